"""The reduced model: derived from the full plant, shown to match it, exported and read back."""

from __future__ import annotations

import itertools
import json
import math
import re
import subprocess

import casadi as ca
import control
import fmpy
import numpy as np
import pytest
import scipy.io
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from torqueshape.core.errors import OperatingPointError, ParameterError
from torqueshape.core.jit import c_compiler
from torqueshape.core.units import REFERENCE_ENGINE_SPEED
from torqueshape.reduced.balanced import balanced_truncation
from torqueshape.reduced.discretize import discretize, max_sample_time
from torqueshape.reduced.export import export_all
from torqueshape.reduced.linearize import LinearModel, linearize_plant, shuffle_frequency_hz
from torqueshape.reduced.validate import (
    build_reduced,
    frequency_table,
    tip_in_comparison,
)

from conftest import requires_c_compiler

SPEED = REFERENCE_ENGINE_SPEED


@pytest.fixture(scope="module")
def full5(params):
    return linearize_plant(params, 5, SPEED)


@pytest.fixture(scope="module")
def reduced5(params):
    return build_reduced(params, 5)


def test_linearization_is_the_exact_jacobian(params, full5):
    # independent check: central finite differences of the CasADi f at the same point
    from torqueshape.plant.model import model_for

    m = model_for(params)
    p = m.parameters(params, 5)
    x0, u0 = full5.x0, full5.u0
    A_fd = np.zeros_like(full5.A)
    for j in range(m.nx):
        h = 1e-6 * max(1.0, abs(x0[j]))
        xp, xm = x0.copy(), x0.copy()
        xp[j] += h
        xm[j] -= h
        A_fd[:, j] = (np.array(m.f(xp, u0, p)).ravel() - np.array(m.f(xm, u0, p)).ravel()) / (
            2 * h)
    # reference: central differences with h = 1e-6: truncation O(h²) and round-off O(ε/h) ≈ 1e-10
    # relative, far inside 1e-5 (the stiff tire rows have entries 1e6 times the smallest)
    np.testing.assert_allclose(full5.A, A_fd, rtol=1e-5, atol=1e-4 * np.abs(full5.A).max())
    assert full5.state_names[0] == "engine_speed" and full5.operating_point.gear == 5


def test_python_control_round_trip_keeps_names(full5):
    sys = full5.to_statespace()
    assert list(sys.state_labels) == list(full5.state_names)
    back = LinearModel.from_statespace(sys)
    np.testing.assert_array_equal(back.A, full5.A)
    assert back.output_names == full5.output_names


def test_reduced_shuffle_frequency_within_3_percent_at_every_gear(params):
    for gear, full, red in frequency_table(params):
        assert abs(red / full - 1) <= 0.03, (gear, full, red)


def test_lumped_values_follow_the_physics(params):
    lo, hi = build_reduced(params, 1).lumped, build_reduced(params, 10).lumped
    # reflected to the input, the wheel side grows as 1/ratio²
    # reference: 1/ratio² exactly for the wheel and vehicle; the propshaft and final drive's own
    # inertias reflect through the gear ratio only, a few % of the total
    assert hi.inertia_wheel / lo.inertia_wheel == pytest.approx(
        (lo.total_ratio / hi.total_ratio) ** 2, rel=0.05)
    assert lo.half_gap > hi.half_gap  # the final drive's gap seen from the input shrinks


def test_tip_in_through_both_backlashes_fits_the_full_plant(params):
    cmp_ = tip_in_comparison(params, 5)
    assert cmp_.fit_engine_speed >= 85.0
    assert cmp_.fit_vehicle_acceleration >= 85.0
    assert cmp_.closure_error <= 0.010


def test_balanced_truncation_keeps_the_shuffle(full5):
    red = balanced_truncation(full5, 4, ["engine_torque_demand"],
                              ["engine_speed", "vehicle_acceleration"])
    assert red.nstates == 4
    # reference: the full linearization's shuffle mode; truncation keeps the dominant Hankel
    # states, whose mode moves by a fraction of a percent
    assert shuffle_frequency_hz(red.A) == pytest.approx(shuffle_frequency_hz(full5.A), rel=0.01)


