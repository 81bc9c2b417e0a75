"""``make_*`` builders of the TDP recipes (torchrl sota-implementations style)."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from torchrl_tdp.checkpoint import Checkpoint
from torchrl_tdp.data import SegmentDataset
from torchrl_tdp.data.generate import load_or_generate
from torchrl_tdp.data.normalizers import Normalizer
from torchrl_tdp.data.offline import OfflineData
from torchrl_tdp.diffusion import GuideConfig, check_temporal_layout
from torchrl_tdp.envs import env_from_spec, make_env
from torchrl_tdp.factory import make_models, make_planner, resolve_device
from torchrl_tdp.files import FolderLock  # noqa: F401  (the recipes import it from here)
from torchrl_tdp.objectives import InverseDynamicsLoss, TemporalDiffusionLoss, ValueGuideLoss
from torchrl_tdp.runs import (  # noqa: F401  (the recipes import them from here)
    check_writable,
    close_logger,
    make_logger,
    seed_everything,
    set_cpu_math,
)
from torchrl_tdp.schema import MODEL_RULES, TDP_RULES, check_config, integer

MODEL_KEYS = tuple(MODEL_RULES)  # the profile's keys that fix the networks' shapes


@dataclass
class Distributed:
    """This process's place in a ``torchrun`` job (``world_size == 1`` without one)."""

    rank: int
    world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(cfg: DictConfig) -> Distributed:
    """Join the ``torch.distributed`` job torchrun started (env ``WORLD_SIZE`` > 1): nccl with one
    GPU per process (``LOCAL_RANK``) when CUDA is used, gloo on CPUs; else a single process."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    device = resolve_device(cfg.device)
    if world_size == 1:
        return Distributed(0, 1, device)
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    return Distributed(dist.get_rank(), dist.get_world_size(), device)


class LossSum(nn.Module):
    """``batch -> (sum of the loss_* terms, every logged value)``: one module for DDP to wrap."""

    def __init__(self, losses: nn.ModuleDict):
        super().__init__()
        self.losses = losses

    def forward(self, batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        outputs = {key: value for loss in self.losses.values() for key, value in loss(batch).items()}
        total = sum(value for key, value in outputs.items() if key.startswith("loss_"))
        return total, outputs


class Update:
    """One training step on a segment batch, in one place: the losses, backward, each model's
    gradients clipped to norm ``grad_clip``, the optimizer step and the EMA.

    ``update(batch, step)`` makes training step ``step`` (1-based) and returns every logged value
    and ``grad_norm_<model>`` (before clipping). A non-finite loss or gradient norm raises
    ``FloatingPointError`` before the optimizer steps, so the weights stay as they were. The EMA
    (none with ``ema=None``) averages every ``ema_every`` steps, and copies the weights until step
    ``ema_start``.
    """

    def __init__(self, loss_sum: nn.Module, models: nn.ModuleDict, optimizer: torch.optim.Optimizer | None,
                 ema: AveragedModel | None, grad_clip: float, ema_every: int = 1, ema_start: int = 0):
        self.loss_sum, self.models, self.optimizer, self.ema = loss_sum, models, optimizer, ema
        self.grad_clip, self.ema_every, self.ema_start = grad_clip, ema_every, ema_start

    def gradients(self, batch) -> dict[str, float]:
        """The step up to the optimizer's: losses, backward and clipping; returns the logged values."""
        total, outputs = self.loss_sum(batch)
        metrics = {key: float(value.detach()) for key, value in outputs.items()}
        self.models.zero_grad(set_to_none=True)
        total.backward()
        for name, module in self.models.items():
            metrics[f"grad_norm_{name}"] = float(torch.nn.utils.clip_grad_norm_(module.parameters(), self.grad_clip))
        return metrics

    def __call__(self, batch, step: int) -> dict[str, float]:
        metrics = self.gradients(batch)
        bad = [k for k, v in metrics.items() if k.startswith(("loss_", "grad_norm_")) and not math.isfinite(v)]
        if bad:
            raise FloatingPointError(f"training diverged at step {step}: non-finite "
                                     + ", ".join(f"{k}={metrics[k]}" for k in bad))
        self.optimizer.step()
        if self.ema is not None and step % self.ema_every == 0:
            if step < self.ema_start:
                self.ema.module.load_state_dict(self.models.state_dict())
            else:
                self.ema.update_parameters(self.models)
        return metrics


