"""InverseDynamicsLoss: ``|| a_t - I(s_t, s_{t+1}, ..., s_{t+c}) ||^2`` over consecutive valid steps."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from torchrl_tdp.diffusion import DiffusionSchedule
from torchrl_tdp.objectives.common import REDUCTIONS, get_checked, segment_mask


class InverseDynamicsLoss(LossModule):
    """Trains ``I(s_t, s_{t+1}, ..., s_{t+c}) -> a_t`` on segments ``[B, H]`` (windows of ``c + 1``
    steps that are all valid; ``c`` is the module's ``context``, 1 when it has none).

    Args:
        inverse_dynamics: module ``(s [N, obs], s_next [N, obs], ...) -> a [N, act]``.
        obs_dim, action_dim: sizes of ``observation`` and ``action``.
        reduction: ``"mean"`` over valid windows, ``"sum"``, or ``"none"`` (``[*B, H - c, act]``,
            zero on invalid windows).
        validate: check every batch for NaN/inf (one host sync per entry).
        input_levels: the noise level of each input ``s_t, ..., s_{t+c}`` (``c + 1`` ints in
            ``0..schedule.num_steps``) as the planner that acts through the model holds it: each
            state is drawn from ``q(s_k | s)`` at its level before the model reads it (TDP_Inv's
            plan holds ``s_{t+2}`` at level 2, see :func:`~torchrl_tdp.diffusion.plan_levels`).
            Default: every input clean, as the papers train it.
        schedule: the diffusion schedule of ``input_levels`` (required when one is above 0).

    Returns ``loss_inverse_dynamics``. Segments may have any leading batch shape ``[*B, H]``.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.modules import InverseDynamics
        >>> loss = InverseDynamicsLoss(InverseDynamics(2, 1, hidden_dim=8), obs_dim=2, action_dim=1)
        >>> loss(observation=torch.randn(4, 8, 2), action=torch.randn(4, 8, 1)).shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys: ``observation [B, H, obs]``, ``action [B, H, act]``, ``mask [B, H]``."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        mask: NestedKey = "mask"

    default_keys = _AcceptedKeys
    out_keys = ["loss_inverse_dynamics"]

    def __init__(
        self, inverse_dynamics: nn.Module, obs_dim: int, action_dim: int, *, reduction: str | None = None,
        validate: bool = True, input_levels: Sequence[int] | None = None, schedule: DiffusionSchedule | None = None,
    ):
        super().__init__()
        context = getattr(inverse_dynamics, "context", 1)
        if input_levels is not None:
            input_levels = [int(level) for level in input_levels]
            if len(input_levels) != context + 1:
                raise ValueError(f"input_levels gives {len(input_levels)} levels for an inverse dynamics reading "
                                 f"{context + 1} states (s_t .. s_t+{context})")
            if any(input_levels) and schedule is None:
                raise ValueError(f"input_levels {input_levels} noise the inputs: pass the diffusion schedule")
            top = schedule.num_steps if schedule is not None else 0
            if not all(0 <= level <= top for level in input_levels):
                raise ValueError(f"input_levels {input_levels} must lie in 0..{top} (the schedule's levels)")
        self.input_levels = input_levels if input_levels is not None and any(input_levels) else None
        abar = schedule.alphas_cumprod[self.input_levels] if self.input_levels is not None else torch.ones(0)
        self.register_buffer("_input_abar", abar, persistent=False)  # [c + 1]: abar at each input's level
        self.inverse_dynamics = inverse_dynamics
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.reduction = reduction or "mean"
        if self.reduction not in REDUCTIONS:
            raise ValueError(f"unknown reduction {reduction!r}: expected one of {REDUCTIONS}")
        self.validate = validate

    @property
    def in_keys(self):
        """The tensordict keys a call reads: observation, action and mask."""
        keys = self.tensor_keys
        return [keys.observation, keys.action, keys.mask]

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        obs = get_checked(tensordict, keys.observation, name="observation", last_dim=self.obs_dim, ndim=3,
                          finite=self.validate)
        act = get_checked(tensordict, keys.action, name="action", last_dim=self.action_dim, ndim=3, finite=self.validate)
        context = getattr(self.inverse_dynamics, "context", 1)
        steps = obs.shape[-2]
        if steps < context + 1:
            raise ValueError(f"inverse dynamics reading {context} later state(s) needs segments of at least "
                             f"{context + 1} steps, got {steps}")
        if obs.numel() == 0:
            raise ValueError(f"the batch is empty (observation shape {tuple(obs.shape)})")
        mask = segment_mask(tensordict, keys.mask, obs.shape[:-1])
        windows = [slice(k, steps - context + k) for k in range(context + 1)]  # s_t, s_{t+1}, ..., s_{t+c}
        valid = torch.stack([mask[..., w] for w in windows]).all(0).unsqueeze(-1).float()
        if self.validate and not bool(valid.any()):
            raise ValueError(f"the mask {keys.mask!r} leaves no {context + 1} consecutive real steps: nothing to learn from")
        states = [obs[..., w, :] for w in windows]
        if self.input_levels is not None:
            states = [s if level == 0 else abar.sqrt() * s + (1 - abar).sqrt() * torch.randn_like(s)
                      for s, level, abar in zip(states, self.input_levels, self._input_abar)]
        pred = self.inverse_dynamics(*states)
        sq_err = ((pred - act[..., windows[0], :]) ** 2) * valid
        if self.reduction == "mean":
            loss = sq_err.sum() / (valid.sum() * self.action_dim).clamp(min=1.0)
        else:
            loss = self._reduce_loss(sq_err)
        return TensorDict({"loss_inverse_dynamics": loss}, batch_size=[])
