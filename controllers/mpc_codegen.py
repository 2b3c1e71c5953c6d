"""C code for one MPC step of one gear: the model, the condensing and the QP solver, generated
by CasADi from the same symbolic Function the Python controller evaluates.

The generated function ``torqueshape_mpc_step(z0, plan, request, last) → (commands, modes)``
has the gear's matrices and the settings baked in as constants:

- ``z0`` (nz): ω_engine [rad/s], ω_wheel·i [rad/s], lash angle [rad], delivered torque [N·m],
  then the commands still in the engine delay, newest first [N·m];
- ``plan`` (N): the previous ``commands`` shifted by one (last repeated) [N·m];
- ``request`` (N): the driver's request over the horizon [N·m]; ``last``: the previous command;
- ``commands`` (N): the plan, apply ``commands[0]``; ``modes`` (N+1): +1/0/−1 per stage.

QP solver: ``qrqp``, whose generated C is self-contained (no library to link). On the seed
tip-in's recorded states it agrees with the Python step (DAQP) to ~1e-15 where it converges, and
reports failure ("failed to calculate search direction") on a few near-degenerate states
(tests/test_mpc_codegen.py); the C function then returns non-zero and the caller must fall back,
as the Python harness does. DAQP's generated C compiles against the header and static library in
the CasADi wheel but reported failure on every call here, so it is not offered.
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

from controllers.mpc import MpcProblem, MpcSettings, build_problem, step_function
from plant.errors import ParameterError
from plant.parameters import DrivelineParams, validate_gear

CODEGEN_SOLVERS = ("qrqp",)
FUNCTION_NAME = "torqueshape_mpc_step"


def step_for_gear(settings: MpcSettings, params: DrivelineParams, gear,
                  sample_time: float = 0.01) -> tuple[ca.Function, MpcProblem]:
    """The step with the gear's model and the settings as constants (inputs: the state only)."""
    problem = build_problem(settings, params, gear, sample_time)
    generic = step_function(problem.shape, settings.solver, jit=False)
    N, nz = problem.shape.horizon, problem.shape.n_state
    z0, plan = ca.MX.sym("z0", nz), ca.MX.sym("plan", N)
    request, last = ca.MX.sym("request", N), ca.MX.sym("last")
    consts = [ca.DM(m) for m in problem.model] + [ca.DM(problem.p)]
    commands, modes = generic(z0, plan, request, last, *consts)
    fn = ca.Function(FUNCTION_NAME, [z0, plan, request, last], [commands, modes],
                     ["z0", "plan", "request", "last"], ["commands", "modes"])
    return fn, problem


def generate(out: Path, gear, *, solver: str = "qrqp", settings: MpcSettings | None = None,
             params: DrivelineParams | None = None, sample_time: float = 0.01) -> list[Path]:
    """Write ``torqueshape_mpc_step.c``/``.h`` and ``torqueshape_mpc_step.json`` into ``out``.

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
                       "request": problem.shape.horizon, "last": 1},
            "outputs": {"commands": problem.shape.horizon, "modes": problem.shape.horizon + 1},
            "units": "SI: rad/s, rad, N·m (engine-side frame)",
            "build": ["gcc", "-O2", "-fPIC", "-shared", f"{FUNCTION_NAME}.c",
                      "-o", f"lib{FUNCTION_NAME}.so", "-lm"],
        }
        Path(tmp, f"{FUNCTION_NAME}.json").write_text(json.dumps(meta, indent=2) + "\n")
        written = []
        for name in (f"{FUNCTION_NAME}.c", f"{FUNCTION_NAME}.h", f"{FUNCTION_NAME}.json"):
            target = out / name
            os.replace(Path(tmp, name), target)
            written.append(target)
    return written


def compile_shared(c_file: Path, library: Path) -> Path:
    """gcc the generated file into a shared library (the test's and the user's build)."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        raise RuntimeError("no C compiler (gcc or cc) on PATH")
    cmd = [gcc, "-O2", "-fPIC", "-shared", str(c_file), "-o", str(library), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return library
