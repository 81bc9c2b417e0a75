"""TemporalDiffusionLoss and ValueGuideLoss: denoising and value regression on noised plans."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from torchrl_tdp.diffusion import LAYOUTS, DiffusionSchedule, LevelSampler, derive_kappa
from torchrl_tdp.objectives.common import REDUCTIONS, get_checked, segment_mask

PREDICTIONS = ("epsilon", "x0")


class _PlanLoss(LossModule):
    """Shared parts of the plan losses: reading ``[B, H]`` segments into ``x [B, H, D]`` and
    noising them with a layout drawn from the training :class:`LevelSampler` (first state kept
    clean)."""

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys: ``observation [B, H, obs]``, ``action [B, H, act]``, ``mask [B, H]``."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        mask: NestedKey = "mask"

    default_keys = _AcceptedKeys
    noisy_only = True  # drop layouts with nothing to denoise

    def __init__(
        self,
        network: nn.Module,
        schedule: DiffusionSchedule | int,
        obs_dim: int,
        action_dim: int,
        kappa: int | None,
        layout: str,
        uniform_prob: float,
        crop_prob: float,
        states_only: bool,
        positions_per_level: int | None,
        reduction: str | None,
        validate: bool,
    ):
        super().__init__()
        self.validate = validate
        self.reduction = reduction or "mean"
        if self.reduction not in REDUCTIONS:
            raise ValueError(f"unknown reduction {reduction!r}: expected one of {REDUCTIONS}")
        self.schedule = schedule if isinstance(schedule, DiffusionSchedule) else DiffusionSchedule(schedule)
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.states_only = states_only
        self.kappa = kappa
        self.layout = layout
        self.uniform_prob = uniform_prob
        self.crop_prob = crop_prob
        self.positions_per_level = positions_per_level or (2 if states_only else 1)
        if layout not in LAYOUTS:
            raise ValueError(f"unknown layout {layout!r}: expected one of {LAYOUTS}")
        if getattr(network, "level_conditioning", "position") == "scalar" and (
            layout == "mixed" or self.positions_per_level != 1
        ):
            raise ValueError(
                "scalar level conditioning sees only the first position's level, which cannot tell "
                f"{'uniform from temporal layouts' if layout == 'mixed' else 'the pair phases of TDP_Inv apart'}: "
                "use level_conditioning='position', or layout='temporal' / 'uniform' with positions_per_level=1"
            )
        self._samplers: dict[int, LevelSampler] = {}

    @property
    def transition_dim(self) -> int:
        return self.obs_dim + (0 if self.states_only else self.action_dim)

    def level_sampler(self, horizon: int) -> LevelSampler:
        """The training layouts for segments of ``horizon`` steps (built once per horizon)."""
        if horizon not in self._samplers:
            kappa = self.kappa
            if kappa is None:
                kappa = 1 if self.layout == "uniform" else derive_kappa(horizon, self.schedule.num_steps, self.positions_per_level)
            self._samplers[horizon] = LevelSampler(
                horizon, self.schedule.num_steps, kappa, self.layout, self.uniform_prob, self.positions_per_level,
                self.crop_prob, noisy_only=self.noisy_only,
            )
        return self._samplers[horizon]

    def _read_plan(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Size]:
        """Clean plans ``x0 [N, H, D]``, the validity mask ``[N, H]`` and the leading batch
        shape ``B`` of the input ``[*B, H, ...]`` (``N = prod(B)``)."""
        keys = self.tensor_keys
        obs = get_checked(tensordict, keys.observation, name="observation", last_dim=self.obs_dim, ndim=3,
                          finite=self.validate)
        parts = [obs]
        if not self.states_only:
            act = get_checked(tensordict, keys.action, name="action", last_dim=self.action_dim, ndim=3,
                              finite=self.validate)
            if act.shape[:-1] != obs.shape[:-1]:
                raise ValueError(f"action batch {tuple(act.shape[:-1])} differs from observation {tuple(obs.shape[:-1])}")
            parts.append(act)
        mask = segment_mask(tensordict, keys.mask, obs.shape[:-1])
        if obs.numel() == 0:
            raise ValueError(f"the batch is empty (observation shape {tuple(obs.shape)})")
        if self.validate and not bool(mask.any()):
            raise ValueError(f"the mask {keys.mask!r} marks every step of the batch as padding: nothing to learn from")
        horizon = obs.shape[-2]
        x0 = torch.cat(parts, dim=-1)
        return x0.reshape(-1, horizon, x0.shape[-1]), mask.reshape(-1, horizon), obs.shape[:-2]

    def _noised(
        self, x0: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(x_noisy, levels, noise, x0, mask)`` with the first state overwritten by the clean one;
        a triangular batch is cut to its length ``T <= H`` first."""
        levels = self.level_sampler(x0.shape[1]).sample(x0.shape[0]).to(x0.device)
        x0, mask = x0[:, : levels.shape[1]], mask[:, : levels.shape[1]]
        noise = torch.randn_like(x0)
        x_noisy = self.schedule.q_sample(x0, levels, noise, validate=False)  # levels from the table are valid
        x_noisy[:, 0, : self.obs_dim] = x0[:, 0, : self.obs_dim]
        return x_noisy, levels, noise, x0, mask


