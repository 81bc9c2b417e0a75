"""Inverse dynamics ``a_t = I(s_t, s_{t+1}, ..., s_{t+c})`` for TDP_Inv and Decision Diffuser."""
from __future__ import annotations

import torch
from torch import nn


class InverseDynamics(nn.Module):
    """MLP ``(s_t, s_{t+1}, ..., s_{t+c}) -> a_t`` (each state ``[*B, obs_dim]``, normalized units).

    ``context`` is ``c``, the number of later states it reads: 1 is TDP_Inv's and Decision
    Diffuser's ``I(s_t, s_{t+1})``; 2 also reads the state after next (not in the papers).

    Examples:
        >>> import torch
        >>> from torchrl_tdp.modules import InverseDynamics
        >>> inverse = InverseDynamics(obs_dim=4, act_dim=2, hidden_dim=16)
        >>> inverse(torch.randn(5, 4), torch.randn(5, 4)).shape
        torch.Size([5, 2])
        >>> InverseDynamics(4, 2, hidden_dim=16, context=2)(*torch.randn(3, 5, 4)).shape
        torch.Size([5, 2])
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_dim: int = 256, num_layers: int = 2, context: int = 1):
        super().__init__()
        if context < 1:
            raise ValueError(f"context (the later states the inverse dynamics reads) must be >= 1, got {context}")
        self.obs_dim = obs_dim
        self.context = context
        layers: list[nn.Module] = []
        width = (1 + context) * obs_dim
        for _ in range(num_layers):
            layers += [nn.Linear(width, hidden_dim), nn.ReLU()]
            width = hidden_dim
        layers.append(nn.Linear(width, act_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, state: torch.Tensor, *later_states: torch.Tensor) -> torch.Tensor:
        shapes = [tuple(s.shape) for s in (state, *later_states)]
        if len(later_states) != self.context or state.shape[-1] != self.obs_dim or len(set(shapes)) != 1:
            raise ValueError(
                f"expected {1 + self.context} states of size {self.obs_dim} (s_t and the {self.context} after it), "
                f"got shapes {shapes}"
            )
        return self.net(torch.cat([state, *later_states], dim=-1))
