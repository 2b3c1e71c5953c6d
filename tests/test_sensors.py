"""The production sensor models against analytic answers: tooth-period speeds, the crank's gap,
a shaft at rest, the ABS bus, the torque signal, determinism and validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torqueshape.core.errors import ParameterError
from torqueshape.plant.sensors import (
    CrankWheel,
    SensorSettings,
    SensorSuite,
    ToothWheel,
    TorqueSignal,
    speed_from_edges,
    tooth_edges,
)

H = 5e-4  # the plant's sub-step [s]
SPEEDS = SensorSuite.SPEEDS


def _feed(settings, speed, torque, duration, samples_every=0.01):
    """Feed ``speed(t)`` (every shaft) and ``torque(t)`` sub-step by sub-step; sample every
    period: (sample times, samples)."""
    initial = {k: speed(0.0) for k in SPEEDS} | {"delivered_torque": torque(0.0)}
    suite = SensorSuite(settings, 0.0, initial)
    per = round(samples_every / H)
    times, out = [], []
    for k in range(1, round(duration / samples_every) + 1):
        t = (np.arange((k - 1) * per, k * per) + 1) * H
        sig = {n: np.array([speed(x) for x in t]) for n in SPEEDS}
        sig["delivered_torque"] = np.array([torque(x) for x in t])
        suite.advance(t, sig)
        times.append(float(t[-1]))
        out.append(suite.sample(float(t[-1])))
    return np.array(times), out


def test_a_constant_speed_reads_true_to_the_timer_across_the_crank_gap():
    """220 rad/s on the 60-2 crank: 6 edges span ~2.9 ms, so a 1 µs timer allows ~4e-4; every
    sample over two revolutions (some windows span the gap, which counts its two missing
    teeth) reads within that."""
    w = 220.0
    _, out = _feed(SensorSettings.production(), lambda t: w, lambda t: 100.0, 0.2)
    crank = SensorSettings.production().crank
    span = crank.edges * 2 * math.pi / crank.teeth / w
    tol = 2 * crank.timer_resolution_s / span
    for sample in out:
        assert sample["engine_speed"] == pytest.approx(w, rel=tol)
        assert sample["transmission_input_speed"] == pytest.approx(w, rel=tol)


def test_the_gap_is_counted_in_the_angle():
    """Edges across the 60-2 gap: the index jumps by 3 there, the time by 3 pitches."""
    wheel = CrankWheel(timer_resolution_s=0.0)
    t = np.linspace(0.0, 0.1, 2001)
    theta = 200.0 * t  # 3.2 revolutions
    et, em = tooth_edges(t, theta, wheel)
    assert np.all(np.isin(np.diff(em), (1, 3)))
    assert np.count_nonzero(np.diff(em) == 3) == 3
    pitch = 2 * math.pi / 60
    np.testing.assert_allclose(np.diff(et), np.diff(em) * pitch / 200.0, rtol=1e-9)
    for now in et[10:]:
        assert speed_from_edges(et, em, now, wheel) == pytest.approx(200.0, rel=1e-9)


def test_a_ramp_reads_the_speed_of_the_averaging_spans_midpoint():
    """ω = ω₀ + α·t: the mean over the last n edges is the speed at the middle of their time
    span (exactly, for a linear ramp), so the reading lags the true speed by half a span."""
    wheel = ToothWheel(30, 0, 6, timer_resolution_s=0.0)
    w0, acc = 150.0, 400.0
    t = np.linspace(0.0, 0.3, 30001)
    theta = w0 * t + 0.5 * acc * t**2
    et, em = tooth_edges(t, theta, wheel)
    for now in (0.1, 0.2, 0.29):
        got = speed_from_edges(et, em, now, wheel)
        seen = et <= now
        t_last, t_first = et[seen][-1], et[seen][-1 - wheel.edges]
        assert got == pytest.approx(w0 + acc * 0.5 * (t_last + t_first), rel=1e-6)
        assert got < w0 + acc * now


def test_a_shaft_at_rest_reads_zero_after_the_timeout():
    settings = SensorSettings.production()
    times, out = _feed(settings, lambda t: 100.0 if t < 0.05 else 0.0, lambda t: 0.0, 0.5)
    late = times > 0.05 + settings.crank.timeout_s + 0.01
    assert all(s["engine_speed"] == 0.0 for s, lt in zip(out, late, strict=True) if lt)
    assert out[0]["engine_speed"] == pytest.approx(100.0, rel=1e-3)


def test_the_abs_speeds_arrive_late_and_held():
    """A wheel-speed step at 0.1 s reaches the controller no sooner than the bus latency plus
    the averaging, and no later than one bus period more; between messages it is held."""
    s = SensorSettings.production()
    times, out = _feed(s, lambda t: 50.0 if t < 0.1 else 60.0, lambda t: 0.0, 0.3)
    left = np.array([o["wheel_speed_left"] for o in out])
    moved = times[np.flatnonzero(left > 55.0)[0]]
    span = s.abs_ring.edges * 2 * math.pi / s.abs_ring.teeth / 60.0
    assert moved >= 0.1 + s.bus_latency_s
    assert moved <= 0.1 + span + s.bus_latency_s + s.bus_period_s + 0.01
    # a message every 20 ms, sampled every 10 ms: pairs of equal readings once settled
    settled = left[times > 0.2]
    assert np.count_nonzero(np.diff(settled) == 0) >= len(settled) // 2 - 1


def test_the_torque_signal_is_biased_scaled_delayed_and_noisy_as_set():
    quiet = SensorSettings(kind="production", torque=TorqueSignal(
        bias_nm=5.0, gain_error=0.1, delay_s=0.02, noise_nm=0.0))
    times, out = _feed(quiet, lambda t: 200.0, lambda t: 100.0 * t, 0.2)
    for t, o in zip(times, out, strict=True):
        if t > 0.03:
            assert o["delivered_torque"] == pytest.approx(1.1 * 100.0 * (t - 0.02) + 5.0,
                                                          abs=1e-9)
    noisy = SensorSettings(kind="production", seed=7,
                           torque=TorqueSignal(delay_s=0.0, noise_nm=2.0))
    _, a = _feed(noisy, lambda t: 200.0, lambda t: 50.0, 2.0)
    err = np.array([o["delivered_torque"] for o in a]) - 50.0
    assert abs(err.mean()) < 3 * 2.0 / math.sqrt(err.size)
    assert err.std() == pytest.approx(2.0, rel=0.15)


def test_the_same_seed_gives_the_same_readings_bit_for_bit():
    s = SensorSettings(kind="production", seed=3)
    _, a = _feed(s, lambda t: 200.0 + 50 * t, lambda t: 80.0, 0.3)
    _, b = _feed(s, lambda t: 200.0 + 50 * t, lambda t: 80.0, 0.3)
    _, c = _feed(SensorSettings(kind="production", seed=4), lambda t: 200.0 + 50 * t,
                 lambda t: 80.0, 0.3)
    assert a == b
    assert [o["delivered_torque"] for o in a] != [o["delivered_torque"] for o in c]


def test_ideal_sensors_read_the_exact_values():
    _, out = _feed(SensorSettings.ideal(), lambda t: 200.0 + 50 * t, lambda t: 10 * t, 0.1)
    assert out[-1]["engine_speed"] == pytest.approx(205.0)
    assert out[-1]["delivered_torque"] == pytest.approx(1.0)


def test_bad_sensor_settings_name_the_field():
    with pytest.raises(ParameterError, match=r"sensors\.crank\.missing"):
        SensorSettings.from_dict({"crank": {"teeth": 2, "missing": 2}})
    with pytest.raises(ParameterError, match=r"sensors\.kind"):
        SensorSettings(kind="perfect")
    with pytest.raises(ParameterError, match=r"sensors\.torque\.delay_s"):
        SensorSettings.from_dict({"torque": {"delay_s": -1.0}})
    with pytest.raises(ParameterError, match=r"sensors\.colour"):
        SensorSettings.from_dict({"colour": 1})


class _Spy:
    """A pass-through controller that records what it read and the true state."""

    def __new__(cls):
        from torqueshape.controllers.baselines import PassThrough

        class Spy(PassThrough):
            name = "spy"
            uses_oracle = True

            def reset(self, context):
                super().reset(context)
                self.seen = []

            def step(self, t, measurement, driver_request):
                self.seen.append((t, measurement))
                return super().step(t, measurement, driver_request)

        return Spy()


@pytest.mark.slow
def test_the_harness_hands_the_controller_the_sensor_readings():
    """Through a seed tip-in with production sensors, the controller reads the crank speed
    within 2 rad/s of the truth but not equal to it, and the torque signal 20 ms late: its
    error against the true delivered torque is what 20 ms of the torque's rise gives."""
    from torqueshape.experiments.closed_loop import HarnessSettings, run_closed_loop
    from torqueshape.experiments.scenario import scenario_by_name
    from torqueshape.plant.model import DrivelineModel

    quiet = SensorSettings(kind="production", torque=TorqueSignal(noise_nm=0.0))
    spy = _Spy()
    res = run_closed_loop(scenario_by_name("tip-in-traversal-500"), spy,
                          HarnessSettings(sensors=quiet))
    i_e = DrivelineModel.state_names.index("engine_speed")
    err = np.array([m.engine_speed - m.state[i_e] for _, m in spy.seen])
    assert 0 < np.max(np.abs(err)) < 2.0
    tr = res.trace
    for t, m in spy.seen[100:200]:
        late = float(np.interp(t - 0.02, tr.time, tr["delivered_torque"]))
        assert m.delivered_torque_estimate == pytest.approx(late, abs=0.5)
    assert res.trace.info["sensors"] == "production"


