"""Reading a TOML input file, with every way it can be wrong said in one short reason.

Every file reader of the toolkit (parameters, scenarios, controller settings, sensors) goes
through :func:`load_toml_file`, and turns a :class:`TomlFileError` into its own error naming
the file, so the CLI's one-line ``error:`` is the same for all of them.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any

__all__ = ["TomlFileError", "load_toml_file"]

_BOM = b"\xef\xbb\xbf"


class TomlFileError(ValueError):
    """Why a file could not be read as TOML (``reason``; the caller names the file)."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


def load_toml_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The file's table, or :class:`TomlFileError`: no such file, a folder, unreadable, a
    byte-order mark, not UTF-8 (binary), or not TOML."""
    p = Path(path)
    if not p.exists():
        raise TomlFileError("no such file")
    if p.is_dir():
        raise TomlFileError("is a folder, not a file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise TomlFileError(f"cannot be read ({exc.strerror or exc})") from None
    if data.startswith(_BOM):
        raise TomlFileError("starts with a byte-order mark: save it as UTF-8 without one")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TomlFileError(f"is not UTF-8 text (byte {exc.start})") from None
    if "\x00" in text:
        raise TomlFileError("is not text (it holds NUL bytes)")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TomlFileError(f"not valid TOML: {exc}") from None
