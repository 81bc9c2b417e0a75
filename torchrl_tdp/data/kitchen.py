"""FrankaKitchen data in the format of Minari's ``D4RL/kitchen/{mixed,partial}-v2``.

D4RL's kitchen data are human demonstrations: they cannot be made here. What can be made is a
small dataset of random-action episodes written exactly as Minari writes the real ones
(FrankaKitchen-v1 with the dataset's four tasks, dictionary observations with a 59-dim
``observation`` and per-task ``achieved_goal`` / ``desired_goal`` dictionaries, reward = tasks
completed at that step, termination when all four are done), so the whole kitchen path (loader,
training, FrankaKitchen evaluation and D4RL's task-completion score) runs end to end without the
real data. A user with network access trains on the real ones: ``task=kitchen_mixed
dataset.download=true``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from torchrl_tdp.data.offline import staged_dataset
from torchrl_tdp.envs.builders import register_robotics
from torchrl_tdp.envs.scores import D4RL_REF_SCORES

KITCHEN_TASKS = {  # the four tasks of D4RL's kitchen datasets (and of their evaluation)
    "mixed": ["microwave", "kettle", "bottom burner", "light switch"],
    "partial": ["microwave", "kettle", "light switch", "slide cabinet"],
}


def generate_kitchen(kind: str = "mixed", episodes: int = 4, episode_steps: int = 280, seed: int = 0,
                     dataset_id: str | None = None, overwrite: bool = False) -> dict:
    """Write ``tdp/kitchen/<kind>-random-v0``: ``episodes`` random-action episodes of at most
    ``episode_steps`` steps on FrankaKitchen-v1 with ``kind``'s tasks; returns its card."""
    import gymnasium as gym
    import minari

    if kind not in KITCHEN_TASKS:
        raise ValueError(f"unknown kitchen dataset kind {kind!r}: expected one of {sorted(KITCHEN_TASKS)}")
    if episodes < 1 or episode_steps < 1:
        raise ValueError(f"episodes and episode_steps must be >= 1, got {episodes} and {episode_steps}")
    register_robotics()
    dataset_id = dataset_id or f"tdp/kitchen/{kind}-random-v0"
    ref_min, ref_max = D4RL_REF_SCORES["kitchen"]
    with staged_dataset(dataset_id, overwrite) as path:
        env = gym.make("FrankaKitchen-v1", tasks_to_complete=KITCHEN_TASKS[kind], max_episode_steps=episode_steps)
        env.action_space.seed(seed)
        buffers = [_random_episode(env, i, seed + i) for i in range(episodes)]
        minari.create_dataset_from_buffers(
            dataset_id=dataset_id, buffer=buffers, env=env, algorithm_name="random actions", author="torchrl_tdp",
            code_permalink="torchrl_tdp/data/kitchen.py", ref_min_score=ref_min, ref_max_score=ref_max,
            description=f"Random-action episodes in the format of D4RL/kitchen/{kind}-v2 (tasks {KITCHEN_TASKS[kind]}): "
                        "for testing the kitchen path, not for training a planner.",
        )
        env.close()
        returns = [float(np.sum(b.rewards)) for b in buffers]
        card = {"dataset_id": dataset_id, "env": "FrankaKitchen-v1", "tasks": KITCHEN_TASKS[kind], "seed": seed,
                "episodes": episodes, "tasks_completed_mean": float(np.mean(returns)),
                "ref_min_score": ref_min, "ref_max_score": ref_max,
                "note": "random actions in Minari's D4RL kitchen format; the real data are human demonstrations"}
        (Path(path) / "card.json").write_text(json.dumps(card, indent=2))
    return card


def _stack(steps: list) -> dict | np.ndarray:
    """Per-step (nested) dictionary observations -> one (nested) dictionary of ``[T + 1, ...]`` arrays."""
    if isinstance(steps[0], dict):
        return {k: _stack([step[k] for step in steps]) for k in steps[0]}
    return np.stack(steps)


def _random_episode(env, index: int, seed: int):
    from minari.data_collector import EpisodeBuffer

    obs, _ = env.reset(seed=seed)
    observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
    done = False
    while not done:
        action = env.action_space.sample()
        obs, reward, terminated, truncated, _ = env.step(action)
        observations.append(obs)
        actions.append(action)
        rewards.append(reward)
        terminations.append(terminated)
        truncations.append(truncated)
        done = terminated or truncated
    return EpisodeBuffer(id=index, seed=seed, observations=_stack(observations), actions=np.stack(actions),
                         rewards=np.asarray(rewards, dtype=np.float64), terminations=np.asarray(terminations),
                         truncations=np.asarray(truncations))
