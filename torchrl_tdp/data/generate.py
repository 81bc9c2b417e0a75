"""Make offline datasets here, in Minari's format: ``python -m torchrl_tdp.data.generate NAME``.

Names: ``pointmaze-umaze``, ``pointmaze-medium``, ``pointmaze-large`` (``--reward sparse`` for
sparse rewards), written as ``tdp/pointmaze/<maze>-<reward>-v0``; and ``<env>-<kind>`` for
``env`` in hopper, walker2d, halfcheetah and ``kind`` in random, medium, medium-replay, expert,
medium-expert (from the committed behaviour policies), written as ``tdp/<env>/<kind>-v0``; and
``kitchen-mixed``, ``kitchen-partial``: random-action FrankaKitchen episodes in the format of
Minari's ``D4RL/kitchen/<kind>-v2`` (for testing the kitchen path: the real data are human
demonstrations), written as ``tdp/kitchen/<kind>-random-v0``. Datasets go under ``$MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``) with a dataset
card (``card.json``) beside the data.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from torchrl_tdp.data import locomotion, pointmaze
from torchrl_tdp.data.kitchen import KITCHEN_TASKS, generate_kitchen
from torchrl_tdp.data.offline import OfflineData, load_offline_data, parse_spec, staged_dataset
from torchrl_tdp.extras import require

DEFAULT_STEPS = {"umaze": 1_000_000, "medium": 1_000_000, "large": 1_000_000}


def pointmaze_dataset_id(maze: str, reward_type: str, max_dwell: int = 0) -> str:
    return f"tdp/pointmaze/{maze}-{reward_type}{'-dwell' if max_dwell else ''}-v0"


def generate_pointmaze(
    maze: str,
    reward_type: str = "dense",
    total_steps: int | None = None,
    episode_steps: int = 1000,
    action_noise: float = 0.1,
    seed: int = 0,
    dataset_id: str | None = None,
    overwrite: bool = False,
    ref_episodes: int = 20,
    progress: bool = True,
    max_dwell: int = 0,
) -> dict:
    """Generate a PointMaze dataset with the waypoint controller; returns its card.

    ``max_dwell > 0``: the controller stays on each reached goal for ``0..max_dwell`` steps
    (uniform) before the next goal is drawn, so the data holds both staying and leaving.
    """
    if int(max_dwell) != max_dwell or max_dwell < 0:
        raise ValueError(f"max_dwell must be an integer >= 0, got {max_dwell}")
    import minari
    from minari.data_collector import EpisodeBuffer

    dataset_id = dataset_id or pointmaze_dataset_id(maze, reward_type, max_dwell)
    total_steps = DEFAULT_STEPS[maze] if total_steps is None else total_steps
    with staged_dataset(dataset_id, overwrite) as path:
        start = time.perf_counter()
        env = pointmaze.make_pointmaze(maze, reward_type, continuing=True, reset_target=not max_dwell,
                                       max_episode_steps=episode_steps)
        controller = pointmaze.WaypointController.for_env(env, action_noise=action_noise)
        rng = np.random.default_rng(seed)
        episodes, goals, returns = [], [], []
        steps = 0
        with tqdm(total=total_steps, desc=f"pointmaze-{maze}", unit="step", disable=not progress) as bar:
            while steps < total_steps:
                length = min(episode_steps, total_steps - steps)
                buffers, reached = pointmaze.collect_episode(env, controller, length, seed + len(episodes), rng, max_dwell)
                episodes.append(EpisodeBuffer(id=len(episodes), seed=seed + len(episodes), **buffers))
                goals.append(reached)
                returns.append(float(buffers["rewards"].sum()))
                n = len(buffers["actions"])
                steps += n
                bar.update(n)
        refs = pointmaze.reference_scores(maze, reward_type, episodes=ref_episodes, seed=seed + 10_000)
        eval_env = pointmaze.make_pointmaze(maze, reward_type, continuing=True, reset_target=False)
        minari.create_dataset_from_buffers(
            dataset_id=dataset_id,
            buffer=episodes,
            env=env,
            eval_env=eval_env.spec,
            algorithm_name="WaypointController (BFS on the maze grid + PD control)",
            author="torchrl_tdp",
            code_permalink="torchrl_tdp/data/generate.py",
            ref_min_score=refs["ref_min_score"],
            ref_max_score=refs["ref_max_score"],
            description=(
                f"PointMaze {maze} ({reward_type} reward) driven by a waypoint controller to goals drawn anew "
                + (f"after it stayed 0-{max_dwell} steps (uniform) on each reached goal. " if max_dwell
                   else "when reached, as D4RL made maze2d. ")
                + f"Action noise std {action_noise}, seed {seed}."
            ),
        )
        seconds = time.perf_counter() - start
        returns_np = np.asarray(returns)
        card = {
            "dataset_id": dataset_id,
            "env": pointmaze.MAZES[maze],
            "reward_type": reward_type,
            "episodes": len(episodes),
            "steps": steps,
            "episode_steps": episode_steps,
            "action_noise": action_noise,
            "max_dwell": max_dwell,
            "seed": seed,
            "return_mean": float(returns_np.mean()),
            "return_std": float(returns_np.std()),
            "return_min": float(returns_np.min()),
            "return_max": float(returns_np.max()),
            "goals_reached": int(sum(goals)),
            # every episode ends with one goal still pending
            "goal_success_rate": float(sum(goals) / (sum(goals) + len(episodes))),
            **refs,
            "eval_episode_steps": pointmaze.EVAL_EPISODE_STEPS[maze],
            "generation_seconds": round(seconds, 1),
        }
        (Path(path) / "card.json").write_text(json.dumps(card, indent=2))
    return card


def load_or_generate(spec: str, task: Mapping[str, Any] | None = None, download: bool = False) -> OfflineData:
    """Load dataset ``spec``; when it is not here and it is ``task``'s own dataset (a task config:
    ``task["dataset"] == spec``, made by ``python -m torchrl_tdp.data.generate <task["generate"]>``),
    make it first. Any other missing dataset (no task, a foreign or misspelled id, a task without
    ``generate``) fails with the loader's own error."""
    try:
        return load_offline_data(spec, download=download)
    except FileNotFoundError:
        generate = task.get("generate") if task is not None and task.get("dataset") == spec else None
        if not generate:
            raise
    made = main([str(arg) for arg in generate])["dataset_id"]
    if parse_spec(spec) != ("minari", made):
        raise ValueError(f"generate {list(generate)} made minari:{made}, not the dataset {spec} it was asked for")
    return load_offline_data(spec)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="tdp-generate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    names = [f"pointmaze-{m}" for m in pointmaze.MAZES]
    names += [f"{env}-{kind}" for env in locomotion.ENVS for kind in locomotion.KINDS]
    names += [f"kitchen-{kind}" for kind in KITCHEN_TASKS]
    parser.add_argument("name", choices=names)
    parser.add_argument("--reward", choices=["dense", "sparse"], default="dense")
    parser.add_argument("--steps", type=int, default=None,
                        help="total environment steps (default: 1M for mazes, 200k for locomotion, 4 episodes "
                             "for kitchen)")
    parser.add_argument("--episode-steps", type=int, default=None,
                        help="steps per episode (default: 1000 for mazes, 280 for kitchen)")
    parser.add_argument("--action-noise", type=float, default=0.1)
    parser.add_argument("--max-dwell", type=int, default=0,
                        help="mazes: stay 0..N steps (uniform) on each reached goal before the next (default 0: leave at once)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dataset-id", default=None)
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--card", type=Path, default=None, help="also write the card to this file")
    args = parser.parse_args(argv)
    if args.steps is not None and args.steps < 1:
        parser.error(f"--steps must be >= 1 (omit it for the default), got {args.steps}")
    family, kind = args.name.split("-", 1)
    if args.episode_steps is None:
        args.episode_steps = 280 if family == "kitchen" else 1000
    if args.episode_steps < 1:
        parser.error(f"--episode-steps must be >= 1, got {args.episode_steps}")
    if args.max_dwell < 0:
        parser.error(f"--max-dwell must be >= 0, got {args.max_dwell}")
    if not (math.isfinite(args.action_noise) and args.action_noise >= 0):
        parser.error(f"--action-noise must be a finite number >= 0, got {args.action_noise}")
    require("minari", *(("gymnasium_robotics",) if family in ("pointmaze", "kitchen") else ()),
            feature=f"making the {args.name} dataset")
    if family == "pointmaze":
        card = generate_pointmaze(
            kind, args.reward, args.steps, args.episode_steps, args.action_noise, args.seed, args.dataset_id, args.overwrite,
            max_dwell=args.max_dwell,
        )
    elif family == "kitchen":
        episodes = 4 if args.steps is None else max(1, math.ceil(args.steps / args.episode_steps))
        card = generate_kitchen(kind, episodes, args.episode_steps, args.seed, args.dataset_id, args.overwrite)
    else:
        steps = 200_000 if args.steps is None else args.steps
        card = locomotion.generate_locomotion(family, kind, steps, args.seed, args.dataset_id, args.overwrite)
    text = json.dumps(card, indent=2)
    print(text)
    if args.card:
        args.card.parent.mkdir(parents=True, exist_ok=True)
        args.card.write_text(text + "\n")
    return card


if __name__ == "__main__":
    main()
