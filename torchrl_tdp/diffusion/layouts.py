"""Noise-level layouts: which level each plan position sits at, and how plans move between them.

A layout is a ``LongTensor[T]`` (or ``[*B, T]``) of levels in ``[0, K]``. A *denoising path*
is the list of ``(levels, next_levels)`` pairs a planner steps through, one network call each;
a *stage* optionally appends pure-noise positions before walking its path. Triangular initial
planning, plan refinement, Diffuser, DDIM and warm-start are all lists of stages.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch


def uniform_levels(k: torch.Tensor | int, horizon: int) -> torch.Tensor:
    """Every position at level ``k`` (classic Diffuser). ``k: [*B]`` -> ``[*B, horizon]``.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.diffusion import uniform_levels
        >>> uniform_levels(torch.tensor([1, 2]), horizon=3)
        tensor([[1, 1, 1],
                [2, 2, 2]])
    """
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

    Examples:
        >>> from torchrl_tdp.diffusion import temporal_levels
        >>> temporal_levels(3, horizon=6, kappa=2, num_steps=12)
        tensor([ 3,  5,  7,  9, 11, 12])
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

    Examples:
        >>> import torch
        >>> from torchrl_tdp.diffusion import denoising_path
        >>> [(a.tolist(), b.tolist()) for a, b in denoising_path(torch.tensor([2, 4]), torch.tensor([0, 2]))]
        [([2, 4], [1, 3]), ([1, 3], [0, 2])]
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
    """Append ``append`` pure-noise positions (level K), then walk ``steps``.

    With ``renoise_from`` (the levels ``[T]`` the plan sits at after the append), the plan is
    first noised forward from those levels to the path's first levels (``steps[0][0]``).
    ``top_moving_levels`` (computed once, as Python ints) holds each step's highest level that a
    position leaves (0 when none moves): guidance skips a step where it is ``<= t_stopgrad``.

    Examples:
        >>> from torchrl_tdp.diffusion import refinement_schedule
        >>> stage = refinement_schedule(horizon=4, kappa=1, num_steps=4)
        >>> stage.append, [(start.tolist(), end.tolist()) for start, end in stage.steps]
        (1, [([1, 2, 3, 4], [0, 1, 2, 3])])
    """

    append: int
    steps: list[tuple[torch.Tensor, torch.Tensor]]
    renoise_from: torch.Tensor | None = None
    top_moving_levels: list[int] = field(init=False, repr=False)

    def __post_init__(self):
        self.top_moving_levels = [int(torch.where(nxt < lv, lv, 0).max()) for lv, nxt in self.steps]


def plan_levels(horizon: int, kappa: int, num_steps: int, positions_per_level: int = 1) -> torch.Tensor:
    """Levels of a finished TDP plan: ``i * kappa`` (``(i // 2) * kappa`` for TDP_Inv).

    Examples:
        >>> from torchrl_tdp.diffusion import plan_levels
        >>> plan_levels(horizon=6, kappa=2, num_steps=12)
        tensor([ 0,  2,  4,  6,  8, 10])
        >>> plan_levels(horizon=6, kappa=2, num_steps=6, positions_per_level=2)   # TDP_Inv
        tensor([0, 0, 2, 2, 4, 4])
    """
    return temporal_levels(0, horizon, kappa, num_steps, positions_per_level)


def groups(horizon: int, positions_per_level: int = 1) -> int:
    """``S = ceil(H / positions_per_level)``: how many level groups a TDP plan has."""
    return -(-horizon // positions_per_level)


def check_temporal_layout(horizon: int, kappa: int, num_steps: int, positions_per_level: int = 1) -> None:
    """Refuse ``(H, K, kappa, positions_per_level)`` combinations TDP does not define.

    The method needs ``K == S * kappa`` with ``S = H / positions_per_level`` groups (the paper
    sets ``kappa = K / H``; TDP_Inv lowers the level every two positions, so ``K = H / 2 * kappa``):
    then the last position of a finished plan sits at ``K - kappa``, a refinement appends pure
    noise at ``K`` and costs ``kappa`` calls, and a triangular plan ``K``. Otherwise raises a
    ``ValueError`` naming the consistent alternatives.

    Examples:
        >>> from torchrl_tdp.diffusion import check_temporal_layout
        >>> check_temporal_layout(horizon=20, kappa=1, num_steps=20)
        >>> check_temporal_layout(horizon=20, kappa=2, num_steps=20)
        Traceback (most recent call last):
            ...
        ValueError: a temporal layout needs num_steps == horizon / positions_per_level * kappa, but num_steps=20, horizon=20, positions_per_level=1, kappa=2 (20 * 2 = 40): use num_steps=40 or kappa=1 or horizon=10
    """
    if horizon < 1 or kappa < 1 or num_steps < 1 or positions_per_level not in (1, 2):
        raise ValueError(
            f"need horizon >= 1, kappa >= 1, num_steps >= 1 and positions_per_level in (1, 2); got "
            f"horizon={horizon}, kappa={kappa}, num_steps={num_steps}, positions_per_level={positions_per_level}"
        )
    if horizon % positions_per_level:
        raise ValueError(
            f"horizon {horizon} must be a multiple of positions_per_level={positions_per_level} "
            f"(TDP_Inv denoises states in pairs): use horizon={horizon + 1} or {horizon - 1}"
        )
    n_groups = groups(horizon, positions_per_level)
    if num_steps != n_groups * kappa:
        options = [f"num_steps={n_groups * kappa}"]
        if num_steps % n_groups == 0:
            options.append(f"kappa={num_steps // n_groups}")
        if num_steps % kappa == 0:
            options.append(f"horizon={positions_per_level * num_steps // kappa}")
        raise ValueError(
            f"a temporal layout needs num_steps == horizon / positions_per_level * kappa, but "
            f"num_steps={num_steps}, horizon={horizon}, positions_per_level={positions_per_level}, kappa={kappa} "
            f"({n_groups} * {kappa} = {n_groups * kappa}): use " + " or ".join(options)
        )


def derive_kappa(horizon: int, num_steps: int, positions_per_level: int = 1) -> int:
    """``kappa = K / S`` (the paper's choice), checked by :func:`check_temporal_layout`.

    Examples:
        >>> from torchrl_tdp.diffusion import derive_kappa
        >>> derive_kappa(horizon=20, num_steps=20), derive_kappa(horizon=20, num_steps=20, positions_per_level=2)
        (1, 2)
    """
    kappa = max(num_steps // groups(horizon, positions_per_level), 1)
    check_temporal_layout(horizon, kappa, num_steps, positions_per_level)
    return kappa


TRIANGULAR_MODES = ("full", "growing")


def triangular_schedule(
    horizon: int, kappa: int, num_steps: int, positions_per_level: int = 1, mode: str = "full", stride: int = 1
) -> list[Stage]:
    """Triangular initial planning in ``K`` network calls, ending at :func:`plan_levels`.

    ``mode="growing"`` is the paper's: the plan grows ``positions_per_level`` positions at a
    time, each append followed by ``kappa`` calls on the short plan (stage ``s`` ends at the
    final layout raised by ``(S - 1 - s) * kappa``). ``mode="full"`` runs the same levels at full
    length: positions not yet "appended" are held at pure noise (level ``K``), so every input is a
    full-length temporal layout ``min(k + (i // ppl) * kappa, K)``.

    ``stride > 1`` (not in the paper; full mode only) lowers the start level ``k`` by ``stride``
    per call, ``ceil(K / stride)`` calls through the same family of layouts (each a DDPM posterior
    step over ``stride`` levels, as a respaced sampler takes).

    Examples:
        >>> from torchrl_tdp.diffusion import triangular_schedule
        >>> (stage,) = triangular_schedule(horizon=4, kappa=1, num_steps=4)   # K = 4 calls
        >>> [a.tolist() for a, _ in stage.steps] + [stage.steps[-1][1].tolist()]
        [[4, 4, 4, 4], [3, 4, 4, 4], [2, 3, 4, 4], [1, 2, 3, 4], [0, 1, 2, 3]]
        >>> (stage,) = triangular_schedule(horizon=4, kappa=1, num_steps=4, stride=2)   # 2 calls
        >>> [a.tolist() for a, _ in stage.steps] + [stage.steps[-1][1].tolist()]
        [[4, 4, 4, 4], [2, 3, 4, 4], [0, 1, 2, 3]]
    """
    check_temporal_layout(horizon, kappa, num_steps, positions_per_level)
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    final = plan_levels(horizon, kappa, num_steps, positions_per_level)
    if mode == "full":
        return [Stage(horizon, denoising_path(uniform_levels(num_steps, horizon), final, stride))]
    if mode != "growing":
        raise ValueError(f"unknown triangular mode {mode!r}: expected one of {TRIANGULAR_MODES}")
    if stride != 1:
        raise ValueError(f"a strided triangular plan (stride={stride}) is defined for mode='full' only: its growing "
                         "stages walk kappa levels each")
    n_stages = groups(horizon, positions_per_level)
    stages = []
    levels = torch.zeros(0, dtype=torch.long)
    for s in range(n_stages):
        length = (s + 1) * positions_per_level
        append = length - levels.numel()
        start = torch.cat([levels, torch.full((append,), num_steps, dtype=torch.long)])
        target = final[:length] + (n_stages - 1 - s) * kappa
        stages.append(Stage(append, denoising_path(start, target)))
        levels = target
    return stages


def refinement_schedule(
    horizon: int, kappa: int, num_steps: int, positions_per_level: int = 1, depth: int = 0
) -> Stage:
    """One refinement in ``kappa + depth`` calls: the plan (already shifted by one position) gets
    a pure-noise position appended and walks from the shifted levels back to :func:`plan_levels`.

    For TDP_Inv the shifted plan ``[0, k, k, 2k, 2k, ..., K]`` is the other pair phase; only the
    odd positions move, so the intermediate layouts are ``[0, k - t, k, 2k - t, ...]``.
    ``depth > 0`` (not in the paper) first re-noises every position ``depth`` levels higher
    (capped at ``K``), so that the near future, almost clean in the carried plan, can still
    follow the observed state; every layout on the way is the temporal layout of start level
    ``depth`` and below, so a model trained for TDP runs it unchanged.

    Examples:
        >>> from torchrl_tdp.diffusion import refinement_schedule
        >>> stage = refinement_schedule(horizon=4, kappa=1, num_steps=4)
        >>> [(a.tolist(), b.tolist()) for a, b in stage.steps]           # kappa = 1 call
        [([1, 2, 3, 4], [0, 1, 2, 3])]
    """
    check_temporal_layout(horizon, kappa, num_steps, positions_per_level)
    if not 0 <= depth <= num_steps - kappa:
        raise ValueError(
            f"refinement depth must be in [0, K - kappa = {num_steps - kappa}] (deeper re-noises the whole plan "
            f"to pure noise), got {depth}"
        )
    final = plan_levels(horizon, kappa, num_steps, positions_per_level)
    shifted = torch.cat([final[1:], torch.tensor([num_steps])])
    start = (shifted + depth).clamp(max=num_steps)
    return Stage(1, denoising_path(start, final), renoise_from=shifted if depth else None)


def full_schedule(horizon: int, num_steps: int, start_level: int | None = None, stride: int = 1) -> Stage:
    """Uniform-level denoising of a whole plan from ``start_level`` to 0.

    Without ``start_level`` the plan starts as pure noise at K (``stride=1``: Diffuser;
    ``stride>1``: DDIM-style striding). With it, the stage is a warm start: a clean previous plan
    is re-noised from level 0 to ``start_level`` (``renoise_from``) and denoised from there.

    Examples:
        >>> from torchrl_tdp.diffusion import full_schedule
        >>> stage = full_schedule(horizon=4, num_steps=10, stride=5)   # DDIM with stride 5: 2 calls
        >>> [(a.tolist(), b.tolist()) for a, b in stage.steps]
        [([10, 10, 10, 10], [5, 5, 5, 5]), ([5, 5, 5, 5], [0, 0, 0, 0])]
    """
    clean = uniform_levels(0, horizon)
    start = uniform_levels(num_steps if start_level is None else start_level, horizon)
    return Stage(0, denoising_path(start, clean, stride), renoise_from=None if start_level is None else clean)


LAYOUTS = ("temporal", "uniform", "mixed")


def _temporal_family(horizon: int, kappa: int, num_steps: int, positions_per_level: int) -> torch.Tensor:
    """Every full-length temporal layout a TDP planner visits, ``[N, H]``.

    ``min(c + (i // ppl) * kappa, K)`` for ``c in 0..K``; for TDP_Inv also the other pair phase
    and the refinement's intermediate layouts, ``c + (i // 2) * kappa + (i % 2) * (kappa - t)``
    for ``t in 0..kappa``.
    """
    c = torch.arange(num_steps + 1).unsqueeze(-1)
    i = torch.arange(horizon)
    if positions_per_level == 1:
        return (c + i * kappa).clamp(max=num_steps)
    rows = [(c + (i // 2) * kappa + (i % 2) * (kappa - t)).clamp(max=num_steps) for t in range(kappa + 1)]
    return torch.unique(torch.cat(rows), dim=0)


class LevelSampler:
    """The training distribution of per-position noise levels, as an explicit table.

    Every layout the sampler can draw is a row of :attr:`layouts` (``[N, H]``) or, for the
    short plans of ``"growing"`` triangular planning, of :attr:`crops` (length ``L`` -> ``[n, L]``),
    so :meth:`contains` tells exactly whether a planner's input was seen in training.

    - ``"temporal"``: the TDP layouts of :func:`_temporal_family` (``c in 0..K``);
    - ``"uniform"``: ``[c] * H`` (Diffuser);  ``"mixed"``: both, uniform with ``uniform_prob``.

    With ``crop_prob > 0`` a batch is, with that probability, a triangular batch: one length
    ``L < H`` tied to the start level as in the paper (positions at level ``>= K`` cut off, the
    appended one kept) and temporal rows of that length. ``noisy_only`` drops layouts with no
    noisy position (nothing to denoise; the value guide keeps them: it ranks finished plans).

    Examples:
        >>> import torch
        >>> from torchrl_tdp.diffusion import LevelSampler
        >>> sampler = LevelSampler(horizon=4, num_steps=4, kappa=1, layout="temporal")
        >>> sampler.layouts                      # every start level k: levels min(k + i, K) per position i
        tensor([[0, 1, 2, 3],
                [1, 2, 3, 4],
                [2, 3, 4, 4],
                [3, 4, 4, 4],
                [4, 4, 4, 4]])
        >>> sampler.sample(3, generator=torch.Generator().manual_seed(0)).shape
        torch.Size([3, 4])
    """

    def __init__(
        self,
        horizon: int,
        num_steps: int,
        kappa: int,
        layout: str = "temporal",
        uniform_prob: float = 0.5,
        positions_per_level: int = 1,
        crop_prob: float = 0.0,
        noisy_only: bool = False,
    ):
        if layout not in LAYOUTS:
            raise ValueError(f"unknown layout {layout!r}: expected one of {LAYOUTS}")
        for name, p in (("uniform_prob", uniform_prob), ("crop_prob", crop_prob)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {p}")
        if crop_prob > 0 and layout == "uniform":
            raise ValueError("crop_prob > 0 trains the short plans of growing triangular planning: needs a temporal layout")
        self.horizon, self.num_steps, self.kappa = horizon, num_steps, kappa
        self.layout, self.crop_prob = layout, crop_prob
        families = []
        if layout != "uniform":
            check_temporal_layout(horizon, kappa, num_steps, positions_per_level)
            temporal = _temporal_family(horizon, kappa, num_steps, positions_per_level)
            families.append((temporal, 1.0 - uniform_prob if layout == "mixed" else 1.0))
        if layout != "temporal":
            families.append((uniform_levels(torch.arange(num_steps + 1), horizon), uniform_prob if layout == "mixed" else 1.0))
        keep = [(rows[rows.amax(-1) > 0] if noisy_only else rows, w) for rows, w in families]
        self.layouts = torch.cat([rows for rows, _ in keep])
        self.weights = torch.cat([torch.full((len(rows),), w / len(rows)) for rows, w in keep])
        self.crops: dict[int, torch.Tensor] = {}
        if crop_prob > 0:
            phase0 = temporal_levels(torch.arange(num_steps + 1), horizon, kappa, num_steps, positions_per_level)
            n_kept = positions_per_level * ((num_steps - torch.arange(num_steps + 1)) // kappa + 1)
            for length in sorted(set(n_kept.clamp(max=horizon).tolist()) - {horizon}):
                rows = phase0[n_kept == length, :length]
                self.crops[length] = rows[rows.amax(-1) > 0] if noisy_only else rows
        # a triangular batch picks its length as the paper's k ~ U{1..K} would
        self.crop_lengths = torch.tensor(sorted(self.crops)) if self.crops else torch.zeros(0, dtype=torch.long)
        self.crop_weights = torch.tensor([float(len(self.crops[n])) for n in self.crop_lengths.tolist()])

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Levels ``[B, T]``: ``T = H``, or a triangular batch's ``T < H``."""
        if self.crops and float(torch.rand((), generator=generator)) < self.crop_prob:
            length = int(self.crop_lengths[torch.multinomial(self.crop_weights, 1, generator=generator)])
            rows = self.crops[length]
            return rows[torch.randint(len(rows), (batch_size,), generator=generator)]
        idx = torch.multinomial(self.weights, batch_size, replacement=True, generator=generator)
        return self.layouts[idx]

    def contains(self, levels: torch.Tensor) -> bool:
        """Whether every row of ``levels [*B, T]`` is a layout this sampler draws."""
        rows = torch.unique(levels.reshape(-1, levels.shape[-1]).cpu(), dim=0)
        table = self.layouts if rows.shape[-1] == self.horizon else self.crops.get(rows.shape[-1])
        if table is None or not len(rows):
            return False
        return bool((rows.unsqueeze(1) == table.unsqueeze(0)).all(-1).any(-1).all())