def _against_fine_rk4(model, mode: str, ts: float) -> None:
    """The discrete mode against the affine ODE with u delayed by τ, integrated by RK4 on a
    2 µs grid (on which the delayed input switches exactly): within 1e-6 at every sample (the
    fine RK4's own error is far below that)."""
    d = discretize(model, ts)
    m = model.modes[mode]
    rng = np.random.default_rng(3)
    u_seq = rng.uniform(-50, 300, 15)
    x0 = np.array([220.0, 219.0, 0.1 if mode == "positive" else (-0.1 if mode == "negative"
                                                                  else 0.0), 20.0])
    tau = model.lumped.delay
    fine = round(ts / 2e-6)
    t_end = ts * len(u_seq)
    tt = np.linspace(0.0, t_end, fine * len(u_seq) + 1)
    x = x0.copy()
    xs_true = [x0.copy()]
    for k in range(len(tt) - 1):
        tm = 0.5 * (tt[k] + tt[k + 1]) - tau
        idx = math.floor(tm / ts + 1e-12)
        u = u_seq[idx] if idx >= 0 else 0.0
        h = tt[k + 1] - tt[k]
        bu = m.B.ravel() * u + m.f
        k1 = m.A @ x + bu
        k2 = m.A @ (x + 0.5 * h * k1) + bu
        k3 = m.A @ (x + 0.5 * h * k2) + bu
        k4 = m.A @ (x + h * k3) + bu
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if (k + 1) % fine == 0:
            xs_true.append(x.copy())
    z = np.concatenate([x0, np.zeros(d.delay_steps)])
    dm = d.modes[mode]
    for k, u in enumerate(u_seq):
        z = dm.A @ z + dm.B.ravel() * u + dm.f
        # reference: RK4 at a 100× finer step: its error (h/100)⁴ ≈ 1e-12 relative; the exact
        # discretization (matrix exponential) agrees to round-off, so 1e-6 is generous
        np.testing.assert_allclose(z[:4], xs_true[k + 1], rtol=1e-6, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["positive", "gap", "negative"])
@pytest.mark.parametrize("ts", [0.01, 0.012])  # 50 ms is 5 steps; at 12 ms a fractional delay
def test_discrete_modes_match_the_continuous_affine_system(reduced5, mode, ts):
    _against_fine_rk4(reduced5, mode, ts)


