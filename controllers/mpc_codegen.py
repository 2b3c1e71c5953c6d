"""C for the MPC as an ECU component: one module for every gear (``torqueshape mpc-codegen``).

The module (``controllers/c/ts_mpc.c``, its interface ``ts_mpc.h``) runs one period of
:class:`torqueshape.controllers.mpc.LinearMpc` from the estimator's output on: the reference
shaping (preview, the torque signal's offset, the rise after a closure), the contact
disturbance estimate, the settled dead band, the departure seed and mode schedule with the
condensed QP (:mod:`torqueshape.controllers.mpc_qp`, generated here by CasADi as
``ts_mpc_qp``, its model an input), DAQP's solve from the previous active set with an
iteration cap, and the torque monitor (:mod:`torqueshape.controllers.monitor`). What this
module writes:

- ``ts_mpc_qp.c``: the QP data (H, g, Aᵀ dense; bounds; schedule) of
  :func:`qp_data_function` with the departure seed, one Function for every gear;
- ``ts_mpc_tables.h``: per gear the four modes' (A, B, f), the QP's parameter vector, the
  engine's range and the lumped inertias; ``ts_mpc_config.h``: sizes and settings;
- the fixed sources beside this module (``c/``): the driver, the monitor, DAQP's sources
  (vendored from its sdist, MIT) and the header that renames them under ``ts_``;
- ``main.c`` (a recorded tip-in from CSV to commands), ``Makefile``, ``CMakeLists.txt``,
  ``ts_mpc.json`` (the layout) and ``README.md`` (calling it from a 10 ms task, Simulink).

Everything compiles as one translation unit with any C99 compiler, in double or (``-DTS_MPC_FLOAT``)
float. ``max_solves`` > 1 (re-posing the QP on its own schedule) is not in the C module.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import asdict, replace
from pathlib import Path

import casadi as ca
import numpy as np

import torqueshape.estimation as _estimation
from torqueshape.controllers.monitor import MonitorSettings, engine_model
from torqueshape.controllers.mpc import (
    RISE_RATE_FLOOR,
    MpcProblem,
    MpcSettings,
    _departure_plan,
    build_problem,
)
from torqueshape.controllers.mpc_qp import (
    MODE_ORDER,
    PARAMETERS,
    QP_INPUTS,
    QpShape,
    qp_data_function,
    schedule_function,
)
from torqueshape.core.errors import ParameterError
from torqueshape.core.jit import c_compiler, run_command
from torqueshape.estimation.codegen import (
    estimator_models,
    estimator_tables,
    hub_line_periods,
    prior_function,
    structural_entries,
)
from torqueshape.estimation.kalman_step import kalman_step_function
from torqueshape.estimation.model import CHANNELS, EstimatorSettings
from torqueshape.plant.parameters import FORWARD_GEARS, REVERSE, DrivelineParams
from torqueshape.plant.sensors import SensorSettings

__all__ = [
    "C_DIR",
    "FIXED_SOURCES",
    "MODULE",
    "build_command",
    "compile_example",
    "compile_shared",
    "gear_code",
    "generate",
    "module_shape",
    "qp_function",
    "worst_stack",
]

#: The fixed C sources shipped with the package (the estimator's from its own layer).
C_DIR = Path(__file__).parent / "c"
ESTIMATOR_C_DIR = Path(_estimation.__file__).parent / "c"
MODULE = "ts_mpc"
FIXED_SOURCES = ("ts_mpc.c", "ts_mpc.h", "torque_monitor.c", "torque_monitor.h",
                 "daqp_names.h", "main.c", "Makefile", "CMakeLists.txt", "README.md")
ESTIMATOR_SOURCES = ("ts_estimator.c", "ts_estimator.h")
#: the lowest engine speed at start the estimator's hub line is sized for [rad/s] (600 rpm)
MIN_START_SPEED = 600.0 * 2.0 * 3.141592653589793 / 60.0


def gear_code(gear: int | str) -> int:
    """The C module's gear input: 1 … 10, −1 for reverse."""
    return -1 if gear == REVERSE else int(gear)


