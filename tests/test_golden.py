"""The golden outputs (``tests/golden/``): every shipped scenario through ``compare`` (three of
them with their tuning levels), the scenario library through ``compare``, ``reproduce`` and
``pid-design``,
against what was recorded. (``limits.json``, an hour to record, is pinned by
``tests/test_frontier.py``: a recorded point replayed, one re-solved.)

A refactoring leaves every figure identical; a change that moves one re-records the files
(``python tests/golden/record.py``) in the same commit and says why in ``CHANGELOG.md``.
Only wall-clock columns are left out. Numbers are compared as written (``metrics.csv`` at six
significant digits) or, in JSON, to 1e-9 relative: the runs are deterministic, so anything
larger is a changed result, not noise.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
from pathlib import Path

import pytest
from golden.record import LIBRARY, SCENARIOS

from torqueshape.experiments.cli import main

GOLDEN = Path(__file__).parent / "golden"
SCENARIO_FILES = sorted(p.name for p in SCENARIOS.glob("*.toml"))
LIBRARY_FILES = sorted(p.name for p in LIBRARY.glob("*.toml"))
WALL_CLOCK = {"solve_ms_median", "solve_ms_p99"}
#: the scenarios whose tuning rows are compared here too (``--tuning`` runs every tunable
#: controller at each of its levels, four times the work): a traversal each way and a gear
#: of its own. Every scenario's own rows are compared; ``record.py`` records all tuning rows.
TUNING_FILES = ("seed-3.1.2.1-tip-out-traversal-150.toml", "seed-3.1.2.2-tip-in-traversal-500.toml",
                "tip-in-gear8-500.toml")

pytestmark = pytest.mark.slow


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in csv.DictReader(fh)]


def _scenario_name(file: str, folder: Path = SCENARIOS) -> str:
    import tomllib

    return tomllib.loads((folder / file).read_text())["name"]


def _same_json(a, b, where: str = "") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _same_json(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same_json(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and isinstance(b, (int, float)):
        assert (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-9,
                                                                  abs_tol=1e-12), (where, a, b)
    else:
        assert a == b, (where, a, b)


def test_the_tuning_rows_compared_are_shipped_scenarios_with_recorded_rows():
    import csv as _csv

    with open(GOLDEN / "tuning.csv", newline="") as fh:
        recorded = {r["scenario"] for r in _csv.DictReader(fh)}
    assert set(TUNING_FILES) <= set(SCENARIO_FILES)
    assert {_scenario_name(f) for f in TUNING_FILES} <= recorded


@pytest.mark.parametrize("file", SCENARIO_FILES)
def test_compare_matches_the_golden_rows(file, tmp_path):
    out = tmp_path / "compare"
    tuning = file in TUNING_FILES
    assert main(["compare", str(SCENARIOS / file), *(["--tuning"] if tuning else []),
                 "--out", str(out)]) == 0
    name = _scenario_name(file)
    pairs = (("metrics.csv", "metrics.csv"), ("tuning.csv", "tuning.csv"))[:2 if tuning else 1]
    for ours, golden in pairs:
        want = [r for r in _rows(GOLDEN / golden) if r["scenario"] == name]
        assert want, f"no golden rows for {name}"
        assert _rows(out / ours) == want
    # and at full precision
    ours = json.loads((out / "metrics.json").read_text())
    golden = json.loads((GOLDEN / "metrics.json").read_text())
    for key, golden_key in (("runs", "runs"), ("tuning", "tuning"))[:2 if tuning else 1]:
        want = [{k: v for k, v in r.items() if k not in WALL_CLOCK}
                for r in golden[golden_key] if r["scenario"] == name]
        _same_json([{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in ours[key]], want)


@pytest.mark.parametrize("file", LIBRARY_FILES)
def test_every_controller_runs_every_library_case_without_a_stall_as_recorded(file, tmp_path):
    """The scenario library: every registered controller runs it (exit 0: no run failed),
    none stalls, and every figure is the recorded one."""
    out = tmp_path / "library"
    assert main(["compare", str(LIBRARY / file), "--out", str(out)]) == 0
    rows = _rows(out / "metrics.csv")
    from torqueshape.controllers.registry import default_names

    assert [r["controller"] for r in rows] == default_names()
    assert all(float(r["stalled"]) == 0.0 for r in rows)
    name = _scenario_name(file, LIBRARY)
    assert rows == [r for r in _rows(GOLDEN / "library-metrics.csv") if r["scenario"] == name]
    golden = json.loads((GOLDEN / "library-metrics.json").read_text())
    _same_json([{k: v for k, v in r.items() if k not in WALL_CLOCK}
                for r in json.loads((out / "metrics.json").read_text())["runs"]],
               [{k: v for k, v in r.items() if k not in WALL_CLOCK}
                for r in golden["runs"] if r["scenario"] == name])


def test_reproduce_matches_the_golden_claims(tmp_path):
    main(["reproduce", "--out", str(tmp_path)])  # exit 1 while a claim fails
    _same_json(json.loads((tmp_path / "claims.json").read_text()),
               json.loads((GOLDEN / "claims.json").read_text()))


def test_pid_design_matches_the_golden_table():
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["pid-design", "--gear", "all"]) == 0
    assert buf.getvalue() == (GOLDEN / "pid-design.txt").read_text()
