"""`torqueshape sweep` (issue 22): the spec, the factors on a truck, Dask execution with its
journal, and the sensitivity path checked on the Ishigami function."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

from torqueshape.experiments.cli import EXIT_BAD_INPUT, EXIT_INTERRUPTED, main
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.experiments.sweep_analysis import stage_indices
from torqueshape.experiments.sweep_design import design_points, planned_runs
from torqueshape.experiments.sweep_exec import Journal, dask_client, run_sweep, stage_units
from torqueshape.experiments.sweep_runs import TIMING_COLUMNS, Unit, evaluate_unit, point_scenario
from torqueshape.experiments.sweep_spec import SweepSpecError, sweep_spec_from_dict

from conftest import interruptible_cli

pytest.importorskip("distributed")
pytest.importorskip("SALib")
cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the test evaluators, to workers

REPO = Path(__file__).resolve().parents[1]
TIP_IN = "tip-in-traversal-500"


def _ishigami_spec(method: str = "saltelli", samples: int = 1024, **design) -> dict:
    return {"name": "ishigami", "evaluate": "ishigami", "seed": 7,
            "design": {"method": method, "samples": samples, **design},
            "factors": {f"x{i}": {"range": [-math.pi, math.pi]} for i in (1, 2, 3)}}


def _table(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def client():
    with dask_client(workers=2) as c:
        yield c


# ---- the spec ------------------------------------------------------------------------------

@pytest.mark.parametrize(("change", "key"), [
    ({"factors": {"plant.vehicle.nonsense": {"range": [1, 2]}}}, "plant.vehicle.nonsense"),
    ({"factors": {"plant.vehicle.mass": {"range": [1, 2]}}}, "plant.vehicle.mass"),
    ({"factors": {"plant.vehicle.mass": {"range": [3000, 2000]}}}, "plant.vehicle.mass"),
    ({"factors": {"plant.transmission.ratios[12]": {"scale": [0.9, 1.1]}}},
     "plant.transmission.ratios[12]"),
    ({"factors": {"scenario.gear": {"range": [1, 5]}}}, "scenario.gear"),
    ({"factors": {"scenario.gear": {"levels": [3, 11]}}}, "scenario.gear"),
    ({"factors": {"scenario.grade_percent": {"scale": [0.9, 1.1]}}}, "scenario.grade_percent"),
    ({"factors": {"sensors.torque.noise_nm": {"range": [0.5, 500.0]}}}, "sensors.torque.noise_nm"),
    ({"factors": {"scenario.ramp_rate_nm_s": {"range": [10.0, 500.0]}}},
     "scenario.ramp_rate_nm_s"),
    ({"design": {"method": "sobol", "samples": 6}}, "design.samples"),
    ({"design": {"method": "latin"}}, "design.method"),
    ({"design": {"method": "lhs", "refine": {"keep": 2}}}, "design.refine"),
    ({"controllers": ["none", "nobody"]}, "controllers[1]"),
    ({"scenarios": ["no-such-scenario"]}, "scenarios[0]"),
    ({"colour": "red"}, "colour"),
])
def test_a_bad_spec_names_the_field(change, key):
    spec = {"name": "s", "scenarios": [TIP_IN], "controllers": ["none"],
            "design": {"method": "lhs", "samples": 2},
            "factors": {"plant.vehicle.mass": {"scale": [0.9, 1.1]}}} | change
    with pytest.raises(SweepSpecError) as info:
        sweep_spec_from_dict(spec, "s.toml")
    assert key in str(info.value)


def test_a_bad_spec_exits_2_naming_the_field_and_writes_nothing(tmp_path, capsys):
    spec = tmp_path / "bad.toml"
    spec.write_text('name = "bad"\nscenarios = ["tip-in-traversal-500"]\ncontrollers = ["none"]'
                    '\n[factors]\n"plant.final_drive.backlash_deg" = { range = [1.0, 90.0] }\n')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "final_drive.backlash_deg" in err and "20" in err
    assert "Traceback" not in err and not out.exists()


def test_every_design_gives_its_documented_count_and_is_seeded():
    for method, samples, expect in (("grid", 3, 27), ("lhs", 5, 5), ("sobol", 8, 8),
                                    ("saltelli", 16, 16 * 5), ("morris", 4, 4 * 4)):
        spec = sweep_spec_from_dict(_ishigami_spec(method, samples))
        pts = design_points(spec)
        assert len(pts) == expect == planned_runs(spec), method
        again = design_points(sweep_spec_from_dict(_ishigami_spec(method, samples)))
        assert [p.values for p in pts] == [p.values for p in again]
        x = np.array([[p.values[f"x{i}"] for i in (1, 2, 3)] for p in pts])
        assert x.min() >= -math.pi - 1e-12 and x.max() <= math.pi + 1e-12


def test_discrete_levels_are_crossed_with_the_continuous_design():
    spec = sweep_spec_from_dict({
        "name": "g", "scenarios": [TIP_IN], "controllers": ["none", "pid"],
        "design": {"method": "lhs", "samples": 3},
        "factors": {"scenario.gear": {"levels": [3, 5]},
                    "plant.vehicle.mass": {"scale": [0.9, 1.1]}}})
    pts = design_points(spec)
    assert [p.values["scenario.gear"] for p in pts] == [3, 3, 3, 5, 5, 5]
    assert [p.values["plant.vehicle.mass"] for p in pts[:3]] == [
        p.values["plant.vehicle.mass"] for p in pts[3:]]
    assert planned_runs(spec) == 12


# ---- the factors on a truck ------------------------------------------------------------------

def test_factors_reach_the_truck_the_model_the_sensors_and_the_scenario():
    base = scenario_by_name(TIP_IN)
    spec = sweep_spec_from_dict({
        "name": "f", "scenarios": [TIP_IN], "controllers": ["none"],
        "factors": {"plant.transmission.ratios[4]": {"range": [1.4, 1.6]},
                    "plant.final_drive.backlash_deg": {"scale": [0.5, 1.5]},
                    "model.vehicle.mass": {"scale": [0.8, 1.2]},
                    "sensors.torque.noise_nm": {"range": [0.1, 3.0]},
                    "scenario.gear": {"levels": [4, 5]},
                    "scenario.tcc_capacity_nm": {"range": [300.0, 900.0]},
                    "scenario.ramp_rate_nm_s": {"range": [250.0, 1000.0]}}})
    s = point_scenario(base, spec.factors, {
        "plant.transmission.ratios[4]": 1.5, "plant.final_drive.backlash_deg": 1.5,
        "model.vehicle.mass": 0.8, "sensors.torque.noise_nm": 2.5, "scenario.gear": 4,
        "scenario.tcc_capacity_nm": 400.0, "scenario.ramp_rate_nm_s": 1000.0}, "production", 9)
    truck, model = s.params(), s.controller_params()
    assert truck.transmission.ratios[4] == 1.5 and truck.transmission.ratios[3] == 1.769
    assert truck.final_drive.backlash_deg == pytest.approx(1.5 * 2.0)
    assert model.final_drive.backlash_deg == 2.0  # the model keeps its own backlash
    assert model.vehicle.mass == pytest.approx(0.8 * 2400.0) and truck.vehicle.mass == 2400.0
    assert s.sensors.kind == "production" and s.sensors.torque.noise_nm == 2.5
    assert s.sensors.seed == 9 and s.gear == 4 and s.tcc_points == ((0.0, 400.0),)
    # the ramp: −30 → 220 N·m from 1 s at 1000 N·m/s ends at 1.25 s
    assert s.request_points[:3] == ((0.0, -30.0), (1.0, -30.0), (1.25, 220.0))
    final = point_scenario(base, spec.factors, {"scenario.ramp_rate_nm_s": 500.0}, "production",
                           0)
    assert final.request_points[2] == (1.5, 220.0)  # the shipped ramp, at its own rate


def test_a_run_that_raises_is_recorded_and_the_others_on_that_truck_run():
    spec = sweep_spec_from_dict({"name": "r", "scenarios": [TIP_IN], "controllers": ["none"],
                                 "design": {"method": "lhs", "samples": 1}})
    unit = stage_units(spec, design_points(spec), "v")[0]
    from dataclasses import replace

    rows = evaluate_unit(replace(unit, controllers=("no-such-controller", "none")))
    assert rows[0]["failed"] and "no-such-controller" in rows[0]["error"]
    assert not rows[1]["failed"] and rows[1]["clunk_rad_s"] > 0


# ---- execution on Dask ----------------------------------------------------------------------

def test_the_ishigami_sobol_indices_are_recovered_through_the_sweep(client, tmp_path):
    """S1 = (0.314, 0.442, 0), ST = (0.558, 0.442, 0.244) for a = 7, b = 0.1 (Saltelli et al.
    2010), through the designs, the workers, the journal and SALib's estimator."""
    spec = sweep_spec_from_dict(_ishigami_spec("saltelli", 2048))
    result = run_sweep(spec, tmp_path, client, "v")
    assert result.failed == 0 and len(result.rows) == 2048 * 5
    recs = stage_indices(spec, result.rows, "saltelli", spec.continuous, 2048, "main")
    s1 = [r["S1"] for r in recs]
    st = [r["ST"] for r in recs]
    assert s1 == pytest.approx([0.3139, 0.4424, 0.0], abs=0.04)
    assert st == pytest.approx([0.5576, 0.4424, 0.2437], abs=0.04)
    morris = sweep_spec_from_dict(_ishigami_spec("morris", 40))
    res = run_sweep(morris, tmp_path / "m", client, "v")
    mu = {r["factor"]: r["mu_star"] for r in
          stage_indices(morris, res.rows, "morris", morris.continuous, 40, "main")}
    assert mu["x1"] > mu["x3"] > 0 and mu["x2"] > mu["x3"]  # x3 acts only through x1


