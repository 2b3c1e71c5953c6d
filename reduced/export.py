"""Export of the reduced model to other tools.

- ``reduced.npz`` / ``reduced.json``: every mode's continuous (A, B, f) and discrete
  (A_d, B_d, f_d) matrices, sample time, state/input/output names and units, the operating
  point, the lumped parameters and the mode equations with their switching surfaces.
- ``reduced.mat``: MATLAB, ``load reduced.mat; sys = ss(A, B, C, D, Ts)`` gives the discrete
  positive-contact model (C picks engine speed, reflected wheel speed, lash angle); every mode
  is there too as ``A_<mode>``, ``B_<mode>``, ``f_<mode>``.
- ``reduced_f.casadi`` / ``reduced_h.casadi`` / ``reduced_step.casadi``: serialized
  ``casadi.Function`` s (continuous ODE, outputs, one discrete PWA step).
- ``reduced_c/``: C source of the same three functions (CasADi code generation) with a header.
- ``reduced.fmu``: an FMI 3.0 co-simulation FMU stepping the discrete PWA model, engine delay
  included (:mod:`torqueshape.reduced.fmu`): at the sample instants it is ``reduced_step``.

Everything is built in a temporary folder and each file is moved into place atomically.
"""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.io

from torqueshape.core.atomic import atomic_write_bytes
from torqueshape.core.provenance import code_version
from torqueshape.reduced.discretize import DiscretePWA
from torqueshape.reduced.fmu import build_cosim_fmu
from torqueshape.reduced.two_inertia import TwoInertiaModel

__all__ = [
    "MODE_EQUATIONS",
    "discrete_step_function",
    "export_all",
    "fmu_start",
    "model_dict",
]

MODE_EQUATIONS = {
    "positive": "T_s = k*(lash_angle - alpha) + c*(w1 - w2)",
    "gap": "T_s = 0",
    "negative": "T_s = k*(lash_angle + alpha) + c*(w1 - w2)",
    "common": ("J1*dw1/dt = T - T_s - c1*w1; J2*dw2/dt = T_s - T_road(w2); "
               "dlash_angle/dt = w1 - w2; dT/dt = (T_dem - T)/tau"),
}


def discrete_step_function(dpwa: DiscretePWA) -> ca.Function:
    """z⁺ = A_m z + B_m u + f_m with m chosen by the lash angle (if_else on the surfaces)."""
    nz = len(dpwa.state_names)
    z = ca.SX.sym("z", nz)
    u = ca.SX.sym("u")
    nxt = {m: ca.DM(d.A) @ z + ca.DM(d.B) @ u + ca.DM(d.f) for m, d in dpwa.modes.items()}
    phi = z[dpwa.lash_index]
    a = dpwa.half_gap
    out = ca.if_else(phi > a, nxt["positive"], ca.if_else(phi < -a, nxt["negative"], nxt["gap"]))
    return ca.Function("reduced_step", [z, u], [out], ["z", "u"], ["z_next"])


def model_dict(model: TwoInertiaModel, dpwa: DiscretePWA, operating_point: dict) -> dict:
    modes = {}
    for name, m in model.modes.items():
        d = dpwa.modes[name]
        modes[name] = {"A": m.A.tolist(), "B": m.B.tolist(), "f": m.f.tolist(),
                       "A_d": d.A.tolist(), "B_d": d.B.tolist(), "f_d": d.f.tolist(),
                       "equation": MODE_EQUATIONS[name],
                       "region": model.switching_surfaces()[name]}
    return {
        "format": "torqueshape.reduced/1",
        "sample_time_s": dpwa.sample_time,
        "delay_steps": dpwa.delay_steps,
        "state_names": list(model.state_names),
        "discrete_state_names": list(dpwa.state_names),
        "input_names": list(model.input_names),
        "output_names": list(model.output_names),
        "units": dict(model.units) | {n: "N·m" for n in dpwa.state_names[4:]},
        "operating_point": operating_point,
        "lumped_parameters": model.lumped.as_dict(),
        "equations": MODE_EQUATIONS["common"],
        "modes": modes,
    }


