"""Component laws on their own: the backlash law above all."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from torqueshape.plant import components as cp

finite = st.floats(-1e3, 1e3, allow_nan=False)
gap = st.floats(1e-4, 0.2)
stiff = st.floats(1.0, 1e6)
damp = st.floats(0.0, 1e3)


@given(phi=st.floats(-1, 1), w=finite, b=gap, k=stiff, d=damp)
def test_backlash_torque_is_exactly_zero_inside_the_gap(phi, w, b, k, d):
    inside = phi * b  # |phi| <= 1 → inside [-b, b]
    assert cp.elastic_backlash(inside, w, b, k, d) == 0.0


@given(extra=st.floats(1e-9, 0.5), w=finite, b=gap, k=stiff, d=damp)
def test_backlash_torque_never_has_the_wrong_sign(extra, w, b, k, d):
    # positive flank never pulls (τ ≥ 0), negative flank never pushes (τ ≤ 0), whatever ω
    assert cp.elastic_backlash(b + extra, w, b, k, d) >= 0.0
    assert cp.elastic_backlash(-b - extra, w, b, k, d) <= 0.0


@given(extra=st.floats(0.0, 0.5), w=finite, b=gap, k=stiff, d=damp)
def test_damping_torque_never_exceeds_the_spring_torque(extra, w, b, k, d):
    phi = b + extra
    tau = cp.elastic_backlash(phi, w, b, k, d)
    # against the penetration the law sees: (b + extra) − b differs from extra by rounding
    # (1e-10 on 0.125 comes back 8e-8 larger), which hypothesis found
    assert tau <= 2.0 * k * (phi - b) * (1 + 1e-12) + 1e-12


def _modelica_elasto_backlash(phi: float, w: float, b: float, k: float, d: float) -> float:
    """The Modelica Standard Library's ElastoBacklash, branch by branch, written from its
    documentation (an implementation independent of ours)."""
    if -b <= phi <= b:
        return 0.0
    if phi > b:
        tau_c, tau_d = k * (phi - b), d * w
        return 0.0 if tau_c + tau_d <= 0.0 else tau_c + min(tau_c, tau_d)
    tau_c, tau_d = k * (phi + b), d * w
    return 0.0 if tau_c + tau_d >= 0.0 else tau_c + max(tau_c, tau_d)


@given(phi=st.floats(-0.7, 0.7), w=finite, b=gap, k=stiff, d=damp)
def test_both_flanks_follow_the_modelica_law(phi, w, b, k, d):
    ours = cp.elastic_backlash(phi, w, b, k, d)
    want = _modelica_elasto_backlash(phi, w, b, k, d)
    # the only difference is how the penetration φ ∓ b is rounded: a few ulp of k·|φ|
    assert ours == pytest.approx(want, rel=1e-9, abs=1e-9 * k * (abs(phi) + b))


@given(phi=st.floats(-0.7, 0.7), w=finite, b=gap, k=stiff, d=damp)
def test_the_law_is_odd_the_negative_flank_mirrors_the_positive(phi, w, b, k, d):
    assert cp.elastic_backlash(-phi, -w, b, k, d) == -cp.elastic_backlash(phi, w, b, k, d)


@given(extra=st.floats(0.0, 0.5), w=finite, b=gap, k=stiff, d=damp)
def test_on_the_negative_flank_damping_never_exceeds_the_spring_torque(extra, w, b, k, d):
    phi = -b - extra
    tau = cp.elastic_backlash(phi, w, b, k, d)
    assert tau >= 2.0 * k * (phi + b) * (1 + 1e-12) - 1e-12


def test_negative_contact_pressing_adds_damping_and_separating_never_pushes():
    b, k, d = 0.05, 2e5, 50.0
    phi = -b - 1e-4  # 20 N·m of spring
    assert cp.elastic_backlash(phi, -0.2, b, k, d) == pytest.approx(-20.0 - 10.0)  # pressing
    assert cp.elastic_backlash(phi, +10.0, b, k, d) == 0.0  # separating fast: no push
    taus = [cp.elastic_backlash(-b - e, -3.0, b, k, d) for e in (1e-4, 1e-6, 1e-8, 1e-10)]
    assert taus == sorted(taus) and taus[-1] > -1e-4  # continuous at the onset


def test_torque_is_continuous_at_contact_onset():
    b, k, d, w = 0.05, 2e5, 50.0, 3.0  # closing at 3 rad/s
    taus = [cp.elastic_backlash(b + e, w, b, k, d) for e in (1e-4, 1e-6, 1e-8, 1e-10)]
    assert taus == sorted(taus, reverse=True)
    assert taus[-1] < 1e-4  # → 0 as the flank is reached, no jump of d·ω = 150 N·m


def test_separating_contact_does_not_pull_where_the_naive_law_would():
    b, k, d = 0.05, 2e5, 50.0
    phi, w = b + 1e-5, -10.0  # just in contact, flanks separating fast
    naive = k * (phi - b) + d * w
    assert naive < 0  # the dead-zone law with damping gives a pulling torque here
    assert cp.elastic_backlash(phi, w, b, k, d) == 0.0


def test_plain_spring_when_undamped():
    assert cp.elastic_backlash(0.3, 5.0, 0.1, 100.0, 0.0) == pytest.approx(20.0)
    assert cp.elastic_backlash(-0.3, 5.0, 0.1, 100.0, 0.0) == pytest.approx(-20.0)


def test_same_law_on_floats_numpy_and_casadi():
    rng = np.random.default_rng(1)
    phi = rng.uniform(-0.2, 0.2, 200)
    w = rng.uniform(-20, 20, 200)
    b, k, d = 0.05, 1e4, 30.0
    as_numpy = cp.elastic_backlash(phi, w, b, k, d)
    as_float = np.array([cp.elastic_backlash(float(a), float(c), b, k, d)
                         for a, c in zip(phi, w, strict=True)])
    x, v = ca.SX.sym("x"), ca.SX.sym("v")
    f = ca.Function("f", [x, v], [cp.elastic_backlash(x, v, b, k, d)])
    as_casadi = np.array(f.map(200)(phi, w)).ravel()
    assert isinstance(cp.elastic_backlash(0.1, 0.0, b, k, d), float)
    np.testing.assert_array_equal(as_numpy, as_float)
    # reference: the same law in NumPy: CasADi's VM differs by round-off, a few ulp of k·|φ| ≤ 1e3
    np.testing.assert_allclose(as_casadi, as_numpy, rtol=0, atol=1e-12)


def test_lockup_clutch_locked_slipping_and_open():
    # locked: passes the damper torque, disc follows the engine exactly
    t, rate = cp.lockup_clutch(0.3, 200.0, 5.0, 700.0)
    assert t == pytest.approx(201.5) and rate == pytest.approx(0.3)
    # slipping: torque at capacity, in the direction of the would-be torque
    t, rate = cp.lockup_clutch(0.3, 800.0, 5.0, 700.0)
    assert t == pytest.approx(700.0)
    assert rate == pytest.approx((700.0 - 800.0) / 5.0)
    # open: nothing passes, the damper relaxes
    t, rate = cp.lockup_clutch(50.0, 100.0, 5.0, 0.0)
    assert t == 0.0 and rate == pytest.approx(-20.0)


def test_converter_passes_nothing_at_coupling_and_reverses_in_overrun():
    kappa = 1e-3
    tp, tt = cp.converter_torques(200.0, 200.0, kappa, 2.0, 0.85)
    assert tp == 0.0 and tt == 0.0
    tp, tt = cp.converter_torques(200.0, 0.0, kappa, 2.0, 0.85)  # stall
    assert tp == pytest.approx(40.0) and tt == pytest.approx(80.0)
    tp, tt = cp.converter_torques(200.0, 220.0, kappa, 2.0, 0.85)  # overrun: engine braked
    assert tp < 0 and tt == pytest.approx(tp)


@given(rates=st.lists(st.floats(-50, 50), min_size=5, max_size=60))
@settings(max_examples=50)
def test_dahl_hysteresis_stays_within_its_bound(rates):
    h, hmax, sigma, dt = 0.0, 8.0, 1500.0, 1e-4
    for w in rates:
        for _ in range(20):
            h += dt * cp.dahl_hysteresis_rate(h, w, sigma, hmax)
            assert abs(h) <= hmax * (1 + 1e-6)


def test_road_load_uses_exact_grade_geometry():
    m, g = 2000.0, 9.81
    f = cp.road_load_force(0.0, m, g, 0.0, 0.0, 1.2, 3.0, 0.0, 10.0, 0.0)
    assert f == pytest.approx(m * g * np.sin(np.arctan(0.1)))
    # head wind adds drag at the air speed
    f0 = cp.road_load_force(20.0, m, g, 0.0, 0.0, 1.2, 3.0, 0.4, 0.0, 0.0)
    f1 = cp.road_load_force(20.0, m, g, 0.0, 0.0, 1.2, 3.0, 0.4, 0.0, 5.0)
    assert f0 == pytest.approx(0.5 * 1.2 * 3.0 * 0.4 * 400)
    assert f1 == pytest.approx(0.5 * 1.2 * 3.0 * 0.4 * 625)


# Each law with arguments where every branch it has is away from a tie (inside/outside a gap as
# named), for the dispatch test below.
_SAMPLES = {
    "dead_zone": (0.12, 0.05),
    "backlash_position": (0.03, 0.05),
    "elastic_backlash": (0.07, 2.0, 0.05, 1e4, 30.0),
    "elastic_backlash_energy": (0.07, 0.05, 1e4),
    "spring_damper": (0.01, 0.5, 1e4, 30.0),
    "engine_torque_rate": (100.0, 300.0, 0.08, -10.0, 400.0),
    "converter_torques": (220.0, 150.0, 2e-3, 2.0, 0.85),
    "dahl_hysteresis_rate": (5.0, 0.3, 100.0, 20.0),
    "lockup_clutch": (0.5, 100.0, 10.0, 150.0),
    "road_load_force": (20.0, 2400.0, 9.81, 0.01, 1e-5, 1.2, 3.0, 0.4, 5.0, 3.0),
    "smooth_sign": (0.05, 0.1),
}


def _parts(result):
    return result if isinstance(result, tuple) else (result,)


@pytest.mark.parametrize("name", sorted(_SAMPLES))
def test_every_law_takes_any_one_argument_as_casadi_or_numpy(name):
    """The module's promise: floats, NumPy arrays and CasADi values alike, whichever argument
    carries the type. With one argument a ``casadi.DM`` the result is a DM (CasADi's ops were
    chosen; NumPy's on a DM hand back an array), with one a NumPy array an array, and the
    values are the floats' (reference: the same law on floats, round-off only). No NumPy
    function is ever called on the CasADi value: CasADi answers those only in a legacy mode it
    announces it will drop, with a FutureWarning, which the suite's ``filterwarnings`` makes an
    error."""
    law, args = getattr(cp, name), _SAMPLES[name]
    want = _parts(law(*args))
    for i in range(len(args)):
        as_dm = list(args)
        as_dm[i] = ca.DM(args[i])
        got = _parts(law(*as_dm))  # a NumPy call on it would raise (pyproject's filterwarnings)
        # a part that does not depend on that argument may stay a float; none is an array
        assert any(isinstance(g, ca.DM) for g in got), (name, i)
        assert not any(isinstance(g, np.ndarray) for g in got), (name, i)
        np.testing.assert_allclose([float(g) for g in got], want, rtol=1e-12)
        as_array = list(args)
        as_array[i] = np.full(3, args[i])
        got = _parts(law(*as_array))
        assert any(np.shape(g) == (3,) for g in got), (name, i)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-12)


def test_the_backlash_laws_return_plain_floats_for_floats():
    assert type(cp.elastic_backlash(0.07, 2.0, 0.05, 1e4, 30.0)) is float
    assert type(cp.elastic_backlash_energy(0.07, 0.05, 1e4)) is float


def test_backlash_position_is_the_angle_inside_the_gap_and_the_flank_outside():
    b = 0.05
    assert [cp.backlash_position(p, b) for p in (-0.2, -0.05, -0.01, 0.0, 0.03, 0.05, 0.2)] == \
        pytest.approx([-b, -b, -0.01, 0.0, 0.03, b, b])


def test_contact_energy_is_half_k_times_the_penetration_squared():
    b, k = 0.05, 2e4
    assert cp.elastic_backlash_energy(0.03, b, k) == 0.0
    assert cp.elastic_backlash_energy(0.08, b, k) == pytest.approx(0.5 * k * 0.03**2)
    assert cp.elastic_backlash_energy(-0.09, b, k) == pytest.approx(0.5 * k * 0.04**2)
    # it is the work of the contact torque: ∫ k·δ dφ over the penetration (undamped)
    phis = np.linspace(b, 0.08, 2001)
    work = np.trapezoid([cp.elastic_backlash(p, 0.0, b, k, 0.0) for p in phis], phis)
    assert work == pytest.approx(cp.elastic_backlash_energy(0.08, b, k), rel=1e-6)


_CURVE_RAD_S = [105.0, 200.0, 300.0, 450.0]
_CURVE_NM = [300.0, 420.0, 470.0, 380.0]


@pytest.mark.parametrize("speed", [50.0, 105.0, 150.0, 300.0, 400.0, 450.0, 600.0])
def test_full_load_curve_interpolates_and_holds_at_its_ends_on_floats_and_symbols(speed):
    """Reference: linear interpolation written out; below the first and above the last point
    the curve holds its end values. The same on floats, on a CasADi engine speed with numeric
    points, and on CasADi points."""
    i = max(0, min(len(_CURVE_RAD_S) - 2, int(np.searchsorted(_CURVE_RAD_S, speed)) - 1))
    s0, s1 = _CURVE_RAD_S[i], _CURVE_RAD_S[i + 1]
    t0, t1 = _CURVE_NM[i], _CURVE_NM[i + 1]
    clipped = min(max(speed, _CURVE_RAD_S[0]), _CURVE_RAD_S[-1])
    want = t0 + (t1 - t0) * (clipped - s0) / (s1 - s0)
    assert cp.full_load_torque(speed, _CURVE_RAD_S, _CURVE_NM) == pytest.approx(want)
    w = ca.SX.sym("w")
    f = ca.Function("f", [w], [cp.full_load_torque(w, _CURVE_RAD_S, _CURVE_NM)])
    assert float(f(speed)) == pytest.approx(want)
    pts = ca.SX.sym("pts", len(_CURVE_RAD_S))
    g = ca.Function("g", [w, pts], [cp.full_load_torque(w, pts, _CURVE_NM)])
    assert float(g(speed, _CURVE_RAD_S)) == pytest.approx(want)


def test_converter_torque_ratio_falls_linearly_from_stall_to_coupling():
    """TR(SR) = TR_stall − (TR_stall − 1)·SR/SR_c below the coupling point (seed eq. 5), with
    SR = ω_t/abs(ω_p) for abs(ω_p) ≥ 1 rad/s, also at a low impeller speed."""
    kappa, tr_stall, sr_c = 1e-3, 2.2, 0.85
    for w_p, sr in ((200.0, 0.0), (200.0, 0.3), (200.0, 0.6), (1.5, 0.5), (-150.0, 0.4)):
        tp, tt = cp.converter_torques(w_p, sr * abs(w_p), kappa, tr_stall, sr_c)
        assert tt / tp == pytest.approx(tr_stall - (tr_stall - 1.0) * sr / sr_c)


def test_dahl_rate_uses_its_own_bound_however_small():
    """dH/dt = σ·ω − σ·abs(ω)·H/H_max, also for H_max below 1 N·m (the floor only guards 0)."""
    assert cp.dahl_hysteresis_rate(0.2, -3.0, 50.0, 0.5) == pytest.approx(
        50.0 * -3.0 - 50.0 * 3.0 * 0.2 / 0.5)
    assert np.isfinite(cp.dahl_hysteresis_rate(0.0, 1.0, 50.0, 0.0))


def test_a_slipping_clutch_with_a_light_damper_relaxes_at_its_own_rate():
    """dφ/dt = ω_slip − (T_lock − C)/c with c = 0.5 N·m·s/rad (the floor only guards c = 0)."""
    t, rate = cp.lockup_clutch(0.3, 800.0, 0.5, 700.0)
    assert t == pytest.approx(700.0)
    assert rate == pytest.approx(0.3 - (800.0 + 0.5 * 0.3 - 700.0) / 0.5)


def test_rolling_resistance_acts_on_the_normal_force_on_a_grade():
    """F_RR = m·g·cos α·(a + b·v²)·σ(v), α = atan(grade/100): on a 10% grade the normal force
    is m·g/sqrt(1.01), not m·g (reference: the trigonometric form)."""
    m, g, a, b, v = 2000.0, 9.81, 0.012, 2e-6, 15.0
    f = cp.road_load_force(v, m, g, a, b, 1.2, 3.0, 0.0, 10.0, 0.0)
    sigma = v / np.sqrt(v**2 + 0.1**2)
    alpha = np.arctan(0.1)
    assert f == pytest.approx(m * g * np.cos(alpha) * (a + b * v**2) * sigma
                              + m * g * np.sin(alpha), rel=1e-12)


def test_smooth_sign_is_one_over_root_two_at_its_scale():
    assert cp.smooth_sign(0.1, 0.1) == pytest.approx(1 / np.sqrt(2))
    assert cp.smooth_sign(-3.0, 0.5) == pytest.approx(-3.0 / np.sqrt(9.25))


@given(st.floats(-0.2, 0.2), st.floats(-50.0, 50.0), st.floats(1e2, 1e5), st.floats(0.0, 100.0))
def test_shaft_torque_is_stiffness_times_twist_plus_damping_times_twist_rate(
        twist, rate, k, c):
    """T = k·Δθ + c·Δω (seed eqs. 12, 16, 17): linear in each, and the pieces add."""
    # reference: the law itself in plain floats; its two terms are one product each, so the
    # only error is one rounding per operation
    assert cp.spring_damper(twist, rate, k, c) == pytest.approx(k * twist + c * rate,
                                                                rel=1e-12, abs=1e-9)
    assert cp.spring_damper(twist, 0.0, k, c) == pytest.approx(k * twist, rel=1e-12, abs=1e-12)
    assert cp.spring_damper(0.0, rate, k, c) == pytest.approx(c * rate, rel=1e-12, abs=1e-12)


def test_the_engine_lag_closes_the_gap_at_one_over_tau_inside_its_range():
    """dT/dt = (sat(T_dem) − T)/τ: 100 N·m short at τ = 80 ms is 1250 N·m/s up; the same
    distance above is as fast down; a demand outside the range aims at its edge."""
    assert cp.engine_torque_rate(100.0, 200.0, 0.08, -10.0, 400.0) == pytest.approx(1250.0)
    assert cp.engine_torque_rate(300.0, 200.0, 0.08, -10.0, 400.0) == pytest.approx(-1250.0)
    assert cp.engine_torque_rate(0.0, 900.0, 0.08, -10.0, 400.0) == pytest.approx(5000.0)
    assert cp.engine_torque_rate(0.0, -90.0, 0.08, -10.0, 400.0) == pytest.approx(-125.0)
    assert cp.engine_torque_rate(50.0, 50.0, 0.08, -10.0, 400.0) == 0.0
