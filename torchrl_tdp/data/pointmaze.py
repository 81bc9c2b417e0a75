"""PointMaze datasets made here, the way D4RL made maze2d: a waypoint controller chasing goals.

The controller plans a shortest path on the maze grid (breadth-first search over open cells),
then drives the point mass to the next cell centre with PD control; when a goal is reached the
environment (``continuing_task=True, reset_target=True``) draws a new one.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase

from torchrl_tdp.envs.builders import register_robotics

MAZES = {"umaze": "PointMaze_UMaze-v3", "medium": "PointMaze_Medium-v3", "large": "PointMaze_Large-v3"}
# D4RL maze2d evaluation horizons
EVAL_EPISODE_STEPS = {"umaze": 300, "medium": 600, "large": 800}


def make_pointmaze(maze: str, reward_type: str = "dense", *, continuing: bool = True, reset_target: bool = True,
                   max_episode_steps: int | None = None) -> gym.Env:
    """A gymnasium PointMaze env: ``maze`` in ``umaze | medium | large``, ``reward_type`` dense or sparse."""
    if maze not in MAZES:
        raise ValueError(f"unknown maze {maze!r}: expected one of {sorted(MAZES)}")
    if reward_type not in ("dense", "sparse"):
        raise ValueError(f"unknown reward type {reward_type!r}: expected 'dense' or 'sparse'")
    register_robotics()
    return gym.make(
        MAZES[maze], reward_type=reward_type, continuing_task=continuing, reset_target=reset_target,
        max_episode_steps=max_episode_steps or EVAL_EPISODE_STEPS[maze],
    )


@dataclass
class WaypointController:
    """Shortest-path waypoints on the maze grid, followed with PD control.

    ``action = clip(p_gain * (waypoint - xy) - d_gain * velocity, -1, 1)`` (D4RL maze2d used
    ``p_gain=10, d_gain=1``), plus Gaussian ``action_noise``.
    """

    maze_map: list[list[int]]
    cell_xy_to_rowcol: callable
    cell_rowcol_to_xy: callable
    p_gain: float = 10.0
    d_gain: float = 1.0
    action_noise: float = 0.0

    @classmethod
    def for_env(cls, env: gym.Env, **kwargs) -> "WaypointController":
        maze = env.unwrapped.maze
        return cls(maze.maze_map, maze.cell_xy_to_rowcol, maze.cell_rowcol_to_xy, **kwargs)

    def _path(self, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
        """Cells from ``start`` to ``goal`` (inclusive), by breadth-first search over open cells."""
        parents = {start: None}
        queue = deque([start])
        while queue:
            cell = queue.popleft()
            if cell == goal:
                break
            r, c = cell
            for nxt in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if nxt not in parents and self.maze_map[nxt[0]][nxt[1]] != 1:
                    parents[nxt] = cell
                    queue.append(nxt)
        if goal not in parents:
            raise RuntimeError(f"no path from cell {start} to cell {goal}")
        path = [goal]
        while parents[path[-1]] is not None:
            path.append(parents[path[-1]])
        return path[::-1]

    def waypoint(self, xy: np.ndarray, goal: np.ndarray) -> np.ndarray:
        start = tuple(int(v) for v in self.cell_xy_to_rowcol(xy))
        target = tuple(int(v) for v in self.cell_xy_to_rowcol(goal))
        path = self._path(start, target)
        if len(path) <= 2:
            # in the goal cell or next to it: head for the goal itself
            return goal if len(path) == 1 else np.asarray(self.cell_rowcol_to_xy(np.array(path[1])))
        return np.asarray(self.cell_rowcol_to_xy(np.array(path[1])))

    def pd_action(self, xy: np.ndarray, velocity: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The PD action toward the next waypoint, before noise and clipping."""
        return self.p_gain * (self.waypoint(xy, goal) - xy) - self.d_gain * velocity

    def __call__(self, obs: dict, rng: np.random.Generator | None = None) -> np.ndarray:
        action = self.pd_action(obs["observation"][:2], obs["observation"][2:4], obs["desired_goal"])
        if self.action_noise and rng is not None:
            action = action + rng.normal(0.0, self.action_noise, size=action.shape)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


