"""MPC solve times in closed loop, the generated C module against every peer on the same QP,
and the same optimal control problem in do-mpc.

    python benchmarks/mpc_speed.py            (the peers: pip install -e ".[bench]")

0. The C module (``torqueshape mpc-codegen``) on the seed traversals, production sensors:
   the whole controller (the estimator and guards, then the whole step) from Python (one
   ctypes call) and from the C ``main`` on the recorded sensors; the whole step (shaping,
   schedule, condensing, DAQP from the previous active set, the
   monitor) from the C ``main`` on the recorded estimates (clock_gettime around
   the call; built with ``-DTS_MPC_PROFILE`` it also times the QP data and the solve alone,
   with ``-DTS_MPC_COLD`` every solve starts from an empty working set, and with
   ``-DTS_MAIN_REPEAT=5`` each step's time is the least of five calls from copies of the
   state before it, the step's own cost without the machine's preemptions), beside the same
   condensed QPs (H, g, A, bounds: the C module's own, recorded at each step) solved
   through ``qpsolvers`` by OSQP, proxsuite, PIQP, Clarabel and DAQP's Python package, each
   warm-started from the previous step's solution where it takes one (the solve alone,
   qpsolvers' conversion included; also as the least of five calls per QP, as for our least-of-5
   row), and by cvxpygen's generated C (OSQP, the QP's data as
   DPP parameters: min ½‖L x‖² + gᵀx, H = LᵀL). Median, p99 and max per row, and the ratio
   of each row's to the C main's, all measured in this one run.

1. Every solve of ``mpc`` in closed loop on the seed traversal scenarios: median, p99, max [ms]
   (the whole step from Python: QP data, DAQP, read-back). Goals: median ≤ 0.3 ms, p99 ≤ 1 ms.
2. From recorded closed-loop states, the same OCP posed in do-mpc (discrete model along the same
   mode schedule, impacts and bound rows as time-varying parameters, same horizon, weights, hard
   bounds, the same per-stage slacks with the same penalties, solved by IPOPT as do-mpc does):
   the first commands
   must agree within 1e-4 (relative), and the ratio of median solve times is printed, both
   measured here in one run.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
import time
import warnings

import casadi as ca
import numpy as np

from torqueshape.controllers.mpc import LinearMpc
from torqueshape.controllers.mpc_qp import (
    MODE_ORDER,
    PARAMETERS,
    prediction_function,
    qp_data_function,
)
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name

SCENARIOS = ("tip-in-traversal-500", "tip-in-traversal-1000", "tip-out-traversal-150")


def closed_loop_times() -> tuple[np.ndarray, LinearMpc]:
    times, first = [], None
    for name in SCENARIOS:
        ctrl = LinearMpc(record=True)
        res = run_closed_loop(scenario_by_name(name), ctrl)
        assert res.fallbacks == 0, f"{name}: {res.fallbacks} fallbacks"
        times += res.solve_times_ms
        first = first or ctrl
    return np.array(times), first


FLAGS = ("w_positive", "w_gap_final_drive", "w_gap_transmission", "w_negative", "impact",
         "contact", "coef", "hi_on", "hi", "lo_on", "lo", "arrive_pos", "arrive_neg")


def stage_data(ctrl: LinearMpc, inputs) -> dict[str, np.ndarray]:
    """The schedule, flags and bound values our QP uses for these inputs, read off its data and
    its condensed prediction (so do-mpc gets exactly the same problem, in state form)."""
    pr = ctrl.problem
    N = pr.shape.horizon
    z0, plan, ref, last = inputs
    args = (ref, last, *pr.model, pr.p)
    out = qp_data_function(pr.shape)(z0, plan, *args)
    A, lba, uba, modes = (np.array(ca.densify(out[i])) for i in (2, 3, 4, 7))
    lba, uba, modes = lba.ravel(), uba.ravel(), modes.ravel()
    predict = prediction_function(pr.shape)
    off_dw, off_phi, _ = (np.array(x).ravel() for x in predict(z0, plan, np.zeros(N), *args))
    # the rows' coefficients: R (∂Δω/∂U) and Φ (∂φ/∂U) from the prediction, A = on·R + c·Φ
    cols = [predict(z0, plan, np.eye(N)[j], *args) for j in range(N)]
    R = np.column_stack([np.array(c[0]).ravel() - off_dw for c in cols])
    Phi = np.column_stack([np.array(c[1]).ravel() - off_phi for c in cols])
    rows = A[N:2 * N, :N]
    on = np.any(rows != 0, axis=1).astype(float)
    coef = np.array([float(np.dot(rows[k] - on[k] * R[k], Phi[k]) / max(np.dot(Phi[k], Phi[k]),
                                                                       1e-300)) for k in range(N)])
    hi, lo = uba[N:2 * N], lba[N:2 * N]
    up = (modes[:N] == -1) & (modes[1:] > 0)
    return {
        "w_positive": (modes[:N] == 2).astype(float), "w_gap_final_drive": (modes[:N] == 1) * 1.0,
        "w_gap_transmission": (modes[:N] == -1) * 1.0, "w_negative": (modes[:N] == -2) * 1.0,
        "impact": up.astype(float), "contact": (np.abs(modes[1:]) == 2).astype(float),
        "coef": coef,
        "hi_on": np.isfinite(hi) * 1.0,
        "hi": np.where(np.isfinite(hi), hi + off_dw + coef * off_phi, 0.0),
        "lo_on": np.isfinite(lo) * 1.0,
        "lo": np.where(np.isfinite(lo), lo + off_dw + coef * off_phi, 0.0),
        "arrive_pos": np.isfinite(lba[2 * N:]).astype(float),
        "arrive_neg": np.isfinite(uba[2 * N:]).astype(float),
    }


def dompc_controller(ctrl: LinearMpc):
    import do_mpc

    pr = ctrl.problem
    N, nz = pr.shape.horizon, pr.shape.n_state
    P = dict(zip(PARAMETERS, pr.p, strict=True))
    model = do_mpc.model.Model("discrete")
    z = model.set_variable("_x", "z", shape=(nz, 1))
    u = model.set_variable("_u", "u")
    s = model.set_variable("_u", "s")
    tv = {n: model.set_variable("_tvp", n) for n in (*FLAGS, "r")}
    As, Bs, fs = ([ca.DM(m) for m in pr.model[4 * i:4 * i + 4]] for i in range(3))
    w = [tv[f"w_{m}"] for m in MODE_ORDER]
    pre = sum(wi * (Ai @ z + Bi * u + fi) for wi, Ai, Bi, fi in zip(w, As, Bs, fs, strict=True))
    # the plastic impact where the transmission's sub-gap is left upwards: Δω⁺ = r·Δω
    ratio = 1 + tv["impact"] * (P["impact_ratio"] - 1)
    z_next = ca.vertcat(pre[1] + ratio * (pre[0] - pre[1]), pre[1:])
    model.set_rhs("z", z_next)
    dw = z_next[0] - z_next[1]
    phi = z_next[pr.shape.lash_index]
    T = z_next[pr.shape.torque_index]
    model.set_expression("stage_cost",
                         P["w_request"] * (u - tv["r"]) ** 2 + P["w_delivered"] * (T - tv["r"]) ** 2
                         + tv["contact"] * P["w_twist_rate"] * dw ** 2
                         + P["slack_penalty"] * s + s ** 2)
    speed = dw + tv["coef"] * phi
    for name, expr in {
        "rate_up": u - z[4], "rate_down": z[4] - u,
        "speed_hi": tv["hi_on"] * (speed - tv["hi"] - s),
        "speed_lo": tv["lo_on"] * (tv["lo"] - speed - s),
        "arr_pos": tv["arrive_pos"] * (P["half_gap"] - phi - s),
        "arr_neg": tv["arrive_neg"] * (phi + P["half_gap"] - s),
    }.items():
        model.set_expression(name, expr)
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = N
    mpc.settings.t_step = ctrl.context.sample_time
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-12,
                                "ipopt.acceptable_tol": 1e-12, "ipopt.sb": "yes"}
    mpc.set_objective(lterm=model.aux["stage_cost"], mterm=ca.DM(0))
    mpc.set_rterm(u=P["w_rate"], s=0.0)
    mpc.bounds["lower", "_u", "u"] = P["torque_min"]
    mpc.bounds["upper", "_u", "u"] = P["torque_max"]
    mpc.bounds["lower", "_u", "s"] = 0.0
    step = P["rate_step"]
    mpc.set_nl_cons("rate_up", model.aux["rate_up"], ub=step)
    mpc.set_nl_cons("rate_down", model.aux["rate_down"], ub=step)
    for name in ("speed_hi", "speed_lo", "arr_pos", "arr_neg"):
        mpc.set_nl_cons(name, model.aux[name], ub=0.0)
    data = {"stage": {n: np.zeros(N) for n in FLAGS}, "ref": np.zeros(N)}
    template = mpc.get_tvp_template()

    def tvp_fun(_t):
        for k in range(N):
            for n in FLAGS:
                template["_tvp", k, n] = data["stage"][n][k]
            template["_tvp", k, "r"] = data["ref"][k]
        template["_tvp", N, "r"] = data["ref"][-1]
        return template

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    return mpc, data


def _qp_data(ctrl: LinearMpc, fn) -> list[tuple]:
    """Each recorded step's condensed QP, as the C module poses it."""
    out = []
    for k, ((z0, plan, ref, last), u) in enumerate(ctrl.recorded):
        H, g, At, lba, uba, lbx, ubx, _ = (np.array(x) for x in fn(
            z0, plan, ref, last, *ctrl.recorded_model(k), ctrl.problem.p))
        out.append((H, g.ravel(), At.T, lba.ravel(), uba.ravel(), lbx.ravel(), ubx.ravel(), u))
    return out


