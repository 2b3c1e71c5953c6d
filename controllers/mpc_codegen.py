"""C code for one MPC step of one gear: the model, the condensing and the QP solver, generated
by CasADi from the same symbolic Function the Python controller evaluates.

The generated function ``torqueshape_mpc_step(z0, plan, request, last) → (commands, modes,
solves)`` has the gear's matrices and the settings baked in as constants:

- ``z0`` (nz): ω_engine [rad/s], ω_wheel·i [rad/s], lash angle [rad], delivered torque [N·m],
  then the commands still in the engine delay, newest first [N·m];
- ``plan`` (N): the previous ``commands`` shifted by one (last repeated) [N·m];
- ``request`` (N): the tracked request over the horizon [N·m] — the driver's, extrapolated and
  rise-shaped after a closure (``torqueshape.controllers.mpc.LinearMpc.tracked_request``, a few
  lines the
  ECU wrapper carries); ``last``: the previous command;
- ``commands`` (N): the plan, apply ``commands[0]``; ``modes`` (N+1): the mode schedule
  (+2 positive contact, +1 final drive's sub-gap, −1 transmission's, −2 negative contact);
  ``solves``: QPs solved.

QP solver: ``daqp``, the Python controller's own: the generated C includes ``<daqp/api.h>`` and
links DAQP's static library, both copied from the CasADi wheel into the output folder (DAQP is
MIT-licensed), so the folder builds on its own with the gcc line in the JSON. It returns the
Python step's command exactly on the seed tip-in's recorded states (tests/test_mpc_codegen.py).
A failed solve makes the C function return non-zero: the caller falls back, as the harness does.
(CasADi's self-contained ``qrqp`` is not offered: on the same 200 states it reported failure on
14 and returned a command 3.6% off on one more.)
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import asdict, replace
from pathlib import Path

import casadi as ca

from torqueshape.controllers.mpc import (
    MpcProblem,
    MpcSettings,
    build_problem,
    daqp_files,
    step_function,
)
from torqueshape.controllers.mpc_qp import MODE_ORDER
from torqueshape.core.errors import ParameterError
from torqueshape.core.jit import c_compiler
from torqueshape.plant.parameters import DrivelineParams, validate_gear

__all__ = [
    "CODEGEN_SOLVERS",
    "FUNCTION_NAME",
    "build_command",
    "compile_shared",
    "generate",
    "step_for_gear",
]

CODEGEN_SOLVERS = ("daqp",)
FUNCTION_NAME = "torqueshape_mpc_step"


def step_for_gear(settings: MpcSettings, params: DrivelineParams, gear,
                  sample_time: float = 0.01) -> tuple[ca.Function, MpcProblem]:
    """The step with the gear's model and the settings as constants. Inputs: the state, the
    plan, the tracked request, the last command, and the offsets added to the positive and
    negative contact modes' affine terms (the disturbance estimate the caller applies, zero
    for the nominal model: ``LinearMpc.model_with_disturbance``, ``recorded_offsets``)."""
    problem = build_problem(settings, params, gear, sample_time)
    generic = step_function(problem.shape, settings.solver, False, settings.max_solves,
                            settings.seed_departure)
    N, nz = problem.shape.horizon, problem.shape.n_state
    z0, plan = ca.MX.sym("z0", nz), ca.MX.sym("plan", N)
    request, last = ca.MX.sym("request", N), ca.MX.sym("last")
    offsets = {side: ca.MX.sym(f"offset_{side}", nz) for side in ("positive", "negative")}
    consts = [ca.DM(m) for m in problem.model]
    k = 2 * len(MODE_ORDER)
    for side, off in offsets.items():
        consts[k + MODE_ORDER.index(side)] = consts[k + MODE_ORDER.index(side)] + off
    commands, modes, solves = generic(z0, plan, request, last, *consts, ca.DM(problem.p))
    names = ["z0", "plan", "request", "last", "offset_positive", "offset_negative"]
    fn = ca.Function(FUNCTION_NAME, [z0, plan, request, last, *offsets.values()],
                     [commands, modes, solves], names, ["commands", "modes", "solves"])
    return fn, problem


def _daqp_files() -> tuple[Path, Path]:
    files = daqp_files()
    if files is None:
        raise RuntimeError(f"DAQP's headers or static library are missing from "
                           f"{Path(ca.__file__).parent}")
    return files


def build_command(solver: str, c_name: str, library: str) -> list[str]:
    """The gcc line that builds the generated folder into a shared library (run inside it)."""
    extra = ["-I.", "libdaqpstat.a"] if solver == "daqp" else []
    return ["gcc", "-O2", "-fPIC", "-shared", c_name, *extra, "-o", library, "-lm"]


def generate(out: Path, gear, *, solver: str = "daqp", settings: MpcSettings | None = None,
             params: DrivelineParams | None = None, sample_time: float = 0.01) -> list[Path]:
    """Write ``torqueshape_mpc_step.c``/``.h`` and ``torqueshape_mpc_step.json`` into ``out``
    (with DAQP: also ``daqp/*.h`` and ``libdaqpstat.a``).

    Written to a temporary folder first and moved in file by file, so a failure leaves no
    half-written output."""
    if solver not in CODEGEN_SOLVERS:
        raise ParameterError("solver", solver, f"one of {', '.join(CODEGEN_SOLVERS)} "
                             "(code generation)")
    params = params or DrivelineParams()
    gear = validate_gear(gear)
    settings = replace(settings or MpcSettings(), solver=solver)
    fn, problem = step_for_gear(settings, params, gear, sample_time)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        cg = ca.CodeGenerator(f"{FUNCTION_NAME}.c", {"with_header": True})
        cg.add(fn)
        cg.generate(tmp + os.sep)
        meta = {
            "function": FUNCTION_NAME,
            "gear": gear,
            "sample_time_s": sample_time,
            "solver": solver,
            "settings": asdict(settings),
            "inputs": {"z0": list(problem.pwa.state_names), "plan": problem.shape.horizon,
                       "request": problem.shape.horizon, "last": 1,
                       "offset_positive": len(problem.pwa.state_names),
                       "offset_negative": len(problem.pwa.state_names)},
            "outputs": {"commands": problem.shape.horizon, "modes": problem.shape.horizon + 1,
                        "solves": 1},
            "mode_codes": {"positive": 2, "gap_final_drive": 1, "gap_transmission": -1,
                           "negative": -2},
            "units": "SI: rad/s, rad, N·m (engine-side frame)",
            "offsets": ("added to the positive / negative contact modes' affine terms: the "
                        "disturbance estimate while the pedal is held at rest on that flank, "
                        "else zero (torqueshape.controllers.mpc.LinearMpc.model_with_disturbance)"),
            "request": ("the tracked request: the driver's, extrapolated at its rate over the "
                        "horizon and clipped to the engine's range; from a closure on its side "
                        "a ramp from zero at settings.rise_per_request_rate x the fastest "
                        "request rate of the last second, at most settings.rise_rate [N·m/s] "
                        "(torqueshape.controllers.mpc.LinearMpc.tracked_request, rise_shaped)"),
            "build": build_command(solver, f"{FUNCTION_NAME}.c", f"lib{FUNCTION_NAME}.so"),
        }
        names = [f"{FUNCTION_NAME}.c", f"{FUNCTION_NAME}.h", f"{FUNCTION_NAME}.json"]
        if solver == "daqp":
            include, lib = _daqp_files()
            Path(tmp, "daqp").mkdir()
            for h in sorted(include.glob("*.h")):
                shutil.copyfile(h, Path(tmp, "daqp", h.name))
                names.append(f"daqp/{h.name}")
            shutil.copyfile(lib, Path(tmp, lib.name))
            names.append(lib.name)
            meta["third_party"] = "DAQP (MIT licence): daqp/*.h and libdaqpstat.a, from CasADi"
        Path(tmp, f"{FUNCTION_NAME}.json").write_text(json.dumps(meta, indent=2) + "\n")
        written = []
        if solver == "daqp":
            (out / "daqp").mkdir(exist_ok=True)
        for name in names:
            target = out / name
            os.replace(Path(tmp, name), target)
            written.append(target)
    return written


def compile_shared(c_file: Path, library: Path, solver: str = "daqp") -> Path:
    """gcc the generated folder into a shared library (the test's and the user's build)."""
    gcc = c_compiler()
    if gcc is None:
        raise RuntimeError("no C compiler (gcc or cc) on PATH")
    cmd = build_command(solver, c_file.name, str(Path(library).resolve()))
    subprocess.run([gcc, *cmd[1:]], check=True, capture_output=True, text=True,
                   cwd=c_file.parent)
    return library
