"""Input checks shared by the losses: every bad batch fails with a message naming the problem."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

COLLECTOR_MASK = ("collector", "mask")  # written by torchrl's SliceSampler(pad_output=True)
REDUCTIONS = ("mean", "sum", "none")


def get_checked(
    tensordict: TensorDictBase,
    key: NestedKey,
    *,
    name: str,
    last_dim: int | None = None,
    ndim: int | None = None,
    finite: bool = True,
) -> torch.Tensor:
    """``tensordict[key]`` after checking presence, rank, last dimension and (``finite``, one
    host sync) finiteness. ``ndim`` is the least number of dims (``[*B, H, D]`` has ``len(B) + 2``)."""
    if key not in tensordict.keys(include_nested=True):
        raise KeyError(
            f"{name} key {key!r} is missing from the batch (keys: {sorted(map(str, tensordict.keys(True, True)))}); "
            f"rename it with loss.set_keys({name}=...)"
        )
    value = tensordict.get(key)
    if ndim is not None and value.dim() < ndim:
        raise ValueError(f"{name} {key!r} must have at least {ndim} dims [*batch, horizon, ...], got shape {tuple(value.shape)}")
    if last_dim is not None and value.shape[-1] != last_dim:
        raise ValueError(f"{name} {key!r} has last dimension {value.shape[-1]}, expected {last_dim}")
    if finite and value.is_floating_point() and not bool(torch.isfinite(value).all()):
        raise ValueError(f"{name} {key!r} contains NaN or infinite values")
    return value


def segment_mask(tensordict: TensorDictBase, key: NestedKey, shape: torch.Size) -> torch.Tensor:
    """Validity mask ``[*B, H]`` (``True`` where a step is real), read from ``key`` or else from
    torchrl's ``("collector", "mask")``; all-valid when neither is present."""
    keys = tensordict.keys(include_nested=True)
    if key not in keys:
        if COLLECTOR_MASK not in keys:
            return torch.ones(shape, dtype=torch.bool, device=tensordict.device)
        key = COLLECTOR_MASK
    mask = tensordict.get(key)
    if mask.shape[-1:] == (1,) and mask.dim() == len(shape) + 1:
        mask = mask.squeeze(-1)
    if mask.shape != shape:
        raise ValueError(f"mask {key!r} must have shape {tuple(shape)}, got {tuple(mask.shape)}")
    return mask.bool()