def make_update(cfg: DictConfig, loss_sum: nn.Module, models: nn.ModuleDict, optimizer: torch.optim.Optimizer,
                ema: AveragedModel) -> Update:
    """The recipe's :class:`Update` at ``cfg.train``'s clipping and EMA settings."""
    train = cfg.train
    return Update(loss_sum, models, optimizer, ema, train.grad_clip, train.ema_every, train.ema_start)


def validate_config(cfg: DictConfig) -> None:
    """Refuse out-of-range or mistyped settings before any work, naming the key, value and range
    (:data:`torchrl_tdp.schema.TDP_RULES`; the planners' own settings when they are built)."""
    check_config(cfg, TDP_RULES)
    for name, planner in cfg.planners.items():
        if planner.get("guide") is not None:
            try:
                GuideConfig(**planner.guide)
            except (TypeError, ValueError) as err:
                raise ValueError(f"config planners.{name}.guide is invalid: {err}") from err
    for setting in ("planner_episodes", "planner_max_steps"):
        for name, value in cfg.evaluate[setting].items():
            if name not in cfg.planners or not integer(1)[0](value):
                raise ValueError(f"config evaluate.{setting}.{name}={value!r} is invalid: expected a configured "
                                 f"planner ({sorted(cfg.planners)}) and an integer >= 1")
    if cfg.loss.layout != "uniform":
        p = cfg.profile
        check_temporal_layout(p.horizon, p.kappa, p.num_steps, 2 if p.states_only else 1)


def check_planners(cfg: DictConfig) -> None:
    """Build the planners the run evaluates (``evaluate.planners``, and ``tdp`` for the quick
    evaluations of ``train.eval_every``) on the profile's networks for one observation and one
    action dimension, before any data is loaded: a setting that loading the finished checkpoint
    would refuse is refused now, naming the planner."""
    model_cfg, loss_cfg = model_config(cfg), OmegaConf.to_container(cfg.loss, resolve=True)
    models, norm = make_models(model_cfg, 1, 1), Normalizer(torch.zeros(1), torch.ones(1))
    for name in dict.fromkeys([*cfg.evaluate.planners, *(["tdp"] if cfg.train.eval_every else [])]):
        if name not in cfg.planners:
            raise ValueError(f"config evaluate.planners names {name!r}, which cfg.planners does not configure: "
                             f"expected some of {sorted(cfg.planners)}")
        planner_cfg = cfg.planners[name]
        try:
            make_planner(OmegaConf.to_container(planner_cfg, resolve=True), models, model_cfg, norm, norm,
                         loss_cfg=loss_cfg, reward_scale=cfg.dataset.reward_scale)
        except (ValueError, TypeError, KeyError) as err:
            raise ValueError(f"config planners.{name} is invalid for this run ({type(err).__name__}: {err}); "
                             "nothing was trained") from err


def model_config(cfg: DictConfig) -> dict[str, Any]:
    """The part of the profile that fixes the networks' shapes (saved in checkpoints)."""
    return {k: OmegaConf.to_container(cfg.profile, resolve=True)[k] for k in MODEL_KEYS}


def make_offline_data(cfg: DictConfig, generate_missing: bool = False) -> OfflineData:
    """Load ``cfg.dataset.spec``; with ``generate_missing``, make the task's own dataset first
    (only when the spec is that dataset: a misspelled or foreign id fails with its own error)."""
    return load_or_generate(cfg.dataset.spec, cfg.task if generate_missing else None, cfg.dataset.download)


def make_dataset(cfg: DictConfig, data: OfflineData, normalizers: tuple[Normalizer, Normalizer] | None = None,
                 batch_size: int | None = None) -> SegmentDataset:
    """Training segments of ``data`` as ``cfg`` sets them up; ``normalizers`` (a checkpoint's)
    instead of fitting them on ``data``."""
    return SegmentDataset(
        data, horizon=cfg.profile.horizon, batch_size=batch_size or cfg.train.batch_size,
        normalizer=cfg.dataset.normalizer, discount=cfg.dataset.discount,
        termination_penalty=cfg.dataset.termination_penalty, reward_scale=cfg.dataset.reward_scale,
        value_horizon=cfg.dataset.value_horizon, normalizers=normalizers,
    )


