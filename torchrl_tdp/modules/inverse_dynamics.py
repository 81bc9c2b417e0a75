"""Inverse dynamics ``a_t = I(s_t, s_{t+1})`` for TDP_Inv and Decision Diffuser."""
from __future__ import annotations

import torch
from torch import nn


class InverseDynamics(nn.Module):
    """MLP ``(s_t [*B, obs_dim], s_next [*B, obs_dim]) -> a_t [*B, act_dim]`` (normalized units).

    Examples:
        >>> import torch
        >>> from torchrl_tdp.modules import InverseDynamics
        >>> inverse = InverseDynamics(obs_dim=4, act_dim=2, hidden_dim=16)
        >>> inverse(torch.randn(5, 4), torch.randn(5, 4)).shape
        torch.Size([5, 2])
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_dim: int = 256, num_layers: int = 2):
        super().__init__()
        self.obs_dim = obs_dim
        layers: list[nn.Module] = []
        width = 2 * obs_dim
        for _ in range(num_layers):
            layers += [nn.Linear(width, hidden_dim), nn.ReLU()]
            width = hidden_dim
        layers.append(nn.Linear(width, act_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, state: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        if state.shape[-1] != self.obs_dim or next_state.shape != state.shape:
            raise ValueError(
                f"expected two states of size {self.obs_dim}, got {tuple(state.shape)} and {tuple(next_state.shape)}"
            )
        return self.net(torch.cat([state, next_state], dim=-1))
