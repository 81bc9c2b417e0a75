"""TorchRL environments for evaluating planners on what a dataset was collected in."""
from __future__ import annotations

import functools
from typing import Any

import torch
from torchrl.data import TensorSpec
from torchrl.envs import (
    CatTensors,
    Compose,
    DoubleToFloat,
    EnvBase,
    GymEnv,
    InitTracker,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)


def register_robotics() -> None:
    """Register gymnasium-robotics' envs (PointMaze, FrankaKitchen) with gymnasium."""
    import gymnasium as gym

    from torchrl_tdp.extras import require

    gym.register_envs(*require("gymnasium_robotics", feature="PointMaze and FrankaKitchen environments"))


def make_base_env(env_id: str, env_kwargs: dict[str, Any] | None = None,
                  observation_keys: tuple[str, ...] = ("observation", "desired_goal")) -> TransformedEnv:
    """``GymEnv(env_id, **env_kwargs)`` with float32 data, dict observations concatenated (in
    ``observation_keys`` order, as the dataset loader does) into ``observation``, ``is_init``,
    ``step_count`` and ``episode_reward``.

    Examples:
        >>> from torchrl_tdp.envs import make_base_env
        >>> env = make_base_env("Pendulum-v1")
        >>> sorted(k for k in env.reset().keys() if k != "done" and k != "terminated" and k != "truncated")
        ['episode_reward', 'is_init', 'observation', 'step_count']
    """
    if env_id.startswith("PointMaze") or env_id.startswith("FrankaKitchen"):
        register_robotics()
    env = GymEnv(env_id, **(env_kwargs or {}))
    transforms = [DoubleToFloat()]
    obs_keys = [k for k in observation_keys if k in env.observation_spec.keys()]
    if "observation" in env.observation_spec.keys() and len(obs_keys) > 1:
        transforms.append(CatTensors(obs_keys, out_key="observation", del_keys=True, sort=False))
    transforms += [InitTracker(), StepCounter(), RewardSum()]
    return TransformedEnv(env, Compose(*transforms))


def make_env(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    *,
    num_envs: int = 1,
    parallel: bool = False,
    mp_start_method: str | None = None,
    primer_from: Any | None = None,
    observation_keys: tuple[str, ...] = ("observation", "desired_goal"),
) -> EnvBase:
    """One env, or ``num_envs`` in a ``SerialEnv``/``ParallelEnv`` (one batch planned together).

    ``primer_from``: a planner whose primers (its state; ``previous_reward`` for TDP's value
    criterion) are appended to the env. ``parallel``: a ``ParallelEnv`` (one process per env),
    its workers started by ``mp_start_method`` (``None``: torchrl's default, ``"fork"``, ``"spawn"``).

    Examples:
        >>> from torchrl_tdp.envs import close_env, make_env
        >>> env = make_env("Pendulum-v1", num_envs=2)            # a SerialEnv: the planner sees one batch
        >>> env.batch_size
        torch.Size([2])
        >>> close_env(env)
    """
    factory = functools.partial(make_base_env, env_id, env_kwargs, observation_keys)  # picklable, for ParallelEnv
    if num_envs == 1:
        env = factory()
    elif parallel:
        env = ParallelEnv(num_envs, factory, mp_start_method=mp_start_method)
    else:
        env = SerialEnv(num_envs, factory)
    if primer_from is None:
        return env
    primers = primer_from.make_tensordict_primer()
    if isinstance(env, TransformedEnv):
        env.append_transform(primers)
        return env
    return TransformedEnv(env, primers)


def env_from_spec(spec: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """``(env_id, kwargs)`` from a Minari/gymnasium ``EnvSpec`` dict (as a dataset stores it).

    Examples:
        >>> from torchrl_tdp.envs import env_from_spec
        >>> env_from_spec({"id": "Hopper-v5", "max_episode_steps": 1000, "kwargs": {}})
        ('Hopper-v5', {'max_episode_steps': 1000})
    """
    kwargs = dict(spec.get("kwargs") or {})
    if spec.get("max_episode_steps"):
        kwargs["max_episode_steps"] = spec["max_episode_steps"]
    return spec["id"], kwargs


def env_action_spec(spec: dict[str, Any]) -> TensorSpec:
    """The action spec (its bounds) of the env a dataset's ``EnvSpec`` dict names, read from a
    short-lived instance of it."""
    env = make_base_env(*env_from_spec(spec))
    try:
        return env.action_spec_unbatched.clone()
    finally:
        close_env(env)


def close_env(env: EnvBase) -> None:
    """``env.close()``, keeping the process's torch thread count: closing a torchrl batched env
    (``SerialEnv`` too) sets it to up to the count at torchrl's import plus its workers, which
    oversubscribes cores that one-thread jobs share (a BC run slowed 58 -> 8 steps/s after the
    first learning-curve evaluation closed its 5-env ``SerialEnv``: libgomp spinning). A batched
    env that never started (every evaluation round read back from disk) is closed already.

    Examples:
        >>> from torchrl_tdp.envs import close_env, make_env
        >>> env = make_env("Pendulum-v1", num_envs=2)
        >>> env.rollout(3).shape
        torch.Size([2, 3])
        >>> close_env(env)
    """
    threads = torch.get_num_threads()
    env.close(raise_if_closed=False)
    torch.set_num_threads(threads)