def make_losses(cfg: DictConfig, models: nn.ModuleDict, obs_dim: int, action_dim: int) -> nn.ModuleDict:
    prof, loss = cfg.profile, cfg.loss
    common = dict(kappa=prof.kappa, layout=loss.layout, uniform_prob=loss.uniform_prob, crop_prob=loss.crop_prob,
                  states_only=prof.states_only)
    diffusion = TemporalDiffusionLoss(
        models["denoiser"], prof.num_steps, obs_dim, action_dim, prediction=prof.prediction,
        action_weight=loss.action_weight, condition_dropout=loss.condition_dropout,
        condition_scale=cfg.task.returns_scale, **common,
    )
    diffusion.set_keys(condition="value_target")  # Decision Diffuser conditions on the return-to-go
    losses = nn.ModuleDict({
        "diffusion": diffusion,
        "value": ValueGuideLoss(models["value"], prof.num_steps, obs_dim, action_dim, **common),
    })
    if "inverse_dynamics" in models:
        losses["inverse_dynamics"] = InverseDynamicsLoss(models["inverse_dynamics"], obs_dim, action_dim)
    return losses


OPTIMIZER_KEYS = ("lr", "weight_decay")


def make_optimizer(cfg: DictConfig, models: nn.Module) -> torch.optim.Optimizer:
    """AdamW over all parameters at once (``foreach``: the same updates to the bit as the per-tensor
    loop, PyTorch's CPU default; its step 1.8x faster on the cpu profile's 238 tensors). A resumed
    optimizer keeps the implementation its checkpoint recorded (the same updates either way)."""
    return torch.optim.AdamW(models.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay, foreach=True)


def apply_optimizer_settings(cfg: DictConfig, optimizer: torch.optim.Optimizer) -> dict[str, tuple[float, float]]:
    """After loading a resumed optimizer's state, use this run's ``train.lr`` / ``weight_decay``
    (so the config the checkpoint records is what trained it); returns what changed."""
    changed = {}
    for key in OPTIMIZER_KEYS:
        new = float(cfg.train[key])
        for group in optimizer.param_groups:
            if group[key] != new:
                changed[key] = (group[key], new)
                group[key] = new
    return changed


def make_ema(cfg: DictConfig, models: nn.Module) -> AveragedModel:
    return AveragedModel(models, multi_avg_fn=get_ema_multi_avg_fn(cfg.train.ema_decay), use_buffers=True)


def make_eval_env(checkpoint: Checkpoint, num_envs: int, primer_from=None, max_steps: int | None = None):
    """The dataset's evaluation env, checked against the checkpoint's sizes."""
    spec = checkpoint.trained_on.eval_env_spec
    if not spec:
        raise ValueError("the checkpoint records no evaluation environment (its dataset has no env spec)")
    env_id, kwargs = env_from_spec(spec)
    if max_steps:
        kwargs["max_episode_steps"] = max_steps
    env = make_env(env_id, kwargs, num_envs=num_envs, primer_from=primer_from,
                   observation_keys=checkpoint.trained_on.observation_keys)
    checkpoint.check_dimensions(env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1], f"env {env_id}")
    return env


def make_planners(cfg: DictConfig, names, models, checkpoint: Checkpoint, obs_norm, act_norm, action_spec,
                  device: torch.device | None = None) -> dict[str, Any]:
    """The planners ``names`` of ``cfg.planners`` on the trained models, on ``device`` (default
    ``cfg.device``)."""
    unknown = [n for n in names if n not in cfg.planners]
    if unknown:
        raise KeyError(f"unknown planners {unknown}: configured ones are {sorted(cfg.planners)}")
    device = device or resolve_device(cfg.device)
    return {
        name: make_planner(cfg.planners[name], models, checkpoint.model_config, obs_norm, act_norm, action_spec,
                           loss_cfg=checkpoint.config["loss"], reward_scale=cfg.dataset.reward_scale,
                           trained_on=checkpoint.trained_on).to(device)
        for name in names
    }
