"""Compiled CasADi Functions: C through a cache shared by every process, a VM fallback, and
NumPy-bound buffers.

Shared by the plant simulator and the controllers, which evaluate one symbolic Function many
times: compiling it once with ``-O3`` is worth seconds; the buffer interface removes the per-call
conversion that would otherwise dominate a sub-millisecond call. A Function's library is
compiled once per structure and kept in the user's cache (:func:`cache_dir`), keyed by
:func:`cache_key`, so a second process, a sweep's worker or the next run loads it at once.
The compiler runs as a child of this process (``subprocess``), so a Ctrl-C reaches both.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import shutil
import signal
import subprocess
import tempfile
import time
import uuid
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = [
    "Buffered",
    "c_compiler",
    "cache_dir",
    "cache_key",
    "cached_library",
    "compile_external",
    "compile_function",
    "run_command",
]

#: Every library is built with these (they are part of the cache key).
_OPT_FLAGS = ("-O3", "-fPIC", "-shared")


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


def cache_dir() -> Path:
    """The compiled-code cache: ``$TORQUESHAPE_CACHE_DIR``, else ``$XDG_CACHE_HOME/torqueshape``,
    else ``~/.cache/torqueshape`` (the user's cache, never the repository), ``compiled/``
    inside. Safe to delete at any time: a miss compiles anew."""
    root = os.environ.get("TORQUESHAPE_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "torqueshape")
    return Path(root) / "compiled"


@functools.cache
def _compiler_identity(cc: str) -> str:
    """The compiler's real path and the first line of its ``--version`` (a cache key part)."""
    try:
        version = run_command([cc, "--version"], timeout=30).stdout.partition("\n")[0]
    except (OSError, subprocess.TimeoutExpired):
        version = "?"
    return f"{os.path.realpath(cc)} {version}"


def run_command(cmd: list[str], cwd: str | None = None,
         timeout: float | None = None) -> subprocess.CompletedProcess:
    """``cmd``'s output, waited for in short slices: a SIGINT that the kernel hands to another
    of this process's threads (OpenBLAS keeps some) leaves the main thread blocked in a single
    long wait until the child ends; in slices, the KeyboardInterrupt is raised at once. The
    child is killed when anything interrupts the wait; a child ended by SIGINT (the terminal's
    Ctrl-C reaches the whole process group) is a KeyboardInterrupt too."""
    deadline = None if timeout is None else time.monotonic() + timeout
    with subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True) as proc:
        try:
            while True:
                try:
                    out, err = proc.communicate(timeout=0.1)
                    break
                except subprocess.TimeoutExpired:
                    if deadline is not None and time.monotonic() > deadline:
                        raise
        except BaseException:
            proc.kill()
            raise
    if proc.returncode == -signal.SIGINT:
        raise KeyboardInterrupt(f"interrupted while running {cmd[0]}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def _c_source(fn: ca.Function) -> str:
    """``fn`` as one C file (CasADi's code generator, no header)."""
    with tempfile.TemporaryDirectory(prefix="torqueshape_cg_") as folder:
        cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
        cg.add(fn)
        cg.generate(folder + os.sep)
        return Path(folder, f"{fn.name()}.c").read_text()


def cache_key(source: str, cc: str, flags: list[str] | tuple[str, ...]) -> str:
    """SHA-256 of what decides the library: CasADi's version, the compiler and its flags, and
    the Function (its generated C, which is a function of its graph alone)."""
    h = hashlib.sha256()
    for part in (ca.__version__, _compiler_identity(cc), "\0".join(flags), source):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def cached_library(fn: ca.Function, cc: str, flags: list[str] | tuple[str, ...] = ()) -> Path:
    """The shared library of ``fn`` in :func:`cache_dir`, compiled there on a miss with
    ``cc -O3 -fPIC -shared`` and ``flags``. Written atomically (compiled under a unique
    name, then ``os.replace``): processes that compile the same key at once each leave a
    whole library, and a reader never loads a half-written one. Raises
    ``subprocess.CalledProcessError`` or ``OSError`` when the compile fails; a Ctrl-C stops
    the compiler and raises KeyboardInterrupt, leaving nothing (:func:`run_command`)."""
    source = _c_source(fn)
    key = cache_key(source, cc, [*_OPT_FLAGS, *flags])
    lib = cache_dir() / f"{fn.name()}-{key[:40]}.so"
    if lib.is_file():
        return lib
    lib.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="torqueshape_cc_") as folder:
        src = Path(folder, f"{fn.name()}.c")
        src.write_text(source)
        part = lib.parent / f".{lib.name}.{uuid.uuid4().hex}.part"
        try:
            cmd = [cc, *_OPT_FLAGS, str(src), *flags, "-o", str(part), "-lm"]
            done = run_command(cmd, cwd=folder)
            if done.returncode:
                raise subprocess.CalledProcessError(done.returncode, cmd, done.stdout,
                                                    done.stderr)
            os.replace(part, lib)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.remove(part)
    return lib


def compile_function(name: str, ins: list, outs: list, jit: bool) -> ca.Function:
    """``casadi.Function(name, ins, outs)``, compiled to C (shared subexpressions eliminated)
    through :func:`cached_library` when ``jit`` and a compiler works; without a C compiler on
    PATH, CasADi's VM, said once per process. A Ctrl-C during the compile raises
    KeyboardInterrupt (it does not fall back to the VM)."""
    cc = c_compiler() if jit else None
    fn = ca.Function(name, ins, outs, {"cse": True} if cc else {})
    if jit and cc is None:
        _say_no_compiler()
    if cc is None:
        return fn
    try:
        return ca.external(name, str(cached_library(fn, cc)))
    except (OSError, RuntimeError, subprocess.CalledProcessError) as exc:
        warnings.warn(f"compiling {name} failed, using CasADi's VM: {_why(exc)}", stacklevel=2)
        return fn


def compile_external(fn: ca.Function,
                     flags: list[str] | tuple[str, ...] = ()) -> ca.Function | None:
    """``fn`` generated to C, built by the C compiler (``-O3``, through the cache of
    :func:`cached_library`) and loaded back (``casadi.external``): the whole call runs
    compiled, plugins included (``flags`` carries their include folders and static
    libraries). None when no compiler builds it."""
    cc = c_compiler()
    if cc is None:
        return None
    try:
        return ca.external(fn.name(), str(cached_library(fn, cc, flags)))
    except (OSError, RuntimeError, subprocess.CalledProcessError) as exc:
        warnings.warn(f"compiling {fn.name()} failed, using CasADi's VM: {_why(exc)}",
                      stacklevel=2)
        return None


def _why(exc: BaseException) -> str:
    if isinstance(exc, subprocess.CalledProcessError):
        return f"{exc}: {(exc.stderr or '').strip()[-400:]}"
    return str(exc)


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
