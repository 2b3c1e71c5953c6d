"""Fuzzing the command line's input contract (``docs/cli.md``) through ``--check``.

Each example writes one input file (a scenario, a parameter set, controller settings or a
sensor file) mutated from a valid one by a class of bad input: a value of the wrong type, not
finite, out of range or absurd; an unknown key; a name that reaches a file name; bytes that
are not UTF-8 TOML. Every command that reads that kind of file checks it. Each run must exit 0
or 2, print one ``error:`` line on 2 and no traceback, and write nothing at all (``--check``
never writes, and nothing may appear beside the input either). A few real runs of valid
mutations close the loop: exit 0, and every file inside ``--out``.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import math
import os
import tempfile
from pathlib import Path

import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from torqueshape.experiments.cli import EXIT_BAD_INPUT, main

#: a valid scenario, as a table
SCENARIO = {"name": "fuzz", "gear": 5, "duration_s": 1.2,
            "initial": {"engine_speed_rpm": 2090.0, "contact": "negative"},
            "request": {"points": [[0.0, -30.0], [0.5, -30.0], [0.8, 120.0], [1.2, 120.0]]}}

#: the commands that read a scenario file, with the options each needs
SCENARIO_COMMANDS = (["simulate"], ["simulate", "--controller", "mpc"],
                     ["compare", "--controllers", "none,pid,mpc"], ["limits"],
                     ["monte-carlo", "--draws", "2"])
#: the commands that read a parameter file (``--params``)
PARAMS_COMMANDS = (["params"], ["simulate"], ["reduce"], ["pid-design", "--gear", "3"],
                   ["mpc-codegen"], ["compare", "--controllers", "none"])

_WEIRD = st.one_of(
    st.just(math.inf), st.just(-math.inf), st.just(math.nan), st.just(1e308), st.just(-1e-300),
    st.integers(-10**12, 10**12), st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=12), st.booleans(), st.lists(st.floats(-1e3, 1e3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
    st.sampled_from(["../../x", "a/b", "/etc/passwd", "x" * 300, "", "R", "reverse", "0x10"]))

#: where a scenario's values sit (a path of keys; an int indexes a list)
_SCENARIO_PATHS = (("name",), ("gear",), ("duration_s",), ("initial", "engine_speed_rpm"),
                   ("initial", "contact"), ("request", "points"), ("request", "points", 1),
                   ("request", "points", 2, 0), ("request", "points", 3, 1),
                   ("parameters", "vehicle.mass"), ("parameters", "transmission.backlash_deg"),
                   ("parameters", "transmission.ratios"), ("parameters", "nope.field"),
                   ("road", "grade_percent"), ("tcc", "capacity_nm"), ("sensors", "kind"),
                   ("sensors", "bus_period_s"), ("controller", "parameters"),
                   ("metrics", "start_s"), ("unknown_key",))

#: a parameter file's groups and fields, some real and some not
_PARAM_KEYS = (("vehicle", "mass"), ("transmission", "backlash_deg"), ("transmission", "ratios"),
               ("final_drive", "stiffness"), ("engine", "full_load_torque"),
               ("engine", "time_constant"), ("tire", "rolling_radius"), ("nope", "x"),
               ("vehicle", "weight"))


def _set(table: dict, path: tuple, value) -> dict:
    """A deep copy of ``table`` with ``value`` at ``path``; what is missing on the way, or of
    the wrong kind (an earlier mutation's scalar, an empty list), is made anew."""
    import copy

    out = copy.deepcopy(table)
    node = out
    for step, nxt in itertools.pairwise(path):
        kind = list if isinstance(nxt, int) else dict
        key = step
        if isinstance(node, list):
            if not node:
                node.append(kind())
            key = min(step, len(node) - 1)
            if not isinstance(node[key], kind):
                node[key] = kind()
        elif not isinstance(node.get(key), kind):
            node[key] = kind()
        node = node[key]
    last = path[-1]
    if isinstance(node, list):
        if node:
            node[min(last, len(node) - 1)] = value
        else:
            node.append(value)
    else:
        node[last] = value
    return out


def _toml_bytes(table: dict) -> bytes | None:
    try:
        return tomli_w.dumps(table).encode()
    except (TypeError, ValueError):  # NaN keys, mixed arrays: not TOML at all
        return None


_RAW = st.sampled_from([b"\xef\xbb\xbfname = 'bom'\n", b"name = \xff\xfe\n", b"\x00\x01\x02",
                        b"name = [unclosed\n", b"", b"gear = 5\n", b"[initial\n"])


@st.composite
def scenario_files(draw) -> bytes:
    if draw(st.integers(0, 9)) == 0:
        return draw(_RAW)
    table = SCENARIO
    for _ in range(draw(st.integers(1, 2))):
        table = _set(table, draw(st.sampled_from(_SCENARIO_PATHS)), draw(_WEIRD))
    data = _toml_bytes(table)
    return data if data is not None else draw(_RAW)


@st.composite
def params_files(draw) -> bytes:
    if draw(st.integers(0, 9)) == 0:
        return draw(_RAW)
    group, field = draw(st.sampled_from(_PARAM_KEYS))
    data = _toml_bytes({group: {field: draw(_WEIRD)}})
    return data if data is not None else draw(_RAW)


def _check(argv: list[str], root: Path) -> None:
    """One ``--check`` run: exit 0 or 2, one ``error:`` line on 2, no traceback, and nothing
    new anywhere under ``root`` (the input's folder; ``--out`` sits inside it)."""
    before = {p for p in root.rglob("*")}
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = main([*argv, "--check"])
        except SystemExit as exc:  # argparse's own refusals
            rc = exc.code
    text = err.getvalue()
    assert rc in (0, EXIT_BAD_INPUT), (argv, rc, text)
    assert "Traceback" not in text and "Traceback" not in out.getvalue(), text
    if rc == EXIT_BAD_INPUT:
        assert sum(line.startswith("error:") for line in text.splitlines()) == 1, text
    assert {p for p in root.rglob("*")} == before, argv


#: 40 examples per class, derandomized (the same examples on every run of one hypothesis
#: version); ``TORQUESHAPE_FUZZ_EXAMPLES=N`` runs N random ones instead, for a longer hunt
_EXAMPLES = os.environ.get("TORQUESHAPE_FUZZ_EXAMPLES")
_FUZZ = settings(max_examples=int(_EXAMPLES or 40), deadline=None, derandomize=not _EXAMPLES,
                 database=None, suppress_health_check=[HealthCheck.too_slow])


def _check_file(content: bytes, argv) -> None:
    """:func:`_check` with ``content`` written to ``s.toml`` in a fresh folder; ``argv`` maps
    (the file, the folder) to the command line."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        path = root / "s.toml"
        path.write_bytes(content)
        _check(argv(str(path), root), root)


@_FUZZ
@given(content=scenario_files(), command=st.sampled_from(SCENARIO_COMMANDS))
def test_a_bad_scenario_file_is_refused_cleanly_and_nothing_is_written(content, command):
    _check_file(content, lambda path, root: [command[0], path, *command[1:], "--out",
                                             str(root / "out")])


@_FUZZ
@given(content=params_files(), command=st.sampled_from(PARAMS_COMMANDS))
def test_a_bad_parameter_file_is_refused_cleanly_and_nothing_is_written(content, command):
    no_out = command[0] in ("params", "pid-design")
    _check_file(content, lambda path, root: [*command, "--params", path,
                                             *([] if no_out else ["--out", str(root / "out")])])


@_FUZZ
@given(value=_WEIRD, option=st.sampled_from(["--set", "--sensors", "--controller-settings",
                                             "--controller-model", "--out"]))
def test_a_bad_option_value_is_refused_cleanly_and_nothing_is_written(value, option):
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        text = value if isinstance(value, str) else repr(value)
        if option == "--set":
            text = f"vehicle.mass={text}"
        elif option == "--out":
            (root / "file").write_text("x")
            text = str(root / "file" / text.replace("\x00", ""))[:4000]
        elif "\x00" in text or not text:
            text = "missing.toml"
        else:
            text = str(root / text.replace("/", "_"))[:200]
        argv = ["simulate", "--out", str(root / "out"), option, text]
        if option == "--out":
            argv = ["simulate", "--out", text]
        _check(argv, root)


@settings(max_examples=3, deadline=None, derandomize=True)
@given(gear=st.integers(1, 10), rate=st.floats(100.0, 3000.0), final=st.floats(20.0, 300.0))
def test_a_few_real_runs_of_valid_inputs_write_only_inside_out(gear, rate, final):
    table = {**SCENARIO, "gear": gear,
             "request": {"points": [[0.0, -30.0], [0.4, -30.0],
                                    [0.4 + (final + 30.0) / rate, final], [1.2, final]]}}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        scen = root / "s.toml"
        scen.write_bytes(_toml_bytes(table))
        out = root / "deep" / "out"
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            assert main(["simulate", str(scen), "--out", str(out)]) == 0, err.getvalue()
        written = {p for p in root.rglob("*") if p.is_file()} - {scen}
        assert written and all(out in p.parents for p in written)
