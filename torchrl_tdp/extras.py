"""Optional dependencies: which extra of ``pyproject.toml`` brings each one, and a one-line error
naming it when a feature needs a module that is not installed.

The core (planners, losses, networks, data tensors, envs, evaluation, the zoo) imports none of
them at import time; the features that need one call :func:`require` where they start.
"""
from __future__ import annotations

import importlib
from types import ModuleType

EXTRA_OF = {"minari": "minari", "h5py": "minari", "huggingface_hub": "minari", "gymnasium_robotics": "robotics",
            "omegaconf": "recipes", "hydra": "recipes", "wandb": "recipes", "matplotlib": "recipes"}


class MissingExtra(ImportError):
    """A feature needs an optional dependency that is not installed; the message names the extra."""


def require(*modules: str, feature: str) -> list[ModuleType]:
    """Import ``modules`` (top-level names of :data:`EXTRA_OF`) or raise :class:`MissingExtra`
    naming every missing one's extra in one line.

    Examples:
        >>> import math
        >>> require("math", feature="arithmetic")[0] is math
        True
        >>> EXTRA_OF["gymnasium_robotics"]
        'robotics'
    """
    loaded, missing = [], []
    for name in modules:
        try:
            loaded.append(importlib.import_module(name))
        except ModuleNotFoundError as err:
            if err.name != name.split(".")[0]:
                raise  # the module is there but one of its own imports is not: not a missing extra
            missing.append(name)
    if missing:
        extras = sorted({EXTRA_OF.get(name, name) for name in missing})
        raise MissingExtra(f"{feature} needs {', '.join(missing)} (not installed): "
                           f"pip install 'torchrl_tdp[{','.join(extras)}]'")
    return loaded