def _peer_times(qps: list[tuple], solver: str, repeat: int = 1
                ) -> tuple[list[float], float, int]:
    """(solve times [ms], largest |u₀ − ours| where it returned a solution, how many it did
    not) of one qpsolvers backend on the recorded QPs; with ``repeat``, each QP's time is the
    least of that many calls (each from the same initial values: qpsolvers keeps no state)."""
    from qpsolvers import solve_qp

    times, worst, x, failed = [], 0.0, None, 0
    for H, g, A, lba, uba, lbx, ubx, u in qps:
        up, lo = np.isfinite(uba), np.isfinite(lba)
        G = np.vstack([A[up], -A[lo]])
        h = np.concatenate([uba[up], -lba[lo]])
        best, start = np.inf, x
        for _ in range(repeat):
            t0 = time.perf_counter()
            x = solve_qp(H, g, G, h, lb=lbx, ub=ubx, solver=solver, initvals=start)
            best = min(best, 1e3 * (time.perf_counter() - t0))
        times.append(best)
        if x is None:
            failed += 1
        else:
            worst = max(worst, abs(float(x[0]) - u))
    return times, worst, failed


def _main_table(c, flags: list[str], sensors: bool = False) -> np.ndarray:
    """The C ``main`` built with ``-DTS_MPC_PROFILE`` (and ``flags``) on ``c``'s recorded run,
    the estimate-level rows (``ts_mpc_step``) or with ``sensors`` the sensor-level ones (the
    whole controller, ``ts_mpc_control``): its output table (module docstring of ``main.c``)."""
    import tempfile
    from pathlib import Path

    from torqueshape.controllers.mpc_codegen import compile_example

    with tempfile.TemporaryDirectory() as tmp:
        exe = compile_example(c.c.module.folder, Path(tmp, "main"),
                              ("-DTS_MPC_PROFILE", *flags))
        Path(tmp, "in.csv").write_text(c.recorded_csv(sensors=sensors))
        subprocess.run([str(exe), f"{tmp}/in.csv", f"{tmp}/out.csv"], check=True,
                       capture_output=True)
        return np.loadtxt(f"{tmp}/out.csv", delimiter=",", skiprows=1)


