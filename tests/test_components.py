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
