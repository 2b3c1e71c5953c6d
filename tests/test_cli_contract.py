"""The command line's output contract (``docs/cli.md``): ``--check`` on every command, the
output folder checked before any work and written through a staging folder, names from input
kept inside it, files that are not TOML refused by name, an interrupt and a closed stdout."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from torqueshape.experiments import cli
from torqueshape.experiments.cli import EXIT_BAD_INPUT, EXIT_CLOSED_PIPE, EXIT_INTERRUPTED, main

from conftest import interruptible_cli

#: A short scenario, quick to run closed loop.
SHORT = '''name = "{name}"
gear = 5
duration_s = 1.2
[initial]
engine_speed_rpm = 2090
contact = "negative"
[request]
points = [[0.0, -30.0], [0.5, -30.0], [0.8, 120.0], [1.2, 120.0]]
'''

#: Every command with an ``--out``, with the arguments it needs.
COMMANDS = {
    "simulate": [],
    "compare": ["--controllers", "none"],
    "reproduce": [],
    "limits": [],
    "monte-carlo": ["--draws", "2"],
    "reduce": [],
    "mpc-codegen": [],
}


def _files(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file()}


def _bad(capsys, argv: list[str], needle: str) -> None:
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err and "Traceback" not in err, err


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_check_validates_runs_nothing_and_writes_nothing(tmp_path, capsys, command):
    out = tmp_path / "out"
    assert main([command, *COMMANDS[command], "--out", str(out), "--check"]) == 0
    assert "inputs are valid" in capsys.readouterr().out
    assert not out.exists() and _files(tmp_path) == set()


@pytest.mark.parametrize("command", ["params", "pid-design"])
def test_check_on_a_command_without_out(capsys, command):
    assert main([command, "--check"]) == 0
    assert main([command, "--set", "vehicle.mass=-1", "--check"]) == EXIT_BAD_INPUT
    assert "vehicle.mass" in capsys.readouterr().err


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_an_out_that_is_a_file_is_refused_before_any_work(tmp_path, capsys, command):
    f = tmp_path / "taken"
    f.write_text("mine")
    _bad(capsys, [command, *COMMANDS[command], "--out", str(f)], "is a file")
    _bad(capsys, [command, *COMMANDS[command], "--out", str(f / "below")], "is a file")
    assert f.read_text() == "mine" and _files(tmp_path) == {f}


@pytest.mark.parametrize(("content", "needle"), [
    (b"\xef\xbb\xbfname = 'x'\n", "byte-order mark"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not UTF-8"),
    (b"name = \x00\n", "NUL"),
    (b"name = \n", "not valid TOML"),
])
def test_a_file_that_is_not_toml_text_is_named_with_why(tmp_path, capsys, content, needle):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(content)
    out = tmp_path / "out"
    _bad(capsys, ["compare", str(bad), "--out", str(out)], needle)
    _bad(capsys, ["simulate", "--params", str(bad), "--out", str(out)], needle)
    _bad(capsys, ["compare", "--controller-settings", str(bad), "--out", str(out)], needle)
    assert not out.exists()


def test_a_folder_given_as_a_file_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    _bad(capsys, ["compare", str(tmp_path), "--out", str(out)], "is a folder")
    _bad(capsys, ["simulate", "--params", str(tmp_path), "--out", str(out)], "is a folder")
    assert not out.exists()


@pytest.mark.parametrize("command", ["compare", "monte-carlo"])
@pytest.mark.parametrize(("value", "needle"), [("", "--controllers"),
                                               (",", "--controllers"),
                                               ("pid,,mpc", "--controllers"),
                                               ("none,none", "each name once")])
def test_an_empty_or_repeated_controller_list_is_bad_input(tmp_path, capsys, command, value,
                                                            needle):
    _bad(capsys, [command, "--controllers", value, "--out", str(tmp_path / "o")], needle)


def test_two_scenarios_of_one_name_are_bad_input(tmp_path, capsys):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(SHORT.format(name="same"))
    b.write_text(SHORT.format(name="same"))
    _bad(capsys, ["compare", str(a), str(b), "--controllers", "none", "--out",
                  str(tmp_path / "o")], "scenario name")


@pytest.mark.slow
def test_two_identical_runs_write_identical_files_but_the_timings(tmp_path):
    """metrics.csv, metrics.json, summary.md and every figure byte for byte; the wall-clock
    step times only in timing.csv, one row per run."""
    scen = tmp_path / "s.toml"
    scen.write_text(SHORT.format(name="twice"))
    out, runs = tmp_path / "out", []
    for _ in range(2):  # the same command twice (summary.md names it, --out included)
        assert main(["compare", str(scen), "--controllers", "none,mpc", "--out", str(out)]) == 0
        runs.append({p.name: p.read_bytes() for p in out.iterdir()})
    assert runs[0].keys() == runs[1].keys()
    want = {"metrics.csv", "metrics.json", "summary.md", "timing.csv", "pareto.png"}
    assert want <= runs[0].keys()
    for name in sorted(runs[0].keys() - {"timing.csv"}):
        assert runs[0][name] == runs[1][name], name
    assert b"solve_ms" not in runs[0]["metrics.csv"] + runs[0]["metrics.json"]
    timing = runs[0]["timing.csv"].decode().splitlines()
    assert timing[0] == "scenario,controller,aggressiveness,solve_ms_median,solve_ms_p99"
    assert len(timing) == 3 and timing[2].startswith("twice,mpc,,")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["a/../../../ESCAPED", "x" * 300, ".hidden", "tab\there"])
def test_a_name_from_input_never_leaves_out(tmp_path, name):
    scen = tmp_path / "in" / "s.toml"
    scen.parent.mkdir()
    scen.write_text(SHORT.format(name=name.replace("\t", "\\t")))
    out = tmp_path / "deep" / "out"
    assert main(["compare", str(scen), "--controllers", "none", "--out", str(out)]) == 0
    written = _files(tmp_path) - {scen}
    assert written and all(out.resolve() in p.resolve().parents for p in written)
    assert all(len(p.name) <= 255 and not p.name.startswith(".") for p in written)
    assert not any(p.name.startswith(".torqueshape-staging") for p in out.iterdir())


def test_an_interrupt_exits_130_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    def interrupted(args):
        (Path(args.out) / "half.csv").write_text("half")  # into the staging folder
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "cmd_simulate", interrupted)  # the parser binds it when built
    out = tmp_path / "out"
    assert main(["simulate", "--out", str(out)]) == EXIT_INTERRUPTED
    assert "interrupted" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_a_monte_carlo_run_that_fails_is_reported_and_the_others_complete(tmp_path, capsys,
                                                                           monkeypatch):
    """Exit 1; every output written; the failed run listed in summary.md, summary.json and
    on stderr; the draw's other runs and the other draws kept."""
    import json

    from torqueshape.experiments import draws as draws_module

    real, calls = draws_module.run_closed_loop, []

    def flaky(scenario, controller, settings=None):
        calls.append(controller.name)
        if controller.name == "ratelimit" and calls.count("ratelimit") == 2:
            raise FloatingPointError("the step diverged")
        return real(scenario, controller, settings)

    monkeypatch.setattr(draws_module, "run_closed_loop", flaky)
    scen = tmp_path / "s.toml"
    scen.write_text(SHORT.format(name="short"))
    out = tmp_path / "mc"
    rc = main(["monte-carlo", str(scen), "--draws", "2", "--controllers", "ratelimit", "--out",
               str(out)])
    assert rc == cli.EXIT_RUN_FAILED
    err = capsys.readouterr().err
    assert "error: draw 1 × ratelimit failed: FloatingPointError: the step diverged" in err
    assert {p.name for p in out.iterdir()} == {"summary.md", "summary.json", "draws.csv",
                                               "monte-carlo.png"}
    doc = json.loads((out / "summary.json").read_text())
    assert doc["failures"] == [{"draw": 1, "controller": "ratelimit",
                                "error": "FloatingPointError: the step diverged"}]
    assert doc["controllers"]["ratelimit"]["draws"] == 1.0
    assert "## Failed runs" in (out / "summary.md").read_text()
    assert len((out / "draws.csv").read_text().splitlines()) == 1 + 3


