"""The output folder's contract: checked before any work, written through a staging folder,
and file names derived from input kept to a safe set inside it.

- :func:`check_out`: ``--out`` must be a folder that exists or can be created, and be
  writable; a file, or a read-only parent, is bad input (before any computation).
- :func:`staged`: the command writes into a hidden staging folder inside ``--out``; when it
  completes every file moves into place (``os.replace``, atomic per file), and when it fails
  or is interrupted the staging folder is removed, with ``--out`` itself if this call created
  it. A reader never sees a half-written file.
- :func:`safe_name`: a file-name stem from input (a scenario's name): letters, digits and
  ``._-`` only, no leading dot, at most :data:`MAX_NAME` characters, with a short hash of
  the original appended whenever anything was changed, so two names stay two files.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["MAX_NAME", "OutputError", "check_out", "safe_name", "staged"]

MAX_NAME = 80
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
_STAGE_PREFIX = ".torqueshape-staging-"


class OutputError(ValueError):
    """An output folder that cannot be written: named, with why."""


def safe_name(name: str) -> str:
    """``name`` reduced to ``[A-Za-z0-9._-]``, no leading dot or dash, at most
    :data:`MAX_NAME` characters; a changed name ends in ``-`` and 8 hex digits of the
    original's SHA-256, so distinct names stay distinct."""
    clean = _UNSAFE.sub("_", name).lstrip(".-") or "unnamed"
    if clean == name and len(name) <= MAX_NAME:
        return name
    tag = hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    return f"{clean[:MAX_NAME - 9]}-{tag}"


def check_out(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """``path`` as the output folder, or :class:`OutputError`: a file, a parent that is a
    file, or no write access where the folder is or would be created."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{option} {out}: is a file, not a folder")
    base = out
    while not base.exists():
        if base.parent == base:
            break
        base = base.parent
    if base.exists() and not base.is_dir():
        raise OutputError(f"{option} {out}: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {out}: {base} is not writable")
    return out


@contextmanager
def staged(out: Path) -> Iterator[Path]:
    """A staging folder inside ``out`` to write into; its files move into ``out`` (keeping
    their relative paths) when the block completes, and nothing of it stays when the block
    raises (an interrupt included)."""
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=_STAGE_PREFIX, dir=out))
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        if created and not any(out.iterdir()):
            out.rmdir()
        raise
    try:
        for src in sorted(p for p in stage.rglob("*") if p.is_file()):
            dst = out / src.relative_to(stage)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