def test_results_do_not_depend_on_worker_count(client, tmp_path):
    spec = sweep_spec_from_dict(_ishigami_spec("lhs", 300))
    two = run_sweep(spec, tmp_path / "two", client, "v")
    with dask_client(workers=1) as one_client:
        one = run_sweep(spec, tmp_path / "one", one_client, "v")
    assert _table(one.rows) == _table(two.rows)


def _kills_its_worker_once(marker: str, unit: Unit) -> list[dict]:
    if unit.point == 5 and not os.path.exists(marker):
        Path(marker).touch()
        os._exit(1)  # the worker process dies mid-chunk
    return evaluate_unit(unit)


def _raises_on_point(point: int, unit: Unit) -> list[dict]:
    if unit.point == point:
        raise RuntimeError(f"injected failure at point {point}")
    return evaluate_unit(unit)


def test_a_worker_killed_mid_sweep_loses_no_run(client, tmp_path):
    spec = sweep_spec_from_dict(_ishigami_spec("lhs", 64))
    marker = tmp_path / "killed"
    result = run_sweep(spec, tmp_path / "out", client, "v",
                       evaluator=partial(_kills_its_worker_once, str(marker)))
    assert marker.exists()  # a worker did die
    assert len(result.rows) == 64 and result.failed == 0
    reference = run_sweep(spec, tmp_path / "ref", client, "v")
    assert _table(result.rows) == _table(reference.rows)


