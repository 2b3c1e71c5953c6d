"""Re-record the golden outputs: ``python tests/golden/record.py`` (about 6 minutes).

Each file here is what one command wrote (or printed), on every shipped scenario:

- ``metrics.csv``, ``metrics.json``, ``tuning.csv``:
  ``torqueshape compare experiments/scenarios/*.toml --tuning`` (every registered controller,
  and the tuning levels of every tunable one);
- ``library-metrics.csv``, ``library-metrics.json``: ``torqueshape compare
  experiments/scenarios/library/*.toml`` (every registered controller, no tuning levels: the
  library checks that every controller runs every case, without a stall);
- ``limits.json``: ``torqueshape limits`` on the 1000 N·m/s seed tip-in;
- ``claims.json``: ``torqueshape reproduce``;
- ``pid-design.txt``: ``torqueshape pid-design --gear all``.

``tests/test_golden.py`` runs the same commands and compares, timing columns aside. A change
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
# the 1000 N·m/s seed tip-in: every part of the report (traversals, floors, both controllers'
# best rises) in one run; each limits run takes minutes, and test_limits covers the 500 N·m/s
LIMITS_SCENARIOS = ("seed-3.1.3.1-tip-in-traversal-1000.toml",)


def main() -> int:
    from torqueshape.experiments.cli import main as cli

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        scenarios = sorted(str(p) for p in SCENARIOS.glob("*.toml"))
        assert cli(["compare", *scenarios, "--tuning", "--out", str(out / "compare")]) == 0
        library = sorted(str(p) for p in LIBRARY.glob("*.toml"))
        assert cli(["compare", *library, "--out", str(out / "library")]) == 0
        for name in ("metrics.csv", "metrics.json"):
            shutil.copyfile(out / "library" / name, HERE / f"library-{name}")
        assert cli(["limits", *(str(SCENARIOS / s) for s in LIMITS_SCENARIOS),
                    "--out", str(out / "limits")]) == 0
        cli(["reproduce", "--out", str(out / "reproduce")])  # exit 1 while a claim fails
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert cli(["pid-design", "--gear", "all"]) == 0
        for src in ("compare/metrics.csv", "compare/metrics.json", "compare/tuning.csv",
                    "limits/limits.json",
                    "reproduce/claims.json"):
            shutil.copyfile(out / src, HERE / Path(src).name)
        (HERE / "pid-design.txt").write_text(buf.getvalue())
    print(f"recorded the golden outputs in {HERE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
