"""The seed's Chapter 3 claims measured on our traces (the code of `torqueshape reproduce`)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from torqueshape.experiments.open_loop import simulate_scenario
from torqueshape.experiments.reproduce import (
    CLOCK_DIPS,
    DIP_LEVEL_NM,
    PHASE_DIPS,
    SETTINGS,
    Run,
    evaluate_claims,
    nodip_500,
    phase_timed_dips,
    traversal_start,
)
from torqueshape.experiments.scenario import seed_scenarios


@pytest.fixture(scope="module")
def claims_and_runs():
    scenarios = {s.name: s for s in seed_scenarios()}
    scenarios["tip-in-nodip-500"] = nodip_500(scenarios)
    runs = {n: Run(s, simulate_scenario(s, SETTINGS)) for n, s in scenarios.items()}
    runs |= {n: Run(s, simulate_scenario(s, SETTINGS)) for n, s in phase_timed_dips(runs).items()}
    return {c.number: c for c in evaluate_claims(runs)}, runs


# The seed's own figures (Chapter 3), read off its text: event times on its axis [s]
SEED_TIP_IN = {"transmission": 11.14, "final_drive": 11.19}
SEED_TIP_OUT_OPENINGS = {"final_drive": 9.9, "transmission": 10.14}


def _first(trace, element, kind, flank):
    return next(e.time for e in trace.events
                if e.element == element and e.kind == kind and e.flank == flank)


def test_positive_contact_runs_never_open_a_lash(claims_and_runs):
    """Seed 3.1.1: both lashes stay on their positive flanks, engine and reflected wheel speed
    together (within 1% of the engine speed)."""
    runs = claims_and_runs[1]
    for name in ("tip-out-positive-150", "tip-in-positive-500"):
        tr = runs[name].trace
        assert tr.events == []
        assert tr.edge("transmission_backlash_position").min() >= 5.0 - 1e-9
        assert tr.edge("final_drive_backlash_position").min() >= 2.0 - 1e-9
        gap = np.abs(tr.edge("engine_speed") - tr.edge("wheel_speed_reflected"))
        assert gap.max() <= 0.01 * tr.edge("engine_speed").max()


def test_tip_in_closures_follow_the_seeds_order_and_spacing(claims_and_runs):
    """Seed 3.1.2.2: the transmission reaches positive contact, then the final drive, 50 ms
    apart. Ours are later on the seed's axis (its delivered torque turns positive sooner than
    a 50 ms delay and an 80 ms lag allow: the reproduction report), by at most 150 ms, and
    their spacing is the seed's within 20 ms (the seed's times are given to 10 ms)."""
    run = claims_and_runs[1]["tip-in-traversal-500"]
    tx = _first(run.trace, "transmission", "closing", "positive") + run.offset()
    fd = _first(run.trace, "final_drive", "closing", "positive") + run.offset()
    assert tx < fd
    for ours, seed in ((tx, SEED_TIP_IN["transmission"]), (fd, SEED_TIP_IN["final_drive"])):
        assert 0.0 <= ours - seed <= 0.150
    seed_gap = SEED_TIP_IN["final_drive"] - SEED_TIP_IN["transmission"]
    assert fd - tx == pytest.approx(seed_gap, abs=0.020)


def test_tip_out_opens_the_final_drive_first_then_the_transmission(claims_and_runs):
    """Seed 3.1.2.1: the final drive leaves positive contact before the transmission. The
    seed's times precede what its own stated ramp can reach (0 N·m only at 10.33 s, the report),
    so ours come later, by at most 0.6 s."""
    run = claims_and_runs[1]["tip-out-traversal-150"]
    fd = _first(run.trace, "final_drive", "opening", "positive") + run.offset()
    tx = _first(run.trace, "transmission", "opening", "positive") + run.offset()
    assert fd < tx
    for ours, seed in ((fd, SEED_TIP_OUT_OPENINGS["final_drive"]),
                       (tx, SEED_TIP_OUT_OPENINGS["transmission"])):
        assert 0.0 <= ours - seed <= 0.6


def _spectral_peak_hz(trace, t_from, seconds=1.5):
    """The engine speed's dominant frequency over ``seconds`` after ``t_from``, by a
    zero-padded FFT of the detrended signal: independent of the report's zero crossings."""
    sel = (trace.time >= t_from) & (trace.time <= t_from + seconds)
    t, y = trace.time[sel], trace["engine_speed"][sel]
    y = y - np.polyval(np.polyfit(t, y, 1), t)
    n = 1 << 16
    spectrum = np.abs(np.fft.rfft(y * np.hanning(y.size), n))
    freq = np.fft.rfftfreq(n, t[1] - t[0])
    band = (freq > 2.0) & (freq < 20.0)
    return float(freq[band][np.argmax(spectrum[band])])


