"""Per-dimension affine normalizers fitted on a dataset and saved with checkpoints."""
from __future__ import annotations

import torch
from torch import nn

NORMALIZER_KINDS = ("gaussian", "limits")


class Normalizer(nn.Module):
    """``normalize(x) = (x - loc) / scale`` over the last dimension; ``unnormalize`` inverts it.

    ``"gaussian"``: ``loc`` the mean, ``scale`` the standard deviation (Diffuser's
    GaussianNormalizer). ``"limits"``: maps ``[min, max]`` to ``[-1, 1]``. Constant dimensions
    get ``scale = 1``. ``loc`` and ``scale`` are buffers, so they are in the ``state_dict``.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.data import Normalizer
        >>> norm = Normalizer(loc=torch.tensor([1.0, -1.0]), scale=torch.tensor([2.0, 0.5]))
        >>> norm.normalize(torch.tensor([3.0, 0.0]))
        tensor([1., 2.])
        >>> norm.unnormalize(torch.tensor([1.0, 2.0]))
        tensor([3., 0.])
    """

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, kind: str = "gaussian"):
        super().__init__()
        if kind not in NORMALIZER_KINDS:
            raise ValueError(f"unknown normalizer {kind!r}: expected one of {NORMALIZER_KINDS}")
        if loc.shape != scale.shape or loc.dim() != 1:
            raise ValueError(f"loc and scale must be 1-D of equal size, got {tuple(loc.shape)}, {tuple(scale.shape)}")
        self.kind = kind
        self.register_buffer("loc", loc.float().clone())
        self.register_buffer("scale", scale.float().clone())

    @classmethod
    def fit(cls, data: torch.Tensor, kind: str = "gaussian", eps: float = 1e-6) -> "Normalizer":
        """Fit on ``data [N, dim]`` (any leading dims are flattened)."""
        data = data.reshape(-1, data.shape[-1]).double()
        if not bool(torch.isfinite(data).all()):
            raise ValueError("cannot fit a normalizer on data containing NaN or infinite values")
        if kind == "gaussian":
            loc, scale = data.mean(0), data.std(0, unbiased=False)
        elif kind == "limits":
            lo, hi = data.min(0).values, data.max(0).values
            loc, scale = (hi + lo) / 2, (hi - lo) / 2
        else:
            raise ValueError(f"unknown normalizer {kind!r}: expected one of {NORMALIZER_KINDS}")
        scale = torch.where(scale < eps, torch.ones_like(scale), scale)
        return cls(loc, scale, kind)

    @property
    def dim(self) -> int:
        """The size of the last dimension it normalizes."""
        return self.loc.numel()

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """``(x - loc) / scale`` over the last dimension."""
        return (x - self.loc) / self.scale

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """``x * scale + loc``, the inverse of :meth:`normalize`."""
        return x * self.scale + self.loc

    def extra_repr(self) -> str:
        return f"kind={self.kind}, dim={self.dim}"
