"""How a sweep scales (issue 22), measured side by side in one run on this machine:

1. throughput: the same closed-loop sweep on a local Dask cluster of 1 worker and of 2
   (workers warmed first: imports and compiled code loaded), and their ratio;
2. per-run overhead: the same chunks sent through the same cluster with an evaluator that does
   no work (scheduling, serialisation of the units and rows, the journal) per run, as a fraction
   of a run's own simulation time; and the whole sweep's efficiency,
   Σ run time / (wall time × workers);
3. the compiled-code cache: a fresh process's first closed loop (``mpc``) with an empty cache
   against one with the cache the first left warm.

    python benchmarks/sweep_speed.py [--points N]

Targets: 2 workers ≥ 1.8× 1 worker; overhead ≤ 10% of a run; a warm cache removes the compile.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from torqueshape.experiments.sweep_exec import dask_client, run_sweep
from torqueshape.experiments.sweep_runs import Unit
from torqueshape.experiments.sweep_spec import sweep_spec_from_dict


def _spec(points: int, seed: int):
    return sweep_spec_from_dict({
        "name": "speed", "scenarios": ["tip-in-traversal-500"], "controllers": ["none", "pid"],
        "seed": seed, "design": {"method": "lhs", "samples": points},
        "factors": {"plant.final_drive.backlash_deg": {"scale": [0.7, 1.3]},
                    "plant.vehicle.mass": {"scale": [0.85, 1.15]}}})


def nothing(unit: Unit) -> list[dict]:
    """An evaluator that does no work: rows of the size a run's are, at once."""
    return [{"run_id": f"{unit.stage}:{unit.point:06d}:{unit.scenario_index}:{c}",
             **unit.values, **{f"m{i}": 0.0 for i in range(40)}, "failed": False,
             "run_time_s": 0.0} for c in unit.controllers]


def _timed(client, spec, evaluator=None) -> tuple[float, list[dict]]:
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        kw = {"evaluator": evaluator} if evaluator else {}
        res = run_sweep(spec, Path(out), client, "bench", stream=open(os.devnull, "w"), **kw)
        return time.perf_counter() - t, res.rows


def throughput(points: int) -> dict[int, tuple[float, float]]:
    """workers → (wall time, Σ run time) of one sweep of ``points`` trucks."""
    out = {}
    for workers in (1, 2):
        with dask_client(workers=workers) as client:
            _timed(client, _spec(2 * workers, 99))  # warm every worker
            wall, rows = _timed(client, _spec(points, 1))
            out[workers] = (wall, sum(r["run_time_s"] for r in rows))
            if workers == 2:
                noop, _ = _timed(client, _spec(points, 1), nothing)
                out[0] = (noop, 0.0)
    return out


_FIRST_RUN = """
import time
t = time.perf_counter()
from dataclasses import replace
from torqueshape.controllers import registry
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.plant.sensors import SensorSettings
s = replace(scenario_by_name("tip-in-traversal-500"), sensors=SensorSettings.production())
run_closed_loop(s, registry.make("mpc"))
print(time.perf_counter() - t)
"""


def cache_start() -> tuple[float, float]:
    """(cold, warm): a fresh process's first mpc closed loop, empty cache, then warm."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "TORQUESHAPE_CACHE_DIR": cache}
        times = [float(subprocess.run([sys.executable, "-c", _FIRST_RUN], env=env, check=True,
                                      capture_output=True, text=True).stdout.split()[-1])
                 for _ in range(2)]
    return times[0], times[1]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=32, help="trucks per timed sweep")
    points = ap.parse_args().points
    t = throughput(points)
    runs = 2 * points
    (w1, r1), (w2, r2), (noop, _) = t[1], t[2], t[0]
    print(f"{runs} closed-loop runs (none, pid on {points} trucks):")
    print(f"  1 worker : {w1:6.1f} s, {runs / w1:5.2f} runs/s, efficiency {r1 / w1:.0%}")
    print(f"  2 workers: {w2:6.1f} s, {runs / w2:5.2f} runs/s, efficiency {r2 / (2 * w2):.0%}")
    speedup = w1 / w2
    print(f"  speed-up 2 vs 1: {speedup:.2f}× ({'met' if speedup >= 1.8 else 'NOT met'}: "
          "target ≥ 1.8×)")
    per_run = r2 / runs
    overhead = 2 * noop / runs  # worker-seconds of a no-op sweep, per run
    print(f"  overhead per run (no-op evaluator through the same cluster): {overhead * 1e3:.1f} "
          f"ms = {overhead / per_run:.1%} of a run's {per_run:.2f} s "
          f"({'met' if overhead / per_run <= 0.10 else 'NOT met'}: target ≤ 10%)")
    cold, warm = cache_start()
    print(f"first mpc closed loop in a fresh process: cold cache {cold:.1f} s, warm {warm:.1f} s"
          f" ({cold / warm:.1f}×; the compile removed: {cold - warm:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
