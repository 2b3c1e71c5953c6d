"""The compiled-code cache shared across processes (core/jit.py): one compile per structure,
keyed by CasADi's version, the compiler and its flags and the Function, written atomically,
outside the repository."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from torqueshape.core import jit

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler")

#: a compiler that counts its compiles (not the ``--version`` asked for the key), then runs
#: the real one
_COUNTING_GCC = """#!/bin/sh
[ "$1" = "--version" ] || echo x >> "{calls}"
exec {real} "$@"
"""


def _function(scale: float) -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("cached_probe", [x], [scale * ca.sin(x) + x**2])


def _counting_compiler(tmp_path: Path) -> tuple[str, Path]:
    calls = tmp_path / "calls"
    cc = tmp_path / "gcc"
    cc.write_text(_COUNTING_GCC.format(calls=calls, real=shutil.which("gcc")))
    cc.chmod(0o755)
    return str(cc), calls


def _count(calls: Path) -> int:
    return len(calls.read_text().splitlines()) if calls.exists() else 0


def test_the_cache_is_in_the_users_cache_folder_not_the_repository(monkeypatch, tmp_path):
    monkeypatch.delenv("TORQUESHAPE_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert jit.cache_dir() == tmp_path / "xdg" / "torqueshape" / "compiled"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert jit.cache_dir() == Path.home() / ".cache" / "torqueshape" / "compiled"
    repo = Path(__file__).resolve().parents[1]
    assert repo not in jit.cache_dir().parents


def test_a_second_build_of_the_same_function_compiles_nothing(monkeypatch, tmp_path):
    monkeypatch.setenv("TORQUESHAPE_CACHE_DIR", str(tmp_path / "cache"))
    cc, calls = _counting_compiler(tmp_path)
    first = jit.cached_library(_function(2.0), cc)
    assert _count(calls) == 1
    again = jit.cached_library(_function(2.0), cc)  # a new Function of the same graph
    assert again == first and _count(calls) == 1
    other = jit.cached_library(_function(3.0), cc)  # another graph: another entry
    assert other != first and _count(calls) == 2
    flagged = jit.cached_library(_function(2.0), cc, ["-DPROBE=1"])  # other flags too
    assert flagged not in (first, other) and _count(calls) == 3
    # what was loaded from the cache computes what the graph does
    f = ca.external("cached_probe", str(again))
    x = np.array([0.1, -0.4, 2.0])
    assert np.allclose(np.asarray(f(x)).ravel(), 2.0 * np.sin(x) + x**2, rtol=0, atol=1e-14)


def test_the_key_changes_with_casadi_version_compiler_and_source(monkeypatch):
    cc = shutil.which("gcc")
    base = jit.cache_key("int f;", cc, ["-O3"])
    assert jit.cache_key("int f;", cc, ["-O3"]) == base
    assert jit.cache_key("int g;", cc, ["-O3"]) != base
    assert jit.cache_key("int f;", cc, ["-O2"]) != base
    monkeypatch.setattr(jit, "_compiler_identity", lambda _cc: "another compiler")
    assert jit.cache_key("int f;", cc, ["-O3"]) != base
    monkeypatch.undo()
    monkeypatch.setattr(jit.ca, "__version__", "0.0.0")
    assert jit.cache_key("int f;", cc, ["-O3"]) != base


def _build_in_child(args: tuple[str, str]) -> str:
    cache, cc = args
    os.environ["TORQUESHAPE_CACHE_DIR"] = cache
    return str(jit.cached_library(_function(5.0), cc))


def test_processes_compiling_one_key_at_once_leave_one_whole_library(tmp_path):
    """Written under a unique name, then renamed: no half-written library, no part left."""
    cache = tmp_path / "cache"
    cc = shutil.which("gcc")
    with ProcessPoolExecutor(4) as pool:
        paths = set(pool.map(_build_in_child, [(str(cache), cc)] * 4))
    assert len(paths) == 1
    entries = sorted(p.name for p in (cache / "compiled").iterdir())
    assert entries == [Path(paths.pop()).name]


def test_a_warm_cache_removes_the_compile_from_a_new_process(tmp_path):
    """A fresh interpreter simulating the seed tip-in: the first compiles the plant, the second
    runs no compiler at all."""
    cc, calls = _counting_compiler(tmp_path)
    bindir = tmp_path / "bin"
    bindir.mkdir()
    os.replace(cc, bindir / "gcc")
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ['PATH']}",
           "TORQUESHAPE_CACHE_DIR": str(tmp_path / "cache")}
    code = ("from torqueshape.experiments.scenario import scenario_by_name;"
            "from torqueshape.experiments.open_loop import simulate_scenario;"
            "simulate_scenario(scenario_by_name('tip-in-traversal-500'))")
    for expected in ("some", "none"):
        before = _count(calls)
        subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=300)
        compiled = _count(calls) - before
        assert (compiled > 0) if expected == "some" else (compiled == 0), (expected, compiled)
