"""One guided reverse-diffusion step for plans whose positions sit at different noise levels."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch

from torchrl_tdp.diffusion.schedule import DiffusionSchedule

Network = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""A network ``(x [B, T, D], levels [B, T]) -> output``."""


GUIDE_TARGETS = ("input", "mean")


@dataclass
class GuideConfig:
    """Value-gradient guidance.

    Each of ``n_guide_steps`` steps computes ``g = scale * var_l * grad_x J(x + shift, l)``
    (``var_l`` the posterior variance when ``scale_grad_by_std``) and adds it to ``shift``.
    ``apply_to="input"`` (Diffuser's ``n_step_guided_p_sample``) shifts the denoiser's input
    ``x_l`` before the denoising call, so the shift reaches the sample through the denoiser;
    ``"mean"`` (the paper's eq. 1, classifier guidance: ``mu + scale * Sigma * grad J``) leaves
    the denoiser's input alone and adds the shift to the posterior mean. Positions at
    ``level <= t_stopgrad`` get no gradient (Diffuser's ``t < t_stopgrad`` with 0-based ``t``).

    Examples:
        >>> from torchrl_tdp.diffusion import GuideConfig
        >>> GuideConfig(scale=0.1, n_guide_steps=2)
        GuideConfig(scale=0.1, n_guide_steps=2, t_stopgrad=2, scale_grad_by_std=True, apply_to='input')
    """

    scale: float = 0.1
    n_guide_steps: int = 2
    t_stopgrad: int = 2
    scale_grad_by_std: bool = True
    apply_to: str = "input"

    def __post_init__(self):
        if not math.isfinite(self.scale) or self.scale < 0:
            raise ValueError(f"guide scale must be a finite number >= 0, got {self.scale}")
        if int(self.n_guide_steps) != self.n_guide_steps or self.n_guide_steps < 0:
            raise ValueError(f"n_guide_steps must be an integer >= 0, got {self.n_guide_steps}")
        if int(self.t_stopgrad) != self.t_stopgrad or self.t_stopgrad < 0:
            raise ValueError(f"t_stopgrad must be an integer >= 0, got {self.t_stopgrad}")
        if self.apply_to not in GUIDE_TARGETS:
            raise ValueError(f"unknown guide apply_to {self.apply_to!r}: expected one of {GUIDE_TARGETS}")