def module_shape(problems: list[MpcProblem]) -> QpShape:
    """One QP shape for every gear: the union of the gears' A patterns (sizes must agree)."""
    first = problems[0].shape
    pattern: set[tuple[int, int]] = set()
    for pr in problems:
        s = pr.shape
        if (s.horizon, s.n_state, s.lash_index, s.torque_index, s.delay_steps) != (
                first.horizon, first.n_state, first.lash_index, first.torque_index,
                first.delay_steps):
            raise ValueError("the gears' reduced models differ in size: one module cannot "
                             "hold them")
        pattern |= set(s.a_pattern)
    ordered = tuple(sorted(pattern, key=lambda rc: (rc[1], rc[0])))
    return replace(first, a_pattern=ordered)


def qp_function(shape: QpShape, seed_departure: bool = True) -> ca.Function:
    """``ts_mpc_qp``: (z0, plan, request, last, A/B/f per mode, p) → (H, g, Aᵀ, lba, uba,
    lbx, ubx, modes): the QP data of :func:`qp_data_function` posed on the departure seed's
    plan (:func:`torqueshape.controllers.mpc._departure_plan`), H and Aᵀ dense column-major
    (so A row-major, as DAQP reads it)."""
    data = qp_data_function(shape, False)
    schedule = schedule_function(shape, False)
    ins = data.mx_in()
    z0, plan, request, last = ins[:4]
    model, p = ins[4:-1], ins[-1]
    if seed_departure:
        plan = _departure_plan(schedule, z0, plan, request, last, model, p, shape.horizon)
    H, g, A, lba, uba, lbx, ubx, modes = data(z0, plan, *ins[2:])
    outs = [ca.densify(H), g, ca.densify(A.T), lba, uba, lbx, ubx, modes]
    return ca.Function(f"{MODULE}_qp", ins, outs, list(QP_INPUTS),
                       ["h", "g", "a_t", "lba", "uba", "lbx", "ubx", "modes"])


def _c_array(values) -> str:
    return "{" + ", ".join(repr(float(v)) for v in np.ravel(values)) + "}"


def _tables(problems: list[MpcProblem], gears: list) -> str:
    """``ts_mpc_tables.h``: A column-major, as the generated function reads its inputs."""
    rows = []
    for gear, pr in zip(gears, problems, strict=True):
        model = pr.model
        A = [np.asarray(model[i]).ravel(order="F") for i in range(4)]
        B = [np.asarray(model[4 + i]).ravel() for i in range(4)]
        f = [np.asarray(model[8 + i]).ravel() for i in range(4)]
        L = pr.lumped
        rows.append(
            f"    {{ /* gear {gear} */\n"
            f"        {{{', '.join(_c_array(a) for a in A)}}},\n"
            f"        {{{', '.join(_c_array(b) for b in B)}}},\n"
            f"        {{{', '.join(_c_array(x) for x in f)}}},\n"
            f"        {_c_array(pr.p)},\n"
            f"        {L.motoring_torque!r}, {L.max_torque!r}, {L.half_gap!r}, "
            f"{L.sub_gap_flank!r}, {L.inertia_engine!r}, {L.inertia_wheel!r}}}")
    codes = ", ".join(str(gear_code(g)) for g in gears)
    return (
        "/* Per gear: the four modes' A (column-major), B, f in the order positive, "
        "gap_final_drive,\n * gap_transmission, negative; the QP's parameters "
        f"({', '.join(PARAMETERS)});\n * the engine's range [N.m], half gap and sub-gap flank "
        "[rad], lumped inertias [kg.m^2]. Generated. */\n"
        "typedef struct {\n"
        "    ts_real A[4][TS_MPC_NZ * TS_MPC_NZ], B[4][TS_MPC_NZ], f[4][TS_MPC_NZ];\n"
        f"    ts_real p[{len(PARAMETERS)}];\n"
        "    ts_real torque_min, torque_max, half_gap, flank, inertia_engine, inertia_wheel;\n"
        "} ts_mpc_gear_table;\n\n"
        f"static const int ts_mpc_gear_codes[TS_MPC_NGEARS] = {{{codes}}};\n\n"
        "static const ts_mpc_gear_table ts_mpc_tables[TS_MPC_NGEARS] = {\n"
        + ",\n".join(rows) + "\n};\n")


