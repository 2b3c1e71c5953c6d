"""Wall time of the default `torqueshape compare` (all seed traversal scenarios × all
registered controllers), measured in-process, twice (the first run includes JIT compilation).

    python benchmarks/compare_speed.py

Goal (issue 5): under 60 s on the 2-core machine.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from torqueshape.controllers import registry
from torqueshape.experiments.compare import default_scenarios, run_comparison, write_outputs


def main() -> int:
    names = registry.names()
    scenarios = default_scenarios()
    for label in ("first (with JIT compilation)", "second"):
        t0 = time.perf_counter()
        results, rows, tuning, _ = run_comparison(scenarios, names, progress=lambda _: None)
        t_runs = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as tmp:
            write_outputs(Path(tmp), results, rows, tuning)
        total = time.perf_counter() - t0
        print(f"{label}: {len(scenarios)} scenarios × {len(names)} controllers = {len(rows)} "
              f"closed loops in {t_runs:.2f} s, with outputs {total:.2f} s "
              f"({'met' if total < 60 else 'NOT met'}: goal < 60 s)")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "torqueshape.experiments.cli", "compare",
                       "--out", tmp],
                       check=True, capture_output=True)
        cli = time.perf_counter() - t0
    print(f"`torqueshape compare` as a fresh process (imports, JIT, runs, outputs): {cli:.2f} s "
          f"({'met' if cli < 60 else 'NOT met'}: goal < 60 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
