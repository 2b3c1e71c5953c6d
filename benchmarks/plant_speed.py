"""Plant simulation speed: our JIT-compiled RK4 against SciPy's solve_ivp, side by side.

Same model (the CasADi plant of the default F-150), same 20 s manoeuvre (tip-in through both
backlashes, tip-out through them, tip-in again), same input, one run of this script on one
core. Accuracy is matched: each peer runs at the loosest tolerance that is at least as accurate
as ours, both measured against a tight CVODES reference (rtol = atol = 1e-10, the request
sampled every 0.05 ms). Error = max |engine speed − reference| over the trace [rpm].

    python benchmarks/plant_speed.py [--quick]

Prints wall times, ratios (peer / ours) and our real-time factor. Goal (issue 2): ≥ 500× real
time and ≥ 20× faster than solve_ivp.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the goal says

import numpy as np
from scipy.integrate import solve_ivp

from torqueshape.core.units import REFERENCE_ENGINE_SPEED, rad_s_to_rpm
from torqueshape.plant.model import model_for
from torqueshape.plant.modes import linearize
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.simulate import (
    PiecewiseLinear,
    SimulationSettings,
    Simulator,
)
from torqueshape.plant.steady_state import solve_operating_point

DURATION = 20.0
REQUEST = PiecewiseLinear([
    [0, -30], [1.0, -30], [1.5, 220], [8.0, 220], [9.5, -30], [14.0, -30], [14.55, 520],
    [20.0, 520],
])


def _err(t_ref, y_ref, t, y) -> float:
    return float(rad_s_to_rpm(np.max(np.abs(np.interp(t_ref, t, y) - y_ref))))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the slowest peer tolerances")
    args = ap.parse_args()
    params = DrivelineParams()
    op = solve_operating_point(params, 5, REFERENCE_ENGINE_SPEED, -10.0, contact="negative")
    model = model_for(params)
    i_w = model.state_index("engine_speed")

    print("reference: CVODES rtol=atol=1e-10, request sampled every 0.05 ms ...", flush=True)
    ref_sim = Simulator(params, 5, SimulationSettings(step=5e-5, output_interval=1e-3,
                                                      cvodes_tolerance=1e-10))
    t0 = time.perf_counter()
    ref = ref_sim.run(op.x, DURATION, REQUEST, method="cvodes")
    t_cvodes = time.perf_counter() - t0
    t_ref, w_ref = ref.time, ref["engine_speed"]

    sim = Simulator(params, 5)
    t0 = time.perf_counter()
    sim.run(op.x, 1.0, REQUEST)  # JIT compilation happens here, once
    t_compile = time.perf_counter() - t0
    walls = []
    for _ in range(5):
        t0 = time.perf_counter()
        ours = sim.run(op.x, DURATION, REQUEST)
        walls.append(time.perf_counter() - t0)
    t_ours = min(walls)
    e_ours = _err(t_ref, w_ref, ours.time, ours["engine_speed"])
    print(f"ours: RK4 h = {sim.settings.step * 1e3:.2f} ms, JIT: {t_ours * 1e3:.1f} ms "
          f"(best of 5; median {np.median(walls) * 1e3:.1f} ms; compile once {t_compile:.1f} s), "
          f"error {e_ours:.4f} rpm, {DURATION / t_ours:.0f}× real time", flush=True)

    p = sim.p
    f_fn = model.f
    tau = params.engine.delay

    def u_of(t):
        return np.array([float(REQUEST(t - tau)), 700.0, 0.0, 0.0])

    def rhs(t, x):
        return np.array(f_fn(x, u_of(t), p)).ravel()

    def jac(t, x):
        return linearize(model, x, u_of(t), p)[0]

    rows = []
    tolerances = [1e-4, 1e-5, 1e-6, 1e-7, 1e-8] if not args.quick else [1e-5, 1e-6, 1e-7]
    for method in ("LSODA", "Radau"):
        chosen = None
        for rtol in tolerances:
            print(f"  solve_ivp {method} rtol={rtol:g} ...", end=" ", flush=True)
            t0 = time.perf_counter()
            sol = solve_ivp(rhs, (0.0, DURATION), op.x, method=method, rtol=rtol,
                            atol=rtol * 1e-2, jac=jac, t_eval=t_ref, max_step=0.01)
            wall = time.perf_counter() - t0
            e = _err(t_ref, w_ref, sol.t, sol.y[i_w]) if sol.success else math.inf
            print(f"{wall:.2f} s, error {e:.4f} rpm, {sol.nfev} f-evals", flush=True)
            if e <= e_ours:
                chosen = (rtol, wall, e)
                break
            chosen = (rtol, wall, e)  # most accurate tried, if none matched
        rows.append((method, *chosen))

    print()
    print("| simulator | setting | wall time [s] | error [rpm] | ratio to ours "
          "| real-time factor |")
    print("|---|---|---|---|---|---|")
    print(f"| ours (RK4, JIT) | h = {sim.settings.step * 1e3:.2f} ms | {t_ours:.4f} | "
          f"{e_ours:.4f} | 1.0 | {DURATION / t_ours:.0f}× |")
    for method, rtol, wall, e in rows:
        matched = "" if e <= e_ours else " (not matched: less accurate)"
        print(f"| solve_ivp {method} | rtol = {rtol:g}{matched} | {wall:.3f} | {e:.4f} | "
              f"{wall / t_ours:.0f}× | {DURATION / wall:.1f}× |")
    print(f"| CVODES reference | rtol = 1e-10, 0.05 ms input | {t_cvodes:.3f} | 0 | "
          f"{t_cvodes / t_ours:.0f}× | {DURATION / t_cvodes:.1f}× |")
    goal_rt = DURATION / t_ours >= 500
    goal_peer = all(wall / t_ours >= 20 for _, _, wall, _ in rows)
    print(f"\ngoal ≥ 500× real time: {'met' if goal_rt else 'NOT met'} "
          f"({DURATION / t_ours:.0f}×); goal ≥ 20× faster than solve_ivp: "
          f"{'met' if goal_peer else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