def _config(fn: ca.Function, est_fns, shape: QpShape, settings: MpcSettings,
            monitor: MonitorSettings, sample_time: float, n_gears: int,
            max_iterations: int, engine: tuple[int, float]) -> str:
    N = shape.horizon
    window = monitor.window(sample_time)
    tau = settings.disturbance_time_constant
    gain = min(1.0, sample_time / tau) if tau > 0 else 0.0
    nv, nc = 2 * N, 3 * N
    # DAQP's workspace, generously: M (nc × nv), R⁻¹, L and D of the working set, vectors
    arena = 8 * (nc * nv + nv * nv + (nv + 2) ** 2 + 40 * (nv + nc)) + 65536
    defs = {
        "TS_MPC_N": N, "TS_MPC_NZ": shape.n_state, "TS_MPC_DELAY": shape.delay_steps,
        "TS_MPC_LASH_INDEX": shape.lash_index, "TS_MPC_NGEARS": n_gears,
        "TS_MPC_NV": nv, "TS_MPC_NC": nc,
        "TS_MPC_MODE_POSITIVE": MODE_ORDER.index("positive"),
        "TS_MPC_MODE_NEGATIVE": MODE_ORDER.index("negative"),
        "TS_MPC_SAMPLE_TIME": repr(sample_time),
        "TS_MPC_RATE_WINDOW": max(1, round(1.0 / sample_time)),
        "TS_MPC_PREVIEW_RAMP": int(settings.preview == "ramp"),
        "TS_MPC_RISE_RATE": repr(settings.rise_rate),
        "TS_MPC_RISE_PER_REQUEST_RATE": repr(settings.rise_per_request_rate),
        "TS_MPC_RISE_RATE_FLOOR": repr(RISE_RATE_FLOOR),
        "TS_MPC_DEAD_BAND": repr(settings.twist_rate_dead_band),
        "TS_MPC_DISTURBANCE_GAIN": repr(gain),
        "TS_MPC_FAULT_RATE": repr(settings.fault_rate),
        "TS_MPC_MAX_ITERATIONS": max_iterations,
        "TS_MPC_MONITOR_OVERDELIVERY": repr(monitor.overdelivery_nm),
        "TS_MPC_MONITOR_WITHHOLD": repr(monitor.withhold_margin_nm),
        "TS_MPC_MONITOR_BAND": repr(monitor.sustain_band_nm),
        "TS_MPC_MONITOR_WINDOW": window,
        "TS_MPC_MONITOR_DELIVERED": int(monitor.basis == "delivered"),
        "TS_MPC_MONITOR_DELAY": engine[0], "TS_MPC_MONITOR_LAG": repr(engine[1]),
        "TS_MPC_QP_SZ_ARG": fn.sz_arg(), "TS_MPC_QP_SZ_RES": fn.sz_res(),
        "TS_MPC_QP_SZ_IW": fn.sz_iw(), "TS_MPC_QP_SZ_W": fn.sz_w(),
        "TS_MPC_ARENA_BYTES": arena,
        "TS_MPC_SLIP_LIMIT": repr(settings.slip_limit),
        "TS_MPC_TORQUE_RATE_LIMIT": repr(settings.torque_rate_limit),
        "TS_MPC_STALL_REQUEST": repr(settings.stall_request),
        "TS_MPC_STALL_PERIODS": max(1, round(settings.stall_time / sample_time)),
        "TS_EST_SZ_ARG": max(f.sz_arg() for f in est_fns),
        "TS_EST_SZ_RES": max(f.sz_res() for f in est_fns),
        "TS_EST_SZ_IW": max(f.sz_iw() for f in est_fns),
        "TS_EST_SZ_W": max(f.sz_w() for f in est_fns),
    }
    lines = [f"#define {k} {v}" for k, v in defs.items()]
    return ("/* Sizes and settings of the generated MPC module (torqueshape mpc-codegen). */\n"
            "#ifndef TS_MPC_CONFIG_H\n#define TS_MPC_CONFIG_H\n\n"
            "#ifdef TS_MPC_FLOAT\n#ifndef TS_MONITOR_FLOAT\n#define TS_MONITOR_FLOAT\n#endif\n"
            "#ifndef DAQP_SINGLE_PRECISION\n#define DAQP_SINGLE_PRECISION\n#endif\n#endif\n"
            f"#define TS_MONITOR_MAX_WINDOW {window}\n"
            f"#define TS_MONITOR_MAX_DELAY {max(1, engine[0])}\n\n"
            + "\n".join(lines) + "\n\n#endif\n")


