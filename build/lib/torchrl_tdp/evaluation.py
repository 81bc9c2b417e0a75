"""Run a planner on (batched) envs and measure what the paper's tables report.

Per planner: episode returns and normalized scores (mean, standard error), decision latency and
decisions per second, denoising network calls per decision, and the mean replanning interval.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from tqdm import tqdm

from torchrl_tdp.envs.scores import normalized_score


class TimedPolicy:
    """Wraps a policy and records the wall time of each call (one decision for the env batch);
    with a ``bar`` (tqdm), advances it per call with the decisions/s so far."""

    def __init__(self, policy, bar=None, batch: int = 1):
        self.policy = policy
        self.seconds: list[float] = []
        self.bar, self.batch = bar, batch

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        start = time.perf_counter()
        with torch.no_grad():
            out = self.policy(tensordict)
        self.seconds.append(time.perf_counter() - start)
        if self.bar is not None:
            self.bar.update(1)
            if len(self.seconds) % 10 == 0:
                self.bar.set_postfix(decisions_per_s=f"{self.batch * len(self.seconds) / sum(self.seconds):.1f}")
        return out


def _first_episode(done: torch.Tensor) -> torch.Tensor:
    """Per env, the index of the step that ends its first episode (``done [E, T]``)."""
    steps = done.shape[1]
    index = torch.where(done, torch.arange(steps), steps - 1)
    return index.min(dim=1).values


def evaluate_planner(
    env: EnvBase,
    planner,
    num_episodes: int,
    max_steps: int,
    ref_scores: tuple[float, float] | None = None,
    seed: int = 0,
    keep_rollouts: bool = False,
    progress: str | None = None,
) -> dict[str, Any]:
    """Roll ``planner`` out until ``num_episodes`` episodes (first episode of each env per round).

    ``env`` may be batched (``SerialEnv``/``ParallelEnv`` of ``E`` envs): each round runs
    ``max_steps`` steps on all of them and keeps each env's first episode. ``progress``: a
    label for a tqdm bar over env steps (with decisions/s); ``None`` shows none.
    """
    batch = env.batch_size.numel() if len(env.batch_size) else 1
    rounds = math.ceil(num_episodes / batch)
    bar = tqdm(total=rounds * max_steps, desc=progress, unit="step") if progress else None
    timed = TimedPolicy(planner, bar, batch)
    returns, lengths, calls, intervals, criteria, rollouts = [], [], [], [], [], []
    for r in range(rounds):
        env.set_seed(seed + 1000 * r)
        td = env.rollout(max_steps, timed, break_when_any_done=False)
        td = td.reshape(batch, -1)
        done = td["next", "done"].reshape(batch, -1)
        end = _first_episode(done)
        for e in range(batch):
            if len(returns) == num_episodes:
                break
            n = int(end[e]) + 1
            ep = td[e, :n]
            returns.append(float(ep["next", "episode_reward"][-1]))
            lengths.append(n)
            calls.extend(ep["planner", "denoise_steps"].reshape(-1).tolist())
            replans = int(ep["planner", "replanned"].sum())
            intervals.append(n / max(replans, 1))
            if ("planner", "criterion") in ep.keys(include_nested=True):
                values = ep["planner", "criterion"].reshape(-1)
                criteria.append(values[~values.isnan()])
        if keep_rollouts:
            rollouts.append(td)
    if bar is not None:
        bar.close()
    seconds = np.asarray(timed.seconds)
    returns_np = np.asarray(returns)
    result = {
        "episodes": len(returns),
        "return_mean": float(returns_np.mean()),
        "return_se": float(returns_np.std(ddof=1) / math.sqrt(len(returns))) if len(returns) > 1 else 0.0,
        "episode_length_mean": float(np.mean(lengths)),
        "decision_latency_s": float(np.median(seconds)),
        "decision_latency_mean_s": float(seconds.mean()),
        "decisions_per_s": float(batch * len(seconds) / seconds.sum()),
        "batch_envs": batch,
        "denoise_steps_per_decision": float(np.mean(calls)),
        "replan_interval": float(np.mean(intervals)),
        "returns": returns,
    }
    if criteria and sum(c.numel() for c in criteria):
        # where to set a replanning threshold: the criterion's quantiles on these rollouts
        qs = torch.tensor([0.5, 0.9, 0.95, 0.99])
        result["criterion_quantiles"] = dict(zip(("q50", "q90", "q95", "q99"), torch.quantile(torch.cat(criteria), qs).tolist()))
    if ref_scores is not None:
        scores = normalized_score(returns_np, *ref_scores)
        result["ref_scores"] = list(ref_scores)
        result["score_mean"] = float(scores.mean())
        result["score_se"] = float(scores.std(ddof=1) / math.sqrt(len(scores))) if len(scores) > 1 else 0.0
    if keep_rollouts:
        result["rollouts"] = rollouts
    return result


def paired_difference(result: dict[str, Any], baseline: dict[str, Any]) -> tuple[float, float]:
    """Mean and standard error of the per-episode differences ``result - baseline``, in score
    units when both have scores (else returns). Both must come from the same evaluation seeds
    (episode ``i`` of each starts from the same state), which is what makes the error paired.
    """
    a, b = np.asarray(result["returns"]), np.asarray(baseline["returns"])
    if a.shape != b.shape:
        raise ValueError(f"paired episodes differ in number: {a.size} vs {b.size}")
    diff = a - b
    if "score_mean" in result and "score_mean" in baseline and result.get("ref_scores"):
        low, high = result["ref_scores"]
        diff = diff * 100.0 / (high - low)
    se = float(diff.std(ddof=1) / math.sqrt(diff.size)) if diff.size > 1 else 0.0
    return float(diff.mean()), se
