"""The reduced model as an FMI 3.0 co-simulation FMU that steps its discrete PWA model.

Each internal step of T seconds is z⁺ = A_m z + B_m u + f_m, the mode m set by the lash angle
(the export's ``reduced_step`` Function, generated to C by CasADi), with the input held over
the step (zero-order hold). z carries the engine delay (``demand_delayed_1 … d``), so at the
sample instants the FMU's outputs are the other exports' discrete states: the same
input–output behaviour, delay included. ``fmi3DoStep`` takes any whole number of sample times.

The FMU holds ``modelDescription.xml``, the shared library for this platform, built with the
system C compiler, and its C sources with ``buildDescription.xml``, so another platform can
build it. The C sources are ``fmu_cosim.c`` (the FMI functions, beside this module), the
generated step, a header of the model's constants (exact hexadecimal floats) and the FMI 3
headers from FMPy. The instantiation token is a hash of the model's constants, and the zip
entries carry a fixed date: the same model gives the same FMU bytes.
"""

from __future__ import annotations

import hashlib
import io
import shutil
import subprocess
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import casadi as ca
import numpy as np

from torqueshape.core.jit import c_compiler
from torqueshape.reduced.discretize import DiscretePWA

__all__ = ["STATE_UNITS", "build_cosim_fmu"]

_TEMPLATE = Path(__file__).with_name("fmu_cosim.c")
_HEADERS = ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)

#: the unit of each discrete state, by name
STATE_UNITS = {"engine_speed": "rad/s", "wheel_speed_reflected": "rad/s", "lash_angle": "rad",
               "delivered_torque": "N.m"}
_UNITS = {"rad/s": '<BaseUnit s="-1" rad="1"/>', "rad": '<BaseUnit rad="1"/>',
          "N.m": '<BaseUnit kg="1" m="2" s="-2"/>', "s": '<BaseUnit s="1"/>'}


def _unit(name: str) -> str:
    return "N.m" if name.startswith("demand_delayed_") else STATE_UNITS[name]


def _model_header(step: ca.Function, dpwa: DiscretePWA, start_state: np.ndarray,
                  start_input: float) -> str:
    values = ", ".join(float(v).hex() for v in start_state)
    return (f"#define TS_NZ {len(dpwa.state_names)}\n"
            f"#define TS_SZ_ARG {max(step.sz_arg(), 2)}\n"
            f"#define TS_SZ_RES {max(step.sz_res(), 1)}\n"
            f"#define TS_SZ_IW {max(step.sz_iw(), 1)}\n"
            f"#define TS_SZ_W {max(step.sz_w(), 1)}\n"
            f"#define TS_SAMPLE_TIME {float(dpwa.sample_time).hex()}\n"
            f"#define TS_START_INPUT {float(start_input).hex()}\n"
            f"static const double ts_start_state[TS_NZ] = {{{values}}};\n")


def _token(header: str, step_c: str) -> str:
    h = hashlib.sha256((header + step_c).encode()).hexdigest()
    return f"{{{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}}}"


def _model_description(name: str, dpwa: DiscretePWA, start_state, start_input: float,
                       token: str, generator: str) -> str:
    """modelDescription.xml: value reference 0 time, 1 the input, 2 … the states (outputs
    with exact start values, settable before initialization ends)."""
    inp = dpwa.input_names[0] if dpwa.input_names else "engine_torque_demand"
    rows = [('    <Float64 name="time" valueReference="0" causality="independent" '
             'variability="continuous" unit="s"/>'),
            (f'    <Float64 name={quoteattr(inp)} valueReference="1" causality="input" '
             f'variability="continuous" start="{float(start_input)!r}" unit="N.m" '
             'description="engine torque demand, held over each sample time"/>')]
    for i, (n, v) in enumerate(zip(dpwa.state_names, start_state, strict=True)):
        rows.append(f'    <Float64 name={quoteattr(n)} valueReference="{i + 2}" '
                    f'causality="output" variability="discrete" initial="exact" '
                    f'start="{float(v)!r}" unit="{_unit(n)}"/>')
    outputs = "\n".join(f'    <Output valueReference="{i + 2}"/>'
                        for i in range(len(dpwa.state_names)))
    units = "\n".join(f'    <Unit name="{u}">{b}</Unit>' for u, b in _UNITS.items())
    T = float(dpwa.sample_time)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName={quoteattr(name)}
  instantiationToken="{token}" generationTool={quoteattr(generator)}
  description="the reduced driveline's discrete PWA model, engine delay included"
  variableNamingConvention="flat">
  <CoSimulation modelIdentifier={quoteattr(name)} fixedInternalStepSize="{T!r}"
    canHandleVariableCommunicationStepSize="true" canGetAndSetFMUState="false"
    canSerializeFMUState="false" providesDirectionalDerivatives="false"
    providesAdjointDerivatives="false" hasEventMode="false"/>
  <UnitDefinitions>
{units}
  </UnitDefinitions>
  <DefaultExperiment startTime="0.0" stepSize="{T!r}"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
{outputs}
  </ModelStructure>