def build_command(output: str, *, double: bool = True, shared: bool = True,
                  sources: tuple[str, ...] = (f"{MODULE}.c",),
                  flags: tuple[str, ...] = ()) -> list[str]:
    """The compiler line that builds the generated folder (run inside it): the module as a
    shared library, or with ``shared`` off ``sources`` as an executable (``main.c`` and
    the module: the example), ``flags`` added (``-DTS_MPC_PROFILE``, sanitizers, …)."""
    cmd = ["cc", "-std=c99", "-O3", "-Idaqp/include", "-I."]
    if not double:
        cmd.append("-DTS_MPC_FLOAT")
    if shared:
        cmd += ["-fPIC", "-shared"]
    return [*cmd, *flags, *sources, "-o", output, "-lm"]


def _layout(shape: QpShape, gears: list, settings: MpcSettings, monitor: MonitorSettings,
            sample_time: float, max_iterations: int, states: list[str],
            estimator_states: tuple[str, ...], sensors: SensorSettings,
            estimator: EstimatorSettings) -> dict:
    N = shape.horizon
    hub = sum(1 for k in estimator_states if k.startswith("hub_speed_lag_"))
    return {
        "module": MODULE,
        "header": f"{MODULE}.h",
        "sample_time_s": sample_time,
        "gears": [gear_code(g) for g in gears],
        "gear_names": [str(g) for g in gears],
        "horizon": N,
        "qp": {"variables": 2 * N, "general_constraints": 3 * N, "bounds": 2 * N,
               "solver": "DAQP 0.11.0 (vendored sources, MIT)",
               "max_iterations": max_iterations,
               "warm_start": "the previous step's active set"},
        "input": {"gear": "int: 1..10, -1 reverse", "driver_request": "N.m",
                  "state": [f"{s} [{u}]" for s, u in zip(states[:4], ("rad/s", "rad/s", "rad",
                                                                       "N.m"), strict=True)],
                  "signal_offset": "N.m"},
        "output": {"command": "N.m", "qp_command": "N.m", "status": "TS_MPC_* bits",
                   "iterations": "int", "modes": N + 1},
        "status_bits": {"TS_MPC_SOLVER_FAILED": 1, "TS_MPC_ITERATION_CAP": 2,
                        "TS_MPC_MONITOR_CLAMP": 4, "TS_MPC_GEAR_CHANGED": 8,
                        "TS_MPC_BAD_INPUT": 16, "TS_MPC_BAD_GEAR": 32,
                        "TS_MPC_SLIP_HELD": 64, "TS_MPC_FAULT_HELD": 128,
                        "TS_MPC_STALL_CLOSED": 256, "TS_MPC_STALL_HELD": 512,
                        "TS_MPC_ESTIMATOR_START": 1024, "TS_MPC_STALL_DECLARED": 2048},
        "fallback": ("a failed or capped solve, a non-finite input or an unknown gear: the "
                     f"request at fault_rate = {settings.fault_rate:g} N.m/s from the last "
                     "command, the plan following it; the next solve starts cold"),
        "estimator": {"states": list(estimator_states), "hub_lag_periods": hub,
                      "sensors": sensors.kind, "settings": asdict(estimator),
                      "channels": list(CHANNELS),
                      "sensor_input": ["engine_speed [rad/s]", "turbine_speed [rad/s]",
                                       "output_speed [rad/s]", "wheel_speed_left [rad/s]",
                                       "wheel_speed_right [rad/s]", "torque_signal [N.m]"]},
        "settings": asdict(settings),
        "monitor": asdict(monitor),
        "units": "SI: rad/s, rad, N.m, s (engine-side frame)",
        "build": {"double": build_command(f"lib{MODULE}.so"),
                  "float": build_command(f"lib{MODULE}_float.so", double=False)},
        "symbols": "every exported symbol starts with ts_",
    }


