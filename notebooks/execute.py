"""Execute the design notebooks in place, storing their outputs: ``python notebooks/execute.py``.

The API reference renders the stored outputs (``docs/``); ``tests/test_notebooks.py`` executes
each notebook afresh, so a stored notebook that no longer runs fails the tests.
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent


def execute(path: Path, timeout_s: int = 1200) -> None:
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=timeout_s, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    tmp = path.with_suffix(".ipynb.tmp")
    nbformat.write(nb, tmp)
    tmp.replace(path)


def main() -> int:
    for path in sorted(HERE.glob("*.ipynb")):
        print(f"executing {path.name}", flush=True)
        execute(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
