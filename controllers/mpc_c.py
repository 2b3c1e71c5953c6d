"""The generated C module (:mod:`torqueshape.controllers.mpc_codegen`) from Python, and
``mpc-c``: the whole MPC controller in that C.

:class:`CModule` loads a built ``libts_mpc.so`` with ctypes and mirrors ``ts_mpc.h``'s
structs from the layout JSON beside it. :class:`CMpc` runs every period through
``ts_mpc_control``: the backlash Kalman filter on the sensors, the slip, fault and stall
guards, the QP step and the torque monitor are all C; Python only carries the harness's
calls and turns the C's status and fault flags into the event texts the reports count, as
:class:`LinearMpc` words them.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from torqueshape.controllers.base import ControllerContext, Measurement
from torqueshape.controllers.monitor import MonitorSettings
from torqueshape.controllers.mpc import LinearMpc, MpcSettings
from torqueshape.controllers.mpc_codegen import MODULE, compile_shared, gear_code, generate
from torqueshape.core.jit import c_compiler, cache_dir, cache_key
from torqueshape.estimation.backlash_kalman import BacklashKalman
from torqueshape.estimation.model import CHANNELS, EstimatorSettings
from torqueshape.plant.parameters import DrivelineParams
from torqueshape.plant.sensors import SensorSettings

__all__ = ["RECORD_COLUMNS", "SENSOR_COLUMNS", "STATUS_BITS", "CModule", "CMpc", "CStep",
           "built_module", "sensor_values"]

#: ``main.c``'s input columns: the estimate (``ts_mpc_step``) …
RECORD_COLUMNS = ("t", "gear", "driver_request", "w_engine", "w_wheel", "lash_angle",
                  "delivered_torque", "signal_offset", "hold_rate")
#: … or the sensors (``ts_mpc_control``)
SENSOR_COLUMNS = ("t", "gear", "driver_request", "engine_speed", "turbine_speed",
                  "output_speed", "wheel_speed_left", "wheel_speed_right", "torque_signal")

STATUS_BITS = {1: "solver failed", 2: "iteration cap", 4: "monitor clamp", 8: "gear changed",
               16: "bad input", 32: "bad gear", 64: "slip held", 128: "fault held",
               256: "stall: flank taken as closed", 512: "stall held",
               1024: "estimator started", 2048: "stall declared"}
_WHEEL_FAULTS = {1: "not a number", 2: "dropped out", 3: "frozen"}


class CModule:
    """A built module: ``folder`` holds ``ts_mpc.json``; ``library`` the shared object."""

    def __init__(self, folder: Path, library: Path, double: bool = True) -> None:
        self.folder, self.library = Path(folder), Path(library)
        self.layout = json.loads((self.folder / f"{MODULE}.json").read_text())
        self.real = ctypes.c_double if double else ctypes.c_float
        N = self.layout["horizon"]
        real = self.real

        class Input(ctypes.Structure):
            _fields_ = [("gear", ctypes.c_int), ("driver_request", real),
                        ("state", real * 4), ("signal_offset", real)]

        class Output(ctypes.Structure):
            _fields_ = [("command", real), ("qp_command", real), ("status", ctypes.c_int),
                        ("iterations", ctypes.c_int), ("modes", real * (N + 1)),
                        ("estimate", real * 4), ("signal_offset", real), ("half_gap", real),
                        ("estimator_mode", ctypes.c_int), ("channels_out", ctypes.c_int),
                        ("wheel_fault", ctypes.c_int * 2), ("hold_rate", real)]

        class Sensors(ctypes.Structure):
            _fields_ = [("gear", ctypes.c_int), ("driver_request", real),
                        ("sensors", real * 6)]

        self.Input, self.Output, self.Sensors = Input, Output, Sensors
        lib = self.lib = ctypes.CDLL(str(self.library))
        lib.ts_mpc_state_size.restype = ctypes.c_size_t
        lib.ts_mpc_init.argtypes = [ctypes.c_void_p, ctypes.c_int, real, ctypes.c_int]
        lib.ts_mpc_step.argtypes = [ctypes.c_void_p, ctypes.POINTER(Input),
                                    ctypes.POINTER(Output)]
        lib.ts_mpc_pass_through.argtypes = [ctypes.c_void_p, real, real]
        lib.ts_mpc_pass_through.restype = real
        lib.ts_mpc_applied.argtypes = [ctypes.c_void_p, real, ctypes.c_int]
        lib.ts_mpc_step_flat.argtypes = [ctypes.c_void_p, ctypes.c_int, real,
                                         ctypes.POINTER(real), real, ctypes.POINTER(real)]
        lib.ts_mpc_control.argtypes = [ctypes.c_void_p, ctypes.POINTER(Sensors),
                                       ctypes.POINTER(Output)]
        lib.ts_mpc_control_flat.argtypes = [ctypes.c_void_p, ctypes.c_int, real,
                                            ctypes.POINTER(real), ctypes.POINTER(real)]
        self.state_size = int(lib.ts_mpc_state_size())

    def new(self, gear, initial_request: float, production_sensors: bool) -> CStep:
        return CStep(self, gear, initial_request, production_sensors)


class CStep:
    """One ``ts_mpc_state`` and the calls on it."""

    def __init__(self, module: CModule, gear, initial_request: float,
                 production_sensors: bool) -> None:
        self.module = module
        self.buffer = ctypes.create_string_buffer(module.state_size)
        flag = module.lib.ts_mpc_init(self.buffer, gear_code(gear), initial_request,
                                      int(production_sensors))
        if flag != 0:
            raise RuntimeError(f"ts_mpc_init returned {flag}")
        self.input, self.output = module.Input(), module.Output()
        self.sensors_input = module.Sensors()
        self.gear = gear_code(gear)

    def step(self, driver_request: float, state, signal_offset: float):
        """(command, QP command, status, iterations, modes)."""
        i = self.input
        i.gear, i.driver_request, i.signal_offset = self.gear, driver_request, signal_offset
        for k in range(4):
            i.state[k] = float(state[k])
        self.module.lib.ts_mpc_step(self.buffer, ctypes.byref(i), ctypes.byref(self.output))
        o = self.output
        return (float(o.command), float(o.qp_command), int(o.status), int(o.iterations),
                np.array(o.modes[:], float))

    def step_flat(self, driver_request: float, state, signal_offset: float) -> tuple[float, int]:
        """``ts_mpc_step_flat``, the C Caller block's entry: (command, status)."""
        real = self.module.real
        x = (real * 4)(*(float(v) for v in state[:4]))
        command = real()
        status = self.module.lib.ts_mpc_step_flat(self.buffer, self.gear, driver_request, x,
                                                  signal_offset, ctypes.byref(command))
        return float(command.value), int(status)

    def control(self, driver_request: float, measurement: Measurement):
        """``ts_mpc_control``: the output struct after one period from the sensors."""
        i = self.sensors_input
        i.gear, i.driver_request = self.gear, driver_request
        for k, v in enumerate(sensor_values(measurement)):
            i.sensors[k] = v
        self.module.lib.ts_mpc_control(self.buffer, ctypes.byref(i), ctypes.byref(self.output))
        return self.output

    def control_flat(self, driver_request: float, measurement: Measurement) -> tuple[float, int]:
        """``ts_mpc_control_flat``: (command, status)."""
        real = self.module.real
        values = (real * 6)(*sensor_values(measurement))
        command = real()
        status = self.module.lib.ts_mpc_control_flat(self.buffer, self.gear, driver_request,
                                                     values, ctypes.byref(command))
        return float(command.value), int(status)

    def pass_through(self, driver_request: float, rate: float) -> float:
        return float(self.module.lib.ts_mpc_pass_through(self.buffer, driver_request, rate))

    def applied(self, command: float, own: bool) -> None:
        self.module.lib.ts_mpc_applied(self.buffer, command, int(own))


