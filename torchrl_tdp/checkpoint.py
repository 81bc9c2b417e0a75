"""Training checkpoints: one bundle (weights, EMA, optimizer, normalizers, config, step, versions).

Written atomically (a temporary file renamed over the target), so a killed run never leaves a
half-written "latest" checkpoint; read with ``torch.load(weights_only=True)``. Each bundle carries
a sha256 of its content (every tensor's bytes and every value, by key), checked on load, so a
file with flipped bytes is refused rather than run.
"""
from __future__ import annotations

import hashlib
import io
import warnings
from pathlib import Path
from typing import Any

import torch

from torchrl_tdp.files import atomic_write

FORMAT = "torchrl_tdp/checkpoint/v1"
REQUIRED = ("format", "step", "config", "obs_dim", "action_dim", "models", "normalizers")


def library_versions() -> dict[str, str]:
    import tensordict
    import torchrl

    import torchrl_tdp

    return {"torch": str(torch.__version__), "torchrl": str(torchrl.__version__), "tensordict": str(tensordict.__version__),
            "torchrl_tdp": torchrl_tdp.__version__}


def content_digest(obj: Any) -> str:
    """sha256 of a bundle's content: tensors by dtype, shape and bytes; other values by ``repr``."""
    digest = hashlib.sha256()

    def visit(value: Any, key: str) -> None:
        if isinstance(value, dict):
            for k in sorted(value, key=str):
                visit(value[k], f"{key}/{k}")
        elif isinstance(value, (list, tuple)):
            for i, item in enumerate(value):
                visit(item, f"{key}[{i}]")
        elif isinstance(value, torch.Tensor):
            t = value.detach().cpu().contiguous().reshape(-1)
            digest.update(f"{key}|{t.dtype}|{tuple(t.shape)}|".encode())
            digest.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        else:
            digest.update(f"{key}|{value!r}|".encode())

    visit(obj, "")
    return digest.hexdigest()


def save_checkpoint(path: str | Path, bundle: dict[str, Any]) -> Path:
    """Atomically write ``bundle`` (plain containers of tensors and primitives) to ``path``."""
    path = Path(path)
    missing = [k for k in REQUIRED if k not in bundle and k != "format"]
    if missing:
        raise KeyError(f"checkpoint bundle is missing {missing}")
    bundle = {"format": FORMAT, "versions": library_versions(), **bundle}
    bundle["sha256"] = content_digest(bundle)
    buffer = io.BytesIO()  # serialized first: a failed file write then raises its own OSError (e.g. no space)
    torch.save(bundle, buffer)
    return atomic_write(path, buffer.getvalue())


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and validate a bundle written by :func:`save_checkpoint`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        bundle = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for truncated or foreign files
        raise ValueError(f"checkpoint {path} is corrupted or not a torchrl_tdp checkpoint: {err}") from err
    if not isinstance(bundle, dict) or bundle.get("format") != FORMAT:
        raise ValueError(f"{path} is not a torchrl_tdp checkpoint (format {bundle.get('format') if isinstance(bundle, dict) else type(bundle)})")
    missing = [k for k in REQUIRED if k not in bundle]
    if missing:
        raise ValueError(f"checkpoint {path} is incomplete: missing {missing}")
    expected = bundle.pop("sha256", None)
    if expected is None:
        warnings.warn(f"checkpoint {path} has no checksum (written before torchrl_tdp checked them): not verified")
    elif content_digest(bundle) != expected:
        raise ValueError(f"checkpoint {path} is corrupted: its content does not match its sha256")
    return bundle


def check_dimensions(bundle: dict[str, Any], obs_dim: int, action_dim: int, where: str = "the environment") -> None:
    """Refuse a checkpoint trained on other observation/action sizes than ``where`` has."""
    if (bundle["obs_dim"], bundle["action_dim"]) != (obs_dim, action_dim):
        raise ValueError(
            f"checkpoint was trained on observations of size {bundle['obs_dim']} and actions of size "
            f"{bundle['action_dim']}, but {where} has observations of size {obs_dim} and actions of size {action_dim}"
        )


def check_dataset(bundle: dict[str, Any], path: str | Path, dataset_id: str, fingerprint: str,
                  allow_other: bool = False) -> None:
    """Refuse to continue a checkpoint trained on another dataset (id or content fingerprint)
    unless ``allow_other`` (``train.allow_other_dataset``: fine-tuning on it)."""
    trained_on = (bundle.get("dataset_id"), bundle.get("dataset_fingerprint"))
    if trained_on != (dataset_id, fingerprint) and not allow_other:
        raise ValueError(
            f"checkpoint {path} was trained on {trained_on[0]} (fingerprint {trained_on[1]}), not on "
            f"{dataset_id} (fingerprint {fingerprint}): use another run_dir, or train.allow_other_dataset=true "
            "to fine-tune on it"
        )