def _cvxpygen_times(qps: list[tuple]) -> tuple[list[float], float, int]:
    """The same QP posed for cvxpygen, DPP-compliant: min ½‖L x‖² + gᵀx, lo ≤ A x ≤ hi,
    xl ≤ x ≤ xu with L (H = LᵀL), g, A and the bounds as parameters (an infinite bound as
    ±1e6: a parameter must be finite); C generated for OSQP (tolerances 1e-6, warm-started
    by the generated code), built, and timed per call of its solve (the parameters'
    canonicalization in C and the solve). (times [ms], largest |u₀ − ours|, failures)."""
    import contextlib
    import importlib
    import os
    import sys
    import tempfile

    import cvxpy as cp
    from cvxpygen import cpg

    H, g, A = qps[0][:3]
    n, m = len(g), len(A)
    x = cp.Variable(n, name="x")
    par = {k: cp.Parameter(shape, name=k) for k, shape in (
        ("L", (n, n)), ("g", n), ("A", (m, n)), ("lo", m), ("hi", m), ("xl", n), ("xu", n))}
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(par["L"] @ x) + par["g"] @ x),
                      [par["A"] @ x >= par["lo"], par["A"] @ x <= par["hi"], x >= par["xl"],
                       x <= par["xu"]])
    assert prob.is_dpp()
    tmp, here = tempfile.mkdtemp(), os.getcwd()
    os.chdir(tmp)  # its code_dir is also the generated package's name
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            cpg.generate_code(prob, code_dir="ts_cvxpygen", solver="OSQP", wrapper=True)
    finally:
        os.chdir(here)
    sys.path.insert(0, tmp)
    module = importlib.import_module("ts_cvxpygen.cpg_module")
    module.set_solver_eps_abs(1e-6)
    module.set_solver_eps_rel(1e-6)
    times, worst, failed = [], 0.0, 0
    for H, g, A, lba, uba, lbx, ubx, u in qps:
        p = module.cpg_params()
        finite = lambda v: np.clip(v, -1e6, 1e6)  # noqa: E731
        p.L = list(np.linalg.cholesky(H).T.flatten(order="F"))
        p.g, p.A = list(g), list(A.flatten(order="F"))
        p.lo, p.hi, p.xl, p.xu = (list(finite(v)) for v in (lba, uba, lbx, ubx))
        upd = module.cpg_updated()
        for k in par:
            setattr(upd, k, True)
        t0 = time.perf_counter()
        res = module.solve(upd, p)
        times.append(1e3 * (time.perf_counter() - t0))
        if res.cpg_info.status not in ("solved", 1):
            failed += 1
        worst = max(worst, abs(float(res.cpg_prim.x[0]) - u))
    return times, worst, failed


