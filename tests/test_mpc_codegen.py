"""The generated C MPC module: built from source in double and float, it runs the closed loop
as the Python MPC does, allocates nothing, exports only ``ts_`` names, caps its solver with a
fallback, and its monitor holds the envelope."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from torqueshape.controllers.monitor import MonitorSettings, TorqueMonitor
from torqueshape.controllers.mpc import LinearMpc, MpcSettings
from torqueshape.controllers.mpc_c import CModule, CMpc
from torqueshape.controllers.mpc_codegen import (
    compile_example,
    compile_shared,
    generate,
    worst_stack,
)
from torqueshape.core.errors import ParameterError
from torqueshape.estimation.backlash_kalman import BacklashKalman
from torqueshape.experiments.cli import main
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.experiments.sweep_runs import _scenario_fields
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.sensors import SensorFaults, SensorSettings

from conftest import requires_c_compiler

pytestmark = requires_c_compiler

#: an envelope the shipped MPC stays inside, so the C loop can be held equal to the Python one
LOOSE = MonitorSettings(overdelivery_nm=200.0, withhold_margin_nm=200.0)


def _production(name: str, **fields):
    """A shipped scenario on production sensors, reshaped by sweep factors (``gear``,
    ``ramp_rate_nm_s``, ``grade_percent``, …) where given."""
    sc = replace(scenario_by_name(name), sensors=SensorSettings.production())
    return _scenario_fields(sc, fields)


@pytest.fixture(scope="module")
def module_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ts_mpc")
    assert main(["mpc-codegen", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def seed_runs():
    """The seed tip-in on production sensors: Python's MPC and the C module's, side by side."""
    sc = _production("tip-in-traversal-500")
    py = run_closed_loop(sc, LinearMpc())
    c = CMpc(monitor=LOOSE)
    res = run_closed_loop(sc, c)
    return sc, py, res, c


def _commands(result) -> np.ndarray:
    return np.asarray(result.trace.signals["torque_request"], float)


def test_the_folder_holds_sources_build_files_and_the_layout(module_dir):
    layout = json.loads((module_dir / "ts_mpc.json").read_text())
    assert layout["gears"] == [*range(1, 11), -1]
    assert layout["qp"]["variables"] == 2 * layout["horizon"]
    for name in ("ts_mpc.c", "ts_mpc.h", "ts_mpc_qp.c", "ts_mpc_tables.h", "main.c",
                 "Makefile", "CMakeLists.txt", "README.md", "daqp/LICENSE", "daqp/src/daqp.c"):
        assert (module_dir / name).is_file(), name
    assert not list(module_dir.rglob("*.a")) and not list(module_dir.rglob("*.so"))


def _faulty(name: str, **faults):
    sc = scenario_by_name(name)
    return replace(sc, sensors=replace(SensorSettings.production(),
                                       faults=SensorFaults(**faults)))


def _other_sensors() -> SensorSettings:
    from torqueshape.plant.sensors import AbsRing, TorqueSignal, TurbineWheel

    p = SensorSettings.production()
    return replace(p, abs_ring=replace(AbsRing(), teeth=96, edges=12), bus_period_s=0.01,
                   bus_latency_s=0.005, turbine=replace(TurbineWheel(), teeth=24),
                   torque=replace(TorqueSignal(), delay_s=0.03, noise_nm=2.0))


def _drawn(name: str, index: int):
    """A drawn truck (plant away from the controller's model), seed not used elsewhere."""
    from torqueshape.experiments.draws import draws

    return draws(index + 1, 909)[index].apply(scenario_by_name(name))


@pytest.mark.parametrize("scenario", [
    lambda: _production("tip-in-traversal-500"),
    lambda: _production("tip-out-traversal-150"),
    # off the shipped rows: 8th gear at another pace and grade (its stall guard fires)
    lambda: _production("tip-in-traversal-500", gear=8, ramp_rate_nm_s=700.0,
                        grade_percent=3.0),
    # the fault checks and guards: a wheel speed lost, the torque signal's jump, a slipping
    # converter, and a drawn truck in 3rd gear
    lambda: _faulty("tip-in-traversal-500", wheel="dropout", wheel_at_s=1.1),
    lambda: _faulty("tip-in-traversal-500", torque_jump_nm=60.0, torque_jump_at_s=1.1),
    lambda: replace(scenario_by_name("tip-in-slipping-clutch-500"),
                    sensors=SensorSettings.production()),
    lambda: _scenario_fields(_drawn("tip-in-traversal-500", 3), {"gear": 3}),
    # sensors not in the repository: a finer ABS ring on a faster bus, a coarser turbine
    # wheel, a slower torque signal (a module generated for them)
    lambda: replace(scenario_by_name("tip-out-traversal-150"), sensors=_other_sensors()),
], ids=["seed-tip-in", "seed-tip-out", "gear8-700-grade3", "wheel-dropout", "torque-jump",
        "slipping-clutch", "drawn-truck-gear3", "other-sensors"])
def test_the_c_controller_runs_the_closed_loop_as_the_python_mpc(scenario):
    """Estimator, guards, QP step and monitor all in C, against LinearMpc with its
    BacklashKalman on the C's layout: the same commands, fallbacks and sensor faults."""
    sc = scenario()
    ctrl = CMpc(monitor=LOOSE)
    res = run_closed_loop(sc, ctrl)
    py = run_closed_loop(sc, LinearMpc(estimator=BacklashKalman(
        hub_lag_periods=ctrl.hub_lag_periods)))
    assert py.fallback_reasons == res.fallback_reasons
    assert py.sensor_faults == res.sensor_faults
    assert np.max(np.abs(_commands(py) - _commands(res))) <= 1e-6
    assert max(ctrl.iterations) < ctrl.c.module.layout["qp"]["max_iterations"] - 1
    assert not any(s & 3 for s in ctrl.statuses)


def test_the_c_estimator_follows_backlash_kalman_period_for_period():
    """The C filter's estimate, period by period, against BacklashKalman fed the same
    sensor samples and applied commands (a wheel that freezes mid-run included): the state
    the step sees, the torque signal's offset and the health."""
    from torqueshape.estimation.base import EstimatorContext, Measurement

    sc = _faulty("tip-in-traversal-1000", wheel="freeze", wheel_at_s=1.2)
    ctrl = CMpc(monitor=LOOSE)
    res = run_closed_loop(sc, ctrl)
    assert res.sensor_faults
    kf = BacklashKalman(hub_lag_periods=ctrl.hub_lag_periods)
    c = ctrl.context
    kf.reset(EstimatorContext(c.params, c.gear, c.sample_time, c.initial_request, c.sensors))
    L = ctrl.problem.lumped  # the first period's command: the held request, as delivered
    applied = min(max(c.initial_request, L.motoring_torque), L.max_torque)
    errors = []
    for row, sensors, (u, _) in zip(ctrl.rows, ctrl.sensor_rows, ctrl.outputs, strict=True):
        m = Measurement(*sensors[3:])
        est = kf.update(row[0], m, applied)
        errors.append(np.max(np.abs(np.r_[est.x, est.signal_offset] - np.array(row[3:8]))
                             / np.array([100.0, 100.0, 0.01, 100.0, 100.0])))
        applied = u
    assert len(errors) == len(ctrl.rows) > 250
    assert max(errors) <= 1e-9
    assert tuple(res.sensor_faults) == kf.estimate().faults


def _build_main(folder: Path, tmp: Path, extra: list[str]) -> Path:
    return compile_example(folder, tmp / "ts_mpc_main", tuple(extra))


def _replay(exe: Path, csv: str, tmp: Path) -> tuple[str, np.ndarray]:
    (tmp / "in.csv").write_text(csv)
    done = subprocess.run([str(exe), str(tmp / "in.csv"), str(tmp / "out.csv")],
                          capture_output=True, text=True, check=True)
    return done.stdout, np.loadtxt(tmp / "out.csv", delimiter=",", skiprows=1)


def _run_main(folder: Path, csv: str, tmp: Path, extra: list[str]) -> tuple[str, np.ndarray]:
    return _replay(_build_main(folder, tmp, extra), csv, tmp)


def test_main_replays_the_recorded_tip_in_with_no_allocation(seed_runs, tmp_path):
    _, _, _, ctrl = seed_runs
    folder = ctrl.c.module.folder
    wrap = ["-DTS_COUNT_ALLOC", "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc,--wrap=free"]
    exe = _build_main(folder, tmp_path, wrap)
    for sensors in (True, False):  # the whole controller, and the step on the estimate
        out, table = _replay(exe, ctrl.recorded_csv(sensors=sensors), tmp_path)
        assert "allocations: init 0, steps 0" in out
        assert len(table) == len(ctrl.rows)
        # the example's commands are the closed loop's own, bit for bit up to the CSV's digits
        assert np.max(np.abs(table[:, 1] - np.array(ctrl.outputs)[:, 0])) <= 1e-9


def test_every_exported_symbol_has_the_prefix(module_dir, tmp_path):
    cc = shutil.which("gcc") or shutil.which("cc")
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("no nm")
    obj = tmp_path / "ts_mpc.o"
    subprocess.run([cc, "-std=c99", "-O2", "-I.", "-Idaqp/include", "-c", "ts_mpc.c", "-o",
                    str(obj)], cwd=module_dir, check=True)
    listed = subprocess.run([nm, "-g", "--defined-only", str(obj)], capture_output=True,
                            text=True, check=True).stdout.split("\n")
    names = [line.split()[-1] for line in listed if line.strip()]
    assert "ts_mpc_step" in names and "ts_daqp_ldp" in names
    assert [n for n in names if not n.startswith("ts_")] == []


def test_strict_c99_in_double_and_float_and_the_worst_stack_is_bounded(module_dir):
    cc = shutil.which("gcc") or shutil.which("cc")
    for flags in ([], ["-DTS_MPC_FLOAT"]):
        done = subprocess.run([cc, "-std=c99", "-pedantic", "-Wall", "-Werror", "-O2", "-I.",
                               "-Idaqp/include", *flags, "-c", "ts_mpc.c", "-o", "strict.o"],
                              check=False, cwd=module_dir, capture_output=True,
                              text=True)
        assert done.returncode == 0, done.stderr
    done = subprocess.run(["make", "stack"], check=False, cwd=module_dir, capture_output=True,
                          text=True)
    if done.returncode != 0:
        pytest.skip(f"make stack (GCC >= 10's -fcallgraph-info): {done.stderr[-200:]}")
    graph = (module_dir / "ts_mpc_stack.ci").read_text()
    nv = json.loads((module_dir / "ts_mpc.json").read_text())["qp"]["variables"]
    for root in ("ts_mpc_control", "ts_mpc_step", "ts_mpc_init"):
        total, path = worst_stack(graph, root, nv + 1)
        assert path[0] == root and 0 < total < 1 << 20
        print(f"{root}: worst-case stack {total} bytes via {' → '.join(path)}")


@pytest.mark.parametrize("name", ["tip-in-traversal-500", "tip-in-traversal-1000"])
def test_the_float_build_lands_a_tip_in_as_the_double_one(name):
    """Float against double through the same closed loop: the same clunk and response (the
    commands differ by a few N·m where the QP's conditioning meets float's 7 digits)."""
    from torqueshape.experiments.compare import metrics_row, reference_acceleration

    sc = _production(name)
    ref = reference_acceleration(sc)
    metrics = []
    for double in (True, False):
        ctrl = CMpc(monitor=LOOSE, double=double)
        res = run_closed_loop(sc, ctrl)
        assert res.fallbacks == 0 and not any(s & 3 for s in ctrl.statuses)
        metrics.append(metrics_row(res, ref).metrics)
    dbl, flt = metrics
    assert flt["clunk_rad_s"] == pytest.approx(dbl["clunk_rad_s"], rel=0.02)
    assert flt["response_time_s"] == pytest.approx(dbl["response_time_s"], abs=0.01)


def test_an_iteration_cap_falls_back_to_the_rate_limited_request(tmp_path):
    out = tmp_path / "capped"
    generate(out, monitor=LOOSE, max_iterations=10)
    lib = compile_shared(out, out / "libts_mpc.so")
    module = CModule(out, lib)
    step = module.new(5, 20.0, True)
    settings = MpcSettings()
    seen, last = [], 20.0
    for k in range(60):
        r = 20.0 if k < 5 else 250.0
        u, _qp, status, iterations, _ = step.step(r, [200.0, 200.0, 0.03, last], 0.0)
        step.applied(u, True)
        if status & 2:  # capped: the request at fault_rate from the last command
            assert status & 1 and iterations <= 10
            expected = last + min(max(r - last, -settings.fault_rate * 0.01),
                                  settings.fault_rate * 0.01)
            assert u == pytest.approx(expected, abs=1e-9)
        seen.append(status)
        last = u
    assert any(s & 2 for s in seen)


def test_bad_input_and_an_unknown_gear_give_the_fallback_and_a_gear_change_is_flagged(
        seed_runs):
    module = seed_runs[3].c.module
    step = module.new(5, 20.0, True)
    u, _, status, _, _ = step.step(float("nan"), [200.0, 200.0, 0.03, 20.0], 0.0)
    assert status & 16 and math.isfinite(u)
    step.gear = 11
    u, _, status, _, _ = step.step(30.0, [200.0, 200.0, 0.03, 20.0], 0.0)
    assert status & 32 and math.isfinite(u)
    step.gear = 6
    _, _, status, _, _ = step.step(30.0, [200.0, 200.0, 0.03, 20.0], 0.0)
    assert status & 8 and not status & 48
    with pytest.raises(RuntimeError, match="ts_mpc_init"):
        module.new(11, 20.0, True)


@pytest.mark.parametrize("basis", ["command", "delivered"])
def test_the_default_monitor_holds_the_envelope_and_counts_its_clamps(seed_runs, basis):
    """With the monitor's default bounds, in either basis, the shipped MPC's tip-in is
    clamped: each period's command is the Python monitor's verdict on the module's own
    command, held periods included, and each clamp is a counted fallback."""
    from torqueshape.controllers.monitor import engine_model

    sc = seed_runs[0]
    settings = MonitorSettings(basis=basis)
    ctrl = CMpc(monitor=settings)
    res = run_closed_loop(sc, ctrl)
    L, c = ctrl.problem.lumped, ctrl.context
    monitor = TorqueMonitor(settings, c.sample_time, c.initial_request,
                            (L.motoring_torque, L.max_torque),
                            engine_model(c.params, c.sample_time))
    clamps = 0
    for row, (u, qp) in zip(ctrl.rows, ctrl.outputs, strict=True):
        before = monitor.clamps
        assert monitor.step(row[2], qp) == pytest.approx(u, abs=1e-9)
        clamps += monitor.clamps > before
    assert clamps > 0 and res.fallbacks >= clamps


def test_codegen_refuses_bad_settings_by_name_and_writes_nothing(tmp_path):
    with pytest.raises(ParameterError, match="max_solves"):
        generate(tmp_path / "x", settings=MpcSettings(max_solves=2))
    assert not (tmp_path / "x").exists()
    assert main(["mpc-codegen", "--horizon", "3", "--out", str(tmp_path / "y")]) == 2
    assert main(["mpc-codegen", "--max-iterations", "1", "--out", str(tmp_path / "z")]) == 2
    assert main(["mpc-codegen", "--sample-time", "0", "--out", str(tmp_path / "w")]) == 2
    bad = tmp_path / "bad.toml"
    for text in ("monitor = 3\n", "[monitor]\noverdelivery_nm = -1.0\n", "[monitor]\nb = 1\n"):
        bad.write_text(text)
        assert main(["mpc-codegen", "--monitor", str(bad), "--out", str(tmp_path / "v")]) == 2
    assert not any((tmp_path / d).exists() for d in "yzwv")


def test_another_truck_gets_its_own_tables(tmp_path):
    worn = DrivelineParams().with_overrides({"transmission.backlash_deg": 6.5})
    generate(tmp_path / "a")
    generate(tmp_path / "b", params=worn)
    a, b = ((tmp_path / d / "ts_mpc_tables.h").read_text() for d in "ab")
    assert a != b
    assert (tmp_path / "a" / "ts_mpc_qp.c").read_text() == (
        tmp_path / "b" / "ts_mpc_qp.c").read_text()


@pytest.mark.parametrize("name,fields", [
    ("tip-in-traversal-500", {}),
    ("tip-out-traversal-150", {}),
    # off the shipped rows
    ("tip-in-traversal-500", {"gear": 3, "ramp_rate_nm_s": 400.0, "grade_percent": -2.0}),
    ("tip-in-traversal-500", {"gear": 8, "ramp_rate_nm_s": 700.0, "grade_percent": 3.0}),
])
def test_the_c_step_agrees_with_an_independent_numpy_and_quadprog_qp(name, fields):
    """Each QP step of the C closed loop against the same QP condensed in NumPy and solved by
    quadprog (tests/reference_mpc.py), from the inputs the Python MPC posed at that step."""
    from reference_mpc import Reference, solve

    from torqueshape.controllers.mpc_qp import PARAMETERS

    sc = _production(name, **fields)
    py = LinearMpc(record=True)
    run_closed_loop(sc, py)
    ctrl = CMpc(monitor=LOOSE)
    run_closed_loop(sc, ctrl)
    qp_c = [qp for row, (_, qp) in zip(ctrl.rows, ctrl.outputs, strict=True) if row[-1] == 0]
    assert len(qp_c) == len(py.recorded) >= 250
    pr, s = py.problem, py.problem.shape
    errors = []
    for k, (((z0, plan, ref, last), _), c) in enumerate(zip(py.recorded, qp_c, strict=True)):
        reference = Reference(py.recorded_model(k), pr.p, PARAMETERS, s.horizon,
                              s.lash_index, s.torque_index, s.delay_steps)
        (H, g, A, lo, hi, lbx, ubx), _ = reference.qp(z0, plan, ref, last)
        errors.append(abs(solve(H, g, A, lo, hi, lbx, ubx)[0] - c))
    print(f"{name} {fields}: {len(errors)} steps, largest difference {max(errors):.2e} N·m")
    assert max(errors) <= 1e-6


def test_no_step_reaches_the_iteration_cap_on_monte_carlo_trucks():
    """Drawn trucks (backlash, stiffness, mass, torque-signal error, sensor noise) on both seed
    traversals, the controller on its nominal model: the solver always converges, under the
    cap."""
    from torqueshape.experiments.draws import draws

    cap = None
    for name in ("tip-in-traversal-500", "tip-out-traversal-150"):
        for d in draws(8, 2026):
            ctrl = CMpc()
            run_closed_loop(d.apply(scenario_by_name(name)), ctrl)
            cap = ctrl.c.module.layout["qp"]["max_iterations"]
            assert not any(s & 3 for s in ctrl.statuses), d.index
            assert max(ctrl.iterations) < cap - 1


def test_mpc_c_is_registered_on_request_with_the_mpc_settings():
    from torqueshape.controllers import registry

    assert "mpc-c" in registry.names() and "mpc-c" not in registry.default_names()
    ctrl = registry.make("mpc-c", {"mpc": MpcSettings(horizon=20)})
    assert isinstance(ctrl, CMpc) and ctrl.settings.horizon == 20
    own = registry.make("mpc-c", {"mpc-c": MpcSettings(horizon=25), "mpc": MpcSettings()})
    assert own.settings.horizon == 25


@pytest.mark.slow
def test_the_expanded_module_replays_the_seed_tip_in_as_the_mx_one(seed_runs, tmp_path):
    """``--expand`` (one flat SX graph for the QP data): a far smaller state, the same
    commands on the recorded seed tip-in, call for call."""
    _, _, _, ctrl = seed_runs
    out = tmp_path / "expanded"
    assert main(["mpc-codegen", "--expand", "--out", str(out), "--monitor",
                 str(_monitor_file(tmp_path))]) == 0
    module = CModule(out, compile_shared(out, out / "libts_mpc.so"))
    assert module.state_size < ctrl.c.module.state_size / 2
    step = module.new(ctrl.context.gear, ctrl.context.initial_request, True)
    for row, (u, _) in zip(ctrl.rows, ctrl.outputs, strict=True):
        if row[-1] > 0:
            mine = step.pass_through(row[2], row[-1])
        else:
            mine = step.step(row[2], row[3:7], row[7])[0]
        step.applied(mine, True)
        assert mine == pytest.approx(u, abs=1e-9)


def _monitor_file(tmp_path: Path) -> Path:
    path = tmp_path / "monitor.toml"
    path.write_text(f"[monitor]\noverdelivery_nm = {LOOSE.overdelivery_nm}\n"
                    f"withhold_margin_nm = {LOOSE.withhold_margin_nm}\n")
    return path


def test_the_flat_entry_for_simulink_steps_as_the_struct_one(seed_runs):
    """``ts_mpc_step_flat`` (scalars and arrays, for the C Caller block) on two states side by
    side with ``ts_mpc_step``, through the recorded seed tip-in."""
    ctrl = seed_runs[3]
    module = ctrl.c.module
    a = module.new(ctrl.context.gear, ctrl.context.initial_request, True)
    b = module.new(ctrl.context.gear, ctrl.context.initial_request, True)
    for row in ctrl.rows:
        if row[-1] > 0:
            ua, ub = a.pass_through(row[2], row[-1]), b.pass_through(row[2], row[-1])
        else:
            ua, _, status, *_ = a.step(row[2], row[3:7], row[7])
            ub, flat_status = b.step_flat(row[2], row[3:7], row[7])
            assert flat_status == status
        assert ua == ub
        a.applied(ua, True)
        b.applied(ub, True)


def test_the_flat_controller_entry_runs_as_the_struct_one(seed_runs):
    """``ts_mpc_control_flat`` (six sensor values in an array) beside ``ts_mpc_control`` on
    two states, through the recorded seed tip-in's sensors: the same commands and status,
    and both the closed loop's own."""
    from torqueshape.estimation.base import Measurement

    ctrl = seed_runs[3]
    module = ctrl.c.module
    a = module.new(ctrl.context.gear, ctrl.context.initial_request, True)
    b = module.new(ctrl.context.gear, ctrl.context.initial_request, True)
    for row, (u, _) in zip(ctrl.sensor_rows, ctrl.outputs, strict=True):
        m = Measurement(*row[3:])
        out = a.control(row[2], m)
        ua, status = float(out.command), int(out.status)
        ub, flat_status = b.control_flat(row[2], m)
        assert (ua, status) == (ub, flat_status) and ua == u
        a.applied(ua, True)
        b.applied(ub, True)


def _spoiled_row(values: list, k: int, rng) -> str:
    """One CSV row: gear 5 first; else, one period in seven or so, one value after the gear
    made special (NaN, ±∞, ±1e300, 0)."""
    if k == 0:
        values[1] = 5
    if rng.random() < 0.15:
        values[int(rng.integers(2, 9))] = float(rng.choice(
            [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0]))
    return ",".join(str(v) if isinstance(v, int) else repr(float(v)) for v in values)


def _hostile_csv(seed: int, rows: int = 400) -> str:
    """Random periods in main.c's format: wild but finite values, non-finite ones, unknown
    gears, gear changes and held periods."""
    rng = np.random.default_rng(seed)
    from torqueshape.controllers.mpc_c import RECORD_COLUMNS

    lines = [",".join(RECORD_COLUMNS)]
    for k in range(rows):
        values = [k * 0.01, int(rng.choice([5, 5, 5, 1, 10, -1, 11, 0])),
                  rng.uniform(-100, 500), rng.uniform(-50, 800), rng.uniform(-50, 800),
                  rng.uniform(-0.5, 0.5), rng.uniform(-100, 500), rng.uniform(-50, 50),
                  float(rng.choice([0.0] * 9 + [400.0, -1.0, math.nan]))]
        lines.append(_spoiled_row(values, k, rng))
    return "\n".join(lines) + "\n"


def _hostile_sensor_csv(seed: int, rows: int = 400) -> str:
    """Random sensor periods in main.c's format around a cruise: noise, spikes, NaN and
    infinite readings, frozen and dropped wheels, unknown gears and gear changes."""
    rng = np.random.default_rng(seed)
    from torqueshape.controllers.mpc_c import SENSOR_COLUMNS

    lines = [",".join(SENSOR_COLUMNS)]
    w = 200.0
    for k in range(rows):
        w = float(np.clip(w + rng.normal(0, 5), 20, 600))
        values = [k * 0.01, int(rng.choice([5] * 12 + [1, 10, -1, 11, 0])),
                  rng.uniform(-100, 500), w, w + rng.normal(0, 2), w / 1.52,
                  w / 5.396, w / 5.396 * rng.choice([1.0, 1.0, 1.0, 0.0]),
                  rng.uniform(-100, 500)]
        lines.append(_spoiled_row(values, k, rng))
    return "\n".join(lines) + "\n"


def test_hostile_input_never_crashes_the_module_nor_leaves_a_non_finite_command(seed_runs,
                                                                                 tmp_path):
    """The recorded tip-in and random hostile periods through main.c, under AddressSanitizer
    and UndefinedBehaviorSanitizer where the compiler has them: no report, exit 0, every
    command finite, and every period with a bad input or gear flagged."""
    ctrl = seed_runs[3]
    folder = ctrl.c.module.folder
    flags = ["-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
    cc = shutil.which("gcc") or shutil.which("cc")
    probe = subprocess.run([cc, *flags, "-x", "c", "-", "-o", str(tmp_path / "probe")],
                           input="int main(void){return 0;}", text=True, capture_output=True,
                           check=False)
    exe = _build_main(folder, tmp_path, flags if probe.returncode == 0 else [])
    for csv in (ctrl.recorded_csv(), _hostile_csv(1), _hostile_csv(2)):
        _, table = _replay(exe, csv, tmp_path)
        assert np.all(np.isfinite(table[:, 1]))
        inputs = np.genfromtxt(csv.splitlines()[1:], delimiter=",")
        stepped = ~(inputs[:, 8] > 0)
        bad = ~np.all(np.isfinite(inputs[:, 2:8]), axis=1) & stepped
        assert np.all(table[bad, 3].astype(int) & 16)
    for csv in (ctrl.recorded_csv(sensors=True), _hostile_sensor_csv(3), _hostile_sensor_csv(4)):
        _, table = _replay(exe, csv, tmp_path)
        assert np.all(np.isfinite(table[:, 1]))
        inputs = np.genfromtxt(csv.splitlines()[1:], delimiter=",")
        unknown = ~np.isin(inputs[:, 1], [*range(1, 11), -1])
        assert np.all(table[unknown, 3].astype(int) & 32)


def test_worst_stack_sums_the_deepest_chain_and_bounds_recursion():
    """A synthetic call graph in GCC's .ci form: main → a (100) → b (50), main → c (10) → d
    (30) ⇄ e (20) recursive; library calls count nothing."""
    nodes = {"main": 8, "a": 100, "b": 50, "c": 10, "d": 30, "e": 20}
    text = "".join(f'node: {{ title: "f.c:{n}" label: "{n}\\nf.c:1:1\\n{b} bytes (static)" }}\n'
                   for n, b in nodes.items())
    edges = [("main", "a"), ("a", "b"), ("main", "c"), ("c", "d"), ("d", "e"), ("e", "d")]
    text += "".join(f'edge: {{ sourcename: "f.c:{s}" targetname: "f.c:{t}" }}\n'
                    for s, t in edges)
    text += 'edge: { sourcename: "f.c:b" targetname: "memset" }\n'
    assert worst_stack(text, "a", 3) == (150, ["a", "b"])
    # the cycle d ⇄ e counts depth × (30 + 20): 8 + 10 + 3·50 = 168 > 8 + 150
    total, path = worst_stack(text, "main", 3)
    assert total == 168 and path[:2] == ["main", "c"] and set(path[2:]) == {"d", "e"}
    assert worst_stack(text, "main", 1)[0] == 158
    with pytest.raises(ValueError, match="not in the call graph"):
        worst_stack(text, "nowhere", 3)