class WaypointPolicy:
    """The controller as a TorchRL policy on ``make_env``'s PointMaze observation: ``observation``
    ``[*B, 6]`` (x, y, vx, vy, goal x, goal y) in, ``action`` ``[*B, 2]`` out. The action noise is
    drawn from torch's global generator, which ``run_rounds`` seeds per evaluation round."""

    def __init__(self, controller: WaypointController):
        self.controller = controller

    @classmethod
    def for_env_id(cls, env_id: str, env_kwargs: dict | None = None, action_noise: float = 0.0) -> "WaypointPolicy":
        """The policy for the maze of gymnasium-robotics' ``env_id`` (``PointMaze_Medium-v3``)."""
        register_robotics()
        env = gym.make(env_id, **(env_kwargs or {}))
        try:
            return cls(WaypointController.for_env(env, action_noise=action_noise))
        finally:
            env.close()

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict["observation"]
        if obs.shape[-1] != 6:
            raise ValueError(f"WaypointPolicy reads a 6-dim PointMaze observation (x, y, vx, vy, goal x, goal y), "
                             f"got {obs.shape[-1]} dims")
        flat = obs.reshape(-1, 6).double().numpy()
        actions = torch.as_tensor(np.stack([self.controller.pd_action(o[:2], o[2:4], o[4:]) for o in flat]))
        if self.controller.action_noise:
            actions = actions + self.controller.action_noise * torch.randn(actions.shape, dtype=actions.dtype)
        tensordict["action"] = actions.clamp(-1.0, 1.0).to(obs.dtype).reshape(*obs.shape[:-1], 2)
        return tensordict


def _episode_return(env: gym.Env, policy, seed: int, rng: np.random.Generator) -> tuple[float, bool]:
    """Return of one evaluation episode and whether the goal was ever reached."""
    obs, _ = env.reset(seed=seed)
    total, reached = 0.0, False
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, rng))
        total += float(reward)
        reached |= bool(info.get("success", False))
        if terminated or truncated:
            return total, reached


def reference_scores(maze: str, reward_type: str, episodes: int = 20, seed: int = 0) -> dict[str, float]:
    """Mean evaluation return of a uniform random policy (ref min) and of the controller (ref max).

    Evaluation follows D4RL maze2d: one fixed goal per episode, ``EVAL_EPISODE_STEPS[maze]`` steps.
    """
    env = make_pointmaze(maze, reward_type, continuing=True, reset_target=False)
    controller = WaypointController.for_env(env)
    rng = np.random.default_rng(seed)
    random_policy = lambda obs, rng: rng.uniform(-1, 1, size=2).astype(np.float32)  # noqa: E731
    rand = [_episode_return(env, random_policy, seed + i, rng)[0] for i in range(episodes)]
    ctrl = [_episode_return(env, controller, seed + i, rng) for i in range(episodes)]
    env.close()
    return {
        "ref_min_score": float(np.mean(rand)),
        "ref_max_score": float(np.mean([r for r, _ in ctrl])),
        "controller_goal_rate": float(np.mean([g for _, g in ctrl])),
    }


GOAL_RADIUS = 0.45  # gymnasium-robotics' success distance


def redraw_goal(env: gym.Env, achieved: np.ndarray) -> None:
    """A new goal away from ``achieved``, drawn as the env's own ``reset_target`` does."""
    maze_env = env.unwrapped
    while np.linalg.norm(achieved - maze_env.goal) <= GOAL_RADIUS:
        maze_env.goal = maze_env.add_xy_position_noise(maze_env.generate_target_goal())
    maze_env.update_target_site_pos()


def collect_episode(env: gym.Env, controller: WaypointController, steps: int, seed: int,
                    rng: np.random.Generator, max_dwell: int = 0) -> tuple[dict, int]:
    """One data episode of ``steps`` steps as Minari buffers, and the number of goals reached.

    ``max_dwell > 0`` (with an env made with ``reset_target=False``): after reaching a goal the
    controller stays on it for a number of steps drawn uniformly from ``0..max_dwell`` before a
    new goal is drawn; ``0`` leaves the redraw to the env (at once, on arrival).
    """
    obs, _ = env.reset(seed=seed)
    observations = {k: [v] for k, v in obs.items()}
    actions, rewards, terminations, truncations = [], [], [], []
    goals, dwell_left = 0, None
    for t in range(steps):
        action = controller(obs, rng)
        obs, reward, terminated, truncated, info = env.step(action)
        reached = bool(info.get("success", False))
        if max_dwell:
            if dwell_left is None and reached:
                goals += 1
                dwell_left = int(rng.integers(0, max_dwell + 1))
            elif dwell_left is not None:
                dwell_left -= 1
            if dwell_left is not None and dwell_left <= 0:
                redraw_goal(env, obs["achieved_goal"])
                dwell_left = None
        else:
            goals += reached
        for k, v in obs.items():
            observations[k].append(v)
        actions.append(action)
        rewards.append(reward)
        terminations.append(terminated)
        truncations.append(truncated or t == steps - 1)
        if terminated or truncated:
            break
    buffers = {
        "observations": {k: np.stack(v) for k, v in observations.items()},
        "actions": np.stack(actions),
        "rewards": np.asarray(rewards, dtype=np.float64),
        "terminations": np.asarray(terminations),
        "truncations": np.asarray(truncations),
    }
    return buffers, goals
