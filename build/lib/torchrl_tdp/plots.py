"""Figures of an evaluation: candidate plans over the maze (paper Fig. 1) and returns over time."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _draw_maze(ax, maze_map: list[list[int]], scaling: float = 1.0) -> None:
    rows, cols = len(maze_map), len(maze_map[0])
    x0, y0 = cols / 2 * scaling, rows / 2 * scaling
    for r in range(rows):
        for c in range(cols):
            if maze_map[r][c] == 1:
                # gymnasium-robotics: x grows with the column, y falls with the row
                ax.add_patch(plt.Rectangle((c * scaling - x0, y0 - (r + 1) * scaling), scaling, scaling, color="0.3"))
    ax.set_xlim(-x0, x0)
    ax.set_ylim(-y0, y0)
    ax.set_aspect("equal")


def plot_maze_plans(path: Path, maze_map: list[list[int]], plans_by_planner: dict[str, list[tuple[int, np.ndarray, np.ndarray]]]) -> Path:
    """One row per planner, one column per chosen step: the carried plans' x-y (``[m, H, 2]``),
    the executed trajectory so far and the goal."""
    n_rows = len(plans_by_planner)
    n_cols = max(len(v) for v in plans_by_planner.values())
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(3 * n_cols, 3 * n_rows), squeeze=False)
    for row, (name, snapshots) in enumerate(plans_by_planner.items()):
        for col, (step, plans, trajectory) in enumerate(snapshots):
            ax = axes[row, col]
            _draw_maze(ax, maze_map)
            for plan in plans:
                ax.plot(plan[:, 0], plan[:, 1], "-", color="tab:blue", alpha=0.4, lw=1)
            ax.plot(plans[0, :, 0], plans[0, :, 1], "-", color="tab:red", lw=1.5)
            ax.plot(trajectory[:, 0], trajectory[:, 1], "k.", ms=2)
            ax.plot(trajectory[-1, 4], trajectory[-1, 5], "g*", ms=10)
            ax.set_title(f"{name}, step {step}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_returns(path: Path, curves: dict[str, dict[str, Any]]) -> Path:
    """Cumulative reward of the first episode per planner, with its replanning steps marked."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for name, curve in curves.items():
        cumulative = np.cumsum(curve["reward"])
        line, = ax.plot(cumulative, label=name)
        replans = np.nonzero(curve["replanned"])[0]
        ax.plot(replans, cumulative[replans], "|", color=line.get_color(), ms=8)
    ax.set_xlabel("environment step")
    ax.set_ylabel("cumulative reward (| = replanning)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
