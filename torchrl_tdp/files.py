"""Files that survive a killed writer and a second process: atomic writes and folder locks.

A core module (no optional dependency). Checkpoints, evaluation results, rounds and the zoo
manifest are written through :func:`atomic_write`; training and evaluation runs hold their folder
with :class:`FolderLock`, an OS lock (``filelock``, which torch already depends on): the OS
releases it when its process ends or is killed, so a lock never goes stale, whatever pid a
leftover lock file may name.
"""
from __future__ import annotations

import errno
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout

SPACE_ERRORS = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "the disk quota is exhausted",
                errno.EFBIG: "the file size limit (ulimit -f) is reached"}


def atomic_write(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder, fsynced, then
    renamed over ``path``: a killed or failed writer leaves the previous file (or none), never
    half of one. A write that fails for lack of space raises ``OSError`` saying so."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp's 0600 would make the file private to its writer
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError) and err.errno in SPACE_ERRORS:
            raise OSError(err.errno, f"could not write {path} ({len(data)} bytes): {SPACE_ERRORS[err.errno]}; "
                                     f"free space there or write elsewhere (the previous {path.name}, if any, "
                                     "is unchanged)") from err
        raise
    return path


def write_json_atomic(path: str | Path, payload: Any, **dump_kwargs: Any) -> Path:
    """``payload`` as JSON (indent 2 unless ``dump_kwargs`` say otherwise), written atomically."""
    return atomic_write(path, (json.dumps(payload, **{"indent": 2, **dump_kwargs}) + "\n").encode())


def as_json(value: Any) -> Any:
    """``value`` as it reads back from a JSON file (keys sorted, tuples as lists, other objects as
    their ``str``): what a saved key is compared with.

    Examples:
        >>> as_json({"b": (1, 2), "a": 1.5})
        {'a': 1.5, 'b': [1, 2]}
    """
    return json.loads(json.dumps(value, sort_keys=True, default=str))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


class FolderLock:
    """``folder/.lock`` held for the life of a ``with`` block: a second holder, in this process
    or another, is refused at once with a ``RuntimeError`` naming the folder and ``what`` holds it.

    Examples:
        >>> import tempfile
        >>> folder = tempfile.mkdtemp()
        >>> with FolderLock(folder, "training run"):
        ...     FolderLock.is_held(folder)
        True
        >>> FolderLock.is_held(folder)
        False
    """

    def __init__(self, folder: str | Path, what: str = "run"):
        self.folder, self.what = Path(folder), what
        self._lock = FileLock(self.folder / ".lock", timeout=0)

    def __enter__(self) -> FolderLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        try:
            self._lock.acquire()
        except Timeout:
            raise RuntimeError(f"{self.folder} is in use by another {self.what} (a live process holds "
                               f"{self._lock.lock_file}): wait for it to finish, or use another folder") from None
        return self

    def __exit__(self, *exc) -> None:
        self._lock.release()

    @staticmethod
    def is_held(folder: str | Path) -> bool:
        """Whether a live process (this one included) holds ``folder``'s lock now."""
        if not (Path(folder) / ".lock").exists():
            return False
        probe = FileLock(Path(folder) / ".lock", timeout=0)
        try:
            probe.acquire()
        except Timeout:
            return True
        probe.release()
        return False