@pytest.mark.parametrize("name", ["tip-in-traversal-500", "tip-in-traversal-1000"])
def test_shuffle_after_the_tip_in_rings_in_the_seeds_7_to_8_hz(claims_and_runs, name):
    run = claims_and_runs[1][name]
    last = [e.time for e in run.trace.closures() if e.element == "final_drive"][-1]
    assert 7.0 <= _spectral_peak_hz(run.trace, last) <= 8.0


def test_the_faster_tip_in_rings_at_the_same_frequency_and_larger(claims_and_runs):
    """Seed 3.1.3.1: 1000 against 500 N·m/s, the same frequency within 0.5 Hz, larger."""
    runs = claims_and_runs[1]
    f = {}
    for name in ("tip-in-traversal-500", "tip-in-traversal-1000"):
        tr = runs[name].trace
        last = [e.time for e in tr.closures() if e.element == "final_drive"][-1]
        f[name] = _spectral_peak_hz(tr, last)
    assert abs(f["tip-in-traversal-1000"] - f["tip-in-traversal-500"]) <= 0.5
    assert runs["tip-in-traversal-1000"].amplitude("turbine_speed") > \
        runs["tip-in-traversal-500"].amplitude("turbine_speed")


def test_delivered_torque_follows_the_request_a_delay_later(claims_and_runs):
    """Seed eqs. 1-2: the delivered torque does not move until the engine's 50 ms delay has
    passed after the request starts to change, then moves."""
    run = claims_and_runs[1]["tip-in-positive-500"]
    tr, e = run.trace, run.scenario.params().engine
    t_change = run.scenario.request_change_time()
    delivered = tr["delivered_torque"]
    before = tr.time < t_change + e.delay - 2e-3
    after = (tr.time > t_change + e.delay + 0.02)
    assert np.ptp(delivered[before]) < 1e-9
    assert np.ptp(delivered[after]) > 1.0




def test_seed_claim_5_the_dip_placed_by_the_traversals_phase_lowers_the_oscillation(
        claims_and_runs):
    """Seed 3.1.4 by its phase, not its clock: the request dips to −20 N·m for 0.1 s from the
    instant the first lash leaves its flank in the run without the dip; it lowers the engine-
    and turbine-speed oscillation at both rates (peak-to-peak over the same window from the
    ramp's start), as the seed says."""
    claims, runs = claims_and_runs
    for dip, plain in PHASE_DIPS:
        start = traversal_start(runs[plain])
        # the rule, not a tuned time: the dip's first point at the lash-opening instant
        t, v = np.array(runs[dip].scenario.request_points).T
        assert t[np.flatnonzero(v == DIP_LEVEL_NM)[0]] == start
        for signal in ("engine_speed", "turbine_speed"):
            assert runs[dip].amplitude(signal) < runs[plain].amplitude(signal), (dip, signal)
    assert claims[5].passed  # the report's verdict is the same measurement


def test_our_final_drive_opens_when_the_transmission_lands(claims_and_runs):
    """Why claim 5's rule is the first opening, not our final drive's: in our plant the final
    drive leaves its flank only after the transmission's landing has pushed it (a few ms later:
    the impact travelling down the stiff shafts), so a dip at our final drive's opening comes
    after the first landing, a phase the seed's dip (both lashes still traversing) never saw."""
    tr = claims_and_runs[1]["tip-in-nodip-500"].trace
    landing = _first(tr, "transmission", "closing", "positive")
    assert _first(tr, "transmission", "opening", "negative") < landing
    assert landing < _first(tr, "final_drive", "opening", "negative") < landing + 5e-3


def test_the_seeds_dip_lands_mid_traversal_and_the_jump_back_lands_harder(claims_and_runs):
    """The seed's clock timing on our plant (a diagnostic beside claim 5): the dip reaches the
    delivered torque (its start plus the engine delay) before the run without it has landed the
    transmission on its positive flank, and the torque jumping back onto the ramp lands that
    flank harder than the plain ramp does, at both rates."""
    runs = claims_and_runs[1]
    for dip, plain in CLOCK_DIPS:
        points = runs[dip].scenario.request_points
        dip_start = next(t for (t, v), (t2, v2) in itertools.pairwise(points)
                         if t2 == t and v2 < v)
        delay = runs[dip].scenario.params().engine.delay

        def positive_landings(name):
            return [e for e in runs[name].trace.closures("transmission")
                    if e.flank == "positive"]
        assert dip_start + delay < positive_landings(plain)[0].time, dip
        assert (max(e.rel_speed for e in positive_landings(dip))
                > max(e.rel_speed for e in positive_landings(plain))), dip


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
    assert "tip-in-traversal-500.png" in pngs and len(pngs) == 10
    assert data["dip_sweep"] and {"lower"} <= set(data["dip_sweep"][0])
