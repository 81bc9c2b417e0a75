"""TemporalDiffusionLoss and ValueGuideLoss: denoising and value regression on noised plans."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from torchrl_tdp.diffusion import DiffusionSchedule, sample_training_levels
from torchrl_tdp.objectives.common import get_checked, segment_mask

PREDICTIONS = ("epsilon", "x0")


class _PlanLoss(LossModule):
    """Shared parts of the plan losses: reading ``[B, H]`` segments into ``x [B, H, D]`` and
    noising them with a training layout (first state kept clean)."""

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys: ``observation [B, H, obs]``, ``action [B, H, act]``, ``mask [B, H]``."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        mask: NestedKey = "mask"

    default_keys = _AcceptedKeys

    def __init__(
        self,
        schedule: DiffusionSchedule | int,
        obs_dim: int,
        action_dim: int,
        kappa: int,
        layout: str,
        uniform_prob: float,
        states_only: bool,
        positions_per_level: int | None,
    ):
        super().__init__()
        self.schedule = schedule if isinstance(schedule, DiffusionSchedule) else DiffusionSchedule(schedule)
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.states_only = states_only
        self.kappa = kappa
        self.layout = layout
        self.uniform_prob = uniform_prob
        self.positions_per_level = positions_per_level or (2 if states_only else 1)
        # validates the layout name now rather than at the first batch
        sample_training_levels(1, 1, self.schedule.num_steps, kappa, layout, uniform_prob)

    @property
    def transition_dim(self) -> int:
        return self.obs_dim + (0 if self.states_only else self.action_dim)

    def _read_plan(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Clean plans ``x0 [B, H, D]`` and the validity mask ``[B, H]``."""
        keys = self.tensor_keys
        obs = get_checked(tensordict, keys.observation, name="observation", last_dim=self.obs_dim, ndim=3)
        parts = [obs]
        if not self.states_only:
            act = get_checked(tensordict, keys.action, name="action", last_dim=self.action_dim, ndim=3)
            if act.shape[:2] != obs.shape[:2]:
                raise ValueError(f"action batch {tuple(act.shape[:2])} differs from observation {tuple(obs.shape[:2])}")
            parts.append(act)
        return torch.cat(parts, dim=-1), segment_mask(tensordict, keys.mask, obs.shape[:2])

    def _noised(self, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(x_noisy, levels, noise)`` with the first state overwritten by the clean one."""
        batch, horizon = x0.shape[:2]
        levels = sample_training_levels(
            batch, horizon, self.schedule.num_steps, self.kappa, self.layout, self.uniform_prob,
            self.positions_per_level,
        ).to(x0.device)
        noise = torch.randn_like(x0)
        x_noisy = self.schedule.q_sample(x0, levels, noise)
        x_noisy[:, 0, : self.obs_dim] = x0[:, 0, : self.obs_dim]
        return x_noisy, levels, noise


class TemporalDiffusionLoss(_PlanLoss):
    """Denoising loss of the temporal diffusion model (paper eq. 3).

    Each sample draws ``k ~ U{1..K}``; position ``i`` is noised at ``min(k + i*kappa, K)``
    (``layout="temporal"``), at ``k`` (``"uniform"``, Diffuser) or either (``"mixed"``). The first
    state is always clean (it is the conditioning). The network predicts the noise
    (``prediction="epsilon"``) or the clean plan (``"x0"``); the squared error is weighted by
    ``action_weight`` on the first action, by zero on the clean first state and on padded steps.
    With probability ``crop_prob`` a batch is cut to a random length ``1..H``, so the model also
    learns the short plans of triangular initial planning.

    Args:
        denoiser: network ``(x [B, T, D], levels [B, T]) -> [B, T, D]``.
        schedule: a :class:`DiffusionSchedule` or its number of steps ``K``.
        obs_dim, action_dim: sizes of ``observation`` and ``action``.

    Returns a tensordict with ``loss_diffusion`` and diagnostics ``first_step_error``,
    ``mean_level``, ``horizon``; ``first_step_error`` is the error on what a planner acts
    on: the first action, or ``s_{t+1}`` for states-only plans.
    """

    def __init__(
        self,
        denoiser: nn.Module,
        schedule: DiffusionSchedule | int,
        obs_dim: int,
        action_dim: int,
        *,
        kappa: int = 1,
        layout: str = "mixed",
        uniform_prob: float = 0.5,
        prediction: str = "epsilon",
        action_weight: float = 10.0,
        crop_prob: float = 0.25,
        states_only: bool = False,
        positions_per_level: int | None = None,
    ):
        super().__init__(schedule, obs_dim, action_dim, kappa, layout, uniform_prob, states_only, positions_per_level)
        if prediction not in PREDICTIONS:
            raise ValueError(f"unknown prediction {prediction!r}: expected one of {PREDICTIONS}")
        self.denoiser = denoiser
        self.prediction = prediction
        self.action_weight = action_weight
        self.crop_prob = crop_prob

    @property
    def in_keys(self):
        keys = self.tensor_keys
        return [keys.observation, keys.mask] + ([] if self.states_only else [keys.action])

    out_keys = ["loss_diffusion", "first_step_error", "mean_level", "horizon"]

    def _weights(self, mask: torch.Tensor) -> torch.Tensor:
        """Per-element loss weights ``[B, H, D]``."""
        weights = mask.unsqueeze(-1).float().expand(*mask.shape, self.transition_dim).clone()
        weights[:, 0, : self.obs_dim] = 0.0
        if not self.states_only:
            weights[:, 0, self.obs_dim :] *= self.action_weight
        return weights

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x0, mask = self._read_plan(tensordict)
        horizon = x0.shape[1]
        if horizon > 1 and self.crop_prob > 0 and float(torch.rand(())) < self.crop_prob:
            horizon = int(torch.randint(1, horizon + 1, ()))
            x0, mask = x0[:, :horizon], mask[:, :horizon]
        x_noisy, levels, noise = self._noised(x0)
        pred = self.denoiser(x_noisy, levels)
        target = noise if self.prediction == "epsilon" else x0
        weights = self._weights(mask)
        sq_err = (pred - target) ** 2
        loss = (sq_err * weights).sum() / weights.sum().clamp(min=1.0)
        first_step = sq_err[:, 0, self.obs_dim :].mean() if not self.states_only else sq_err[:, min(1, horizon - 1)].mean()
        return TensorDict(
            {
                "loss_diffusion": loss,
                "first_step_error": first_step.detach(),
                "mean_level": levels.float().mean(),
                "horizon": torch.tensor(float(horizon)),
            },
            batch_size=[],
        )


class ValueGuideLoss(_PlanLoss):
    """Regression of the value guide ``J(x_k(tau), levels)`` onto the segment's return.

    ``value_target`` is the per-step discounted return-to-go ``[B, H(, 1)]``; a segment's
    target is its value at the first step.

    Plans are noised with the same layouts as the diffusion model sees (so ``J`` is accurate at
    every level the planners guide at). Returns ``loss_value`` plus ``value_mean``,
    ``target_mean`` and ``value_correlation``.
    """

    @dataclass
    class _AcceptedKeys(_PlanLoss._AcceptedKeys):
        """The plan keys plus ``value_target [B, H, 1]``, the return-to-go of each step."""

        value_target: NestedKey = "value_target"

    default_keys = _AcceptedKeys

    def __init__(
        self,
        value_network: nn.Module,
        schedule: DiffusionSchedule | int,
        obs_dim: int,
        action_dim: int,
        *,
        kappa: int = 1,
        layout: str = "mixed",
        uniform_prob: float = 0.5,
        states_only: bool = False,
        positions_per_level: int | None = None,
    ):
        super().__init__(schedule, obs_dim, action_dim, kappa, layout, uniform_prob, states_only, positions_per_level)
        self.value_network = value_network

    @property
    def in_keys(self):
        keys = self.tensor_keys
        return [keys.observation, keys.value_target] + ([] if self.states_only else [keys.action])

    out_keys = ["loss_value", "value_mean", "target_mean", "value_correlation"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x0, _ = self._read_plan(tensordict)
        target = get_checked(tensordict, self.tensor_keys.value_target, name="value_target")
        if target.shape[:2] != x0.shape[:2] or target[0, 0].numel() != 1:
            raise ValueError(
                f"value_target must be the per-step return-to-go [B, H] or [B, H, 1], got {tuple(target.shape)}"
            )
        target = target[:, 0].reshape(-1, 1)
        x_noisy, levels, _ = self._noised(x0)
        value = self.value_network(x_noisy, levels)
        loss = ((value - target) ** 2).mean()
        stacked = torch.stack([value.detach().flatten(), target.flatten()])
        corr = torch.corrcoef(stacked)[0, 1] if x0.shape[0] > 1 else torch.tensor(float("nan"))
        return TensorDict(
            {
                "loss_value": loss,
                "value_mean": value.detach().mean(),
                "target_mean": target.mean(),
                "value_correlation": corr,
            },
            batch_size=[],
        )
