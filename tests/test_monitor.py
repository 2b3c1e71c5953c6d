"""The torque monitor (issue 23, item 2): the envelope around the driver's request, in Python
and in C, driven by faulty controller outputs."""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from torqueshape.controllers.base import Controller
from torqueshape.controllers.monitor import (
    C_SOURCE,
    Monitored,
    MonitorSettings,
    TorqueMonitor,
)
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name
from torqueshape.plant.sensors import SensorSettings

T = 0.01
finite = st.floats(-600.0, 600.0, allow_nan=False)
anything = st.one_of(finite, st.sampled_from([math.nan, math.inf, -math.inf, 1e9, -1e9]))


def _envelope(requests: list[float], k: int, n: int, s: MonitorSettings,
              rng: tuple[float, float] = (-math.inf, math.inf)) -> tuple[float, float]:
    """The module docstring's bounds, computed afresh from the whole request history."""
    clipped = [min(max(r, rng[0]), rng[1]) for r in requests]
    window = clipped[max(0, k - n + 1):k + 1]
    window = [clipped[0]] * (n - len(window)) + window  # the held request before the run
    held = max(window) - min(window) <= s.sustain_band_nm
    return (min(window) - s.withhold_margin_nm if held else -math.inf,
            max(window) + s.overdelivery_nm)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(st.lists(st.tuples(finite, anything), min_size=1, max_size=300),
       st.floats(0.0, 50.0), st.floats(0.0, 50.0), st.floats(0.0, 50.0), st.floats(0.01, 2.0))
def test_every_command_leaves_inside_the_envelope_and_each_change_is_counted(
        steps, over, margin, band, window_s):
    s = MonitorSettings(overdelivery_nm=over, withhold_margin_nm=margin, sustain_band_nm=band,
                        max_withhold_s=window_s)
    n, rng = s.window(T), (-10.0, 542.0)
    requests = [r for r, _ in steps]
    mon = TorqueMonitor(s, T, requests[0], rng)
    changed = 0
    for k, (r, u) in enumerate(steps):
        out = mon.step(r, u)
        lo, hi = _envelope(requests, k, n, s, rng)
        assert lo <= out <= hi
        if math.isfinite(u) and lo <= u <= hi:
            assert out == u  # a command inside passes untouched
        else:
            changed += 1
            assert out == (min(max(r, rng[0]), rng[1]) if not math.isfinite(u)
                           else min(max(u, lo), hi))
    assert mon.clamps == changed


@settings(max_examples=200, derandomize=True, deadline=None)
@given(st.lists(st.tuples(finite, anything), min_size=1, max_size=300),
       st.floats(0.0, 50.0), st.floats(0.0, 50.0), st.floats(0.0, 50.0), st.floats(0.01, 2.0),
       st.integers(0, 8), st.floats(0.5, 0.99))
def test_in_the_delivered_basis_the_modelled_torque_keeps_the_envelope(
        steps, over, margin, band, window_s, delay, lag):
    """The engine model run afresh on the commands let through: each command's delivered
    torque, d + 1 periods on, inside that period's envelope; a command whose torque would be
    inside passes untouched."""
    s = MonitorSettings(overdelivery_nm=over, withhold_margin_nm=margin, sustain_band_nm=band,
                        max_withhold_s=window_s, basis="delivered")
    n, rng = s.window(T), (-10.0, 542.0)
    requests = [r for r, _ in steps]
    first = min(max(requests[0], rng[0]), rng[1])
    mon = TorqueMonitor(s, T, requests[0], rng, (delay, lag))
    line = [first] * delay  # u[j - d] for j = 0, 1, …: the held request, then the outputs
    delivered = first  # T̂[k]

    def sat(v: float) -> float:
        return min(max(v, rng[0]), rng[1])

    for k, (r, u) in enumerate(steps):
        ahead = delivered
        for j in range(k, k + delay):
            ahead = lag * ahead + (1 - lag) * sat(line[j])  # T̂[k + d]
        out = mon.step(r, u)
        lo, hi = _envelope(requests, k, n, s, rng)
        reached = lag * ahead + (1 - lag) * sat(out)  # T̂[k + d + 1]
        # inside, unless the engine's range cannot reach it (saturation)
        assert lo - 1e-6 <= reached or lo == -math.inf or out >= rng[1]
        assert reached <= hi + 1e-6 or out <= rng[0]
        if math.isfinite(u) and lo - 1e-9 <= lag * ahead + (1 - lag) * u <= hi + 1e-9:
            assert out == pytest.approx(u, abs=1e-6)
        line.append(out)
        delivered = lag * delivered + (1 - lag) * sat(line[k])


