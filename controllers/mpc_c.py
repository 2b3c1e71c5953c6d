"""The generated C module (:mod:`torqueshape.controllers.mpc_codegen`) from Python, and
``mpc-c``: the MPC whose step from the estimate on is that C.

:class:`CModule` loads a built ``libts_mpc.so`` with ctypes and mirrors ``ts_mpc.h``'s
structs from the layout JSON beside it. :class:`CMpc` is :class:`LinearMpc` with its QP step,
shaping and monitor in C: the estimator, the slip, fault and stall guards stay in Python (as
they would run before the module in an ECU task), and the C module's state is the source of
truth for the command, its delay line and plan.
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
from torqueshape.estimation.base import Estimate
from torqueshape.plant.parameters import DrivelineParams

__all__ = ["RECORD_COLUMNS", "STATUS_BITS", "CModule", "CMpc", "CStep", "built_module"]

#: ``main.c``'s input columns
RECORD_COLUMNS = ("t", "gear", "driver_request", "w_engine", "w_wheel", "lash_angle",
                  "delivered_torque", "signal_offset", "hold_rate")

STATUS_BITS = {1: "solver failed", 2: "iteration cap", 4: "monitor clamp", 8: "gear changed",
               16: "bad input", 32: "bad gear"}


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
                        ("iterations", ctypes.c_int), ("modes", real * (N + 1))]

        self.Input, self.Output = Input, Output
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

    def pass_through(self, driver_request: float, rate: float) -> float:
        return float(self.module.lib.ts_mpc_pass_through(self.buffer, driver_request, rate))

    def applied(self, command: float, own: bool) -> None:
        self.module.lib.ts_mpc_applied(self.buffer, command, int(own))


@functools.cache
def built_module(settings: MpcSettings, params: DrivelineParams, monitor: MonitorSettings,
                 sample_time: float, double: bool = True) -> CModule:
    """The module for these settings, truck and monitor, generated and built once per
    machine: generated into a staging folder in the compile cache, which becomes the cached
    folder (named by the hash of its sources) once built, or is dropped when that exists."""
    cc = c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler (cc or gcc) on PATH")
    cache_dir().mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".ts_mpc_", dir=cache_dir()))
    try:
        generate(staging, settings=settings, params=params, monitor=monitor,
                 sample_time=sample_time)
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
    """``mpc-c``: :class:`LinearMpc` with the step from the estimate on in the generated C
    (module docstring); ``monitor``: the envelope compiled into the module."""

    name = "mpc-c"

    def __init__(self, settings: MpcSettings | None = None,
                 monitor: MonitorSettings | None = None, double: bool = True) -> None:
        super().__init__(settings)
        self.monitor_settings = monitor or MonitorSettings()
        self.double = double
        #: per period, the C call's inputs as ``main.c`` reads them (:data:`RECORD_COLUMNS`)
        #: and its (command, QP command)
        self.rows: list[tuple] = []
        self.outputs: list[tuple[float, float]] = []

    def describe(self) -> str:
        m = self.monitor_settings
        return (f"{super().describe()}, generated C, torque monitor +{m.overdelivery_nm:g}/"
                f"−{m.withhold_margin_nm:g} N·m over {m.max_withhold_s:g} s")

    def _bind_step(self, context: ControllerContext) -> None:
        """The C module's state instead of the Python QP step (never built here)."""
        module = built_module(self.settings, context.params, self.monitor_settings,
                              context.sample_time, self.double)
        self.c = module.new(context.gear, context.initial_request,
                            context.sensors.kind != "ideal")

    def reset(self, context: ControllerContext) -> None:
        super().reset(context)
        self.iterations: list[int] = []
        self.statuses: list[int] = []
        self._c_events: list[str] = []
        self.rows, self.outputs = [], []
        self._t = 0.0

    def recorded_csv(self) -> str:
        """The run's C inputs in ``main.c``'s format (header and one row per period)."""
        lines = [",".join(RECORD_COLUMNS)]
        lines += [",".join(repr(float(v)) for v in row) for row in self.rows]
        return "\n".join(lines) + "\n"

    def own_fallbacks(self) -> list[str]:
        return [*super().own_fallbacks(), *self._c_events]

    def _pass_through(self, driver_request: float, rate: float | None = None) -> float:
        rate = rate or self.settings.torque_rate_limit
        e = self.estimate
        self.rows.append((self._t, self.c.gear, driver_request, *e.x[:4], e.signal_offset, rate))
        u = self.c.pass_through(driver_request, rate)
        self.outputs.append((u, u))
        self._past.append(u)
        self._issued += 1
        self._last = u
        return u

    def applied(self, command: float, own: bool) -> None:
        self.c.applied(command, own)
        self._hold_applied(self._past, command, own)

    def step(self, t: float, measurement: Measurement, driver_request: float) -> float:
        self._t = t
        return super().step(t, measurement, driver_request)

    def _planned(self, estimate: Estimate, driver_request: float) -> float:
        """The period's QP step in C, on ``self.estimate`` and ``estimate``'s signal offset
        (:meth:`LinearMpc._planned`'s inputs); the C state keeps its own plan and delay line,
        the Python mirror of them (``_past``, ``_last``) follows for the guards."""
        x, offset = self.estimate.x, estimate.signal_offset
        self.rows.append((self._t, self.c.gear, driver_request, *x[:4], offset, 0.0))
        start = time.perf_counter()
        u, qp, status, iterations, modes = self.c.step(driver_request, x, offset)
        self._times.append(1e3 * (time.perf_counter() - start))
        self.outputs.append((u, qp))
        self.iterations.append(iterations)
        self.statuses.append(status)
        reasons = [why for bit, why in STATUS_BITS.items() if status & bit and bit != 8]
        if reasons:
            self._c_events.append(f"t = {self._t:.3f} s: C step: {', '.join(reasons)}")
        self._past.append(u)
        self._issued += 1
        self._last = u
        self._set_modes(modes)
        return u