def _scenario_file(tmp_path, sensors_table: str) -> str:
    from torqueshape.experiments.scenario import SCENARIO_DIR

    text = (SCENARIO_DIR / "seed-3.1.1.2-tip-in-positive-500.toml").read_text()
    path = tmp_path / "s.toml"
    path.write_text(text + "\n" + sensors_table)
    return str(path)


def test_a_scenarios_sensors_table_is_validated_and_read(tmp_path):
    from torqueshape.experiments.scenario import ScenarioError, load_scenario

    s = load_scenario(_scenario_file(tmp_path, '[sensors]\nkind = "production"\n'
                                               "[sensors.torque]\nbias_nm = 4.0\n"))
    assert s.sensors.kind == "production" and s.sensors.torque.bias_nm == 4.0
    with pytest.raises(ScenarioError, match=r"sensors\.torque\.bias_nm"):
        load_scenario(_scenario_file(tmp_path, "[sensors.torque]\nbias_nm = 1e6\n"))


@pytest.mark.slow
def test_compare_with_production_sensors_labels_its_rows(tmp_path, capsys):
    import csv

    from torqueshape.experiments.cli import main

    out = tmp_path / "cmp"
    path = _scenario_file(tmp_path, "")
    assert main(["compare", path, "--controllers", "none,pid,mpc,pid-oracle,mpc-oracle",
                 "--sensors", "production", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out / "metrics.csv", newline="")))
    assert {r["controller"]: (r["measurement"], r["reference"]) for r in rows} == {
        "none": ("production sensors", "False"), "pid": ("production sensors", "False"),
        "mpc": ("production sensors", "False"), "pid-oracle": ("ideal signals", "True"),
        "mpc-oracle": ("oracle (full state)", "True")}
    estimators = {r["controller"]: r["estimator"] for r in rows}
    assert estimators["mpc"] == "backlash Kalman filter"
    assert estimators["mpc-oracle"] == "state feedback (oracle)"
    assert "*reference*" in (out / "summary.md").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensors]\nkind = 'perfect'\n")
    assert main(["compare", path, "--sensors", str(bad), "--out", str(tmp_path / "no")]) == 2
    assert "sensors.kind" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()


def test_every_real_sensor_setting_has_a_finite_range_and_refuses_beyond_it():
    """As the plant's parameters: a bus period of 1e9 s or a noise of 1e12 N·m is bad input,
    named with its range, not a run that never sees a wheel speed."""
    import dataclasses
    import math

    from torqueshape.core.errors import ParameterError

    def specs(cls, prefix=""):
        for f in dataclasses.fields(cls):
            spec = f.metadata.get("spec")
            if spec is not None and spec.kind == "number":
                yield f"{prefix}{f.name}", cls, f.name, spec
            elif dataclasses.is_dataclass(f.default_factory if f.default_factory
                                          is not dataclasses.MISSING else None):
                yield from specs(f.default_factory, f"{prefix}{f.name}.")

    found = list(specs(SensorSettings))
    assert len(found) >= 10
    for name, cls, field, spec in found:
        assert spec.lo is not None and spec.hi is not None and math.isfinite(spec.hi), name
        with pytest.raises(ParameterError, match=field):
            cls(**{field: spec.hi * 2.0 + 1.0})