def _mat_bytes(model: TwoInertiaModel, dpwa: DiscretePWA) -> bytes:
    nz = len(dpwa.state_names)
    C = np.zeros((3, nz))
    for i, n in enumerate(("engine_speed", "wheel_speed_reflected", "lash_angle")):
        C[i, dpwa.state_names.index(n)] = 1.0
    pos = dpwa.modes["positive"]
    data = {"A": pos.A, "B": pos.B, "C": C, "D": np.zeros((3, 1)), "Ts": dpwa.sample_time,
            "f": pos.f[:, None], "half_gap": dpwa.half_gap}
    for name, d in dpwa.modes.items():
        data[f"A_{name}"], data[f"B_{name}"], data[f"f_{name}"] = d.A, d.B, d.f[:, None]
        c = model.modes[name]
        data[f"Ac_{name}"], data[f"Bc_{name}"], data[f"fc_{name}"] = c.A, c.B, c.f[:, None]
    data["state_names"] = np.array(dpwa.state_names, dtype=object)
    buf = io.BytesIO()
    scipy.io.savemat(buf, data)
    return buf.getvalue()


def _npz_bytes(model: TwoInertiaModel, dpwa: DiscretePWA) -> bytes:
    arrays = {"sample_time": np.array(dpwa.sample_time), "half_gap": np.array(dpwa.half_gap),
              "state_names": np.array(model.state_names),
              "discrete_state_names": np.array(dpwa.state_names)}
    for name, m in model.modes.items():
        d = dpwa.modes[name]
        arrays |= {f"{name}_A": m.A, f"{name}_B": m.B, f"{name}_f": m.f,
                   f"{name}_A_d": d.A, f"{name}_B_d": d.B, f"{name}_f_d": d.f}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def fmu_start(model: TwoInertiaModel, dpwa: DiscretePWA) -> tuple[np.ndarray, float]:
    """The FMU's default start: cruise at the reference wheel speed in positive contact, the
    delay line holding the cruise torque (z₀ [SI], u₀ [N·m]); settable in the FMU."""
    L = model.lumped
    w_ref = model.wheel_speed_ref
    cruise = float(L.road_torque(w_ref)) + L.engine_damping * w_ref
    x0 = np.asarray(model.steady_state(w_ref, cruise, "positive"), dtype=float).ravel()
    return np.concatenate([x0, np.full(len(dpwa.state_names) - len(x0), cruise)]), cruise


def export_all(model: TwoInertiaModel, dpwa: DiscretePWA, out: Path, operating_point: dict,
               fmu: bool = True) -> list[Path]:
    """Write every export format into ``out``; returns the paths written."""
    out = Path(out)
    step = discrete_step_function(dpwa)
    with tempfile.TemporaryDirectory(prefix="torqueshape_export_") as tmp:
        tmpd = Path(tmp)
        blobs: dict[str, bytes] = {
            "reduced.json": json.dumps(model_dict(model, dpwa, operating_point), indent=2,
                                       default=_jsonable).encode(),
            "reduced.npz": _npz_bytes(model, dpwa),
            "reduced.mat": _mat_bytes(model, dpwa),
        }
        for fn in (model.f, model.h, step):
            path = tmpd / f"{fn.name()}.casadi"
            fn.save(str(path))
            blobs[path.name] = path.read_bytes()
        cdir = tmpd / "c"
        cdir.mkdir()
        gen = ca.CodeGenerator("torqueshape_reduced.c", {"with_header": True})
        for fn in (model.f, model.h, step):
            gen.add(fn)
        gen.generate(str(cdir) + os.sep)
        for p in cdir.iterdir():
            blobs[f"reduced_c/{p.name}"] = p.read_bytes()
        if fmu:
            fdir = tmpd / "fmu"
            fdir.mkdir()
            z0, u0 = fmu_start(model, dpwa)
            blobs["reduced.fmu"] = build_cosim_fmu(step, dpwa, z0, u0, fdir,
                                                   generator=f"torqueshape {code_version()}")
        written = []
        for rel, data in blobs.items():
            atomic_write_bytes(out / rel, data)
            written.append(out / rel)
    return written


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return str(v)
