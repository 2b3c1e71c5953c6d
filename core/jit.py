"""Compiled CasADi Functions: JIT to C with a VM fallback, and NumPy-bound buffers.

Shared by the plant simulator and the controllers, which evaluate one symbolic Function many
times: compiling it once with ``-O3`` is worth seconds; the buffer interface removes the per-call
conversion that would otherwise dominate a sub-millisecond call.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import os
import shutil
import subprocess
import tempfile
import uuid
import warnings

import casadi as ca
import numpy as np

__all__ = [
    "Buffered",
    "c_compiler",
    "compile_external",
    "compile_function",
]

# Generated C goes to the temp folder (never the user's working folder), with a unique suffix.
_JIT_OPTS = {
    "cse": True,  # shared subexpressions (unrolled RK4 sub-steps: ~11% fewer operations)
    "jit": True,
    "compiler": "shell",
    "jit_name": "torqueshape_jit",
    "jit_temp_suffix": True,
    "jit_options": {"flags": ["-O3"], "verbose": False,
                    "directory": tempfile.gettempdir() + os.sep},
}


def c_compiler() -> str | None:
    """The C compiler every build here uses: ``gcc``, else ``cc``, on PATH; None without one
    (the JIT then falls back to CasADi's VM, code generation raises, and the tests that compile
    C skip with the reason ``no C compiler``)."""
    return shutil.which("gcc") or shutil.which("cc")


@functools.cache
def _say_no_compiler() -> None:
    """Once per process."""
    warnings.warn("no C compiler (gcc or cc on PATH): CasADi's VM evaluates the model, "
                  "slower, with the same results", stacklevel=4)


#: CasADi runs the JIT's compiler through ``system()``, which ignores SIGINT in the caller:
#: a Ctrl-C kills the compiler and CasADi only sees a failed compile. The compiler is called
#: through this wrapper instead, which leaves a marker when SIGINT reached it (a trap, not an
#: ignore, so the compiler itself still stops at once); the marker turns the failure back into
#: the KeyboardInterrupt it was.
_WRAPPER = """#!/bin/sh
trap 'touch "$TORQUESHAPE_JIT_INTERRUPTED"' INT
"$TORQUESHAPE_JIT_CC" "$@"
"""


@functools.cache
def _compiler_wrapper() -> str:
    folder = tempfile.mkdtemp(prefix="torqueshape_cc_")
    atexit.register(shutil.rmtree, folder, True)
    path = os.path.join(folder, "cc")
    with open(path, "w") as fh:
        fh.write(_WRAPPER)
    os.chmod(path, 0o700)
    return path


def _jit_function(name: str, ins: list, outs: list, cc: str) -> ca.Function:
    """The JIT compile through :data:`_WRAPPER`: KeyboardInterrupt when SIGINT stopped it."""
    wrapper = _compiler_wrapper()
    opts = {**_JIT_OPTS, "jit_options": {**_JIT_OPTS["jit_options"], "compiler": wrapper,
                                         "linker": wrapper}}
    marker = os.path.join(os.path.dirname(wrapper), f"interrupted-{uuid.uuid4().hex}")
    saved = {k: os.environ.get(k) for k in ("TORQUESHAPE_JIT_CC", "TORQUESHAPE_JIT_INTERRUPTED")}
    os.environ["TORQUESHAPE_JIT_CC"], os.environ["TORQUESHAPE_JIT_INTERRUPTED"] = cc, marker
    try:
        return ca.Function(name, ins, outs, opts)
    except RuntimeError:
        if os.path.exists(marker):
            raise KeyboardInterrupt(f"interrupted while compiling {name}") from None
        raise
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        with contextlib.suppress(FileNotFoundError):
            os.remove(marker)


def compile_function(name: str, ins: list, outs: list, jit: bool) -> ca.Function:
    """``casadi.Function(name, ins, outs)``, compiled to C when ``jit`` and a compiler works;
    without a C compiler on PATH, CasADi's VM, said once per process. A Ctrl-C during the
    compile raises KeyboardInterrupt (it does not fall back to the VM)."""
    cc = c_compiler() if jit else None
    if jit and cc is None:
        _say_no_compiler()
        jit = False
    if jit:
        try:
            return _jit_function(name, ins, outs, cc)
        except RuntimeError as exc:  # no working C compiler: same maths on the VM
            warnings.warn(f"JIT compilation failed, using CasADi's VM: {exc}", stacklevel=3)
    return ca.Function(name, ins, outs)


def compile_external(fn: ca.Function,
                     flags: list[str] | tuple[str, ...] = ()) -> ca.Function | None:
    """``fn`` generated to C, built by gcc -O3 into a shared library in a temporary folder and
    loaded back (``casadi.external``): the whole call runs compiled, plugins included (``flags``
    carries their include folders and static libraries). None when no compiler builds it."""
    gcc = c_compiler()
    if gcc is None:
        return None
    folder = tempfile.mkdtemp(prefix="torqueshape_")
    atexit.register(shutil.rmtree, folder, True)
    name = fn.name()
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    cg.add(fn)
    cg.generate(folder + os.sep)
    lib = os.path.join(folder, f"lib{name}.so")
    cmd = [gcc, "-O3", "-fPIC", "-shared", f"{name}.c", *flags, "-o", lib, "-lm"]
    try:
        subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=folder)
    except (OSError, subprocess.CalledProcessError) as exc:
        warnings.warn(f"compiling {name} failed, using CasADi's VM: {exc}", stacklevel=2)
        return None
    return ca.external(name, lib)


class Buffered:
    """A Function bound once to NumPy arrays (CasADi's buffer interface): no conversion per call.

    Matrices are column-major in CasADi, so an nr×nc argument is held as a C-ordered nc×nr array
    (its transpose). Every input and output must be dense.
    """

    def __init__(self, fn: ca.Function) -> None:
        self._buf, self._trigger = fn.buffer()
        self._args = [np.zeros((fn.size2_in(i), fn.size1_in(i))) for i in range(fn.n_in())]
        self._res = [np.zeros((fn.size2_out(i), fn.size1_out(i))) for i in range(fn.n_out())]
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self._res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        for dst, src in zip(self._args, args, strict=False):
            dst[...] = np.reshape(np.asarray(src, dtype=float).T, dst.shape)
        self._trigger()
        return [r.T.copy() for r in self._res]
