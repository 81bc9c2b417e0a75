"""InverseDynamicsLoss: ``|| a_t - I(s_t, s_{t+1}) ||^2`` over consecutive valid steps."""
from __future__ import annotations

from dataclasses import dataclass

from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from torchrl_tdp.objectives.common import get_checked, segment_mask


class InverseDynamicsLoss(LossModule):
    """Trains ``I(s_t, s_{t+1}) -> a_t`` on segments ``[B, H]`` (pairs where both steps are valid).

    Args:
        inverse_dynamics: module ``(s [N, obs], s_next [N, obs]) -> a [N, act]``.
        obs_dim, action_dim: sizes of ``observation`` and ``action``.

    Returns ``loss_inverse_dynamics``.
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys: ``observation [B, H, obs]``, ``action [B, H, act]``, ``mask [B, H]``."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        mask: NestedKey = "mask"

    default_keys = _AcceptedKeys
    out_keys = ["loss_inverse_dynamics"]

    def __init__(self, inverse_dynamics: nn.Module, obs_dim: int, action_dim: int):
        super().__init__()
        self.inverse_dynamics = inverse_dynamics
        self.obs_dim = obs_dim
        self.action_dim = action_dim

    @property
    def in_keys(self):
        keys = self.tensor_keys
        return [keys.observation, keys.action, keys.mask]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        obs = get_checked(tensordict, keys.observation, name="observation", last_dim=self.obs_dim, ndim=3)
        act = get_checked(tensordict, keys.action, name="action", last_dim=self.action_dim, ndim=3)
        if obs.shape[1] < 2:
            raise ValueError("inverse dynamics needs segments of at least 2 steps")
        mask = segment_mask(tensordict, keys.mask, obs.shape[:2])
        pair_valid = (mask[:, :-1] & mask[:, 1:]).unsqueeze(-1).float()
        pred = self.inverse_dynamics(obs[:, :-1], obs[:, 1:])
        sq_err = ((pred - act[:, :-1]) ** 2) * pair_valid
        loss = sq_err.sum() / (pair_valid.sum() * self.action_dim).clamp(min=1.0)
        return TensorDict({"loss_inverse_dynamics": loss}, batch_size=[])
