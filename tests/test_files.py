"""Atomic writes and folder locks (torchrl_tdp.files): a failed write keeps the previous file and
says why; a lock ends with its process."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _in_child(code: str, tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)


def test_a_write_past_the_file_size_limit_keeps_the_old_file_and_names_the_limit(tmp_path):
    target = tmp_path / "checkpoint.pt"
    target.write_bytes(b"old")
    code = (
        "import resource, torch; from torchrl_tdp.checkpoint import save_checkpoint; "
        "resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096)); "
        "save_checkpoint('checkpoint.pt', {'step': 1, 'config': {}, 'obs_dim': 1, 'action_dim': 1, "
        "'models': {'w': torch.zeros(10000)}, 'normalizers': {}})"
    )
    out = _in_child(code, tmp_path)
    assert out.returncode != 0
    assert "file size limit (ulimit -f)" in out.stderr and "checkpoint.pt" in out.stderr
    assert "enforce fail" not in out.stderr
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_a_folder_lock_ends_with_its_process(tmp_path):
    from torchrl_tdp.files import FolderLock

    holder = subprocess.Popen([sys.executable, "-c", "import sys; from torchrl_tdp.files import FolderLock; "
                               f"lock = FolderLock({str(tmp_path)!r}).__enter__(); print('held', flush=True); "
                               "sys.stdin.read()"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert holder.stdout.readline().strip() == "held"
    assert FolderLock.is_held(tmp_path)
    with pytest.raises(RuntimeError, match="in use by another run"):
        with FolderLock(tmp_path):
            pass
    holder.kill()  # killed, not released: the OS frees the lock
    holder.wait()
    with FolderLock(tmp_path):
        pass