def test_a_failing_chunk_is_recorded_and_the_sweep_goes_on(client, tmp_path):
    spec = sweep_spec_from_dict(_ishigami_spec("lhs", 64))
    result = run_sweep(spec, tmp_path, client, "v", evaluator=partial(_raises_on_point, 10))
    failed = [r for r in result.rows if r["failed"]]
    assert len(result.rows) == 64 and failed and all(
        "injected failure at point 10" in r["error"] for r in failed)
    assert all(math.isfinite(r["y"]) for r in result.rows if not r["failed"])


def test_a_journal_of_another_version_or_spec_is_refused(tmp_path, capsys):
    spec = sweep_spec_from_dict(_ishigami_spec("lhs", 8), digest="abc")
    Journal(tmp_path, spec, "v1").record([{"run_id": "main:000000:0:ishigami"}])
    Journal(tmp_path, spec, "v1")  # the same: fine
    from torqueshape.experiments.sweep_exec import JournalError

    with pytest.raises(JournalError, match="toolkit version"):
        Journal(tmp_path, spec, "v2")
    other = sweep_spec_from_dict(_ishigami_spec("lhs", 9), digest="def")
    with pytest.raises(JournalError, match="spec"):
        Journal(tmp_path, other, "v1")


# ---- the command ---------------------------------------------------------------------------

SMALL = """name = "small"
scenarios = ["tip-in-traversal-500"]
controllers = ["none"]
seed = 3
[design]
method = "lhs"
samples = 6
[factors]
"plant.final_drive.backlash_deg" = {{ scale = [0.7, 1.3] }}
"sensors.torque.bias_nm" = {{ range = [-5.0, 5.0] }}
"""


