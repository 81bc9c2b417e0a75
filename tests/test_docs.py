"""The API reference's promises: every public name is in it, documented, with an Examples section
(the examples themselves run as doctests: ``--doctest-modules`` over ``torchrl_tdp``)."""
import importlib
import inspect
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "docs" / "reference"
PACKAGES = ["objectives", "planners", "modules", "diffusion", "data", "envs"]


def _documented() -> set[str]:
    """``module.name`` of every autoclass / autofunction / data entry of the reference pages."""
    names = set()
    for page in REFERENCE.glob("*.rst"):
        module = None
        for line in page.read_text().splitlines():
            if match := re.match(r"\.\. currentmodule:: (\S+)", line):
                module = match.group(1)
            elif match := re.match(r"\.\. (?:autoclass|autofunction|data):: (\S+)", line):
                names.add(f"{module}.{match.group(1)}")
    return names


def _public() -> list[tuple[str, object]]:
    out = [(f"torchrl_tdp.{name}", getattr(importlib.import_module("torchrl_tdp"), name))
           for name in ("load_planner", "load_trained")]
    for package in PACKAGES:
        module = importlib.import_module(f"torchrl_tdp.{package}")
        out += [(f"{module.__name__}.{name}", getattr(module, name)) for name in module.__all__]
    return out


def test_every_public_name_is_in_the_reference():
    missing = sorted({name for name, _ in _public()} - _documented())
    assert not missing, f"not in docs/reference/*.rst: {missing}"


def _resolve(qualname: str):
    module, _, name = qualname.rpartition(".")
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("qualname", sorted(q for q in _documented()
                                            if inspect.isclass(_resolve(q)) or inspect.isfunction(_resolve(q))))
def test_reference_entries_have_docstrings_with_examples(qualname):
    obj = _resolve(qualname)
    doc = inspect.getdoc(obj) or ""
    assert doc, f"{qualname} has no docstring"
    assert "Examples:" in doc and ">>>" in doc, f"{qualname}'s docstring has no Examples section"
    if inspect.isclass(obj):
        undocumented = []
        for key, member in vars(obj).items():
            function = {property: lambda m: m.fget, classmethod: lambda m: m.__func__,
                        staticmethod: lambda m: m.__func__}.get(type(member), lambda m: m)(member)
            # members torchrl adds at run time (LossModule.out_keys) are not ours
            ours = inspect.isfunction(function) and function.__module__.startswith("torchrl_tdp")
            if not key.startswith("_") and ours and not inspect.getdoc(function):
                undocumented.append(key)
        assert not undocumented, f"{qualname}: public members without a docstring: {undocumented}"
