"""Console entry points: ``tdp-train``, ``tdp-evaluate``, ``tdp-demo`` run the hydra recipes of
``sota-implementations/tdp`` (they need the source checkout, as torchrl's recipes do);
``tdp-generate`` makes datasets."""
from __future__ import annotations

import runpy
import sys
from pathlib import Path

RECIPES = Path(__file__).resolve().parents[1] / "sota-implementations" / "tdp"


def _run(script: str) -> None:
    path = RECIPES / script
    if not path.is_file():
        raise SystemExit(f"{path} not found: tdp-{path.stem} runs the recipes of a source checkout (pip install -e .)")
    sys.argv[0] = str(path)
    runpy.run_path(str(path), run_name="__main__")


def train() -> None:
    _run("train.py")


def evaluate() -> None:
    _run("evaluate.py")


def demo() -> None:
    _run("demo.py")


def generate() -> None:
    from torchrl_tdp.data.generate import main

    main()
