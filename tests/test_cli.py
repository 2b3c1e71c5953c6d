"""The command line: outputs, and bad input → exit 2, one clear line, nothing written."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

from torqueshape.experiments.cli import main


def test_params_prints_the_table(capsys):
    assert main(["params"]) == 0
    out = capsys.readouterr().out
    assert "final_drive.backlash_deg" in out and "vehicle.mass" in out


def test_params_saves_toml_that_loads_back(tmp_path):
    from torqueshape.plant.parameters import DrivelineParams

    path = tmp_path / "p.toml"
    assert main(["params", "--set", "vehicle.mass=2450", "--save", str(path)]) == 0
    assert DrivelineParams.load(path).vehicle.mass == 2450.0


@pytest.mark.slow
def test_simulate_writes_trace_events_and_figure(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["events.csv", "figure.png", "trace.csv"]
    with open(out / "events.csv") as fh:
        rows = list(csv.DictReader(fh))
    closings = [r for r in rows if r["kind"] == "closing"]
    assert closings[0]["element"] == "transmission"
    assert (out / "figure.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("argv,needle", [
    (["params", "--set", "vehicle.mass=-1"], "vehicle.mass"),
    (["params", "--set", "engine.inertia=abc"], "engine.inertia"),
    (["simulate", "--set", "tire.stiffness=0"], "tire.stiffness"),
    (["simulate", "--step", "0.01"], "step"),
])
def test_bad_input_exits_2_without_output(tmp_path, capsys, argv, needle):
    out = tmp_path / "never"
    if argv[0] == "simulate":
        argv = [*argv, "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err
    assert not out.exists()


def test_console_script_reports_usage_errors_with_exit_2():
    proc = subprocess.run([sys.executable, "-m", "torqueshape.experiments.cli", "simulate"],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert "--out" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_simulate_one_closed_loop_and_refuse_an_unknown_controller(tmp_path, capsys):
    out = tmp_path / "cl"
    assert main(["simulate", "--controller", "lashzone", "--out", str(out)]) == 0
    header = (out / "trace.csv").read_text().splitlines()[0]
    assert "driver_request_nm" in header  # a closed-loop trace carries the driver's request
    bad = tmp_path / "bad"
    assert main(["simulate", "--controller", "nope", "--out", str(bad)]) == 2
    assert "nope" in capsys.readouterr().err and not bad.exists()


def test_controller_settings_file_sets_each_controllers_own_table(tmp_path):
    from torqueshape.controllers import registry

    path = tmp_path / "controllers.toml"
    path.write_text("[pid]\nlanding_clunk = 0.6\n\n[lashzone]\nslow_rate = 300.0\n")
    settings = registry.load_settings(path)
    assert registry.make("pid", settings).settings.landing_clunk == 0.6
    assert registry.make("lashzone", settings).settings.slow_rate == 300.0
    assert registry.make("mpc", settings).settings == registry.make("mpc").settings


@pytest.mark.parametrize("text,needle", [
    ("[pid]\nlanding_clunk = -1\n", "pid.landing_clunk"),
    ("[pid]\nlanding = 1.0\n", "pid.landing"),
    ("[none]\nx = 1\n", "[none]"),
    ("[pid\n", "valid TOML"),
])
def test_bad_controller_settings_exit_2_before_anything_runs(tmp_path, capsys, text, needle):
    path = tmp_path / "controllers.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert main(["compare", "--controller-settings", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err and "Traceback" not in err
    assert not out.exists()