def test_a_sustained_request_is_never_withheld_longer_than_the_window():
    s = MonitorSettings(max_withhold_s=0.5)
    mon = TorqueMonitor(s, T, -30.0)
    outs = [mon.step(-30.0 if k < 100 else 220.0, -30.0) for k in range(200)]  # withholding
    held_from = 100 + s.window(T) - 1  # the window holds only 220 N·m from here
    assert all(o == -30.0 for o in outs[:held_from])  # inside the window: allowed to lag
    assert all(o == 220.0 - s.withhold_margin_nm for o in outs[held_from:])
    assert mon.clamps == 200 - held_from


def test_a_request_that_is_not_finite_is_replaced_by_the_last_finite_one():
    mon = TorqueMonitor(MonitorSettings(), T, 100.0)
    assert mon.step(math.nan, 100.0) == 100.0 and mon.clamps == 0
    assert mon.step(math.nan, 500.0) == 110.0 and mon.clamps == 1


def test_a_window_longer_than_the_c_state_is_refused_by_name():
    from torqueshape.core.errors import ParameterError

    with pytest.raises(ParameterError, match=r"monitor\.max_withhold_s"):
        MonitorSettings(max_withhold_s=10.0).window(0.001)


# ---- the C implementation -------------------------------------------------------------------

class _Settings(ctypes.Structure):
    _fields_ = [("overdelivery_nm", ctypes.c_double), ("withhold_margin_nm", ctypes.c_double),
                ("sustain_band_nm", ctypes.c_double), ("torque_min", ctypes.c_double),
                ("torque_max", ctypes.c_double), ("window", ctypes.c_int),
                ("delivered", ctypes.c_int), ("delay", ctypes.c_int), ("lag", ctypes.c_double)]


class _State(ctypes.Structure):
    _fields_ = [("requests", ctypes.c_double * 512), ("next", ctypes.c_int),
                ("last", ctypes.c_double), ("clamps", ctypes.c_long),
                ("line", ctypes.c_double * 64), ("line_next", ctypes.c_int),
                ("delivered", ctypes.c_double)]


@pytest.fixture(scope="module")
def c_monitor(tmp_path_factory):
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no C compiler")
    folder = tmp_path_factory.mktemp("monitor")
    lib = folder / "libmonitor.so"
    subprocess.run([gcc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic",
                    "-fPIC", "-shared", str(C_SOURCE), "-o", str(lib), "-lm"], check=True)
    so = ctypes.CDLL(str(lib))
    so.ts_monitor_step.restype = ctypes.c_double
    so.ts_monitor_step.argtypes = [ctypes.POINTER(_Settings), ctypes.POINTER(_State),
                                   ctypes.c_double, ctypes.c_double,
                                   ctypes.POINTER(ctypes.c_int)]
    so.ts_monitor_init.argtypes = [ctypes.POINTER(_Settings), ctypes.POINTER(_State),
                                   ctypes.c_double]
    return so, gcc, folder


@settings(max_examples=150, derandomize=True, deadline=None)
@given(st.lists(st.tuples(finite | st.just(math.nan), anything), min_size=1, max_size=200),
       st.floats(0.0, 50.0), st.floats(0.0, 50.0), st.floats(0.0, 50.0), st.integers(1, 512),
       st.sampled_from(["command", "delivered"]), st.integers(0, 12), st.floats(0.0, 0.99))
def test_the_c_monitor_equals_the_python_one_bit_for_bit(c_monitor, steps, over, margin, band,
                                                         n, basis, delay, lag):
    so = c_monitor[0]
    s = MonitorSettings(overdelivery_nm=over, withhold_margin_nm=margin, sustain_band_nm=band,
                        max_withhold_s=n * T, basis=basis)
    assert s.window(T) == n
    first = steps[0][0] if math.isfinite(steps[0][0]) else 0.0
    py = TorqueMonitor(s, T, first, (-10.0, 542.0), (delay, lag))
    cs = _Settings(over, margin, band, -10.0, 542.0, n, int(basis == "delivered"), delay, lag)
    state, flag = _State(), ctypes.c_int()
    assert so.ts_monitor_init(ctypes.byref(cs), ctypes.byref(state), first) == 0
    for r, u in steps:
        expect = py.step(r, u)
        got = so.ts_monitor_step(ctypes.byref(cs), ctypes.byref(state), r, u,
                                 ctypes.byref(flag))
        assert got == expect or (math.isnan(got) and math.isnan(expect))
    assert state.clamps == py.clamps