def c_module_rows() -> None:
    """Section 0 of the module docstring."""
    from dataclasses import replace

    from torqueshape.controllers.monitor import MonitorSettings
    from torqueshape.controllers.mpc_c import CMpc
    from torqueshape.controllers.mpc_codegen import module_shape, qp_function
    from torqueshape.plant.sensors import SensorSettings

    loose = MonitorSettings(overdelivery_nm=200.0, withhold_margin_nm=200.0)
    rows: dict[str, list[float]] = {k: [] for k in (
        "ours: C controller from Python (ctypes), estimator + whole step",
        "ours: C main, whole controller (estimator, guards, whole step)",
        "ours: C main, whole step", "ours: C main, whole step, least of 5 calls",
        "ours: C main, QP data alone (condensing)", "ours: C main, solve alone (warm start)",
        "ours: C main, solve alone (cold start)")}
    qps, caps, most, iterations = [], 0, 0, []
    for name in SCENARIOS:
        sc = replace(scenario_by_name(name), sensors=SensorSettings.production())
        py, c = LinearMpc(record=True), CMpc(monitor=loose)
        run_closed_loop(sc, py)
        run_closed_loop(sc, c)
        rows["ours: C controller from Python (ctypes), estimator + whole step"] += (
            c.solve_times_ms())
        caps += sum(1 for s in c.statuses if s & 2)
        most = max(most, *c.iterations)
        held = np.array([r[-1] > 0 for r in c.rows])
        warm = _main_table(c, [])[~held]
        cold = _main_table(c, ["-DTS_MPC_COLD"])[~held]
        least = _main_table(c, ["-DTS_MAIN_REPEAT=5"])[~held]
        whole = _main_table(c, [], sensors=True)[~held]
        rows["ours: C main, whole controller (estimator, guards, whole step)"] += list(
            1e-6 * whole[:, 5])
        rows["ours: C main, whole step"] += list(1e-6 * warm[:, 5])
        rows["ours: C main, whole step, least of 5 calls"] += list(1e-6 * least[:, 5])
        rows["ours: C main, QP data alone (condensing)"] += list(1e-6 * warm[:, 6])
        rows["ours: C main, solve alone (warm start)"] += list(1e-6 * warm[:, 7])
        rows["ours: C main, solve alone (cold start)"] += list(1e-6 * cold[:, 7])
        iterations += list(warm[:, 4])
        qps += _qp_data(py, qp_function(module_shape([py.problem])))
    print(f"C module, {len(qps)} QP steps: iteration cap reached {caps} times, at most "
          f"{most} iterations (warm-started: median {np.median(iterations):.0f}, p99 "
          f"{np.percentile(iterations, 99):.0f})")
    agree = {}
    for solver in ("osqp", "proxqp", "piqp", "clarabel", "daqp"):
        try:
            times, worst, failed = _peer_times(qps, solver)
            least, *_ = _peer_times(qps, solver, repeat=5)
        except Exception as exc:  # a backend missing or failing: say so, go on
            print(f"{solver}: not run ({type(exc).__name__}: {exc})")
            continue
        rows[f"{solver} via qpsolvers, same QP, solve alone"] = times
        rows[f"{solver} via qpsolvers, solve alone, least of 5 calls"] = least
        agree[solver] = f"{worst:.1e}" + (f" ({failed} solves failed)" if failed else "")
    try:
        times, worst, failed = _cvxpygen_times(qps)
        rows["cvxpygen C (OSQP), same QP, parameters + solve"] = times
        agree["cvxpygen"] = f"{worst:.1e}" + (f" ({failed} not solved)" if failed else "")
    except Exception as exc:
        print(f"cvxpygen: not run ({type(exc).__name__}: {exc})")
    ref = np.median(rows["ours: C main, whole step"])
    ref99 = np.percentile(rows["ours: C main, whole step"], 99)
    print(f"{'row':58s} {'median':>8s} {'p99':>8s} {'max':>8s}  [ms]  median / p99 vs C main")
    for label, values in rows.items():
        t = np.asarray(values)
        med, p99 = np.median(t), np.percentile(t, 99)
        print(f"{label:58s} {med:8.3f} {p99:8.3f} {t.max():8.3f}  {med / ref:7.1f}× "
              f"{p99 / ref99:7.1f}×")
    print("first command against ours, largest difference [N·m]: "
          + ", ".join(f"{k} {v}" for k, v in agree.items()))
    for label in ("ours: C main, whole controller (estimator, guards, whole step)",
                  "ours: C main, whole step", "ours: C main, whole step, least of 5 calls"):
        t = np.asarray(rows[label])
        print(f"{label}: p99 / median = {np.percentile(t, 99) / np.median(t):.2f} (goal ≤ 2)")


