"""Mutation testing of the core laws with mutmut (not in CI: it takes tens of minutes).

Run from the repository root::

    python tests/mutation/run.py            # every configured module
    python tests/mutation/run.py "torqueshape.reduced.discretize*"   # one module
    python tests/mutation/run.py --results  # the last run's table again

mutmut names a mutant by its file's path and finds it by the importing module's ``__name__``,
so it needs the package laid out as ``src/torqueshape/<layer>/``; the repository keeps its
layers at the top level (installed through setuptools' ``package-dir``). This script stages
that layout in ``build/mutation/`` (the package, ``tests/`` and ``pyproject.toml``, whose
``[tool.mutmut]`` table says what is mutated and which tests run), runs ``mutmut run`` there and
prints killed / survived / other counts per module. The staged tree's ``src/`` comes first on
``sys.path``, ahead of the editable install's finder, so the tests import the mutants.

The survivors and the equivalent mutants are discussed in ``tests/MUTATION.md``.
"""

from __future__ import annotations

import argparse
import collections
import shutil
import subprocess
import sys
from pathlib import Path

__all__ = ["main", "stage"]

ROOT = Path(__file__).resolve().parents[2]
STAGE = ROOT / "build" / "mutation"
LAYERS = ("core", "plant", "reduced", "controllers", "experiments")
_IGNORE = shutil.ignore_patterns("__pycache__", "*.so", "jit_*.c", ".hypothesis")


def stage(target: Path = STAGE) -> Path:
    """Copy the package into ``target/src/torqueshape`` with the tests and the project file.

    mutmut's state (``target/mutants``) goes too: every run starts clean.
    """
    package = target / "src" / "torqueshape"
    if (target / "mutants").exists():
        shutil.rmtree(target / "mutants")
    if package.exists():
        shutil.rmtree(package)
    shutil.copytree(ROOT / "torqueshape", package, ignore=_IGNORE)
    for layer in LAYERS:
        shutil.copytree(ROOT / layer, package / layer, ignore=_IGNORE)
    if (target / "tests").exists():
        shutil.rmtree(target / "tests")
    shutil.copytree(ROOT / "tests", target / "tests", ignore=_IGNORE)
    shutil.copy2(ROOT / "pyproject.toml", target / "pyproject.toml")
    return target


def results(target: Path = STAGE) -> dict[str, collections.Counter]:
    """Per module, the count of each mutant status in mutmut's last run."""
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"],
                         cwd=target, capture_output=True, text=True, check=True).stdout
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for line in out.splitlines():
        name, _, status = line.strip().rpartition(": ")
        if not name:
            continue
        module = name.split(".x")[0].split(".x\u01c1")[0]
        counts[module][status] += 1
    return counts


def _print(counts: dict[str, collections.Counter]) -> None:
    print(f"{'module':42s} {'killed':>7s} {'survived':>9s} {'other':>6s} {'score':>7s}")
    for module, c in sorted(counts.items()):
        killed = c["killed"] + c["timeout"]
        survived = c["survived"]
        other = sum(c.values()) - killed - survived
        score = killed / (killed + survived) if killed + survived else float("nan")
        print(f"{module:42s} {killed:7d} {survived:9d} {other:6d} {score:7.1%}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="mutant name globs (default: every module)")
    ap.add_argument("--results", action="store_true", help="print the last run's table only")
    ap.add_argument("--max-children", type=int, default=2, help="parallel mutants (default 2)")
    args = ap.parse_args(argv)
    if not args.results:
        stage()
        subprocess.run([sys.executable, "-m", "mutmut", "run",
                        "--max-children", str(args.max_children), *args.names],
                       cwd=STAGE, check=False)
    _print(results())
    return 0


if __name__ == "__main__":
    sys.exit(main())