def _against_solve_ivp(model, mode: str, ts: float) -> None:
    """The discrete mode against SciPy's RK45 (rtol 1e-11) on the affine ODE, integrated piece
    by piece between the instants the delayed input switches: an independent integrator, fast
    enough for the fast suite."""
    d = discretize(model, ts)
    m = {**model.modes, **model.sub_gap_modes()}[mode]
    u_seq = np.random.default_rng(5).uniform(-50, 300, 12)
    tau = model.lumped.delay
    x = np.array([220.0, 219.0, 0.1, 20.0])
    z = np.concatenate([x, np.zeros(d.delay_steps)])
    dm = (d.modes | d.sub_gap_modes)[mode]
    for k, u_now in enumerate(u_seq):
        # over [kT, (k+1)T) the plant sees u_{k−j} from kT on, j = the whole samples of τ
        switches = sorted({k * ts, min(max(k * ts + (tau % ts or ts), k * ts), (k + 1) * ts),
                           (k + 1) * ts})
        for a, b in itertools.pairwise(switches):
            idx = math.floor((0.5 * (a + b) - tau) / ts + 1e-12)
            u = u_seq[idx] if idx >= 0 else 0.0
            x = solve_ivp(lambda _t, y, u=u: m.A @ y + m.B.ravel() * u + m.f, (a, b), x,
                          rtol=1e-11, atol=1e-9).y[:, -1]
        z = dm.A @ z + dm.B.ravel() * u_now + dm.f
        # reference: RK45 at rtol 1e-11 per smooth piece: ~1e-9 relative after 12 samples
        np.testing.assert_allclose(z[:4], x, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("mode", ["gap_transmission", "gap_final_drive"])
def test_the_sub_gap_modes_discretize_exactly_and_keep_their_flank(reduced5, mode):
    """The gap's two halves (the engine group alone; everything up to the pinion) are
    discretized like the contact modes, against the same independent integrator, and the
    discrete model keeps the flank between them and the half gap."""
    _against_solve_ivp(reduced5, mode, 0.01)
    d = discretize(reduced5, 0.01)
    assert d.sub_gap_flank == reduced5.lumped.sub_gap_flank != 0.0
    assert d.half_gap == reduced5.lumped.half_gap


@pytest.mark.parametrize(("delay", "steps"), [(0.0, 0), (0.004, 1), (0.01, 1), (0.013, 2),
                                              (0.05, 5)])
def test_delays_of_none_under_one_sample_and_whole_samples_discretize_exactly(params, delay,
                                                                              steps):
    """No delay (no delay states), a delay under one sample (the fractional case alone), exactly
    one sample, one sample and a fraction, and the truck's own 50 ms (5.000…1 samples in
    floating point: five, not six), at 10 ms: each against an independent integrator."""
    model = build_reduced(params.with_overrides({"engine.delay": delay}), 5)
    assert discretize(model, 0.01).delay_steps == steps
    _against_solve_ivp(model, "positive", 0.01)


@pytest.mark.parametrize("ts", [0.0, -0.01, 0.5, math.nan])
def test_bad_sample_time_is_refused(reduced5, ts):
    with pytest.raises(ParameterError, match=rf"sample_time = {re.escape(repr(ts))} is invalid: "
                                             r"expected \(0, .*\) s: below the Nyquist limit "
                                             "of the fastest kept mode"):
        discretize(reduced5, ts)


def test_the_nyquist_bound_itself_is_refused(reduced5):
    limit = max_sample_time(reduced5)
    with pytest.raises(ParameterError, match="sample_time"):
        discretize(reduced5, limit)
    assert discretize(reduced5, 0.999 * limit).sample_time == 0.999 * limit


def test_every_discrete_mode_keeps_its_name_and_the_model_its_inputs(reduced5):
    d = discretize(reduced5, 0.01)
    assert all(m.name == name for name, m in (d.modes | d.sub_gap_modes).items())
    assert set(d.sub_gap_modes) == set(reduced5.sub_gap_modes())
    assert d.input_names == reduced5.input_names


def test_the_mode_follows_the_lash_angle_with_the_flanks_in_the_gap(reduced5):
    """φ > α: positive; φ < −α: negative; −α ≤ φ ≤ α, both flanks included: the gap."""
    d = discretize(reduced5, 0.01)
    a, i = d.half_gap, d.lash_index
    z = np.zeros(len(d.state_names))

    def mode(phi):
        z[i] = phi
        return d.mode_of(z)

    assert [mode(p) for p in (1.01 * a, a, 0.0, -a, -1.01 * a)] == [
        "positive", "gap", "gap", "gap", "negative"]


def test_bad_operating_points_are_refused(params):
    with pytest.raises(ParameterError, match="gear"):
        linearize_plant(params, 11, SPEED)
    with pytest.raises(OperatingPointError):
        linearize_plant(params, 5, SPEED, 150.0, contact="negative")


@pytest.fixture(scope="module")
def exported(tmp_path_factory, reduced5):
    out = tmp_path_factory.mktemp("export")
    d = discretize(reduced5, 0.01)
    export_all(reduced5, d, out, {"gear": 5})
    return out, d


def test_mat_file_loads_into_ss(exported):
    out, d = exported
    mat = scipy.io.loadmat(out / "reduced.mat")
    sys = control.ss(mat["A"], mat["B"], mat["C"], mat["D"], mat["Ts"].item())
    assert sys.dt == pytest.approx(0.01)
    np.testing.assert_array_equal(sys.A, d.modes["positive"].A)
    np.testing.assert_array_equal(mat["A_gap"], d.modes["gap"].A)


def test_json_and_npz_carry_names_units_and_modes(exported):
    out, d = exported
    data = json.loads((out / "reduced.json").read_text())
    assert data["sample_time_s"] == 0.01 and data["delay_steps"] == 5
    assert set(data["modes"]) == {"positive", "gap", "negative"}
    assert data["units"]["lash_angle"] == "rad"
    np.testing.assert_array_equal(np.array(data["modes"]["gap"]["A_d"]), d.modes["gap"].A)
    npz = np.load(out / "reduced.npz")
    np.testing.assert_array_equal(npz["positive_A_d"], d.modes["positive"].A)


def test_serialized_functions_load_and_agree(exported, reduced5):
    out, d = exported
    f = ca.Function.load(str(out / "reduced_f.casadi"))
    x, u = np.array([220.0, 219.0, 0.3, 100.0]), np.array([150.0])
    np.testing.assert_allclose(np.array(f(x, u)), np.array(reduced5.f(x, u)))
    step = ca.Function.load(str(out / "reduced_step.casadi"))
    z = np.concatenate([x, np.full(5, 100.0)])
    # reference: the in-memory Function: serialization is exact, round-off only
    np.testing.assert_allclose(np.array(step(z, 150.0)).ravel(), d.step(z, 150.0), rtol=1e-12)


@requires_c_compiler
def test_generated_c_compiles_and_runs(exported, reduced5, tmp_path):
    out, _ = exported
    main = tmp_path / "main.c"
    main.write_text("""
#include <stdio.h>
#include "torqueshape_reduced.h"
int main(void) {
  casadi_real x[4] = {220.0, 219.0, 0.3, 100.0}, u[1] = {150.0}, xdot[4];
  const casadi_real* arg[2] = {x, u};
  casadi_real* res[1] = {xdot};
  casadi_int iw[64]; casadi_real w[512];
  if (reduced_f(arg, res, iw, w, 0)) return 1;
  for (int i = 0; i < 4; ++i) printf("%.17g\\n", xdot[i]);
  return 0;
}
""")
    exe = tmp_path / "smoke"
    subprocess.run([c_compiler(), "-O2", "-I", str(out / "reduced_c"), str(main),
                    str(out / "reduced_c" / "torqueshape_reduced.c"), "-lm", "-o", str(exe)],
                   check=True)
    got = np.array([float(v) for v in subprocess.run([str(exe)], check=True, capture_output=True,
                                                      text=True).stdout.split()])
    want = np.array(reduced5.f([220.0, 219.0, 0.3, 100.0], [150.0])).ravel()
    # reference: CasADi's VM on the same expression: gcc -O2 keeps IEEE order, round-off only
    np.testing.assert_allclose(got, want, rtol=1e-12)


def _mat_pwa(mat: dict, z: np.ndarray, u: float) -> np.ndarray:
    """An independent step of the exported .mat: the mode by the lash angle against ±half_gap
    (strictly: on a surface the gap's), then A z + B u + f in NumPy."""
    phi, a = z[list(mat["state_names"]).index("lash_angle")], float(mat["half_gap"].item())
    mode = "positive" if phi > a else ("negative" if phi < -a else "gap")
    return mat[f"A_{mode}"] @ z + mat[f"B_{mode}"].ravel() * u + mat[f"f_{mode}"].ravel()


@requires_c_compiler
@pytest.mark.parametrize("points", [
    [(0.0, None), (0.3, None), (0.3, 160.0), (1.5, 160.0)],  # a step, held: in contact
    [(0.0, None), (0.2, None), (0.2, -30.0), (0.7, -30.0), (0.7, 150.0), (1.5, 150.0)],  # lash
], ids=["torque-step", "tip-out-and-in"])
def test_the_fmu_co_simulated_by_fmpy_steps_as_the_mat_model_with_its_engine_delay(
        exported, points):
    """FMPy's co-simulation master, communication step = the sample time (10 ms), the input a
    step at a sample instant: at every sample instant the FMU's states are the .mat model's
    discrete PWA stepped in NumPy (same arithmetic: 1e-9 relative, far inside the 1e-6 the
    issue allows), and its delay line holds the demand as the other exports'."""
    import scipy.io

    out, d = exported
    assert validate_fmu(str(out / "reduced.fmu")) == []
    mat = scipy.io.loadmat(out / "reduced.mat")
    mat["state_names"] = [str(np.asarray(n).item()) for n in mat["state_names"].ravel()]
    md = fmpy.read_model_description(str(out / "reduced.fmu"))
    start = {v.name: float(v.start) for v in md.modelVariables if v.causality == "output"}
    u0 = float(next(v.start for v in md.modelVariables if v.causality == "input"))
    names = list(d.state_names)
    sig = np.array([(t, u0 if u is None else u) for t, u in points],
                   dtype=[("time", float), ("engine_torque_demand", float)])
    res = fmpy.simulate_fmu(str(out / "reduced.fmu"), fmi_type="CoSimulation", input=sig,
                            stop_time=1.5, output_interval=0.01, output=names)
    z = np.array([start[n] for n in names])
    want = [z]
    for k in range(len(res) - 1):
        z = _mat_pwa(mat, z, float(np.interp(k * 0.01 + 1e-9, sig["time"],
                                              sig["engine_torque_demand"])))
        want.append(z)
    got = np.array([[r[n] for n in names] for r in res])
    want = np.array(want)
    np.testing.assert_allclose(res["time"], 0.01 * np.arange(len(res)), atol=1e-12)
    scale = np.maximum(np.max(np.abs(want), axis=0), 1.0)
    assert np.all(np.abs(got - want) <= 1e-9 * scale)
    k = round(points[2][0] / 0.01)  # the input's step reaches T only after the delay
    assert got[k + 1, names.index("demand_delayed_1")] == pytest.approx(points[2][1])
    assert got[k + 1, names.index("delivered_torque")] == pytest.approx(u0)
    assert np.ptp(got[:, names.index("engine_speed")]) > 1.0  # the model really moved
    phi, a = got[:, names.index("lash_angle")], d.half_gap
    crossed = bool(np.any(phi < -a)) and bool(np.any(np.abs(phi) <= a))
    assert crossed == any(u is not None and u < 0 for _, u in points)  # the tip-out: every mode


def test_reduce_cli_writes_everything_and_refuses_bad_input(tmp_path, capsys):
    from torqueshape.experiments.cli import main

    out = tmp_path / "red"
    assert main(["reduce", "--gear", "3", "--out", str(out), "--no-fmu"]) == 0
    assert (out / "reduced.mat").exists() and (out / "reduced_c" / "torqueshape_reduced.c").exists()
    for argv, key in ((["--gear", "0"], "gear"), (["--sample-time", "-1"], "sample_time"),
                      (["--engine-speed-rpm", "-5"], "engine_speed")):
        bad = tmp_path / "bad"
        assert main(["reduce", *argv, "--out", str(bad)]) == 2
        assert key in capsys.readouterr().err
        assert not bad.exists()


def test_transmission_sub_gap_mode_is_the_engine_group_moving_alone(params):
    """While the transmission lash is open the engine and turbine move on their own: in the full
    plant d(J_e ω_e + J_t ω_t)/dt = T (the converter locked, no loss on that side), and the
    reduced ``gap_transmission`` mode predicts that acceleration; the lumped gap mode, which
    puts the gear set's inertia and spin loss on the engine side, misses it by a quarter."""
    from torqueshape.controllers.baselines import PassThrough
    from torqueshape.experiments.closed_loop import run_closed_loop
    from torqueshape.experiments.scenario import scenario_by_name

    tr = run_closed_loop(scenario_by_name("tip-in-traversal-500"), PassThrough()).trace
    tx = [e for e in tr.events if e.element == "transmission"]
    t0 = next(e.time for e in tx if e.kind == "opening")
    t1 = next(e.time for e in tx if e.kind == "closing" and e.time > t0)
    sel = (tr.time > t0 + 0.005) & (tr.time < t1 - 0.005)
    assert sel.sum() > 50
    je, jt = params.engine.inertia, params.torque_converter.turbine_inertia
    group = np.gradient(je * tr["engine_speed"] + jt * tr["turbine_speed"], tr.time)[sel]
    T = tr["delivered_torque"][sel]
    # reference: d/dt of the engine group's momentum on the 1 ms output grid (np.gradient,
    # O(h²)); the converter's slip torque differs from the delivered torque by ~1%
    np.testing.assert_allclose(group, T, atol=0.02 * np.abs(T).max())
    red = build_reduced(params, 5)
    x = np.vstack([tr["engine_speed"][sel], tr["wheel_speed_reflected"][sel], 0 * T, T])

    def rms_error(mode):
        return np.sqrt(np.mean((mode.A[0] @ x + mode.f[0] - group / (je + jt)) ** 2))

    scale = np.sqrt(np.mean((group / (je + jt)) ** 2))
    assert rms_error(red.sub_gap_modes()["gap_transmission"]) < 0.01 * scale
    assert rms_error(red.modes["gap"]) > 0.15 * scale
