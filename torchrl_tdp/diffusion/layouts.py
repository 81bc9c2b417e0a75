"""Noise-level layouts: which level each plan position sits at, and how plans move between them.

A layout is a ``LongTensor[T]`` (or ``[*B, T]``) of levels in ``[0, K]``. A *denoising path*
is the list of ``(levels, next_levels)`` pairs a planner steps through, one network call each;
a *stage* optionally appends pure-noise positions before walking its path. Triangular initial
planning, plan refinement, Diffuser, DDIM and warm-start are all lists of stages.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


def uniform_levels(k: torch.Tensor | int, horizon: int) -> torch.Tensor:
    """Every position at level ``k`` (classic Diffuser). ``k: [*B]`` -> ``[*B, horizon]``."""
    k = torch.as_tensor(k, dtype=torch.long)
    return k.unsqueeze(-1).expand(*k.shape, horizon).clone()


def temporal_levels(
    k: torch.Tensor | int,
    horizon: int,
    kappa: int,
    num_steps: int,
    positions_per_level: int = 1,
) -> torch.Tensor:
    """TDP layout ``levels[i] = min(k + (i // positions_per_level) * kappa, K)``.

    ``positions_per_level=1`` is TDP's state-action layout; ``2`` is TDP_Inv's, where the level
    falls by ``kappa`` every two positions so that ``s_t`` and ``s_{t+1}`` are both clean.
    ``k: [*B]`` -> ``[*B, horizon]``.
    """
    if kappa < 1:
        raise ValueError(f"kappa must be >= 1, got {kappa}")
    k = torch.as_tensor(k, dtype=torch.long)
    offsets = (torch.arange(horizon) // positions_per_level) * kappa
    return (k.unsqueeze(-1) + offsets).clamp(max=num_steps)


def denoising_path(
    start: torch.Tensor, target: torch.Tensor, stride: int = 1
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Steps from ``start`` to ``target`` levels (both ``LongTensor[T]``), one network call each.

    Each step lowers a position by at most ``stride`` levels; positions with more to go start
    first so that all of them arrive together on the last step. Positions already at their
    target stay where they are (they condition the others).
    """
    if start.shape != target.shape:
        raise ValueError(f"start {tuple(start.shape)} and target {tuple(target.shape)} differ")
    if bool((target > start).any()):
        raise ValueError("a denoising path cannot raise a level")
    remaining = start - target
    n_steps = -(-int(remaining.max()) // stride) if remaining.numel() else 0
    steps = []
    levels = start.clone()
    for step in range(n_steps):
        steps_left = n_steps - step
        # positions move once their remaining distance needs every step that is left
        moving = remaining > (steps_left - 1) * stride
        jump = torch.where(moving, (remaining - (steps_left - 1) * stride).clamp(max=stride), 0)
        next_levels = levels - jump
        steps.append((levels, next_levels))
        remaining = remaining - jump
        levels = next_levels
    return steps


@dataclass
class Stage:
    """Append ``append`` pure-noise positions (level K), then walk ``steps``."""

    append: int
    steps: list[tuple[torch.Tensor, torch.Tensor]]


def plan_levels(horizon: int, kappa: int, num_steps: int, positions_per_level: int = 1) -> torch.Tensor:
    """Levels of a finished TDP plan: ``i * kappa`` (``(i // 2) * kappa`` for TDP_Inv)."""
    return temporal_levels(0, horizon, kappa, num_steps, positions_per_level)


def triangular_schedule(
    horizon: int, kappa: int, num_steps: int, positions_per_level: int = 1
) -> list[Stage]:
    """Triangular initial planning: grow the plan ``positions_per_level`` positions at a time.

    After stage ``s`` of ``S = ceil(H / positions_per_level)`` the plan holds the first groups
    at the final layout raised by ``(S - 1 - s) * kappa``; the last stage ends at
    :func:`plan_levels`. With ``K == S * kappa`` every stage costs ``kappa`` calls (K in all).
    """
    final = plan_levels(horizon, kappa, num_steps, positions_per_level)
    n_stages = -(-horizon // positions_per_level)
    stages = []
    levels = torch.zeros(0, dtype=torch.long)
    for s in range(n_stages):
        length = min((s + 1) * positions_per_level, horizon)
        append = length - levels.numel()
        start = torch.cat([levels, torch.full((append,), num_steps, dtype=torch.long)])
        target = (final[:length] + (n_stages - 1 - s) * kappa).clamp(max=num_steps)
        target = torch.minimum(target, start)
        stages.append(Stage(append, denoising_path(start, target)))
        levels = target
    return stages


def refinement_schedule(
    horizon: int, kappa: int, num_steps: int, positions_per_level: int = 1
) -> Stage:
    """One refinement: the plan (already shifted by one position) gets a pure-noise position
    appended and walks from the shifted levels back to :func:`plan_levels`."""
    final = plan_levels(horizon, kappa, num_steps, positions_per_level)
    start = torch.cat([final[1:], torch.tensor([num_steps])])
    return Stage(1, denoising_path(start, torch.minimum(final, start)))


def full_schedule(horizon: int, num_steps: int, start_level: int | None = None, stride: int = 1) -> Stage:
    """Uniform-level denoising of a whole plan from ``start_level`` (default K) to 0.

    ``start_level=K, stride=1`` is Diffuser; ``stride>1`` is DDIM-style striding; a lower
    ``start_level`` is warm-start from a re-noised previous plan.
    """
    start_level = num_steps if start_level is None else start_level
    return Stage(
        0,
        denoising_path(uniform_levels(start_level, horizon), uniform_levels(0, horizon), stride),
    )


def sample_training_levels(
    batch_size: int,
    horizon: int,
    num_steps: int,
    kappa: int,
    layout: str = "temporal",
    uniform_prob: float = 0.5,
    positions_per_level: int = 1,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Training noise levels ``[B, H]``: ``k ~ U{1..K}`` laid out uniformly or temporally.

    ``layout``: ``"temporal"`` (TDP), ``"uniform"`` (Diffuser) or ``"mixed"``, where each sample
    is uniform with probability ``uniform_prob``, so one model serves every planner.
    """
    k = torch.randint(1, num_steps + 1, (batch_size,), generator=generator)
    if layout == "uniform":
        return uniform_levels(k, horizon)
    temporal = temporal_levels(k, horizon, kappa, num_steps, positions_per_level)
    if layout == "temporal":
        return temporal
    if layout == "mixed":
        use_uniform = torch.rand(batch_size, generator=generator) < uniform_prob
        return torch.where(use_uniform.unsqueeze(-1), uniform_levels(k, horizon), temporal)
    raise ValueError(f"unknown layout {layout!r}: expected 'temporal', 'uniform' or 'mixed'")