def test_a_limits_scenario_that_fails_does_not_stop_the_others(tmp_path, capsys, monkeypatch):
    """Each scenario is tried; the failures are listed in limits.md and on stderr; exit 1."""
    from torqueshape.experiments import limits

    tried = []

    def failing(scenario, progress=None):
        tried.append(scenario.name)
        raise ArithmeticError(f"no frontier for {scenario.name}")

    monkeypatch.setattr(limits, "scenario_limits", failing)
    out = tmp_path / "lim"
    assert main(["limits", "--out", str(out)]) == cli.EXIT_RUN_FAILED
    assert tried == ["tip-in-traversal-500", "tip-out-traversal-150"]
    err = capsys.readouterr().err
    assert "error: tip-out-traversal-150 failed: ArithmeticError" in err
    text = (out / "limits.md").read_text()
    assert "## Failed scenarios" in text and "no frontier for tip-in-traversal-500" in text
    assert (out / "limits.json").read_text() == "[]"


#: a C compiler that takes its time: it says it started, then waits for the real one
_SLOW_GCC = """#!/bin/sh
touch "{started}"
sleep 60
exec {real} "$@"
"""


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler")
def test_ctrl_c_during_the_jit_compile_exits_130_and_leaves_nothing(tmp_path):
    """CasADi's own JIT compiled through system(), which ignores SIGINT in the caller: the
    Ctrl-C killed the compiler only, and the run went on on CasADi's VM and exited 0. The
    compile cache is empty here, so the compiler does run."""
    import signal
    import time

    bin_dir, started = tmp_path / "bin", tmp_path / "started"
    bin_dir.mkdir()
    gcc = bin_dir / "gcc"
    gcc.write_text(_SLOW_GCC.format(started=started, real=shutil.which("gcc")))
    gcc.chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
           "TORQUESHAPE_CACHE_DIR": str(tmp_path / "cache")}
    out = tmp_path / "out"
    proc = subprocess.Popen(interruptible_cli("simulate", "--out", str(out)), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while not started.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert started.exists(), proc.communicate()[1]
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_INTERRUPTED, err
    assert "interrupted" in err and "Traceback" not in err
    assert not out.exists()
    assert not [p for p in (tmp_path / "cache").rglob("*") if p.is_file()]  # no part-library


_CLOSED = """
import os, sys
r, w = os.pipe()
os.close(r)  # the reader is gone before the first line
os.dup2(w, 1)
sys.stdout = open(1, "w", buffering=1)
from torqueshape.experiments.cli import main
sys.exit(main(["params"]))
"""


def test_a_closed_stdout_ends_quietly():
    """``torqueshape params | head -1`` after ``head`` has gone: no traceback, exit 141."""
    proc = subprocess.run([sys.executable, "-c", _CLOSED], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == EXIT_CLOSED_PIPE, proc.stderr
    assert proc.stderr == ""


def test_docs_cli_names_every_command_and_option():
    text = (Path(__file__).resolve().parents[1] / "docs" / "cli.md").read_text()
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, sp in sub.choices.items():
        assert f"### `{name}" in text, name
        for action in sp._actions:
            for opt in action.option_strings:
                if opt.startswith("--") and opt != "--help":
                    assert f"`{opt}" in text, (name, opt)


@pytest.mark.parametrize("gear", ["inf", "nan", "-inf", "1e400"])
def test_a_gear_that_is_not_a_finite_number_is_named(tmp_path, capsys, gear):
    scen = tmp_path / "s.toml"
    scen.write_text(SHORT.format(name="g").replace("gear = 5", f"gear = {gear}"))
    _bad(capsys, ["compare", str(scen), "--controllers", "none", "--out", str(tmp_path / "o"),
                  "--check"], "gear")


def test_a_request_above_full_load_is_run_clipped_with_a_warning(tmp_path, capsys):
    scen = tmp_path / "s.toml"
    scen.write_text(SHORT.format(name="big").replace("120.0]", "90000.0]"))
    assert main(["compare", str(scen), "--controllers", "none", "--out", str(tmp_path / "o"),
                 "--check"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "90000" in err and "full load" in err


@pytest.mark.slow
def test_reduce_report_without_a_c_compiler_skips_the_fmu_and_writes_the_rest(tmp_path):
    """gcc is optional (README): on a PATH without one, the model runs on CasADi's VM and the
    FMU, which needs a compiler, is skipped with a warning."""
    bindir = Path(sys.executable).parent
    if any((bindir / cc).exists() for cc in ("gcc", "cc")):
        pytest.skip("the interpreter's own folder holds a C compiler")
    out = tmp_path / "red"
    proc = subprocess.run([sys.executable, "-m", "torqueshape.experiments.cli", "reduce",
                           "--report", "--out", str(out)], capture_output=True, text=True,
                          env={**os.environ, "PATH": str(bindir)}, timeout=900,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "reduced.fmu not built" in proc.stderr and "Traceback" not in proc.stderr
    names = {p.name for p in out.iterdir()}
    assert {"report.md", "reduced.json", "reduced.mat", "reduced_c"} <= names
    assert "reduced.fmu" not in names
