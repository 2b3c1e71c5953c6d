"""The estimation layer: the augmented model against the controller's own reduced model, the
Kalman step against an independent NumPy filter, the fault checks, and the filter on the full
plant with production sensors against the true (reduced) state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torqueshape.controllers.baselines import PassThrough
from torqueshape.estimation.backlash_kalman import BacklashKalman
from torqueshape.estimation.base import EstimatorContext, Measurement, StateFeedback, reduced_state
from torqueshape.estimation.faults import ChannelMonitor, WheelCheck
from torqueshape.estimation.kalman_step import kalman_step_function
from torqueshape.estimation.model import ESTIMATOR_MODES, EstimatorSettings, build_estimator_model
from torqueshape.experiments.closed_loop import HarnessSettings, run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.experiments.targets import OUTPUT_FEEDBACK
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.sensors import SensorFaults, SensorSettings
from torqueshape.reduced.discretize import discretize
from torqueshape.reduced.two_inertia import build_reduced

PARAMS = DrivelineParams()


def _model(gear=5, sensors=None):
    return build_estimator_model(PARAMS, gear, 0.01, sensors or SensorSettings.production(),
                                 EstimatorSettings(), 218.9)


@pytest.mark.parametrize("gear", [3, 5, 8])
def test_the_augmented_model_predicts_as_the_reduced_model_at_the_nominal_gap(gear):
    """With no disturbance and α at its nominal value, each mode's (ω₁, ω₂, φ, T, delay line)
    step is the controller's own discretized reduced model's."""
    m = _model(gear)
    pwa = discretize(build_reduced(PARAMS, gear), 0.01)
    tables = dict(pwa.modes) | dict(pwa.sub_gap_modes)
    rng = np.random.default_rng(1)
    nz = 4 + pwa.delay_steps
    for mode in ESTIMATOR_MODES:
        x = np.zeros(len(m.state_names))
        x[:4] = rng.normal(size=4) * [1.0, 1.0, 0.3, 50.0] + [200.0, 200.0, 0.0, 0.0]
        x[4:nz] = rng.normal(size=nz - 4) * 50.0
        x[m.index("half_gap")] = m.half_gap
        u = 37.0
        mine = (m.A[mode] @ x + m.B * u + m.f[mode])[:nz]
        d = tables[mode]
        theirs = d.A @ x[:nz] + d.B.ravel() * u + d.f
        np.testing.assert_allclose(mine, theirs, rtol=1e-10, atol=1e-9)


def test_a_larger_half_gap_moves_the_contact_flank_by_as_much():
    """In positive contact the shaft torque is k(φ − α): shifting φ and α together changes
    nothing (only the twist is observable in one contact)."""
    m = _model()
    x = np.zeros(len(m.state_names))
    x[:4] = (200.0, 199.0, m.half_gap + 0.05, 80.0)
    x[m.index("half_gap")] = m.half_gap
    y = x.copy()
    y[m.index("lash_angle")] += 0.03
    y[m.index("half_gap")] += 0.03
    a = m.A["positive"] @ x + m.f["positive"]
    b = m.A["positive"] @ y + m.f["positive"]
    np.testing.assert_allclose(b - a, (y - x) * (np.arange(len(x)) == m.index("lash_angle"))
                               + (y - x) * (np.arange(len(x)) == m.index("half_gap")),
                               atol=1e-12)


def test_every_speed_channel_reads_the_common_speed_when_the_shafts_turn_together():
    m = _model()
    for mode in ESTIMATOR_MODES:
        x = np.zeros(len(m.state_names))
        x[:2] = 210.0
        for k, name in enumerate(m.state_names):
            if name.startswith("hub_speed_lag_"):
                x[k] = 210.0
        np.testing.assert_allclose((m.C[mode] @ x)[:4], 210.0)


@pytest.mark.parametrize(("gear", "age"), [(1, 1.0), (1, 0.5), (4, 1.375), (9, 0.25)])
def test_a_tooth_speed_read_late_is_the_nodes_speed_that_many_periods_ago_at_steady_acceleration(
        gear, age):
    """Under a held torque in contact the model settles to a steady acceleration, each node's
    speed rising linearly; a tooth speed averaged over its span is the node's speed half a span
    ago, and the age-corrected row plus its constant reads exactly that: C'x_k + c = C x_{k−a}
    (a linear trend between whole periods)."""
    m = _model(gear)
    x = np.zeros(len(m.state_names))
    x[:4] = (200.0, 200.0, m.half_gap + 0.02, 150.0)
    x[4:4 + m.delay_steps] = 150.0
    x[m.index("half_gap")] = m.half_gap
    past = []
    for _ in range(3000):
        past.append(x.copy())
        x = m.A["positive"] @ x + m.B * 150.0 + m.f["positive"]
    ages = (age, age, age)
    C, c = m.measurement_rows("positive", 0.0, ages), m.measurement_offset("positive", ages)
    now, before = m.C["positive"] @ x, m.C["positive"] @ past[-math.ceil(age)]
    later = m.C["positive"] @ past[-math.floor(age)] if age >= 1 else now
    want = before + (math.ceil(age) - age) * (later - before)
    moved = np.abs(now - want)[:3]
    assert np.all(moved > 1e-4)  # the speeds do move over the age
    # first order along the period: what is left is the acceleration's slow change (the road
    # load rising with speed), far below what the age moved
    assert np.all(np.abs((C @ x + c - want)[:3]) <= 1e-3 * moved)
    np.testing.assert_array_equal(C[3:], m.measurement_rows("positive", 0.0)[3:])


def test_the_tooth_speeds_age_with_their_span_and_not_on_ideal_signals():
    """a = edges·2π/teeth/|ω| / 2 at each wheel's shaft, in periods: the output shaft, slower
    by the gear ratio, reads oldest; exact signals have no age."""
    m = _model(1)
    x = np.zeros(len(m.state_names))
    x[:2] = 200.0
    crank, turbine, output = m.speed_ages("positive", x)
    s = SensorSettings.production()
    span = s.output.edges * 2.0 * math.pi / s.output.teeth / (200.0 / m.gear_ratio)
    assert output == round(8.0 * span / 2.0 / 0.01) / 8.0
    assert output > turbine >= crank >= 0.0
    assert _model(1, SensorSettings.ideal()).speed_ages("positive", x) == (0.0, 0.0, 0.0)


def _numpy_kalman(x, P, u, y, v, A, B, f, Q, C, R):
    """An independent filter: sequential scalar updates, skipping the invalid channels."""
    x = A @ x + B * u + f
    P = A @ P @ A.T + Q
    prior = x.copy()
    for i in np.flatnonzero(v):
        c = C[i]
        s = float(c @ P @ c) + R[i, i]
        k = P @ c / s
        x = x + k * (y[i] - float(c @ x))
        P = P - np.outer(k, c @ P)
    return x, P, prior


def test_the_kalman_step_agrees_with_an_independent_sequential_filter():
    m = _model()
    n = len(m.state_names)
    rng = np.random.default_rng(7)
    G = rng.normal(size=(n, n)) * 0.1
    P = G @ G.T + np.eye(n) * 0.01
    x = rng.normal(size=n)
    y = rng.normal(size=5)
    v = np.array([1.0, 0.0, 1.0, 1.0, 1.0])
    mode = "gap_final_drive"
    R = m.R[mode]  # diagonal: sequential and batch updates are the same filter
    out = kalman_step_function(n, 5)(x, P, 3.0, y, v, m.A[mode], m.B, m.f[mode], m.Q,
                                     m.C[mode], R)
    xs, Ps, prior = _numpy_kalman(x, P, 3.0, y, v, m.A[mode], m.B, m.f[mode], m.Q, m.C[mode], R)
    np.testing.assert_allclose(np.asarray(out[2]).ravel(), prior, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(out[0]).ravel(), xs, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(np.asarray(out[1]), Ps, rtol=1e-6, atol=1e-8)


def test_a_wheel_that_goes_nan_drops_out_or_freezes_is_flagged_and_the_other_used():
    events: list[str] = []
    check = WheelCheck(frozen_periods=4)
    assert check(0.0, 30.0, 30.2, events) == pytest.approx(30.1)
    assert check(0.01, math.nan, 30.3, events) == pytest.approx(30.3)
    assert check(0.02, 0.0, 30.4, events) == pytest.approx(30.4)
    assert any("not a number" in e for e in events) and any("dropped" in e for e in events)
    for k in range(6):
        out = check(0.03 + 0.01 * k, 31.0, 30.5 + 0.1 * k, events)
    assert any("left wheel speed frozen" in e for e in events)
    assert out == pytest.approx(30.5 + 0.1 * 5)  # the right wheel alone
    assert math.isnan(check(0.2, math.nan, math.nan, events))


def test_a_channel_is_left_out_after_its_innovation_stays_outside_the_gate():
    events: list[str] = []
    mon = ChannelMonitor(("a", "b"), 5.0, np.array([3, 3]), np.array([1.0, 1.0]), recovery=4)
    for k in range(2):
        mon.check(k, np.array([0.0, 50.0]), np.zeros(2), np.ones(2), events)
    assert not mon.left_out
    mon.check(2, np.array([0.0, 50.0]), np.zeros(2), np.ones(2), events)
    assert mon.left_out == ("b",) and len(events) == 1
    assert list(mon.valid(np.array([1.0, 1.0]))) == [1.0, 0.0]
    for k in range(3):
        mon.check(3 + k, np.array([0.0, 0.5]), np.zeros(2), np.ones(2), events)
    assert mon.left_out == ("b",)  # not yet: recovery takes 4
    mon.check(6, np.array([0.0, 0.5]), np.zeros(2), np.ones(2), events)
    assert not mon.left_out


class _Probe(PassThrough):
    """`none` on the truck, with the filter run beside it on the same production samples."""

    name = "probe"
    uses_oracle = True

    def __init__(self, estimator=None):
        self.estimator = estimator or BacklashKalman()

    def reset(self, context):
        super().reset(context)
        self.ctx = context
        self.estimator.reset(EstimatorContext(context.params, context.gear, context.sample_time,
                                              context.initial_request,
                                              SensorSettings.production(), context.state_names))
        self.rows, self.last = [], context.initial_request

    def step(self, t, meas, r):
        e = self.estimator.update(t, meas, self.last)
        truth = reduced_state(self.ctx.state_names, meas.state, self.ctx.params, self.ctx.gear)
        self.last = super().step(t, meas, r)
        self.rows.append((truth, e))
        return self.last


def _run(scenario, backlash=1.0, estimator=None):
    params = scenario.params()
    truck = params.with_overrides({
        "transmission.backlash_deg": params.transmission.backlash_deg * backlash,
        "final_drive.backlash_deg": params.final_drive.backlash_deg * backlash})
    probe = _Probe(estimator)
    run_closed_loop(scenario.with_truck(truck),
                    probe, HarnessSettings(sensors=SensorSettings.production()))
    truth = np.array([r[0] for r in probe.rows])
    est = np.array([r[1].x for r in probe.rows])
    return probe, truth, est


def _traversal_rms(truth, est, half_gap):
    gap = np.abs(truth[:, 2]) < half_gap
    assert gap.sum() >= 5
    return float(np.sqrt(np.mean((est[gap, 2] - truth[gap, 2]) ** 2)))


@pytest.mark.parametrize("name", ["tip-in-traversal-500", "tip-in-traversal-1000"])
def test_the_lash_position_is_tracked_through_a_seed_tip_in_within_a_tenth_of_the_half_gap(
        name):
    probe, truth, est = _run(scenario_by_name(name))
    a = probe.estimator.model.half_gap
    assert _traversal_rms(truth, est, a) <= OUTPUT_FEEDBACK.lash_rms_share * a
    # the speeds and the torque too, over the whole run
    assert np.sqrt(np.mean((est[:, 1] - truth[:, 1]) ** 2)) < 0.5
    assert np.sqrt(np.mean((est[:, 3] - truth[:, 3]) ** 2)) < 2.0
    assert probe.rows[-1][1].healthy and not probe.rows[-1][1].faults


@pytest.mark.slow
@pytest.mark.parametrize("backlash", [0.75, 1.3])
def test_the_gap_width_is_learned_within_a_tenth_after_three_traversals(backlash):
    """A worn or a tight truck (not the controller's model): α̂ after three tip-ins and two
    tip-outs is within 10% of the truck's lumped half gap."""
    probe, _, _ = _run(scenario_by_name("tip-in-three-in-a-row-500"), backlash)
    true_half_gap = probe.estimator.model.half_gap * backlash
    learned = probe.rows[-1][1].half_gap
    assert abs(learned / true_half_gap - 1.0) <= OUTPUT_FEEDBACK.gap_width_error
    assert abs(probe.rows[0][1].half_gap / true_half_gap - 1.0) > 0.2  # it had to learn


def test_state_feedback_is_the_reduced_state_of_the_plant():
    sc = scenario_by_name("tip-in-traversal-500")
    probe, truth, _ = _run(sc, estimator=StateFeedback())
    np.testing.assert_array_equal(np.array([r[1].x for r in probe.rows]), truth)
    with pytest.raises(ValueError, match="plant's state"):
        probe.estimator.update(0.0, Measurement(1, 1, 1, 1, 1, 0.0), 0.0)


@pytest.mark.parametrize("fault", [
    SensorFaults(wheel="nan", wheel_at_s=1.1), SensorFaults(wheel="dropout", wheel_at_s=1.1),
    SensorFaults(wheel="freeze", wheel_at_s=1.1),
    SensorFaults(torque_jump_nm=60.0, torque_jump_at_s=1.1)],
    ids=["wheel-nan", "wheel-dropout", "wheel-freeze", "torque-jump"])
@pytest.mark.parametrize("name", ["mpc", "pid"])
def test_a_sensor_fault_is_found_counted_and_the_controller_degrades_without_raising(
        fault, name):
    from dataclasses import replace

    from torqueshape.controllers import registry

    sc = scenario_by_name("tip-in-traversal-500")
    sensors = replace(SensorSettings.production(), faults=fault)
    ctrl = registry.make(name)
    res = run_closed_loop(replace(sc, sensors=sensors), ctrl)
    assert res.sensor_faults, "the fault is found"
    first = float(res.sensor_faults[0].split("=")[1].split("s")[0])
    assert 1.1 - 1e-9 <= first <= 1.1 + (fault.wheel == "freeze") * 0.1 + 1e-9
    assert not any("raised" in r for r in res.fallback_reasons)
    assert any("safe shaping" in r for r in res.fallback_reasons) and res.fallbacks >= 1
    # from the fault on, the command moves at most at the safe rate
    tr = res.trace
    cmd = tr.signals["torque_request"][(tr.time > first + 0.011)]
    step = ctrl.settings.fault_rate * 0.01
    assert np.max(np.abs(np.diff(cmd))) <= step + 1e-6


def test_the_healthy_production_sensors_raise_no_fault_on_drawn_trucks():
    """The fault checks do not fire on the Monte Carlo's torque-signal bias, gain error and
    noise, nor on the impacts of a hard tip-in (`none`)."""
    from dataclasses import replace

    from torqueshape.experiments.draws import draws

    sc = scenario_by_name("tip-in-traversal-1000")
    for d in draws(4, 11):
        probe, _, _ = _run(replace(sc, sensors=d.sensors))
        assert probe.rows[-1][1].healthy and not probe.rows[-1][1].faults, d.factors


def test_a_longer_hub_line_than_the_start_needs_changes_no_estimate():
    """The C module's layout (the hub line sized for the slowest start of any gear) against
    the start speed's own: the extra taps are read by nothing while the truck does not slow,
    so the estimate of a seed tip-in is the same, period by period."""
    sc = scenario_by_name("tip-in-traversal-500")
    own = BacklashKalman()
    _, _, est = _run(sc, estimator=own)
    longer = BacklashKalman(hub_lag_periods=len(own.model.state_names))
    _, _, est_long = _run(sc, estimator=longer)
    assert len(longer.model.state_names) > len(own.model.state_names)
    assert np.max(np.abs(est - est_long) / np.array([100.0, 100.0, 0.01, 100.0])) <= 1e-9


def test_the_c_layout_covers_every_gear_and_the_patterns_every_nonzero():
    """The C module's one layout: the hub line is the longest any gear needs at a 600 rpm
    start (none on ideal sensors); A's pattern holds every gear's and mode's nonzeros, once
    each, column-major; Q's is its diagonal's."""
    from torqueshape.estimation.codegen import (
        estimator_models,
        hub_line_periods,
        structural_entries,
    )
    from torqueshape.estimation.model import wheel_delay_periods
    from torqueshape.plant.parameters import FORWARD_GEARS, REVERSE

    params, gears = DrivelineParams(), [*FORWARD_GEARS, REVERSE]
    sensors = SensorSettings.production()
    w = 2 * math.pi * 600 / 60
    b = hub_line_periods(params, gears, 0.01, sensors, w)
    needs = [wheel_delay_periods(sensors, 0.7 * w / params.total_ratio(g), 0.01) for g in gears]
    assert b == max(needs) and min(needs) < b
    assert hub_line_periods(params, gears, 0.01, SensorSettings.ideal(), w) == 0
    models = estimator_models(params, gears, 0.01, sensors, EstimatorSettings(), b)
    a, q = structural_entries(models)
    assert len(set(a)) == len(a) and list(a) == sorted(a, key=lambda rc: (rc[1], rc[0]))
    for m in models:
        for A in m.A.values():
            assert set(zip(*np.nonzero(A), strict=True)) <= set(a)
        assert set(zip(*np.nonzero(m.Q), strict=True)) == set(q)
