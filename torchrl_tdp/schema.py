"""The config schema: every setting's type and range, written once.

A rule is ``(check, expected)``: ``check(value) -> bool`` and the words naming what is expected.
:func:`check_config` refuses the first key of a rule table whose value breaks its rule, naming the
key, the value and the range. The tables:

- :data:`MODEL_RULES`: a model config (the profile's network sizes; :data:`MODEL_DEFAULTS` fills the keys
  it may leave out). :func:`torchrl_tdp.factory.make_models` checks every model config it builds from,
  a checkpoint's included.
- :data:`TDP_RULES`: the TDP recipes (``sota-implementations/tdp``); ``profile.*`` are the model rules.
- :data:`BASELINE_RULES` and :data:`ALGO_RULES`: the offline-RL baselines (``sota-implementations/baselines``),
  sharing the training-loop keys of :data:`LOOP_RULES` with the TDP recipes.

Planner settings are checked by the planners' constructors, which every recipe calls before any work.

Examples:
    >>> check_config({"train": {"steps": 0}}, {"train.steps": integer(1)})
    Traceback (most recent call last):
    ...
    ValueError: config train.steps=0 is invalid: expected an integer >= 1
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Callable

from torchrl_tdp.data.normalizers import NORMALIZER_KINDS
from torchrl_tdp.diffusion import LAYOUTS
from torchrl_tdp.modules.temporal_unet import LEVEL_CONDITIONING
from torchrl_tdp.objectives.diffusion import PREDICTIONS

Rule = tuple[Callable[[Any], bool], str]


def integer(minimum: int) -> Rule:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= minimum, f"an integer >= {minimum}"


def number(low: float, high: float, low_open: bool = False) -> Rule:
    def ok(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and (
            low < v if low_open else low <= v) and v <= high
    return ok, f"a finite number in {'(' if low_open else '['}{low}, {high}]"


def one_of(*options: Any, meaning: str = "") -> Rule:
    """One of ``options``; ``meaning`` says what each is."""
    return lambda v: v in options, f"one of {list(options)}" + (f" ({meaning})" if meaning else "")


def integers(minimum: int) -> Rule:
    """A non-empty list of integers >= ``minimum``."""
    each = integer(minimum)[0]

    def ok(v):
        return isinstance(v, Sequence) and not isinstance(v, str) and len(v) > 0 and all(each(x) for x in v)
    return ok, f"a non-empty list of integers >= {minimum}"


def optional(rule: Rule) -> Rule:
    """``null`` or what ``rule`` accepts."""
    return lambda v: v is None or rule[0](v), f"null or {rule[1]}"


def _select(cfg: Mapping, key: str) -> Any:
    for part in key.split("."):
        if not isinstance(cfg, Mapping):
            return None
        cfg = cfg.get(part)
    return cfg


def check_config(cfg: Mapping, rules: Mapping[str, Rule], prefix: str = "config ") -> None:
    """Raise ``ValueError`` naming the first key of ``rules`` whose value in ``cfg`` breaks its rule."""
    for key, (ok, expected) in rules.items():
        value = _select(cfg, key)
        if not ok(value):
            shown = list(value) if isinstance(value, Sequence) and not isinstance(value, str) else value
            raise ValueError(f"{prefix}{key}={shown!r} is invalid: expected {expected}")


MODEL_DEFAULTS: dict[str, Any] = {  # what a model config (an older checkpoint's) may leave out
    "kernel_size": 5, "level_conditioning": "position", "prediction": "epsilon", "value_hidden": 256,
    "states_only": False, "inverse_hidden": 256, "inverse_context": 1, "condition_dim": 0,
}

MODEL_RULES: dict[str, Rule] = {
    "horizon": integer(1), "num_steps": integer(1), "kappa": integer(1), "dim": integer(1),
    "dim_mults": integers(1), "kernel_size": integer(1),
    "level_conditioning": one_of(*LEVEL_CONDITIONING), "prediction": one_of(*PREDICTIONS),
    "value_hidden": integer(1), "states_only": one_of(True, False), "inverse_hidden": integer(1),
    "inverse_context": integer(1), "condition_dim": integer(0),
}

LOOP_RULES: dict[str, Rule] = {  # the training loop's keys, the same in every recipe
    "seed": integer(0), "train.steps": integer(1), "train.batch_size": integer(1), "train.log_every": integer(1),
    "train.checkpoint_every": integer(1), "train.threads": integer(1), "train.eval_every": integer(0),
    "train.eval_episodes": integer(1), "evaluate.episodes": integer(1), "evaluate.num_envs": integer(1),
    "evaluate.max_steps": optional(integer(1)),
}

TDP_RULES: dict[str, Rule] = {
    **{f"profile.{key}": rule for key, rule in MODEL_RULES.items()},
    "profile.num_candidates": integer(1), "profile.top_m": integer(1), **LOOP_RULES,
    "train.lr": number(0, math.inf, low_open=True), "train.weight_decay": number(0, math.inf),
    "train.grad_clip": number(0, math.inf, low_open=True), "train.ema_decay": number(0, 1),
    "train.ema_every": integer(1), "train.ema_start": integer(0), "evaluate.threads": integer(1),
    "evaluate.exploration": one_of("random", "deterministic"),
    "loss.layout": one_of(*LAYOUTS), "loss.uniform_prob": number(0, 1),
    "loss.crop_prob": number(0, 1), "loss.action_weight": number(0, 1e6), "loss.condition_dropout": number(0, 1),
    "task.returns_scale": number(0, 1e9, low_open=True), "dataset.discount": number(0, 1, low_open=True),
    "dataset.reward_scale": number(-1e9, 1e9), "dataset.value_horizon": optional(integer(1)),
    "dataset.normalizer": one_of(*NORMALIZER_KINDS), "clip_denoised": optional(number(0, 1e6, low_open=True)),
    "dataset_loss.batches": integer(1), "dataset_loss.batch_size": integer(1),
}

_CRITIC_RULES = {"algo.critic_lr": number(0, 1, low_open=True), "algo.gamma": number(0, 1, low_open=True),
                 "algo.tau": number(0, 1, low_open=True)}

BASELINE_RULES: dict[str, Rule] = {
    **LOOP_RULES, "evaluate.checkpoints": integer(1), "evaluate.checkpoint_spacing": integer(1),
    "algo.actor_lr": number(0, 1, low_open=True), "algo.reward_multiplier": number(0, 1e6, low_open=True),
    "algo.reward_bias": number(-1e6, 1e6), "algo.reward_normalization": one_of("returns", "none"),
    "algo.hidden_sizes": integers(1), "algo.critic_hidden_sizes": optional(integers(1)),
    "algo.init": one_of("torch", "corl", meaning="torch's default initialization, or CORL's"),
}

STOCHASTIC_ACTOR_RULES: dict[str, Rule] = {  # a tanh-normal actor's
    "algo.actor_scale_lb": number(0, 1e3, low_open=True), "algo.actor_log_std_offset": number(-20, 20),
    "algo.actor_scale_mapping": one_of("exp", "softplus", "biased_softplus_1.0"),
}

ALGO_RULES: dict[str, dict[str, Rule]] = {  # each method's own
    "iql": {**_CRITIC_RULES, "algo.expectile": number(0, 1, low_open=True),
            "algo.temperature": number(0, 1e6, low_open=True)},
    "cql": {**_CRITIC_RULES, "algo.alpha_lr": number(0, 1, low_open=True), "algo.min_q_weight": number(0, 1e6),
            "algo.temperature": number(0, 1e6, low_open=True), "algo.num_random": integer(1),
            "algo.bc_steps": integer(0),
            "algo.penalty": one_of("torchrl", "per_state", meaning="CQLLoss's own penalty, or the CQL paper's "
                                   "log-sum-exp over each state's sampled actions")},
    "td3bc": {**_CRITIC_RULES, "algo.alpha": number(0, 1e6), "algo.policy_noise": number(0, 1e6),
              "algo.noise_clip": number(0, 1e6), "algo.policy_update_delay": integer(1)},
    "bc": {},
    "bc_nll": {},
}
