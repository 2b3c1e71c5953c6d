"""Re-record the golden outputs: ``python tests/golden/record.py`` (about 40 minutes), with
``--limits`` the frontier too (about an hour on 2 cores; ``--limits-only`` for it alone), and
``--monte-carlo`` the output-feedback Monte Carlo alone (about 15 minutes).

Each file here is what one command wrote (or printed), on every shipped scenario:

- ``metrics.csv``, ``metrics.json``, ``tuning.csv``:
  ``torqueshape compare experiments/scenarios/*.toml --tuning`` (every registered controller,
  and the tuning levels of every tunable one);
- ``library-metrics.csv``, ``library-metrics.json``: ``torqueshape compare
  experiments/scenarios/library/*.toml`` (every registered controller, no tuning levels: the
  library checks that every controller runs every case, without a stall);
- ``limits.json`` (``--limits``): ``torqueshape limits`` on the drivability targets
  scenarios (``reports/regenerate.py``'s two runs, their lists joined): each frontier and the
  MPC's and the PID's ``frontier_gap_s``. ``tests/test_targets.py`` reads the gaps, and
  ``tests/test_frontier.py`` replays a recorded point and re-solves one;
- ``monte-carlo.json`` (``--monte-carlo``): ``torqueshape monte-carlo --draws 200`` (the
  seed tip-in, seed 2026, ``pid`` and ``mpc`` each paired with ``none``): its
  ``summary.json``, which ``tests/test_output_feedback.py`` checks the targets on;
- ``claims.json``: ``torqueshape reproduce``;
- ``pid-design.txt``: ``torqueshape pid-design --gear all``.

``tests/test_golden.py`` runs the same commands (but ``limits``) and compares, timing columns
aside. A change
that moves a figure re-records these in the same commit and says why in ``CHANGELOG.md``.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIOS = HERE.parents[1] / "experiments" / "scenarios"
LIBRARY = SCENARIOS / "library"


def record_limits(cli, out: Path) -> None:
    """The two ``limits`` runs of ``reports/regenerate.py``, joined into ``limits.json``."""
    import json

    sys.path.insert(0, str(HERE.parents[1] / "reports"))
    from regenerate import LIMITS_TIP_INS, LIMITS_TIP_OUTS

    root = HERE.parents[1]
    items = []
    for name, files in (("tip-ins", LIMITS_TIP_INS), ("tip-outs", LIMITS_TIP_OUTS)):
        assert cli(["limits", *(str(root / f) for f in files), "--out",
                    str(out / name)]) == 0
        items += json.loads((out / name / "limits.json").read_text())
    (HERE / "limits.json").write_text(json.dumps(items, indent=2) + "\n")


def main() -> int:
    from torqueshape.experiments.cli import main as cli

    if "--limits" in sys.argv[1:] or "--limits-only" in sys.argv[1:]:
        with tempfile.TemporaryDirectory() as tmp:
            record_limits(cli, Path(tmp))
        if "--limits-only" in sys.argv[1:]:
            return 0
    if "--monte-carlo" in sys.argv[1:]:
        with tempfile.TemporaryDirectory() as tmp:
            assert cli(["monte-carlo", "--draws", "200", "--out", tmp]) == 0
            shutil.copyfile(Path(tmp) / "summary.json", HERE / "monte-carlo.json")
        return 0

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        scenarios = sorted(str(p) for p in SCENARIOS.glob("*.toml"))
        assert cli(["compare", *scenarios, "--tuning", "--out", str(out / "compare")]) == 0
        library = sorted(str(p) for p in LIBRARY.glob("*.toml"))
        assert cli(["compare", *library, "--out", str(out / "library")]) == 0
        for name in ("metrics.csv", "metrics.json"):
            shutil.copyfile(out / "library" / name, HERE / f"library-{name}")
        cli(["reproduce", "--out", str(out / "reproduce")])  # exit 1 while a claim fails
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert cli(["pid-design", "--gear", "all"]) == 0
        for src in ("compare/metrics.csv", "compare/metrics.json", "compare/tuning.csv",
                    "reproduce/claims.json"):
            shutil.copyfile(out / src, HERE / Path(src).name)
        (HERE / "pid-design.txt").write_text(buf.getvalue())
    print(f"recorded the golden outputs in {HERE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
