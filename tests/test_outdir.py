"""The output folder's contract: names from input stay inside it, it is checked before any
work, and a run that fails or is interrupted leaves nothing half-written."""

from __future__ import annotations

import os

import pytest
from hypothesis import given
from hypothesis import strategies as st

from torqueshape.core.outdir import MAX_NAME, OutputError, check_out, safe_name, staged

_SAFE = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")


@given(st.text(min_size=0, max_size=400))
def test_a_safe_name_is_one_short_plain_file_name(name):
    s = safe_name(name)
    assert s and set(s) <= _SAFE and len(s) <= MAX_NAME
    assert not s.startswith((".", "-")) and s not in (".", "..")


@given(st.text(min_size=1, max_size=200), st.text(min_size=1, max_size=200))
def test_two_names_stay_two_files(a, b):
    if a != b:  # (a changed name carries 32 bits of the original's hash)
        assert safe_name(a) != safe_name(b)


def test_a_plain_name_is_kept_and_an_escaping_one_is_not(tmp_path):
    assert safe_name("tip-in-gear3-500") == "tip-in-gear3-500"
    s = safe_name("a/../../../ESCAPED")
    assert "/" not in s and (tmp_path / s).resolve().parent == tmp_path.resolve()
    assert len(safe_name("x" * 300)) <= MAX_NAME


def test_the_out_folder_is_refused_when_it_is_a_file_or_under_one(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        check_out(f)
    with pytest.raises(OutputError, match="is a file"):
        check_out(f / "below")
    assert check_out(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checked, not created


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write a read-only folder")
def test_a_read_only_out_folder_is_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="not writable"):
            check_out(ro / "out")
    finally:
        ro.chmod(0o700)


def test_staged_files_move_into_place_when_the_block_completes(tmp_path):
    out = tmp_path / "out"
    with staged(out) as stage:
        (stage / "a.txt").write_text("a")
        (stage / "sub").mkdir()
        (stage / "sub" / "b.txt").write_text("b")
        assert not (out / "a.txt").exists()  # not before the end
    assert (out / "a.txt").read_text() == "a" and (out / "sub" / "b.txt").read_text() == "b"
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "sub"]  # no staging left


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_a_failed_or_interrupted_block_leaves_nothing(tmp_path, exc):
    out = tmp_path / "out"
    with pytest.raises(exc), staged(out) as stage:
        (stage / "half.txt").write_text("half")
        raise exc()
    assert not out.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "old.txt").write_text("old")
    with pytest.raises(exc), staged(kept) as stage:
        (stage / "old.txt").write_text("new")
        raise exc()
    assert [p.name for p in kept.iterdir()] == ["old.txt"]
    assert (kept / "old.txt").read_text() == "old"
