"""Regenerate the measured figures kept here: ``python reports/regenerate.py`` from the
repository's root (several minutes on 2 cores).

Each folder is what one command wrote, and each report in it opens with the command and the
commit that produced it:

- ``compare/``: the controllers on the seed traversals, the 3rd- and 8th-gear tip-ins, with
  the tunable controllers' tuning levels (``summary.md``, ``metrics.csv``, ``tuning.csv``,
  overlays, ``pareto.png``);
- ``library/``: every controller on the scenario library (``experiments/scenarios/library/``:
  3rd/8th tip-outs, a pedal tap, three tip-ins in a row, towing, a slipping clutch);
- ``limits/tip-ins/``, ``limits/tip-outs/``: what physics allows on the drivability targets
  scenarios (``experiments/targets.py``): each one's frontier and the MPC's and the PID's
  ``frontier_gap_s`` (``limits.md``, ``limits.json``, ``limits.png``; about an hour);
- ``monte-carlo/``: ``pid`` and ``mpc`` on 200 drawn trucks and sensors, each paired with
  ``none`` on the same truck (``summary.md``, ``draws.csv``, ``monte-carlo.png``; about 25
  minutes);
- ``reproduce/``: the seed's Chapter 3 claims (``report.md``, figures);
- ``sweeps/robustness/``, ``sweeps/sensitivity/``: the shipped sweeps (``sweeps/*.toml``):
  the table (``runs.parquet``, ``runs.csv``), ``summary.md`` with the percentiles, the Sobol
  or Morris indices and what drives clunk and shuffle, ``ecdf.png``, ``sensitivity.png``
  (each journal is started afresh, and not kept; about 15 and 35 minutes);
- ``pid-design.md``: the PID's gains and margins in every gear.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import sys
from pathlib import Path

from torqueshape.core.atomic import atomic_write_text
from torqueshape.core.provenance import provenance
from torqueshape.experiments.cli import main as cli

SCENARIOS = [f"experiments/scenarios/{name}.toml" for name in (
    "seed-3.1.2.2-tip-in-traversal-500", "seed-3.1.3.1-tip-in-traversal-1000",
    "seed-3.1.2.1-tip-out-traversal-150", "tip-in-gear3-500", "tip-in-gear8-500")]
LIMITS_TIP_INS = [f"experiments/scenarios/{name}.toml" for name in (
    "seed-3.1.2.2-tip-in-traversal-500", "tip-in-gear3-500", "tip-in-gear8-500",
    "seed-3.1.3.1-tip-in-traversal-1000")]
LIMITS_TIP_OUTS = ["experiments/scenarios/seed-3.1.2.1-tip-out-traversal-150.toml",
                   "experiments/scenarios/library/tip-out-gear3-150.toml",
                   "experiments/scenarios/library/tip-out-gear8-150.toml"]
RUNS = [
    ["compare", *SCENARIOS, "--tuning", "--out", "reports/compare"],
    ["compare", *sorted(str(p) for p in Path("experiments/scenarios/library").glob("*.toml")),
     "--out", "reports/library"],
    ["limits", *LIMITS_TIP_INS, "--out", "reports/limits/tip-ins"],
    ["limits", *LIMITS_TIP_OUTS, "--out", "reports/limits/tip-outs"],
    ["monte-carlo", "--draws", "200", "--out", "reports/monte-carlo"],
    ["reproduce", "--out", "reports/reproduce"],
    ["sweep", "sweeps/robustness.toml", "--out", "reports/sweeps/robustness"],
    ["sweep", "sweeps/sensitivity.toml", "--out", "reports/sweeps/sensitivity"],
]


def main() -> int:
    if not Path("reports/regenerate.py").is_file():
        print("error: run from the repository's root", file=sys.stderr)
        return 2
    for argv in RUNS:
        print("torqueshape " + " ".join(argv), flush=True)
        if argv[0] == "sweep":  # a fresh sweep, not a resumed one
            shutil.rmtree(Path(argv[-1]) / "journal", ignore_errors=True)
        if cli(argv) not in (0, 1):  # reproduce exits 1 while a claim fails
            return 1
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        cli(["pid-design", "--gear", "all"])
    origin = provenance("torqueshape pid-design --gear all")
    atomic_write_text(Path("reports/pid-design.md"),
                      f"# PID gains and margins\n\n{origin}\n\n```\n{buf.getvalue()}```\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