class TemporalDiffusionLoss(_PlanLoss):
    """Denoising loss of the temporal diffusion model (paper eq. 3).

    With a conditioned denoiser (``TemporalUnet(condition_dim=C)``, Decision Diffuser's), the
    condition is read from ``condition`` (``[*B, H, C]``: its first step, e.g. the return-to-go
    ``value_target``; or ``[*B, C]``), divided by ``condition_scale`` and dropped (replaced by
    the null embedding) with probability ``condition_dropout``, for classifier-free guidance.

    Each sample draws a layout from the :class:`~torchrl_tdp.diffusion.LevelSampler` of
    ``layout``: ``"temporal"`` (position ``i`` at ``min(c + (i // ppl) * kappa, K)``, and for
    TDP_Inv both pair phases and the refinement's intermediate layouts), ``"uniform"``
    (Diffuser) or ``"mixed"`` (either, so one model serves every planner). The first state is
    always clean (it is the conditioning). The network predicts the noise
    (``prediction="epsilon"``) or the clean plan (``"x0"``); the squared error is weighted by
    ``action_weight`` on the first action, by zero on the clean first state, on positions at
    level 0 and on padded steps. ``crop_prob`` is the share of batches cut to the short plans of
    growing triangular planning (``TemporalDiffusionPlanner(triangular="growing")``); the default
    full-length triangular planning needs none.

    Args:
        denoiser: network ``(x [B, T, D], levels [B, T]) -> [B, T, D]``.
        schedule: a :class:`DiffusionSchedule` or its number of steps ``K``.
        obs_dim, action_dim: sizes of ``observation`` and ``action``.
        kappa: level step between position groups; ``None`` derives ``K / (H / ppl)`` from the
            batch's horizon ``H``. ``(H, K, kappa, ppl)`` must be consistent for temporal layouts.
        reduction: ``"mean"`` (weighted over valid, noised elements), ``"sum"`` or ``"none"``
            (the weighted squared errors ``[*B, T, D]``).
        validate: check every batch for NaN/inf (one host sync per entry).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.modules import TemporalUnet
        >>> loss = TemporalDiffusionLoss(TemporalUnet(3, 8, dim=8, dim_mults=(1, 2)), 8, obs_dim=2, action_dim=1)
        >>> batch = TensorDict({"observation": torch.randn(4, 8, 2), "action": torch.randn(4, 8, 1)}, [4, 8])
        >>> loss(batch)["loss_diffusion"].shape
        torch.Size([])
        >>> loss(observation=batch["observation"], action=batch["action"])[0].shape  # keyword call
        torch.Size([])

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
        kappa: int | None = None,
        layout: str = "mixed",
        uniform_prob: float = 0.5,
        prediction: str = "epsilon",
        action_weight: float = 10.0,
        crop_prob: float = 0.0,
        states_only: bool = False,
        positions_per_level: int | None = None,
        reduction: str | None = None,
        validate: bool = True,
        condition_dropout: float = 0.25,
        condition_scale: float = 1.0,
    ):
        super().__init__(
            denoiser, schedule, obs_dim, action_dim, kappa, layout, uniform_prob, crop_prob, states_only, positions_per_level,
            reduction, validate,
        )
        if prediction not in PREDICTIONS:
            raise ValueError(f"unknown prediction {prediction!r}: expected one of {PREDICTIONS}")
        if not 0.0 <= condition_dropout <= 1.0:
            raise ValueError(f"condition_dropout must be in [0, 1], got {condition_dropout}")
        if not condition_scale > 0:
            raise ValueError(f"condition_scale must be > 0, got {condition_scale}")
        self.denoiser = denoiser
        self.prediction = prediction
        self.action_weight = action_weight
        self.condition_dim = getattr(getattr(denoiser, "encoder", None), "condition_dim", 0)
        self.condition_dropout = condition_dropout
        self.condition_scale = condition_scale

    @dataclass
    class _AcceptedKeys(_PlanLoss._AcceptedKeys):
        """The plan keys plus ``condition`` (read only by a conditioned denoiser)."""

        condition: NestedKey = "condition"

    default_keys = _AcceptedKeys

    def _condition(self, tensordict: TensorDictBase, n: int, horizon: int, device) -> tuple[torch.Tensor, torch.Tensor]:
        """``condition [N, C]`` (scaled) and the dropout mask ``[N]`` (True keeps it)."""
        value = get_checked(tensordict, self.tensor_keys.condition, name="condition", finite=self.validate)
        value = value.reshape(n, -1) if value.numel() == n * self.condition_dim else value.reshape(n, horizon, -1)[:, 0]
        if value.shape[-1] != self.condition_dim:
            raise ValueError(f"condition has size {value.shape[-1]}, the denoiser takes {self.condition_dim}")
        keep = torch.rand(n, device=device) >= self.condition_dropout
        return value.to(device, torch.float32) / self.condition_scale, keep

    @property
    def in_keys(self):
        """The tensordict keys a call reads: observation, mask, action (unless states only) and condition (if conditioned)."""
        keys = self.tensor_keys
        return ([keys.observation, keys.mask] + ([] if self.states_only else [keys.action])
                + ([keys.condition] if self.condition_dim else []))

    out_keys = ["loss_diffusion", "first_step_error", "mean_level", "horizon"]

    def _weights(self, mask: torch.Tensor, levels: torch.Tensor) -> torch.Tensor:
        """Per-element loss weights ``[B, T, D]``: valid, noised positions; first state excluded."""
        weights = (mask & (levels > 0)).unsqueeze(-1).float().expand(*mask.shape, self.transition_dim).clone()
        weights[:, 0, : self.obs_dim] = 0.0
        if not self.states_only:
            weights[:, 0, self.obs_dim :] *= self.action_weight
        return weights

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x0, mask, batch_shape = self._read_plan(tensordict)
        extra = self._condition(tensordict, *x0.shape[:2], x0.device) if self.condition_dim else ()
        x_noisy, levels, noise, x0, mask = self._noised(x0, mask)
        horizon = x0.shape[1]
        pred = self.denoiser(x_noisy, levels, *extra)
        target = noise if self.prediction == "epsilon" else x0
        weights = self._weights(mask, levels)
        sq_err = (pred - target) ** 2
        if self.reduction == "mean":
            loss = (sq_err * weights).sum() / weights.sum().clamp(min=1.0)
        else:
            loss = self._reduce_loss(sq_err, weights=weights)
            loss = loss.reshape(*batch_shape, *loss.shape[1:]) if self.reduction == "none" else loss
        first_step = sq_err[:, 0, self.obs_dim :].mean() if not self.states_only else sq_err[:, min(1, horizon - 1)].mean()
        return TensorDict(
            {
                "loss_diffusion": loss,
                "first_step_error": first_step.detach(),
                "mean_level": levels.float().mean(),
                "horizon": torch.tensor(float(horizon), device=x0.device),
            },
            batch_size=[],
        )


class ValueGuideLoss(_PlanLoss):
    """Regression of the value guide ``J(x_k(tau), levels)`` onto the segment's return.

    ``value_target`` is the per-step discounted return-to-go ``[B, H(, 1)]``; a segment's
    target is its value at the first step.

    Plans are noised with the layouts the diffusion model sees (same ``layout``, ``kappa`` and
    ``crop_prob``, so ``J`` is trained on every input the planners guide with), plus the clean
    finished-plan layouts (start level 0) on which planners rank candidates and TDP's value
    criterion compares plans. Returns ``loss_value`` plus ``value_mean``, ``target_mean`` and
    ``value_correlation``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.modules import ValueNetwork
        >>> loss = ValueGuideLoss(ValueNetwork(3, 8, dim=8, dim_mults=(1, 2)), 8, obs_dim=2, action_dim=1)
        >>> batch = TensorDict({"observation": torch.randn(4, 8, 2), "action": torch.randn(4, 8, 1),
        ...                     "value_target": torch.randn(4, 8, 1)}, [4, 8])
        >>> out = loss(batch)
        >>> out["loss_value"].shape, sorted(k for k in out.keys() if k != "loss_value")
        (torch.Size([]), ['target_mean', 'value_correlation', 'value_mean'])
    """

    noisy_only = False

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
        kappa: int | None = None,
        layout: str = "mixed",
        uniform_prob: float = 0.5,
        crop_prob: float = 0.0,
        states_only: bool = False,
        positions_per_level: int | None = None,
        reduction: str | None = None,
        validate: bool = True,
    ):
        super().__init__(
            value_network, schedule, obs_dim, action_dim, kappa, layout, uniform_prob, crop_prob, states_only,
            positions_per_level, reduction, validate,
        )
        self.value_network = value_network

    @property
    def in_keys(self):
        """The tensordict keys a call reads: observation, value_target and action (unless states only)."""
        keys = self.tensor_keys
        return [keys.observation, keys.value_target] + ([] if self.states_only else [keys.action])

    out_keys = ["loss_value", "value_mean", "target_mean", "value_correlation"]

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x0, mask, batch_shape = self._read_plan(tensordict)
        target = get_checked(tensordict, self.tensor_keys.value_target, name="value_target", finite=self.validate)
        step_shape = (*batch_shape, x0.shape[1])
        if tuple(target.shape[: len(step_shape)]) != step_shape or target.numel() != x0.shape[0] * x0.shape[1]:
            raise ValueError(
                f"value_target must be the per-step return-to-go [*B, H] or [*B, H, 1] with [*B, H] = "
                f"{list(step_shape)}, got {tuple(target.shape)}"
            )
        target = target.reshape(x0.shape[0], x0.shape[1])[:, :1].to(x0.dtype)
        x_noisy, levels, _, x0, _ = self._noised(x0, mask)
        value = self.value_network(x_noisy, levels)
        loss = self._reduce_loss((value - target) ** 2)
        loss = loss.reshape(*batch_shape, 1) if self.reduction == "none" else loss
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
