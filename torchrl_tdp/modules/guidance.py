"""Classifier-free guidance (Ho & Salimans, 2022) as a network: Decision Diffuser's sampler."""
from __future__ import annotations

import torch
from torch import nn


class ClassifierFreeGuidance(nn.Module):
    """``(x [B, T, D], levels [B, T]) -> out_null + weight * (out_cond - out_null)``.

    Wraps a denoiser trained with condition dropout (``TemporalUnet(condition_dim=C)`` and
    ``TemporalDiffusionLoss(condition_dropout=p)``): both passes run as one call on the doubled
    batch. ``weight = 1`` is the conditional model, ``0`` the unconditional one. The output is
    combined as the network predicts it (noise or clean plan: the two are affine in each other
    at a given ``x`` and level, so the combination is the same guidance). Any planner runs it as
    its denoiser (``DecisionDiffuserPlanner`` does; so can ``TemporalDiffusionPlanner``).

    Args:
        denoiser: ``(x, levels, condition [B, C], condition_mask [B]) -> out``.
        condition: the condition every plan is sampled with, ``[C]`` (e.g. the target return,
            scaled as in training).
        weight: the guidance weight ``w`` (Decision Diffuser: 1.2).

    Examples:
        >>> import torch
        >>> from torchrl_tdp.modules import ClassifierFreeGuidance, TemporalUnet
        >>> denoiser = TemporalUnet(3, 4, dim=8, dim_mults=(1, 2), condition_dim=1)
        >>> guided = ClassifierFreeGuidance(denoiser, condition=torch.tensor([0.9]), weight=1.2)
        >>> guided(torch.randn(2, 4, 3), torch.full((2, 4), 4)).shape
        torch.Size([2, 4, 3])
    """

    def __init__(self, denoiser: nn.Module, condition: torch.Tensor, weight: float = 1.2):
        super().__init__()
        self.denoiser = denoiser
        self.weight = float(weight)
        self.register_buffer("condition", torch.as_tensor(condition, dtype=torch.float32).reshape(-1))

    @property
    def encoder(self) -> nn.Module:
        """The wrapped denoiser's encoder (planners read its number of noise levels)."""
        return self.denoiser.encoder

    def forward(self, x: torch.Tensor, levels: torch.Tensor) -> torch.Tensor:
        batch = x.shape[0]
        condition = self.condition.expand(2 * batch, -1)
        mask = torch.arange(2 * batch, device=x.device) < batch  # first half conditioned, second null
        out = self.denoiser(torch.cat([x, x]), torch.cat([levels, levels]), condition, mask)
        conditioned, null = out[:batch], out[batch:]
        return null + self.weight * (conditioned - null)
