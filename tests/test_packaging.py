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
