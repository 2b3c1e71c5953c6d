"""Mutation testing of the core laws with mutmut (not in CI: it takes tens of minutes).

Run from the repository root::

    python tests/mutation/run.py            # every configured module
    python tests/mutation/run.py "torqueshape.reduced.discretize*"   # one module
    python tests/mutation/run.py --results  # the last run's table again
    python tests/mutation/run.py --tests tests/test_scenario.py \
        "torqueshape.experiments.scenario.x_scenario_from_dict*"   # these tests only
    python tests/mutation/run.py --recheck --tests tests/test_metrics.py   # see below

``--recheck`` runs the last run's surviving and untested mutants again, against the tests and
project file as they are now (``--tests`` names the files; default: the selection), without
mutmut's stats run: the loop of writing a test for a survivor. It prints each verdict and the
table with those verdicts in place of the old ones.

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
import fnmatch
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

__all__ = ["main", "stage"]

ROOT = Path(__file__).resolve().parents[2]
STAGE = ROOT / "build" / "mutation"
LAYERS = ("core", "plant", "reduced", "controllers", "experiments")
_IGNORE = shutil.ignore_patterns("__pycache__", "*.so", "jit_*.c", ".hypothesis")


def stage(target: Path = STAGE, tests: list[str] | None = None) -> Path:
    """Copy the package into ``target/src/torqueshape`` with the tests and the project file.

    mutmut's state (``target/mutants``) goes too: every run starts clean. ``tests`` replaces
    the project file's test selection (``pytest_add_cli_args_test_selection``) in the copy.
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
    project = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    if tests:
        project = _with_test_selection(project, tests)
    (target / "pyproject.toml").write_text(project, encoding="utf-8")
    return target


def _with_test_selection(project: str, tests: list[str]) -> str:
    """The project file with ``[tool.mutmut]``'s test selection replaced by ``tests``."""
    key = "pytest_add_cli_args_test_selection = ["
    start = project.index(key)
    end = project.index("]", start + len(key)) + 1
    listed = ", ".join(f'"{t}"' for t in tests)
    return project[:start] + key + listed + "]" + project[end:]


def results(target: Path = STAGE) -> dict[str, collections.Counter]:
    """Per module, the count of each mutant status in mutmut's last run."""
    return _count(_statuses(target))


def _statuses(target: Path = STAGE) -> dict[str, str]:
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"],
                         cwd=target, capture_output=True, text=True, check=True).stdout
    pairs = (line.strip().rpartition(": ") for line in out.splitlines())
    return {name: status for name, _, status in pairs if name}


def _selection(project: str) -> list[str]:
    return tomllib.loads(project)["tool"]["mutmut"]["pytest_add_cli_args_test_selection"]


def recheck(names: list[str], tests: list[str] | None, target: Path = STAGE) -> dict[str, str]:
    """Run each surviving or untested mutant of the last run (matching ``names``) against the
    current tests; the verdicts, and the last run's other statuses, by mutant name."""
    statuses = _statuses(target)
    project = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    tests = tests or _selection(project)
    work = target / "mutants" / "recheck"
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(ROOT / "tests", work / "tests",
                    ignore=shutil.ignore_patterns("__pycache__", ".hypothesis", "golden"))
    (work / "pyproject.toml").write_text(project, encoding="utf-8")
    todo = [n for n, st in statuses.items() if st in ("survived", "no tests")
            and (not names or any(fnmatch.fnmatch(n, g) for g in names))]
    for name in ["", *todo]:
        env = dict(os.environ, MUTANT_UNDER_TEST=name,
                   PYTHONPATH=str(target / "mutants" / "src"))
        run = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-n", "0",
                              "-p", "no:benchmark", "-p", "no:cacheprovider", "-m", "not slow",
                              *tests], cwd=work, env=env, capture_output=True, text=True,
                             check=False)
        if not name:
            if run.returncode != 0:
                raise SystemExit("the unmutated code fails these tests:\n" + run.stdout[-3000:])
            continue
        statuses[name] = "killed" if run.returncode != 0 else "survived"
        print(f"{statuses[name]:9s} {name}", flush=True)
    return statuses


def _count(statuses: dict[str, str]) -> dict[str, collections.Counter]:
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for name, status in statuses.items():
        counts[name.split(".x")[0]][status] += 1
    return counts


def _print(counts: dict[str, collections.Counter]) -> None:
    """Killed (a timeout counts), survived, no test ran it (counted as surviving in the score),
    and not run (outside the name globs)."""
    print(f"{'module':42s} {'killed':>7s} {'survived':>9s} {'no tests':>9s} {'not run':>8s}"
          f" {'score':>7s}")
    for module, c in sorted(counts.items()):
        killed = c["killed"] + c["timeout"]
        survived = c["survived"]
        untested = c["no tests"]
        not_run = sum(c.values()) - killed - survived - untested
        tried = killed + survived + untested
        if not tried:
            continue
        print(f"{module:42s} {killed:7d} {survived:9d} {untested:9d} {not_run:8d}"
              f" {killed / tried:7.1%}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="mutant name globs (default: every module)")
    ap.add_argument("--results", action="store_true", help="print the last run's table only")
    ap.add_argument("--max-children", type=int, default=2, help="parallel mutants (default 2)")
    ap.add_argument("--tests", nargs="+", metavar="FILE",
                    help="test files to run instead of pyproject's selection")
    ap.add_argument("--recheck", action="store_true",
                    help="re-run the last run's survivors against the current tests")
    args = ap.parse_args(argv)
    if args.recheck:
        _print(_count(recheck(args.names, args.tests)))
        return 0
    if not args.results:
        stage(tests=args.tests)
        subprocess.run([sys.executable, "-m", "mutmut", "run",
                        "--max-children", str(args.max_children), *args.names],
                       cwd=STAGE, check=False)
    _print(results())
    return 0


if __name__ == "__main__":
    sys.exit(main())