def sensor_values(m: Measurement) -> tuple[float, ...]:
    """The six sensor inputs of ``ts_mpc_control``, in :data:`SENSOR_COLUMNS`' order."""
    return (m.engine_speed, m.transmission_input_speed, m.transmission_output_speed,
            m.wheel_speed_left, m.wheel_speed_right, m.delivered_torque_estimate)


@functools.cache
def built_module(settings: MpcSettings, params: DrivelineParams, monitor: MonitorSettings,
                 sample_time: float, double: bool = True,
                 sensors: SensorSettings | None = None,
                 estimator: EstimatorSettings | None = None) -> CModule:
    """The module for these settings, truck, monitor, sensors (production by default) and
    estimator settings, generated and built once per
    machine: generated into a staging folder in the compile cache, which becomes the cached
    folder (named by the hash of its sources) once built, or is dropped when that exists."""
    cc = c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler (cc or gcc) on PATH")
    cache_dir().mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".ts_mpc_", dir=cache_dir()))
    try:
        generate(staging, settings=settings, params=params, monitor=monitor,
                 sample_time=sample_time, sensors=sensors, estimator=estimator)
        sources = "".join(p.read_text() for p in sorted(staging.rglob("*"))
                          if p.is_file() and p.suffix in (".c", ".h"))
        key = cache_key(sources, cc, ["ts_mpc", "double" if double else "float"])
        folder = cache_dir() / f"ts_mpc_{key[:32]}"
        library = folder / f"lib{MODULE}.so"
        if not library.is_file():
            compile_shared(staging, staging / library.name, double=double)
            with contextlib.suppress(OSError):  # another process built it first
                staging.rename(folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return CModule(folder, library, double)


class CMpc(LinearMpc):
    """``mpc-c``: the whole controller in the generated C (module docstring); ``monitor``:
    the envelope compiled into the module; ``estimator``: the filter's settings compiled in.
    The Python :class:`LinearMpc` it derives from supplies the settings and the reports'
    wording; its own estimator and QP step are never run."""

    name = "mpc-c"

    def __init__(self, settings: MpcSettings | None = None,
                 monitor: MonitorSettings | None = None, double: bool = True,
                 estimator: EstimatorSettings | None = None) -> None:
        self.estimator_settings = estimator or EstimatorSettings()
        super().__init__(settings, estimator=BacklashKalman(self.estimator_settings))
        self.estimator_name = "backlash Kalman filter (C)"
        self.monitor_settings = monitor or MonitorSettings()
        self.double = double
        #: per period, the estimate-level C inputs as ``main.c`` reads them
        #: (:data:`RECORD_COLUMNS`), the sensor-level ones (:data:`SENSOR_COLUMNS`), and the
        #: (command, QP command)
        self.rows: list[tuple] = []
        self.sensor_rows: list[tuple] = []
        self.outputs: list[tuple[float, float]] = []

    def describe(self) -> str:
        m = self.monitor_settings
        return (f"{super().describe()}, generated C, torque monitor +{m.overdelivery_nm:g}/"
                f"−{m.withhold_margin_nm:g} N·m over {m.max_withhold_s:g} s")

    def _bind_step(self, context: ControllerContext) -> None:
        """The C module's state instead of the Python QP step (never built here)."""
        module = built_module(self.settings, context.params, self.monitor_settings,
                              context.sample_time, self.double, context.sensors,
                              self.estimator_settings)
        self.c = module.new(context.gear, context.initial_request,
                            context.sensors.kind != "ideal")

    @property
    def hub_lag_periods(self) -> int:
        """The C estimator's hub line (its layout)."""
        return int(self.c.module.layout["estimator"]["hub_lag_periods"])

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        self.iterations: list[int] = []
        self.statuses: list[int] = []
        self._c_events: list[str] = []
        self._estimator_events: list[str] = []
        self._flags = (0, (0, 0))  # the last period's channels out and wheel faults
        self.rows, self.sensor_rows, self.outputs = [], [], []

    def recorded_csv(self, sensors: bool = False) -> str:
        """The run's C inputs in ``main.c``'s format: the estimate-level rows, or with
        ``sensors`` the sensor-level ones (header and one row per period)."""
        lines = [",".join(SENSOR_COLUMNS if sensors else RECORD_COLUMNS)]
        lines += [",".join(repr(float(v)) for v in row)
                  for row in (self.sensor_rows if sensors else self.rows)]
        return "\n".join(lines) + "\n"

    def own_fallbacks(self) -> list[str]:
        return [*super().own_fallbacks(), *self._c_events]

    def sensor_faults(self) -> list[str]:
        return list(self._estimator_events)

    def applied(self, command: float, own: bool) -> None:
        self.c.applied(command, own)
        self._hold_applied(self._past, command, own)

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        """One period through ``ts_mpc_control``; the C's flags into the event texts."""
        self.sensor_rows.append((t, self.c.gear, driver_request, *sensor_values(measurement)))
        start = time.perf_counter()
        o = self.c.control(driver_request, measurement)
        elapsed = 1e3 * (time.perf_counter() - start)
        status, u = int(o.status), float(o.command)
        x = np.array(o.estimate[:], float)
        self.rows.append((t, self.c.gear, driver_request, *x, float(o.signal_offset),
                          float(o.hold_rate)))
        self.outputs.append((u, float(o.qp_command)))
        self._events(t, measurement, o, status)
        if not o.hold_rate:
            self._times.append(elapsed)
            self.iterations.append(int(o.iterations))
            self.statuses.append(status)
            self._set_modes(o.modes[:])
        self._past.append(u)
        self._issued += 1
        self._last = u
        return u

    def _events(self, t: float, measurement: Measurement, o, status: int) -> None:
        """The period's events as :class:`LinearMpc` and :class:`BacklashKalman` word them."""
        stamp = f"t = {t:.3f} s"
        if status & 1024 and len(self.sensor_rows) > 1:
            self._estimator_events.append(f"{stamp}: estimator restarted (non-finite state)")
        wheels = (int(o.wheel_fault[0]), int(o.wheel_fault[1]))
        out, (last_out, last_wheels) = int(o.channels_out), self._flags
        for side, now, was in zip(("left", "right"), wheels, last_wheels, strict=True):
            if now and now != was:
                self._estimator_events.append(f"{stamp}: {side} wheel speed "
                                              f"{_WHEEL_FAULTS[now]}")
        st = self.estimator_settings
        for i, name in enumerate(CHANNELS):
            if out >> i & 1 and not last_out >> i & 1:
                periods = st.fault_periods if i < 4 else 1
                self._estimator_events.append(
                    f"{stamp}: {name} left out (innovation over {st.fault_gate:g} σ for "
                    f"{periods} periods)")
        self._flags = (out, wheels)
        if status & 64 and not self._slip.active:
            slip = measurement.engine_speed - measurement.transmission_input_speed
            self._slip.events.append(f"{stamp}: lock-up clutch slipping ({slip:.1f} rad/s): "
                                     "request passed through")
        self._slip.active = bool(status & 64)
        if status & 128 and not self._faults.active:
            why = self._estimator_events[-1] if self._estimator_events else "unknown"
            self._faults.events.append(f"{stamp}: sensor fault ({why}): safe shaping")
        if not status & 64:
            self._faults.active = bool(status & 128)
        if status & 2048:  # a stall declared: resolved by the estimator, or held
            self._stall.events.append(
                f"{stamp}: tip-in stalled in the gap: " + ("the flank ahead taken as closed"
                                                           if status & 256 else "safe shaping"))
        reasons = [STATUS_BITS[bit] for bit in (1, 2, 4, 16, 32) if status & bit]
        if reasons:
            self._c_events.append(f"{stamp}: C step: {', '.join(reasons)}")
