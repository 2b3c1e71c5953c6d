"""The seed's Chapter 3 claims measured on our traces (the code of `torqueshape reproduce`)."""

from __future__ import annotations

import pytest

from torqueshape.experiments.open_loop import simulate_scenario
from torqueshape.experiments.reproduce import SETTINGS, Run, evaluate_claims, nodip_500, seed_events
from torqueshape.experiments.scenario import seed_scenarios


@pytest.fixture(scope="module")
def claims_and_runs():
    scenarios = {s.name: s for s in seed_scenarios()}
    scenarios["tip-in-nodip-500"] = nodip_500(scenarios)
    runs = {n: Run(s, simulate_scenario(s, SETTINGS)) for n, s in scenarios.items()}
    return {c.number: c for c in evaluate_claims(runs)}, runs


@pytest.mark.parametrize("number", [1, 2, 3, 4, 6])
def test_seed_claim_holds(claims_and_runs, number):
    claim = claims_and_runs[0][number]
    assert claim.passed, claim.measured


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "Seed 3.1.4: with the seed's dip timing (0.10 s / 0.07 s into the ramp) the dip lands "
    "before our traversal and its jump back onto the ramp drives a harder second impact; "
    "see the dip-timing table in the reproduction report"))
def test_seed_claim_5_torque_dip_lowers_the_oscillation(claims_and_runs):
    claim = claims_and_runs[0][5]
    assert claim.passed, claim.measured


def test_measured_shuffle_frequency_is_in_the_seed_band(claims_and_runs):
    values = claims_and_runs[0][3].values
    assert 7.0 <= values["frequency_hz"] <= 8.0


def test_event_order_matches_the_seed(claims_and_runs):
    rows = seed_events(claims_and_runs[1])
    tip_in = [r for r in rows if r["scenario"] == "tip-in-traversal-500"]
    ours = [r["ours_s"] for r in tip_in]
    seed = [r["seed_s"] for r in tip_in]
    assert ours == sorted(ours) and seed == sorted(seed)  # torque > 0, then tx, then fd


@pytest.mark.slow
def test_reproduce_cli_writes_the_report_and_exit_code_follows_the_claims(tmp_path):
    import json

    from torqueshape.experiments.cli import main

    out = tmp_path / "rep"
    code = main(["reproduce", "--out", str(out)])
    data = json.loads((out / "claims.json").read_text())
    assert code == (0 if all(c["passed"] for c in data["claims"]) else 1)
    report = (out / "report.md").read_text()
    assert "| 3 |" in report and "PASS" in report
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert "tip-in-traversal-500.png" in pngs and len(pngs) == 8
    assert data["dip_sweep"] and {"lower"} <= set(data["dip_sweep"][0])
