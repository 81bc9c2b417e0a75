"""Console entry point ``tdp-generate``: make the datasets of this project (package code, so it
works from any install). The train / evaluate / demo recipes are scripts of a source checkout,
as TorchRL's own are: ``python sota-implementations/tdp/train.py``."""
from __future__ import annotations


def generate() -> None:
    from torchrl_tdp.data.generate import main

    main()
