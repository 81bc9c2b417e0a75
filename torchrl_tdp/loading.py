"""Load a trained checkpoint into ready-to-act planners, outside the recipes.

    planner = torchrl_tdp.load_planner("runs/pointmaze_umaze-cpu/checkpoint.pt", "tdp", num_candidates=32)
    env = make_env(*env_from_spec(planner.eval_env_spec), primer_from=planner, observation_keys=planner.observation_keys)
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import nn
from torchrl.data import TensorSpec

from torchrl_tdp.checkpoint import Checkpoint
from torchrl_tdp.data.normalizers import DataNormalizer, normalizer_from_state
from torchrl_tdp.envs import env_action_spec
from torchrl_tdp.factory import make_models, make_planner
from torchrl_tdp.planners import DiffusionPlannerBase


def _normalizers(checkpoint: Checkpoint) -> tuple[DataNormalizer, DataNormalizer]:
    """The observation and action normalizers a checkpoint was trained with."""
    norms = checkpoint.normalizers
    return tuple(normalizer_from_state(norms[name]) for name in ("observation", "action"))


def load_trained(path: str | Path, use_ema: bool = True) -> tuple[Checkpoint, nn.ModuleDict, DataNormalizer, DataNormalizer]:
    """A planner checkpoint, its (EMA) models in eval mode and its normalizers.

    Examples:
        >>> import torchrl_tdp
        >>> from torchrl_tdp.zoo import zoo_checkpoint
        >>> ckpt, models, obs_norm, act_norm = torchrl_tdp.load_trained(zoo_checkpoint("hopper_medium-cpu-s0"))
        >>> sorted(models.keys()), ckpt.step, ckpt.trained_on.dataset_id, obs_norm.dim, act_norm.dim
        (['denoiser', 'value'], 40000, 'minari:tdp/hopper/medium-v0', 11, 3)
    """
    checkpoint = Checkpoint.load(path)
    if checkpoint.model_config is None:
        raise ValueError(f"checkpoint {path} holds no planner model (no model_config): a baseline's? "
                         "load it with torchrl_tdp.checkpoint.Checkpoint.load")
    models = make_models(checkpoint.model_config, checkpoint.obs_dim, checkpoint.action_dim)
    weights = checkpoint.weights(use_ema)
    bad = [k for k, v in weights.items() if v.is_floating_point() and not bool(v.isfinite().all())]
    if bad:
        raise ValueError(f"checkpoint {path} has non-finite weights ({bad[:3]}{'...' if len(bad) > 3 else ''}): "
                         "its training diverged; use an earlier checkpoint")
    try:
        models.load_state_dict(weights)
    except RuntimeError as err:
        raise ValueError(f"checkpoint {path} does not match its own model config: {err}") from err
    models.eval()
    return (checkpoint, models, *_normalizers(checkpoint))


def load_planner(
    checkpoint: str | Path,
    planner: str = "tdp",
    *,
    action_spec: TensorSpec | None = None,
    use_ema: bool = True,
    **overrides: Any,
) -> DiffusionPlannerBase:
    """A ready planner on a trained checkpoint: its (EMA) networks, normalizers and the
    settings of ``planner`` in the checkpoint's config (``tdp``, ``unguided``, ``diffuser``,
    ``ddim``, ``warm_start``, ...), updated by ``overrides``.

    The planner is checked against the layouts the model was trained on, and carries
    ``eval_env_spec`` (the env its dataset came from), ``observation_keys`` (the dictionary
    observation entries it concatenates), ``dataset_id`` and ``ref_scores``.
    Actions are clipped to ``action_spec``'s bounds; without one, to the bounds of the
    checkpoint's evaluation env (``eval_env_spec``), when it records one.

    Examples:
        >>> import torchrl_tdp
        >>> from torchrl_tdp.zoo import zoo_checkpoint
        >>> planner = torchrl_tdp.load_planner(zoo_checkpoint("hopper_medium-cpu-s0"), "diffuser", num_candidates=8)
        >>> type(planner).__name__, planner.num_candidates, planner.dataset_id
        ('DiffuserPlanner', 8, 'minari:tdp/hopper/medium-v0')
    """
    trained, models, obs_norm, act_norm = load_trained(checkpoint, use_ema)
    if action_spec is None and trained.trained_on.eval_env_spec:
        action_spec = env_action_spec(trained.trained_on.eval_env_spec)
    planners = trained.config["planners"]
    if planner not in planners:
        raise KeyError(f"checkpoint {checkpoint} configures no planner {planner!r}: it has {sorted(planners)}")
    reward_scale = overrides.pop("reward_scale", trained.config["dataset"]["reward_scale"])
    return make_planner(planners[planner], models, trained.model_config, obs_norm, act_norm, action_spec,
                        loss_cfg=trained.config["loss"], reward_scale=reward_scale, trained_on=trained.trained_on,
                        **overrides)
