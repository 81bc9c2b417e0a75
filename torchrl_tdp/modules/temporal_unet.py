"""Diffuser-family temporal U-Net and value network with per-position noise-level embeddings.

Both take ``(x [B, T, D], levels [B, T])`` for any ``1 <= T``: inputs are padded internally to
a multiple of ``2 ** n_downsamples`` (padding positions carry ``x = 0`` at level ``K``, i.e.
pure noise) and the output is cropped back to ``T``.
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

LEVEL_CONDITIONING = ("position", "scalar")


class SinusoidalEmbedding(nn.Module):
    """Sinusoidal embedding of integer levels: ``[...] -> [..., dim]``."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, levels: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000) * torch.arange(half, device=levels.device) / (half - 1))
        args = levels.float().unsqueeze(-1) * freqs
        return torch.cat([args.sin(), args.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish on ``[B, C, T]``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int = 8):
        super().__init__(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )


class ResidualTemporalBlock(nn.Module):
    """Two conv blocks with the level embedding added between them (per position)."""

    def __init__(self, in_channels: int, out_channels: int, embed_dim: int, kernel_size: int):
        super().__init__()
        self.block1 = Conv1dBlock(in_channels, out_channels, kernel_size)
        self.block2 = Conv1dBlock(out_channels, out_channels, kernel_size)
        self.level_mlp = nn.Sequential(nn.Mish(), nn.Linear(embed_dim, out_channels))
        self.residual = (
            nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()
        )

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """``x: [B, C_in, T]``, ``emb: [B, E, T]`` -> ``[B, C_out, T]``."""
        h = self.block1(x) + self.level_mlp(emb.transpose(1, 2)).transpose(1, 2)
        return self.block2(h) + self.residual(x)


class LevelEmbedding(nn.Module):
    """Levels ``[B, T]`` -> embeddings ``[B, E, T]``; ``"scalar"`` uses the first level only
    (the paper's conditioning on the start step ``k``)."""

    def __init__(self, dim: int, conditioning: str):
        super().__init__()
        if conditioning not in LEVEL_CONDITIONING:
            raise ValueError(f"unknown level conditioning {conditioning!r}: expected one of {LEVEL_CONDITIONING}")
        self.conditioning = conditioning
        self.mlp = nn.Sequential(
            SinusoidalEmbedding(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim)
        )

    def forward(self, levels: torch.Tensor) -> torch.Tensor:
        if self.conditioning == "scalar":
            levels = levels[:, :1].expand_as(levels)
        return self.mlp(levels).transpose(1, 2)


def _check_inputs(x: torch.Tensor, levels: torch.Tensor, transition_dim: int) -> None:
    if x.dim() != 3 or x.shape[-1] != transition_dim:
        raise ValueError(f"expected x of shape [B, T, {transition_dim}], got {tuple(x.shape)}")
    if levels.shape != x.shape[:2]:
        raise ValueError(f"levels must have shape {tuple(x.shape[:2])}, got {tuple(levels.shape)}")


class TemporalEncoder(nn.Module):
    """The down path of the temporal U-Net: residual blocks and stride-2 downsampling.

    Returns the features at each resolution (for skip connections), the bottom features
    and the level embedding at each resolution (``[B, E, T / 2**j]``).

    With ``condition_dim > 0`` a condition ``[B, condition_dim]`` (e.g. Decision Diffuser's
    return) is embedded and added to every position's level embedding; where it is absent
    (``condition=None``, or ``condition_mask`` False) a learned null embedding takes its place,
    which is what classifier-free guidance trains and samples with.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.modules import TemporalEncoder
        >>> encoder = TemporalEncoder(3, dim=8, dim_mults=(1, 2), kernel_size=5, num_steps=4, level_conditioning="position")
        >>> x = torch.randn(2, 3, 8)                   # channels first: [B, D, T]
        >>> skips, bottom, embeddings = encoder(x, torch.zeros(2, 8, dtype=torch.long))
        >>> [s.shape for s in skips], bottom.shape
        ([torch.Size([2, 8, 8]), torch.Size([2, 16, 4])], torch.Size([2, 16, 4]))
    """

    def __init__(
        self, transition_dim: int, dim: int, dim_mults: Sequence[int], kernel_size: int,
        num_steps: int, level_conditioning: str, condition_dim: int = 0,
    ):
        super().__init__()
        self.transition_dim = transition_dim
        self.num_steps = num_steps
        self.condition_dim = condition_dim
        if condition_dim:
            self.condition_mlp = nn.Sequential(nn.Linear(condition_dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim))
            self.null_condition = nn.Parameter(torch.zeros(dim))
        self.channels = [transition_dim, *(dim * m for m in dim_mults)]
        self.n_downsamples = len(dim_mults) - 1
        self.level_embedding = LevelEmbedding(dim, level_conditioning)
        self.downs = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(zip(self.channels[:-1], self.channels[1:])):
            last = i == len(dim_mults) - 1
            self.downs.append(nn.ModuleList([
                ResidualTemporalBlock(c_in, c_out, dim, kernel_size),
                ResidualTemporalBlock(c_out, c_out, dim, kernel_size),
                nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1),
            ]))

    def pad(self, x: torch.Tensor, levels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Pad ``T`` to a multiple of ``2 ** n_downsamples``; returns ``x [B, D, T']``, levels, valid mask."""
        _check_inputs(x, levels, self.transition_dim)
        length = x.shape[1]
        multiple = 2**self.n_downsamples
        pad = (-length) % multiple
        valid = torch.ones_like(levels, dtype=torch.bool)
        if pad:
            x = F.pad(x, (0, 0, 0, pad))
            levels = F.pad(levels, (0, pad), value=self.num_steps)
            valid = F.pad(valid, (0, pad), value=False)
        return x.transpose(1, 2), levels, valid

    def condition_embedding(
        self, batch: int, condition: torch.Tensor | None, condition_mask: torch.Tensor | None
    ) -> torch.Tensor:
        """``[B, E, 1]``: the embedded condition, or the null embedding where it is absent."""
        null = self.null_condition.expand(batch, -1)
        if condition is None:
            return null.unsqueeze(-1)
        if condition.shape != (batch, self.condition_dim):
            raise ValueError(f"condition must have shape [{batch}, {self.condition_dim}], got {tuple(condition.shape)}")
        emb = self.condition_mlp(condition.float())
        if condition_mask is not None:
            emb = torch.where(condition_mask.reshape(batch, 1), emb, null)
        return emb.unsqueeze(-1)

    def forward(
        self,
        x: torch.Tensor,
        levels: torch.Tensor,
        condition: torch.Tensor | None = None,
        condition_mask: torch.Tensor | None = None,
    ) -> tuple[list[torch.Tensor], torch.Tensor, list[torch.Tensor]]:
        if condition is not None and not self.condition_dim:
            raise ValueError("this network takes no condition (built with condition_dim=0)")
        emb = self.level_embedding(levels)
        if self.condition_dim:
            emb = emb + self.condition_embedding(x.shape[0], condition, condition_mask)
        embs = [emb]
        skips = []
        for block1, block2, down in self.downs:
            x = block2(block1(x, embs[-1]), embs[-1])
            skips.append(x)
            x = down(x)
            if not isinstance(down, nn.Identity):
                embs.append(F.avg_pool1d(embs[-1], 2))
        return skips, x, embs


class TemporalUnet(nn.Module):
    """Noise (or clean-sample) predictor ``(x [B, T, D], levels [B, T][, condition]) -> [B, T, D]``.

    Diffuser's TemporalUnet (1D residual conv blocks, GroupNorm, Mish, kernel 5, skips) with the
    diffusion-step embedding given per position, so every plan position can be at its own level.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.modules import TemporalUnet
        >>> denoiser = TemporalUnet(transition_dim=6, num_steps=20, dim=8, dim_mults=(1, 2))
        >>> x, levels = torch.randn(3, 8, 6), torch.randint(0, 21, (3, 8))   # a level per position
        >>> denoiser(x, levels).shape
        torch.Size([3, 8, 6])
    """

    def __init__(
        self,
        transition_dim: int,
        num_steps: int,
        dim: int = 32,
        dim_mults: Sequence[int] = (1, 2, 4, 8),
        kernel_size: int = 5,
        level_conditioning: str = "position",
        condition_dim: int = 0,
    ):
        super().__init__()
        self.encoder = TemporalEncoder(
            transition_dim, dim, dim_mults, kernel_size, num_steps, level_conditioning, condition_dim
        )
        channels = self.encoder.channels
        bottom = channels[-1]
        self.mid1 = ResidualTemporalBlock(bottom, bottom, dim, kernel_size)
        self.mid2 = ResidualTemporalBlock(bottom, bottom, dim, kernel_size)
        self.ups = nn.ModuleList()
        pairs = list(zip(channels[1:-1], channels[2:]))
        for c_in, c_out in reversed(pairs):
            self.ups.append(nn.ModuleList([
                ResidualTemporalBlock(c_out * 2, c_in, dim, kernel_size),
                ResidualTemporalBlock(c_in, c_in, dim, kernel_size),
                nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
            ]))
        self.final = nn.Sequential(Conv1dBlock(dim, dim, kernel_size), nn.Conv1d(dim, transition_dim, 1))

    @property
    def level_conditioning(self) -> str:
        """How noise levels enter the network: ``position`` (a level per position) or ``scalar`` (one per plan)."""
        return self.encoder.level_embedding.conditioning

    def forward(
        self,
        x: torch.Tensor,
        levels: torch.Tensor,
        condition: torch.Tensor | None = None,
        condition_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``condition [B, condition_dim]`` (optional; ``condition_mask [B]`` False drops it)."""
        length = x.shape[1]
        h, levels_p, _ = self.encoder.pad(x, levels)
        skips, h, embs = self.encoder(h, levels_p, condition, condition_mask)
        h = self.mid2(self.mid1(h, embs[-1]), embs[-1])
        for i, (block1, block2, up) in enumerate(self.ups):
            emb = embs[-(i + 1)]
            h = torch.cat([h, skips[-(i + 1)]], dim=1)
            h = up(block2(block1(h, emb), emb))
        h = self.final(h)
        return h.transpose(1, 2)[:, :length]


class ValueNetwork(nn.Module):
    """Value guide ``J(x [B, T, D], levels [B, T]) -> [B, 1]`` on the temporal encoder.

    Diffuser's ValueFunction flattens the bottom features, which ties it to one horizon; here
    they are averaged over the valid (unpadded) positions so any length ``T`` is accepted.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.modules import ValueNetwork
        >>> value = ValueNetwork(transition_dim=6, num_steps=20, dim=8, dim_mults=(1, 2))
        >>> value(torch.randn(3, 8, 6), torch.randint(0, 21, (3, 8))).shape
        torch.Size([3, 1])
    """

    def __init__(
        self,
        transition_dim: int,
        num_steps: int,
        dim: int = 32,
        dim_mults: Sequence[int] = (1, 2, 4, 8),
        kernel_size: int = 5,
        level_conditioning: str = "position",
        hidden_dim: int = 256,
    ):
        super().__init__()
        self.encoder = TemporalEncoder(transition_dim, dim, dim_mults, kernel_size, num_steps, level_conditioning)
        bottom = self.encoder.channels[-1]
        self.mid = ResidualTemporalBlock(bottom, bottom // 2, dim, kernel_size)
        self.head = nn.Sequential(
            nn.Linear(bottom // 2 + dim, hidden_dim), nn.Mish(), nn.Linear(hidden_dim, 1)
        )

    @property
    def level_conditioning(self) -> str:
        """How noise levels enter the network: ``position`` (a level per position) or ``scalar`` (one per plan)."""
        return self.encoder.level_embedding.conditioning

    def forward(self, x: torch.Tensor, levels: torch.Tensor) -> torch.Tensor:
        h, levels_p, valid = self.encoder.pad(x, levels)
        _, h, embs = self.encoder(h, levels_p)
        emb = embs[-1]
        h = self.mid(h, emb)
        weights = F.avg_pool1d(valid.float().unsqueeze(1), 2**self.encoder.n_downsamples)
        pooled = (h * weights).sum(-1) / weights.sum(-1)
        pooled_emb = (emb * weights).sum(-1) / weights.sum(-1)
        return self.head(torch.cat([pooled, pooled_emb], dim=-1))