def main() -> int:
    c_module_rows()
    times, ctrl = closed_loop_times()
    print(f"ours, closed loop on {', '.join(SCENARIOS)}: {times.size} solves, median "
          f"{np.median(times):.3f} ms, p99 {np.percentile(times, 99):.3f} ms, max "
          f"{times.max():.3f} ms (goals: median ≤ 0.3 ms, p99 ≤ 1 ms)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import do_mpc  # noqa: F401
    except ImportError:
        print("do-mpc is not installed (pip install -e '.[bench]'): comparison skipped")
        return 0
    mpc, data = dompc_controller(ctrl)
    picks = ctrl.recorded[95:295:10]  # 20 states through the traversal and the settling
    ours, theirs, errors = [], [], []
    for inputs, u in picks:
        z0, plan, ref, last = inputs
        t0 = time.perf_counter()
        ctrl._step(z0, plan, ref, last, *ctrl.problem.model, ctrl.problem.p)
        ours.append(time.perf_counter() - t0)
        data["stage"], data["ref"] = stage_data(ctrl, inputs), ref
        mpc.reset_history()
        mpc.x0 = z0
        mpc.u0 = np.array([last, 0.0])
        mpc.set_initial_guess()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            u_dompc = float(np.ravel(mpc.make_step(z0))[0])
        theirs.append(time.perf_counter() - t0)
        errors.append(abs(u_dompc - u) / max(1.0, abs(u)))
    errors = np.array(errors)
    ratio = np.median(theirs) / np.median(ours)
    print(f"do-mpc (IPOPT) on the same OCP from {len(picks)} recorded states: first command "
          f"agrees within {errors.max():.2e} relative (goal 1e-4: "
          f"{'met' if errors.max() <= 1e-4 else 'NOT met'})")
    print(f"median solve: ours {1e3 * np.median(ours):.3f} ms, do-mpc "
          f"{1e3 * np.median(theirs):.1f} ms: ours {ratio:.0f}× faster (goal ≥ 50×)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