def _sweep(spec: Path, out: Path, **kw) -> subprocess.Popen:
    return subprocess.Popen(interruptible_cli("sweep", str(spec), "--out", str(out),
                                              "--workers", "2"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _rows(out: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return _table(pq.read_table(out / "runs.parquet").to_pylist())


@pytest.mark.slow
def test_an_interrupted_sweep_resumes_to_the_same_table(tmp_path):
    spec = tmp_path / "small.toml"
    spec.write_text(SMALL.format())
    whole = _sweep(spec, tmp_path / "whole")
    assert whole.wait(timeout=600) == 0, whole.communicate()[1]
    out = tmp_path / "cut"
    proc = _sweep(spec, out, start_new_session=True)
    deadline = time.monotonic() + 300
    while not list((out / "journal").glob("chunk-*.jsonl")) and time.monotonic() < deadline:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C after the first chunk
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == EXIT_INTERRUPTED, err
    assert "Traceback" not in err and not (out / "runs.parquet").exists()
    kept = sum(len(f.read_text().splitlines()) for f in (out / "journal").glob("chunk-*"))
    assert 1 <= kept < 6
    again = _sweep(spec, out)
    text, err = again.communicate(timeout=600)
    assert again.returncode == 0, err
    assert f"{6 - kept} run now, {kept} from the journal" in text
    assert _rows(out) == _rows(tmp_path / "whole")


@pytest.mark.slow
def test_the_smoke_sweep_runs_reports_and_reruns_its_worst_run(tmp_path, capsys):
    out = tmp_path / "smoke"
    assert main(["sweep", str(REPO / "sweeps" / "smoke.toml"), "--out", str(out),
                 "--workers", "2"]) == 0
    rows = _rows(out)
    assert len(rows) == 8 and not any(r["failed"] for r in rows)
    assert {r["controller"] for r in rows} == {"none", "mpc"}
    for name in ("plant.final_drive.backlash_deg", "model.vehicle.mass",
                 "sensors.torque.noise_nm", "scenario.grade_percent", "clunk_rad_s",
                 "stalled", "fallbacks", "seed", "version"):
        assert all(name in r for r in rows), name
    import csv

    with (out / "runs.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 8
    info = json.loads((out / "sweep.json").read_text())
    assert info["stages"]["main"]["method"] == "lhs"
    assert (out / "ecdf.png").stat().st_size > 0
    text = (out / "summary.md").read_text()
    assert "## Distributions" in text and "## Worst runs" in text
    # the worst mpc clunk, re-run alone as summary.md says, gives the same figure
    worst = max((r for r in rows if r["controller"] == "mpc"), key=lambda r: r["clunk_rad_s"])
    name = worst["run_id"].replace(":", "_") + ".toml"
    assert f"worst/{name} --controllers mpc" in text
    capsys.readouterr()
    again = tmp_path / "again"
    assert main(["compare", str(out / "worst" / name), "--controllers", "mpc", "--out",
                 str(again)]) == 0
    value = json.loads((again / "metrics.json").read_text())["runs"][0]["clunk_rad_s"]
    assert value == pytest.approx(worst["clunk_rad_s"], rel=1e-9)
    # sweep-report analyses the table again, to the same summary but its provenance line
    assert main(["sweep-report", str(out), "--out", str(tmp_path / "report")]) == 0
    redo = (tmp_path / "report" / "summary.md").read_text()
    assert redo.split("\n", 3)[3] == text.split("\n", 3)[3]


def test_a_morris_screen_then_sobol_on_the_kept_factors_through_the_command(tmp_path, capsys):
    """The two-stage design end to end: the screen keeps x1 and x2 (x3 acts only through
    x1), the refine stage holds x3 at its nominal, and both stages' indices reach the
    outputs."""
    spec = tmp_path / "two.toml"
    spec.write_text('name = "two"\nevaluate = "ishigami"\nseed = 5\n[design]\n'
                    'method = "morris"\nsamples = 40\n[design.refine]\nmethod = "saltelli"\n'
                    'samples = 256\nkeep = 2\nmetrics = ["y"]\n[factors]\n'
                    + "".join(f'x{i} = {{ range = [-3.141592653589793, 3.141592653589793] }}\n'
                              for i in (1, 2, 3)))
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2"]) == 0
    info = json.loads((out / "sweep.json").read_text())
    assert info["stages"]["refine"]["factors"] == ["x1", "x2"]
    rows = _rows(out)
    refine = [r for r in rows if r["stage"] == "refine"]
    assert len(refine) == 256 * 4 and {r["x3"] for r in refine} == {0.0}
    import csv

    with (out / "sensitivity.csv").open() as fh:
        recs = list(csv.DictReader(fh))
    assert {r["method"] for r in recs} == {"morris", "saltelli"}
    s1 = {r["factor"]: float(r["S1"]) for r in recs if r["method"] == "saltelli"}
    # with x3 fixed at 0: y = sin x1 + 7 sin² x2, V1 = 1/2, V2 = 49/8, so S1 = 0.075, 0.925
    assert s1 == pytest.approx({"x1": 0.075, "x2": 0.925}, abs=0.08)
    assert "What drives each metric (stage `refine`" in (out / "summary.md").read_text()