def value_and_grad(value_fn: Network, x: torch.Tensor, levels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``J(x, levels)`` as ``[B]`` and its gradient with respect to ``x`` (``[B, T, D]``).

    Works inside ``torch.no_grad()`` and ``torch.inference_mode()`` (as TorchRL's evaluation
    hooks call policies): gradients are computed on fresh copies of the inputs.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.diffusion import value_and_grad
        >>> from torchrl_tdp.modules import ValueNetwork
        >>> value = ValueNetwork(3, 4, dim=8, dim_mults=(1, 2))
        >>> j, grad = value_and_grad(value, torch.randn(2, 4, 3), torch.zeros(2, 4, dtype=torch.long))
        >>> j.shape, grad.shape
        (torch.Size([2]), torch.Size([2, 4, 3]))
    """
    with torch.inference_mode(False), torch.enable_grad():
        x = x.clone().requires_grad_(True)
        values = value_fn(x, levels.clone()).reshape(x.shape[0])
        (grad,) = torch.autograd.grad(values.sum(), x)
    return values.detach(), grad


def reverse_step(
    denoiser: Network,
    schedule: DiffusionSchedule,
    x: torch.Tensor,
    levels: torch.Tensor,
    next_levels: torch.Tensor,
    *,
    condition: Callable[[torch.Tensor], torch.Tensor] | None = None,
    value_fn: Network | None = None,
    guide: GuideConfig | None = None,
    sampler: str = "ddpm",
    eta: float = 0.0,
    prediction: str = "epsilon",
    clip_denoised: float | None = None,
    noise_scale: float = 1.0,
    generator: torch.Generator | None = None,
    validate: bool = True,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Move every position of ``x [B, T, D]`` from ``levels`` to ``next_levels`` (``[T]`` or
    ``[B, T]``), with one denoiser call. Returns ``(x_next, values)``: ``values [B]`` is ``J``
    at the last guidance step (what Diffuser ranks its samples by), ``None`` without guidance.

    ``sampler="ddpm"`` samples the posterior ``q(x_{l'} | x_l, x0_hat)`` (any jump ``l - l'``);
    ``"ddim"`` takes the DDIM update with noise scale ``eta``. Positions whose level does not
    change are returned untouched. ``condition`` (e.g. first-state inpainting) is applied after
    each guidance step and after the update. ``noise_scale`` multiplies the sampled noise (a
    sampling temperature below 1 draws plans nearer the model's mode). ``validate=False`` skips
    the level checks (host syncs) for schedules known to be valid.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.diffusion import DiffusionSchedule, reverse_step
        >>> from torchrl_tdp.modules import TemporalUnet
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> schedule, denoiser = DiffusionSchedule(4), TemporalUnet(3, 4, dim=8, dim_mults=(1, 2))
        >>> x = torch.randn(2, 4, 3)
        >>> levels = torch.tensor([1, 2, 3, 4])
        >>> x_next, value = reverse_step(denoiser, schedule, x, levels, levels - 1)
        >>> x_next.shape, value is None               # no value_fn: no guidance, no value
        (torch.Size([2, 4, 3]), True)
    """
    condition = condition or (lambda z: z)
    batch_shape = x.shape[:-1]
    levels = levels.expand(batch_shape)
    next_levels = next_levels.expand(batch_shape)
    moving = (next_levels < levels).unsqueeze(-1)
    _, post_var = schedule.posterior(x, x, levels, next_levels, validate)
    values, shift = None, None
    if guide is not None and value_fn is not None and guide.n_guide_steps > 0:
        guided = moving & (levels > guide.t_stopgrad).unsqueeze(-1)
        x_unguided = x
        for _ in range(guide.n_guide_steps):
            values, grad = value_and_grad(value_fn, x, levels)
            if guide.scale_grad_by_std:
                grad = post_var * grad
            x = condition(x + guide.scale * grad * guided)
        if guide.apply_to == "mean":
            x, shift = x_unguided, x - x_unguided
    x0 = clean_estimate(denoiser, schedule, x, levels, prediction=prediction, clip_denoised=clip_denoised,
                        validate=validate)
    noise = noise_scale * torch.randn(x.shape, generator=generator, dtype=x.dtype, device=x.device)
    if sampler == "ddpm":
        mean, var = schedule.posterior(x0, x, levels, next_levels, validate)
        x_next = mean + var.sqrt() * noise
    elif sampler == "ddim":
        eps = schedule.predict_eps(x, levels, x0, validate)
        abar_next = schedule.alphas_cumprod[next_levels].unsqueeze(-1)
        sigma2 = eta**2 * post_var
        x_next = abar_next.sqrt() * x0 + (1 - abar_next - sigma2).clamp(min=0).sqrt() * eps
        x_next = x_next + sigma2.sqrt() * noise
    else:
        raise ValueError(f"unknown sampler {sampler!r}: expected 'ddpm' or 'ddim'")
    if shift is not None:
        x_next = x_next + shift
    return condition(torch.where(moving, x_next, x)), values


def clean_estimate(
    denoiser: Network,
    schedule: DiffusionSchedule,
    x: torch.Tensor,
    levels: torch.Tensor,
    *,
    prediction: str = "epsilon",
    clip_denoised: float | None = None,
    validate: bool = True,
) -> torch.Tensor:
    """The denoiser's estimate of the clean plan ``x0_hat [B, T, D]`` from ``x`` at ``levels`` (one call, no
    gradient): its output itself (``prediction="x0"``) or the one its predicted noise implies, clamped to
    ``[-clip_denoised, clip_denoised]`` when that is given.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.diffusion import DiffusionSchedule, clean_estimate
        >>> x0 = clean_estimate(lambda x, levels: x, DiffusionSchedule(4), torch.ones(1, 2, 3), torch.zeros(2, dtype=torch.long),
        ...                     prediction="x0", clip_denoised=0.5)
        >>> x0.unique().tolist()
        [0.5]
    """
    with torch.no_grad():
        out = denoiser(x, levels)
    if prediction == "epsilon":
        x0 = schedule.predict_x0(x, levels, out, validate)
    elif prediction == "x0":
        x0 = out
    else:
        raise ValueError(f"unknown prediction {prediction!r}: expected 'epsilon' or 'x0'")
    return x0 if clip_denoised is None else x0.clamp(-clip_denoised, clip_denoised)


def condition_first_state(x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
    """Inpaint the observed state: ``x[..., 0, :obs_dim] = state`` (``state: [B, obs_dim]``).

    Examples:
        >>> import torch
        >>> from torchrl_tdp.diffusion import condition_first_state
        >>> plan = torch.zeros(2, 3, 4)          # [B, T, obs_dim + act_dim] with obs_dim 2
        >>> condition_first_state(plan, torch.ones(2, 2))[:, 0]
        tensor([[1., 1., 0., 0.],
                [1., 1., 0., 0.]])
    """
    x = x.clone()
    x[..., 0, : state.shape[-1]] = state
    return x
