"""Noise schedules and closed-form Gaussian diffusion quantities for per-position levels.

Levels are integers in ``[0, K]``: level 0 is clean data and level ``K`` is (nearly) pure
noise. Every function broadcasts a level tensor ``levels: LongTensor[*B, T]`` against a
trajectory ``x: [*B, T, D]``, so each position of a plan can sit at its own noise level.
"""
from __future__ import annotations

import math

import torch
from torch import nn


def cosine_beta_schedule(num_steps: int, s: float = 0.008) -> torch.Tensor:
    """Diffuser's cosine schedule (Nichol & Dhariwal, 2021): betas ``[K]`` in ``(0, 0.999]``.

    Examples:
        >>> from torchrl_tdp.diffusion import cosine_beta_schedule
        >>> cosine_beta_schedule(4)
        tensor([0.1530, 0.4170, 0.7079, 0.9990])
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    steps = num_steps + 1
    t = torch.linspace(0, steps, steps, dtype=torch.float64)
    alphas_cumprod = torch.cos(((t / steps) + s) / (1 + s) * math.pi * 0.5) ** 2
    alphas_cumprod = alphas_cumprod / alphas_cumprod[0]
    betas = 1 - (alphas_cumprod[1:] / alphas_cumprod[:-1])
    return betas.clamp(max=0.999).to(torch.float32)


class DiffusionSchedule(nn.Module):
    """Tables of a K-step Gaussian diffusion, indexed by level ``0..K``.

    ``alphas_cumprod[0] == 1`` (clean) and ``alphas_cumprod[k] = prod_{j<=k} (1 - beta_j)``.
    Stored as buffers so the schedule moves with ``.to(device)`` and is saved with a model.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.diffusion import DiffusionSchedule
        >>> schedule = DiffusionSchedule(20)
        >>> schedule.alphas_cumprod.shape, float(schedule.alphas_cumprod[0])
        (torch.Size([21]), 1.0)
        >>> x0, noise = torch.zeros(2, 8, 3), torch.randn(2, 8, 3)
        >>> levels = torch.arange(8).expand(2, 8)      # one noise level per position
        >>> schedule.q_sample(x0, levels, noise).shape
        torch.Size([2, 8, 3])
    """

    def __init__(self, num_steps: int, betas: torch.Tensor | None = None):
        super().__init__()
        betas = cosine_beta_schedule(num_steps) if betas is None else betas.float()
        if betas.shape != (num_steps,):
            raise ValueError(f"betas must have shape ({num_steps},), got {tuple(betas.shape)}")
        self.num_steps = num_steps
        alphas_cumprod = torch.cumprod(1 - betas.double(), 0)
        self.register_buffer("betas", torch.cat([betas.new_zeros(1), betas]))
        self.register_buffer(
            "alphas_cumprod", torch.cat([alphas_cumprod.new_ones(1), alphas_cumprod]).float()
        )

    def _gather(self, table: torch.Tensor, levels: torch.Tensor, validate: bool = True) -> torch.Tensor:
        if levels.dtype not in (torch.int64, torch.int32):
            raise TypeError(f"levels must be an integer tensor, got {levels.dtype}")
        if validate and levels.numel() and (int(levels.min()) < 0 or int(levels.max()) > self.num_steps):
            raise ValueError(f"levels must lie in [0, {self.num_steps}]")
        return table[levels].unsqueeze(-1)

    # ``validate=False`` skips the range checks (host syncs) for levels known to be valid,
    # e.g. a planner's precomputed schedules.
    def q_sample(self, x0: torch.Tensor, levels: torch.Tensor, noise: torch.Tensor, validate: bool = True) -> torch.Tensor:
        """Forward noising ``x_l = sqrt(abar_l) x0 + sqrt(1 - abar_l) noise`` per position."""
        abar = self._gather(self.alphas_cumprod, levels, validate)
        return abar.sqrt() * x0 + (1 - abar).sqrt() * noise

    def renoise(
        self, x: torch.Tensor, levels: torch.Tensor, new_levels: torch.Tensor, noise: torch.Tensor, validate: bool = True
    ) -> torch.Tensor:
        """Forward noising from ``levels`` to ``new_levels >= levels`` per position:
        ``x_l' = sqrt(abar_l' / abar_l) x_l + sqrt(1 - abar_l' / abar_l) noise``."""
        if validate and bool((new_levels < levels).any()):
            raise ValueError("new_levels must not be below levels: renoising only adds noise")
        ratio = self._gather(self.alphas_cumprod, new_levels, validate) / self._gather(self.alphas_cumprod, levels, validate)
        return ratio.sqrt() * x + (1 - ratio).clamp(min=0).sqrt() * noise

    def predict_x0(self, x: torch.Tensor, levels: torch.Tensor, eps: torch.Tensor, validate: bool = True) -> torch.Tensor:
        """Invert ``q_sample`` given a noise estimate; positions at level 0 are returned as is."""
        abar = self._gather(self.alphas_cumprod, levels, validate)
        return (x - (1 - abar).sqrt() * eps) / abar.sqrt()

    def predict_eps(self, x: torch.Tensor, levels: torch.Tensor, x0: torch.Tensor, validate: bool = True) -> torch.Tensor:
        """Noise implied by ``x`` and a clean estimate; zero at level 0."""
        abar = self._gather(self.alphas_cumprod, levels, validate)
        return (x - abar.sqrt() * x0) / (1 - abar).sqrt().clamp(min=1e-12)

    def posterior(
        self, x0: torch.Tensor, x: torch.Tensor, levels: torch.Tensor, next_levels: torch.Tensor, validate: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and variance of ``q(x_{l'} | x_l, x0)`` for any ``l' <= l`` per position.

        With ``l' = l - 1`` this is the DDPM posterior
        ``mean = b_l sqrt(abar_{l-1})/(1-abar_l) x0 + sqrt(a_l)(1-abar_{l-1})/(1-abar_l) x_l``,
        ``var = b_l (1-abar_{l-1})/(1-abar_l)``; larger jumps give the strided posterior.
        Positions with ``l' == l`` keep ``x`` with zero variance. Shapes: mean ``[*B, T, D]``,
        variance ``[*B, T, 1]``.
        """
        if validate and bool((next_levels > levels).any()):
            raise ValueError("next_levels must not exceed levels")
        abar = self._gather(self.alphas_cumprod, levels, validate)
        abar_next = self._gather(self.alphas_cumprod, next_levels, validate)
        moving = (next_levels < levels).unsqueeze(-1)
        denom = torch.where(moving, 1 - abar, torch.ones_like(abar))
        beta_jump = 1 - abar / abar_next
        coef_x0 = abar_next.sqrt() * beta_jump / denom
        coef_x = (abar / abar_next).sqrt() * (1 - abar_next) / denom
        mean = torch.where(moving, coef_x0 * x0 + coef_x * x, x)
        var = torch.where(moving, beta_jump * (1 - abar_next) / denom, torch.zeros_like(abar))
        return mean, var.clamp(min=0)
