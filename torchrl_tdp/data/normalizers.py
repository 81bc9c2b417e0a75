"""Per-dimension normalizers fitted on a dataset and saved with checkpoints: affine ones
(:class:`Normalizer`) and Decision Diffuser's marginal-CDF one (:class:`CDFNormalizer`)."""
from __future__ import annotations

from typing import Any

import torch
from torch import nn

AFFINE_KINDS = ("gaussian", "limits")
NORMALIZER_KINDS = (*AFFINE_KINDS, "cdf")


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
        if kind not in AFFINE_KINDS:
            raise ValueError(f"unknown affine normalizer {kind!r}: expected one of {AFFINE_KINDS}")
        if loc.shape != scale.shape or loc.dim() != 1:
            raise ValueError(f"loc and scale must be 1-D of equal size, got {tuple(loc.shape)}, {tuple(scale.shape)}")
        self.kind = kind
        self.register_buffer("loc", loc.float().clone())
        self.register_buffer("scale", scale.float().clone())

    @classmethod
    def fit(cls, data: torch.Tensor, kind: str = "gaussian", eps: float = 1e-6) -> "Normalizer":
        """Fit on ``data [N, dim]`` (any leading dims are flattened)."""
        data = _flat_finite(data)
        if kind == "gaussian":
            loc, scale = data.mean(0), data.std(0, unbiased=False)
        elif kind == "limits":
            lo, hi = data.min(0).values, data.max(0).values
            loc, scale = (hi + lo) / 2, (hi - lo) / 2
        else:
            raise ValueError(f"unknown affine normalizer {kind!r}: expected one of {AFFINE_KINDS}")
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

    def state(self) -> dict[str, Any]:
        """What a checkpoint stores: ``{"kind", "loc", "scale"}`` (:func:`normalizer_from_state` rebuilds it)."""
        return {"kind": self.kind, "loc": self.loc, "scale": self.scale}


class CDFNormalizer(nn.Module):
    """Decision Diffuser's ``CDFNormalizer``: each dimension through its empirical marginal CDF
    ``F``, ``normalize(x) = 2 F(clamp(x, min, max)) - 1`` in ``[-1, 1]``; ``unnormalize``
    inverts it after clamping to ``F``'s range, so a plan outside ``[-1, 1]`` maps to the
    data's extremes.

    ``F`` is the piecewise-linear interpolation of ``(x_j, F(x_j))`` over ``knots`` values
    ``x_j`` at evenly spaced ranks of the sorted data (Decision Diffuser interpolates over every
    distinct value: with 2048 knots ``F`` differs from it by at most 1/2048 between knots).
    Buffers ``values`` and ``probs`` (``[dim, knots]``, nondecreasing along the knots; a
    dimension with fewer distinct values repeats its last knot) are in the ``state_dict``. A
    constant dimension normalizes to 0 and unnormalizes to its constant.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.data import CDFNormalizer
        >>> norm = CDFNormalizer.fit(torch.tensor([[0.0], [1.0], [2.0], [3.0]]))
        >>> norm.normalize(torch.tensor([[1.0], [2.5], [9.0]])).squeeze(-1)   # 2 F(x) - 1, clamped
        tensor([0.0000, 0.7500, 1.0000])
        >>> norm.unnormalize(torch.tensor([[0.0], [2.0]])).squeeze(-1)
        tensor([1., 3.])
    """

    kind = "cdf"

    def __init__(self, values: torch.Tensor, probs: torch.Tensor):
        super().__init__()
        if values.shape != probs.shape or values.dim() != 2 or values.shape[1] < 2:
            raise ValueError(f"values and probs must be [dim, knots >= 2] of equal shape, got "
                             f"{tuple(values.shape)}, {tuple(probs.shape)}")
        if bool((values.diff(dim=1) < 0).any() or (probs.diff(dim=1) < 0).any()):
            raise ValueError("CDF knots must be nondecreasing in value and probability")
        self.register_buffer("values", values.float().clone())
        self.register_buffer("probs", probs.float().clone())

    @classmethod
    def fit(cls, data: torch.Tensor, knots: int = 2048) -> "CDFNormalizer":
        """Fit on ``data [N, dim]`` (any leading dims are flattened); ``F(x)`` is the share of data ``<= x``."""
        if knots < 2:
            raise ValueError(f"a CDF normalizer needs knots >= 2, got {knots}")
        data = _flat_finite(data)
        n = data.shape[0]
        ranks = torch.linspace(0, n - 1, min(knots, n)).round().long()
        values, probs = [], []
        for column in data.sort(dim=0).values.T.contiguous():
            v = torch.unique(column[ranks])
            p = torch.searchsorted(column, v, right=True).double() / n
            if v.numel() == 1:  # constant: both knots at the middle, so it normalizes to 0
                v, p = v.repeat(2), torch.full((2,), 0.5, dtype=torch.float64)
            pad = knots - v.numel()
            values.append(torch.cat([v, v[-1:].repeat(pad)]))
            probs.append(torch.cat([p, p[-1:].repeat(pad)]))
        return cls(torch.stack(values), torch.stack(probs))

    @property
    def dim(self) -> int:
        """The size of the last dimension it normalizes."""
        return self.values.shape[0]

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """``2 F(x) - 1`` per dimension of the last axis, ``x`` clamped to the data's range first."""
        return 2 * _interpolate(x, self.values, self.probs) - 1

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """``F^-1((x + 1) / 2)`` per dimension, the probability clamped to ``F``'s range first."""
        return _interpolate((x + 1) / 2, self.probs, self.values)

    def state(self) -> dict[str, Any]:
        """What a checkpoint stores: ``{"kind", "values", "probs"}`` (:func:`normalizer_from_state` rebuilds it)."""
        return {"kind": self.kind, "values": self.values, "probs": self.probs}

    def extra_repr(self) -> str:
        return f"kind=cdf, dim={self.dim}, knots={self.values.shape[1]}"


