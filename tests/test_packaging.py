"""The package as users install it: a wheel (not the editable checkout) imports, ships its data
files and its console script."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel_site(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", str(out),
                    str(ROOT)], check=True, capture_output=True)
    (wheel,) = out.glob("torchrl_tdp-*.whl")
    site = out / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site), str(wheel)],
                   check=True, capture_output=True)
    return site


def _run(site: Path, *cmd: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run(cmd, env=env, cwd=site, capture_output=True, text=True, timeout=300)


def test_wheel_imports_its_own_copy_with_data_files(wheel_site):
    code = (
        "import torchrl_tdp, json, pathlib; from torchrl_tdp.data.behavior import load_behavior_policy; "
        "root = pathlib.Path(torchrl_tdp.__file__).parent; print(root); "
        "print(len(list((root / 'data' / 'cards').glob('*.json')))); "
        "print(len(list((root / 'data' / 'policies').glob('*/manifest.json'))))"
    )
    out = _run(wheel_site, sys.executable, "-c", code)
    assert out.returncode == 0, out.stderr
    root, cards, manifests = out.stdout.split()
    assert root.startswith(str(wheel_site))  # not the checkout
    assert int(cards) >= 5 and int(manifests) == 3


def test_wheel_console_script_runs(wheel_site):
    out = _run(wheel_site, str(wheel_site / "bin" / "tdp-generate"), "--help")
    assert out.returncode == 0, out.stderr
    assert "pointmaze-umaze" in out.stdout


def test_no_core_module_imports_an_optional_dependency():
    """The core install has no extra: importing every core module must not pull one in (the recipes'
    ``runs`` and ``plots`` modules belong to the ``recipes`` extra)."""
    code = (
        "import importlib, pkgutil, sys, torchrl_tdp; "
        "skip = {'torchrl_tdp.runs', 'torchrl_tdp.plots'}; "
        "[importlib.import_module(m.name) for m in pkgutil.walk_packages(torchrl_tdp.__path__, 'torchrl_tdp.') "
        "if m.name not in skip]; "
        "from torchrl_tdp.extras import EXTRA_OF; print(sorted(n for n in EXTRA_OF if n in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[-2] == "[]"


def test_a_missing_extra_is_named_in_one_line(capsys, monkeypatch):
    from torchrl_tdp import cli

    monkeypatch.setitem(sys.modules, "minari", None)  # importing it now raises ModuleNotFoundError
    with pytest.raises(SystemExit) as exit_info:
        cli.generate(["hopper-medium"])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "MissingExtra" in err and "pip install 'torchrl_tdp[minari]'" in err
    monkeypatch.setenv("TDP_DEBUG", "1")
    from torchrl_tdp.extras import MissingExtra

    with pytest.raises(MissingExtra):  # the traceback, on request
        cli.generate(["hopper-medium"])


@pytest.mark.parametrize("flag", ["--max-steps", "--threads", "--episodes"])
def test_tdp_evaluate_refuses_sizes_below_one(flag, capsys):
    from torchrl_tdp import cli

    with pytest.raises(SystemExit) as exit_info:
        cli.evaluate(["hopper_medium-cpu-s0", flag, "0"])
    assert exit_info.value.code == 2 and f"{flag} must be >= 1, got 0" in capsys.readouterr().err