</fmiModelDescription>
"""


_BUILD_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiBuildDescription fmiVersion="3.0">
  <BuildConfiguration modelIdentifier={name}>
    <SourceFileSet language="C99">
      <SourceFile name="fmu_cosim.c"/>
    </SourceFileSet>
  </BuildConfiguration>
</fmiBuildDescription>
"""


def _sources(step: ca.Function, dpwa: DiscretePWA, start_state, start_input: float,
             src: Path) -> str:
    """Write the C sources into ``src``; returns the instantiation token."""
    import fmpy  # the FMI 3 headers ship with FMPy

    gen = ca.CodeGenerator("reduced_step.c", {"with_header": False})
    gen.add(step)
    gen.generate(str(src) + "/")
    header = _model_header(step, dpwa, start_state, start_input)
    token = _token(header, (src / "reduced_step.c").read_text())
    (src / "torqueshape_model.h").write_text(f'#define TS_TOKEN "{token}"\n{header}')
    shutil.copy(_TEMPLATE, src / "fmu_cosim.c")
    for h in _HEADERS:
        shutil.copy(Path(fmpy.__file__).parent / "c-code" / h, src / h)
    return token


def build_cosim_fmu(step: ca.Function, dpwa: DiscretePWA, start_state: np.ndarray,
                    start_input: float, workdir: Path, name: str = "torqueshape_reduced",
                    generator: str = "torqueshape") -> bytes:
    """The zipped FMU of ``step`` (:func:`~torqueshape.reduced.export.discrete_step_function`
    of ``dpwa``) starting at ``start_state`` under ``start_input`` [N·m]. Raises RuntimeError
    without a C compiler or when the build fails."""
    import fmpy

    cc = c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler (gcc or cc on PATH): the FMU's library cannot be built")
    src, lib = Path(workdir) / "sources", Path(workdir) / "binaries" / fmpy.platform_tuple
    src.mkdir(parents=True)
    lib.mkdir(parents=True)
    start_state = np.asarray(start_state, dtype=float).ravel()
    token = _sources(step, dpwa, start_state, start_input, src)
    (src / "buildDescription.xml").write_text(_BUILD_DESCRIPTION.format(name=quoteattr(name)))
    so = lib / f"{name}{fmpy.sharedLibraryExtension}"
    proc = subprocess.run([cc, "-std=c99", "-O2", "-shared", "-fPIC", "-fvisibility=hidden",
                           "-I", str(src), str(src / "fmu_cosim.c"), "-lm", "-o", str(so)],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"the FMU's library did not build: {proc.stderr.strip()[:2000]}")
    files = {"modelDescription.xml": _model_description(name, dpwa, start_state, start_input,
                                                        token, generator).encode()}
    for p in sorted(src.iterdir()):
        files[f"sources/{p.name}"] = p.read_bytes()
    files[f"binaries/{fmpy.platform_tuple}/{so.name}"] = so.read_bytes()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for arc, data in files.items():
            z.writestr(zipfile.ZipInfo(arc, date_time=_ZIP_DATE), data,
                       compress_type=zipfile.ZIP_DEFLATED)
    return buf.getvalue()