def _flat_finite(data: torch.Tensor) -> torch.Tensor:
    data = data.reshape(-1, data.shape[-1]).double()
    if not bool(torch.isfinite(data).all()):
        raise ValueError("cannot fit a normalizer on data containing NaN or infinite values")
    return data


def _interpolate(x: torch.Tensor, xs: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
    """Per last-axis dimension ``d``, the piecewise-linear map through ``(xs[d], ys[d])``
    (``[dim, knots]``, nondecreasing) at ``x [..., dim]``, clamped to the knots' range."""
    if x.shape[-1] != xs.shape[0]:
        raise ValueError(f"a CDF normalizer of {xs.shape[0]} dims got values whose last dim is {x.shape[-1]}")
    flat = x.reshape(-1, xs.shape[0]).T.to(xs.dtype)
    flat = flat.clamp(xs[:, :1], xs[:, -1:]).contiguous()
    hi = torch.searchsorted(xs, flat, right=True).clamp(1, xs.shape[1] - 1)
    x0, x1, y0, y1 = xs.gather(1, hi - 1), xs.gather(1, hi), ys.gather(1, hi - 1), ys.gather(1, hi)
    t = ((flat - x0) / (x1 - x0).clamp(min=1e-12)).clamp(0, 1)
    return (y0 + t * (y1 - y0)).T.reshape(x.shape).to(x.dtype)


DataNormalizer = Normalizer | CDFNormalizer
"""Either normalizer: both have ``normalize``, ``unnormalize``, ``dim``, ``kind`` and ``state``."""


def fit_normalizer(data: torch.Tensor, kind: str = "gaussian") -> DataNormalizer:
    """The normalizer of ``kind`` (``gaussian``, ``limits`` or ``cdf``) fitted on ``data [N, dim]``.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.data import fit_normalizer
        >>> fit_normalizer(torch.randn(100, 3), "cdf")
        CDFNormalizer(kind=cdf, dim=3, knots=2048)
    """
    if kind == "cdf":
        return CDFNormalizer.fit(data)
    if kind not in AFFINE_KINDS:
        raise ValueError(f"unknown normalizer {kind!r}: expected one of {NORMALIZER_KINDS}")
    return Normalizer.fit(data, kind)


def normalizer_from_state(state: dict[str, Any]) -> DataNormalizer:
    """The normalizer a checkpoint stored with ``state()``.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.data import Normalizer, normalizer_from_state
        >>> normalizer_from_state(Normalizer(torch.zeros(2), torch.ones(2)).state())
        Normalizer(kind=gaussian, dim=2)
    """
    kind = state.get("kind")
    if kind == "cdf":
        return CDFNormalizer(state["values"], state["probs"])
    if kind not in AFFINE_KINDS:
        raise ValueError(f"a checkpoint's normalizer has unknown kind {kind!r}: expected one of {NORMALIZER_KINDS}")
    return Normalizer(state["loc"], state["scale"], kind)
