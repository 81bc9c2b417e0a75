"""Build networks and planners from plain config mappings (hydra ``DictConfig`` or ``dict``).

Model config keys: ``horizon, num_steps, kappa, dim, dim_mults, kernel_size,
level_conditioning, prediction, value_hidden, states_only, inverse_hidden`` and
``condition_dim`` (1: a return-conditioned denoiser for Decision Diffuser; default 0).
Planner config keys: ``type`` (``tdp`` | ``diffuser`` | ``dd``) plus that class's keyword
arguments and ``guide`` (a :class:`~torchrl_tdp.diffusion.GuideConfig` mapping, or null for none;
Decision Diffuser takes none).
"""
from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import nn
from torchrl.data import TensorSpec

from torchrl_tdp.data.normalizers import Normalizer
from torchrl_tdp.diffusion import DiffusionSchedule, GuideConfig, LevelSampler
from torchrl_tdp.modules import InverseDynamics, TemporalUnet, ValueNetwork
from torchrl_tdp.planners import (
    DecisionDiffuserPlanner,
    DiffuserPlanner,
    DiffusionPlannerBase,
    TemporalDiffusionPlanner,
    TreeWarmStartPlanner,
)
from torchrl_tdp.schema import MODEL_DEFAULTS, MODEL_RULES, check_config

PLANNER_TYPES = {"tdp": TemporalDiffusionPlanner, "diffuser": DiffuserPlanner, "dd": DecisionDiffuserPlanner,
                 "tree_warm_start": TreeWarmStartPlanner}


def resolve_device(name: str | None = "auto") -> torch.device:
    """``"auto"`` (or ``None``): CUDA when available, else the CPU; otherwise ``torch.device(name)``."""
    if name in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} was asked for, but CUDA is not available here: use device=cpu or auto")
    return device


def transition_dim(model_cfg: Mapping, obs_dim: int, action_dim: int) -> int:
    return obs_dim + (0 if model_cfg.get("states_only", False) else action_dim)


def make_models(model_cfg: Mapping, obs_dim: int, action_dim: int) -> nn.ModuleDict:
    """``denoiser`` and ``value`` on plans of ``transition_dim``; ``inverse_dynamics`` when states-only.

    ``model_cfg`` is checked against :data:`~torchrl_tdp.schema.MODEL_RULES` (with
    :data:`~torchrl_tdp.schema.MODEL_DEFAULTS` for the keys it leaves out)."""
    model_cfg = {**MODEL_DEFAULTS, **model_cfg}
    check_config(model_cfg, MODEL_RULES, prefix="model config ")
    d = transition_dim(model_cfg, obs_dim, action_dim)
    common = dict(
        num_steps=model_cfg["num_steps"], dim=model_cfg["dim"], dim_mults=tuple(model_cfg["dim_mults"]),
        kernel_size=model_cfg["kernel_size"], level_conditioning=model_cfg["level_conditioning"],
    )
    models = nn.ModuleDict({
        "denoiser": TemporalUnet(d, condition_dim=model_cfg["condition_dim"], **common),
        "value": ValueNetwork(d, hidden_dim=model_cfg["value_hidden"], **common),
    })
    if model_cfg["states_only"]:
        models["inverse_dynamics"] = InverseDynamics(obs_dim, action_dim, hidden_dim=model_cfg["inverse_hidden"],
                                                     context=model_cfg["inverse_context"])
    return models


def make_level_samplers(model_cfg: Mapping, loss_cfg: Mapping) -> tuple[LevelSampler, LevelSampler]:
    """The training layouts of the denoiser and of the value guide, as the recipes' losses draw them.

    ``loss_cfg`` keys: ``layout``, ``uniform_prob``, ``crop_prob``.
    """
    ppl = 2 if model_cfg.get("states_only", False) else 1
    args = (model_cfg["horizon"], model_cfg["num_steps"], model_cfg["kappa"], loss_cfg["layout"],
            loss_cfg.get("uniform_prob", 0.5), ppl, loss_cfg.get("crop_prob", 0.0))
    return LevelSampler(*args, noisy_only=True), LevelSampler(*args, noisy_only=False)


def make_planner(
    planner_cfg: Mapping,
    models: nn.ModuleDict,
    model_cfg: Mapping,
    obs_normalizer: Normalizer,
    action_normalizer: Normalizer,
    action_spec: TensorSpec | None = None,
    loss_cfg: Mapping | None = None,
    reward_scale: float = 1.0,
    **overrides: Any,
) -> DiffusionPlannerBase:
    """A planner of ``planner_cfg['type']`` running the trained ``models``.

    ``reward_scale`` is the factor the value targets were trained with (the dataset's); TDP's
    value criterion applies it to the env's rewards (other planners do not read rewards). With
    ``loss_cfg`` (the training's loss settings), the planner is refused if it would feed either
    network a noise-level layout that training never produced. ``overrides`` replace settings
    of ``planner_cfg``; ``guide`` may be ``None`` (unguided), a mapping or a :class:`GuideConfig`.
    """
    options = {k: v for k, v in dict(planner_cfg).items() if k not in ("type", "guide")}
    guide_cfg = overrides.pop("guide", planner_cfg.get("guide", {}))
    options.update(overrides)
    kind = planner_cfg.get("type", "tdp")
    if kind not in PLANNER_TYPES:
        raise ValueError(f"unknown planner type {kind!r}: expected one of {sorted(PLANNER_TYPES)}")
    guide = guide_cfg if guide_cfg is None or isinstance(guide_cfg, GuideConfig) else GuideConfig(**dict(guide_cfg))
    if kind == "tdp":
        options.setdefault("kappa", model_cfg["kappa"])
        options.setdefault("reward_scale", reward_scale)
    networks = (models["denoiser"],) if kind == "dd" else (models["denoiser"], models["value"])
    planner = PLANNER_TYPES[kind](
        *networks,
        DiffusionSchedule(model_cfg["num_steps"]),
        obs_normalizer,
        action_normalizer,
        horizon=model_cfg["horizon"],
        guide=guide,
        prediction=model_cfg.get("prediction", MODEL_DEFAULTS["prediction"]),
        inverse_dynamics=models["inverse_dynamics"] if "inverse_dynamics" in models else None,
        action_spec=action_spec,
        **options,
    )
    if loss_cfg is not None:
        planner.check_layouts(*make_level_samplers(model_cfg, loss_cfg))
    return planner