def test_the_c_monitor_allocates_nothing_and_builds_in_float(c_monitor):
    """No allocator among the object's undefined symbols (it calls none, so it allocates
    nothing, ever), and the float build compiles warning-free."""
    _, gcc, folder = c_monitor
    for flags in ([], ["-DTS_MONITOR_FLOAT"]):
        obj = folder / f"monitor{len(flags)}.o"
        subprocess.run([gcc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic",
                        *flags, "-c", str(C_SOURCE), "-o", str(obj)], check=True)
        undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True,
                                   check=True).stdout.split()
        assert not {"malloc", "calloc", "realloc", "free"} & set(undefined), undefined


# ---- faulty controllers in the closed loop --------------------------------------------------

class _Faulty(Controller):
    """A controller whose output is wrong in one way: far above, NaN, or stuck."""

    def __init__(self, fault: str) -> None:
        self.name, self.fault = f"faulty-{fault}", fault

    def step(self, t, measurement, driver_request):
        return {"high": 2000.0, "nan": math.nan, "stuck": -30.0}[self.fault]


@pytest.mark.parametrize("fault", ["high", "nan", "stuck"])
def test_a_faulty_controller_behind_the_monitor_stays_in_the_envelope(fault):
    sc = replace(scenario_by_name("tip-in-traversal-500"), sensors=SensorSettings.production())
    ctrl = Monitored(_Faulty(fault))
    res = run_closed_loop(sc, ctrl)
    s, n = ctrl.settings, ctrl.settings.window(0.01)
    period = res.trace.info["period_s"]
    k = np.floor(res.trace.time / period + 1e-9).astype(int)
    driver = [float(sc.request()(i * period)) for i in range(int(k.max()) + 1)]
    cmd = res.trace["torque_request"]
    for i in np.unique(k)[::5]:  # the period's last sample holds its own command
        lo, hi = _envelope(driver, int(i), n, s, ctrl.monitor.torque_range)
        assert lo - 1e-9 <= cmd[k == i][-1] <= hi + 1e-9
    assert ctrl.monitor.clamps > 0 and res.fallbacks >= ctrl.monitor.clamps
    if fault == "stuck":  # the held 220 N·m is reached within the window, less the margin
        late = res.trace.time > 1.5 + s.max_withhold_s + period
        assert cmd[late].min() >= 220.0 - s.withhold_margin_nm - 1e-9


@pytest.mark.parametrize("fault", ["high", "nan"])
def test_behind_the_delivered_basis_the_plant_delivers_inside_the_envelope(fault):
    """A faulty controller behind the monitor in the delivered basis: the plant's own
    delivered torque (its engine's delay and lag, integrated) at each sample j stays within
    the envelope of the period k = j − d − 1 whose command it is, though the commands lead."""
    sc = replace(scenario_by_name("tip-in-traversal-500"), sensors=SensorSettings.production())
    s = MonitorSettings(basis="delivered")
    ctrl = Monitored(_Faulty(fault), s)
    res = run_closed_loop(sc, ctrl)
    n, period = s.window(0.01), res.trace.info["period_s"]
    d = round(sc.params().engine.delay / period)
    samples = np.round(res.trace.time / period, 9) % 1 == 0
    t, delivered = res.trace.time[samples], res.trace["delivered_torque"][samples]
    driver = [float(sc.request()(i * period)) for i in range(len(t))]
    for j in range(d + 1, len(t)):
        _, hi = _envelope(driver, j - d - 1, n, s, ctrl.monitor.torque_range)
        assert delivered[j] <= hi + 0.5, t[j]
    assert ctrl.monitor.clamps > 0
    commands = res.trace["torque_request"][samples]
    if fault == "high":  # the commands lead the request: only the delivered torque is bound
        assert np.max(commands - np.asarray(driver)) > s.overdelivery_nm + 20.0


class _Recording(_Faulty):
    """A faulty controller that records what the harness says it applied."""

    def reset(self, context) -> None:
        super().reset(context)
        self.told: list[tuple[float, bool]] = []

    def applied(self, command, own):
        self.told.append((command, own))


def test_a_clamped_command_reaches_the_controller_as_not_its_own():
    sc = replace(scenario_by_name("tip-in-traversal-500"), sensors=SensorSettings.production())
    inner = _Recording("high")
    ctrl = Monitored(inner)
    run_closed_loop(sc, ctrl)
    # every period's 2000 N·m is clamped: the controller hears of the clamped command, not own
    assert inner.told and all(not own and cmd < 2000.0 for cmd, own in inner.told)