def generate(out: Path, *, settings: MpcSettings | None = None,
             params: DrivelineParams | None = None, monitor: MonitorSettings | None = None,
             sample_time: float = 0.01, max_iterations: int = 200,
             expand: bool = False, sensors: SensorSettings | None = None,
             estimator: EstimatorSettings | None = None,
             min_start_speed: float = MIN_START_SPEED) -> list[Path]:
    """Write the module for every gear of ``params`` into ``out`` (module docstring), its
    estimator for ``sensors`` (production by default) with its hub line sized for a start at
    ``min_start_speed`` [rad/s] or faster. Staged in a temporary folder and moved in file by
    file: a failure leaves nothing.

    ``expand``: the QP data as one flat SX graph (``Function.expand``) instead of the MX graph
    of per-stage calls: a work vector about a twentieth the size (the state struct shrinks by
    most of its size) for a C file about ten times longer, whose build takes tens of seconds."""
    settings = settings or MpcSettings()
    monitor = monitor or MonitorSettings()
    params = params or DrivelineParams()
    sensors = sensors or SensorSettings.production()
    estimator = estimator or EstimatorSettings()
    if settings.max_solves != 1:
        raise ParameterError("mpc.max_solves", settings.max_solves, "1 (the C module solves "
                             "one QP per step)")
    if not 10 <= max_iterations <= 100000:
        raise ParameterError("max_iterations", max_iterations, "10 … 100000")
    gears = [*FORWARD_GEARS, REVERSE]
    problems = [build_problem(settings, params, g, sample_time) for g in gears]
    shape = module_shape(problems)
    fn = qp_function(shape, settings.seed_departure)
    if expand:
        fn = fn.expand()
    b = hub_line_periods(params, gears, sample_time, sensors, min_start_speed)
    models = estimator_models(params, gears, sample_time, sensors, estimator, b)
    est_fns = _estimator_functions(len(models[0].state_names), structural_entries(models))
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        cg = ca.CodeGenerator(f"{MODULE}_qp.c", {"with_header": False})
        for f in (fn, *est_fns):
            cg.add(f)
        cg.generate(tmp + os.sep)
        texts = {
            f"{MODULE}_tables.h": _tables(problems, gears),
            "ts_est_tables.h": estimator_tables(models, gears, params, sensors, estimator),
            f"{MODULE}_config.h": _config(fn, est_fns, shape, settings, monitor, sample_time,
                                          len(gears), max_iterations,
                                          engine_model(params, sample_time)),
            f"{MODULE}.json": json.dumps(_layout(shape, gears, settings, monitor, sample_time,
                                                 max_iterations,
                                                 list(problems[0].pwa.state_names),
                                                 models[0].state_names, sensors, estimator),
                                         indent=2) + "\n",
        }
        for name, text in texts.items():
            Path(tmp, name).write_text(text)
        _copy_fixed(Path(tmp))
        names = sorted(str(p.relative_to(tmp)) for p in Path(tmp).rglob("*") if p.is_file())
        written = []
        for name in names:
            target = out / name
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(Path(tmp, name), target)
            written.append(target)
    return written


def _estimator_functions(n: int, entries: tuple[tuple, tuple]) -> tuple[ca.Function, ...]:
    """The Kalman period and the fault gates' prior, named under ``ts_est_``, on A's and Q's
    structural patterns ``entries`` (their zeros skipped)."""
    step = kalman_step_function(n, len(CHANNELS), *entries)
    ins = step.mx_in()
    kalman = ca.Function("ts_est_kalman", ins, step(*ins), step.name_in(), step.name_out())
    return kalman, prior_function(n, len(CHANNELS), *entries)


