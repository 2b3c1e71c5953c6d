"""Write the API reference's pages, one per layer, every module in it:
``python docs/api/generate.py`` (``tests/test_docs.py`` checks that none is missing)."""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
TITLES = {
    "core": "Core: errors, output, compiled Functions, units, settings",
    "plant": "Plant: the full-order nonlinear driveline",
    "reduced": "Reduced model: linearization, reduction, discretization, export",
    "estimation": "Estimation: what a controller knows, from the sensors",
    "controllers": "Controllers",
    "experiments": "Experiments: scenarios, harness, metrics, studies, CLI",
}


def page(layer: str, title: str) -> str:
    text = f"{title}\n{'=' * len(title)}\n\n.. automodule:: torqueshape.{layer}\n\n"
    for path in sorted((ROOT / layer).glob("*.py")):
        if path.stem != "__init__":
            heading = f"``torqueshape.{layer}.{path.stem}``"
            text += (f"{heading}\n{'-' * len(heading)}\n\n"
                     f".. automodule:: torqueshape.{layer}.{path.stem}\n\n")
    return text


if __name__ == "__main__":
    for layer, title in TITLES.items():
        (HERE / f"{layer}.rst").write_text(page(layer, title))
