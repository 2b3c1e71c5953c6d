"""Generated C for one MPC step: compiled with gcc, it returns the Python step's command."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from torqueshape.controllers.mpc import OracleMpc
from torqueshape.controllers.mpc_codegen import FUNCTION_NAME, compile_shared, generate
from torqueshape.experiments.cli import main
from torqueshape.experiments.closed_loop import run_closed_loop
from torqueshape.experiments.scenario import scenario_by_name

from conftest import requires_c_compiler

pytestmark = requires_c_compiler


@pytest.fixture(scope="module")
def recorded():
    ctrl = OracleMpc(record=True)
    run_closed_loop(scenario_by_name("tip-in-traversal-500"), ctrl)
    # 200 periods from just before the tip-in through both closures and the settling, with
    # the contact offsets the step's model carried (the disturbance estimate, once settled)
    return list(zip(ctrl.recorded[90:290], ctrl.recorded_offsets[90:290], strict=True))


def _build(tmp_path_factory, solver: str):
    out = tmp_path_factory.mktemp(f"codegen_{solver}")
    assert main(["mpc-codegen", "--gear", "5", "--out", str(out), "--solver", solver]) == 0
    meta = json.loads((out / f"{FUNCTION_NAME}.json").read_text())
    lib = compile_shared(out / f"{FUNCTION_NAME}.c", out / "libstep.so", solver)
    return ca.external(FUNCTION_NAME, str(lib)), meta


def _compare(fn, recorded, lo=-10.0, hi=473.6):
    """Relative command errors where the compiled solver reports success and stays within the
    torque bounds (what an ECU wrapper must check before applying it), and the other count."""
    errors, rejected = [], 0
    for ((z0, plan, ref, last), u), (pos, neg) in recorded:
        try:
            commands, _, _ = fn(z0, plan, ref, last, pos, neg)
        except RuntimeError:  # the C solver reported failure: the caller falls back
            rejected += 1
            continue
        c = float(commands[0])
        if not lo - 1e-9 <= c <= hi + 1e-9:
            rejected += 1
            continue
        errors.append(abs(c - u) / max(1.0, abs(u)))
    return np.array(errors), rejected


@pytest.mark.slow
def test_compiled_daqp_step_returns_the_python_command_on_every_recorded_state(
        tmp_path_factory, recorded):
    fn, meta = _build(tmp_path_factory, "daqp")
    assert len(recorded) == 200 and meta["inputs"]["plan"] == 30
    assert any(np.any(pos) for _, (pos, _) in recorded)  # the offsets are exercised
    assert meta["solver"] == "daqp" and "libdaqpstat.a" in meta["build"]
    errors, rejected = _compare(fn, recorded)
    assert rejected == 0
    assert errors.max() <= 1e-6


def test_codegen_rejects_a_bad_solver_and_writes_nothing(tmp_path):
    from torqueshape.core.errors import ParameterError

    with pytest.raises(ParameterError, match="solver"):
        generate(tmp_path / "x", 5, solver="qrqp")
    assert not (tmp_path / "x").exists()
    assert main(["mpc-codegen", "--gear", "11", "--out", str(tmp_path / "y")]) == 2
    assert not (tmp_path / "y").exists()