def _copy_fixed(tmp: Path) -> None:
    """The fixed sources, the estimator's and DAQP's (with its licence) into ``tmp``."""
    for name in FIXED_SOURCES:
        shutil.copyfile(C_DIR / name, tmp / name)
    for name in ESTIMATOR_SOURCES:
        shutil.copyfile(ESTIMATOR_C_DIR / name, tmp / name)
    for sub in ("src", "include"):
        (tmp / "daqp" / sub).mkdir(parents=True)
        for f in sorted((C_DIR / "daqp" / sub).iterdir()):
            shutil.copyfile(f, tmp / "daqp" / sub / f.name)
    shutil.copyfile(C_DIR / "daqp" / "LICENSE", tmp / "daqp" / "LICENSE")


def worst_stack(callgraph: str, root: str, recursion_depth: int) -> tuple[int, list[str]]:
    """The worst-case stack use [bytes] from ``root`` and the functions on that path, from
    GCC's ``-fcallgraph-info=su`` graph (``.ci``): the largest sum of frames along a call
    chain. Library calls (no node: ``memset``, ``sqrt``) count 0. Recursion: each cycle of
    mutually recursive functions counts ``recursion_depth`` × the sum of its frames (DAQP's
    only one, ``pivot_last`` → ``remove_constraint`` → ``pivot_last``, works on a working set
    one constraint smaller at each level, so its depth is at most the number of variables
    plus one)."""
    import re

    frames: dict[str, int] = {}
    for title, label in re.findall(r'node: \{ title: "([^"]+)" label: "([^"]*)"', callgraph):
        size = re.search(r"(\d+) bytes", label)
        frames[title] = int(size.group(1)) if size else 0
    calls: dict[str, set[str]] = {n: set() for n in frames}
    for src, dst in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"',
                               callgraph):
        if src in frames and dst in frames:
            calls[src].add(dst)
    start = next((t for t in frames if t == root or t.endswith(":" + root)), None)
    if start is None:
        raise ValueError(f"{root} is not in the call graph")
    component = _components(calls)
    members: dict[int, list[str]] = {}
    for node, c in component.items():
        members.setdefault(c, []).append(node)
    best: dict[int, tuple[int, list[str]]] = {}

    def visit(c: int) -> tuple[int, list[str]]:
        if c not in best:
            nodes = members[c]
            cyclic = len(nodes) > 1 or nodes[0] in calls[nodes[0]]
            own = sum(frames[n] for n in nodes) * (recursion_depth if cyclic else 1)
            below = [visit(d) for d in {component[t] for n in nodes for t in calls[n]} - {c}]
            deepest = max(below, default=(0, []))
            names = sorted(n.split(":")[-1] for n in nodes)
            best[c] = (own + deepest[0], [*names, *deepest[1]])
        return best[c]

    return visit(component[start])


def _components(calls: dict[str, set[str]]) -> dict[str, int]:
    """Strongly connected components (Tarjan, iterative): node → component id."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on, stack, out = set(), [], {}
    counter = 0
    for root in calls:
        if root in index:
            continue
        work = [(root, iter(calls[root]))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    while True:
                        top = stack.pop()
                        on.discard(top)
                        out[top] = index[node]
                        if top == node:
                            break
            elif child not in index:
                index[child] = low[child] = counter
                counter += 1
                stack.append(child)
                on.add(child)
                work.append((child, iter(calls[child])))
            elif child in on:
                low[node] = min(low[node], index[child])
    return out


def _compile(folder: Path, cmd: list[str]) -> None:
    """``cmd`` (:func:`build_command`) with this machine's compiler, inside ``folder``;
    a failure raises with the compiler's message, a Ctrl-C stops it."""
    cc = c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler (cc or gcc) on PATH")
    done = run_command([cc, *cmd[1:]], cwd=str(folder))
    if done.returncode:
        raise subprocess.CalledProcessError(done.returncode, cmd, done.stdout, done.stderr)


def compile_shared(folder: Path, library: Path, *, double: bool = True) -> Path:
    """Build the generated folder into a shared library (the tests' and a user's build)."""
    _compile(folder, build_command(str(Path(library).resolve()), double=double))
    return library


def compile_example(folder: Path, executable: Path, flags: tuple[str, ...] = ()) -> Path:
    """Build ``main.c`` with the module into ``executable`` (``flags``: main.c's options)."""
    _compile(folder, build_command(str(Path(executable).resolve()), shared=False,
                                   sources=("main.c", f"{MODULE}.c"), flags=flags))
    return executable
