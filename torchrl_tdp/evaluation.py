"""Run a planner on (batched) envs and measure what the paper's tables report.

Per planner: episode returns and normalized scores (mean, standard error), decision latency and
decisions per second, denoising network calls per decision, and the mean replanning interval.
"""
from __future__ import annotations

import functools
import json
import math
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from tqdm import tqdm

from torchrl_tdp.envs.scores import normalized_score
from torchrl_tdp.files import as_json, write_json_atomic

CRITERION_QUANTILES = (0.5, 0.75, 0.9, 0.95, 0.99)  # reported for every rollout of a replanning criterion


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


class RoundStore:
    """Finished evaluation rounds on disk, ``<directory>/round_<r>.json``, so that a killed
    evaluation resumes at its first unfinished round.

    ``key`` says what the rounds evaluate (e.g. the checkpoint's digest, the planner's settings,
    the seed, envs, steps, device and threads): a round written under another key is not used
    but run again and overwritten.
    """

    def __init__(self, directory: str | Path, key: Mapping[str, Any]):
        self.directory = Path(directory)
        self.key = as_json(key)

    def path(self, r: int) -> Path:
        return self.directory / f"round_{r}.json"

    def get(self, r: int) -> dict[str, Any] | None:
        """The record of round ``r`` if it was finished under this key, else ``None``."""
        path = self.path(r)
        if not path.exists():
            return None
        try:
            saved = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            tqdm.write(f"[evaluate] {path} is damaged (not a finished round's JSON): running round {r} again")
            return None
        if not isinstance(saved, dict) or saved.get("key") != self.key or "record" not in saved:
            tqdm.write(f"[evaluate] {path} was written for other settings: running round {r} again")
            return None
        return saved["record"]

    def put(self, record: dict[str, Any]) -> None:
        write_json_atomic(self.path(record["round"]), {"key": self.key, "record": record})


@functools.cache
def cpu_model() -> str:
    """The CPU this process runs on (``/proc/cpuinfo``'s model name, else the platform's): episodes
    reproduce bit for bit on the same CPU model, and only statistically on another (MuJoCo
    carries float-level differences on into different trajectories)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def num_batched_envs(env: EnvBase) -> int:
    """How many envs ``env`` steps at once (1 for an unbatched env)."""
    return env.batch_size.numel() if len(env.batch_size) else 1


def _first_episode(done: torch.Tensor) -> torch.Tensor:
    """Per env, the index of the step that ends its first episode (``done [E, T]``)."""
    steps = done.shape[1]
    index = torch.where(done, torch.arange(steps), steps - 1)
    return index.min(dim=1).values


def rollout_first_episodes(env: EnvBase, policy: Callable[[TensorDictBase], TensorDictBase], max_steps: int,
                           keep: int) -> TensorDictBase:
    """``env.rollout(max_steps, policy, break_when_any_done=False)`` (auto-reset, the same calls in
    the same order), stopped at the step where the last of the first ``keep`` batched envs ends
    its first episode: those episodes come out as the full rollout would give them, without the
    steps nobody keeps. Returns ``[E, T]`` (``[T]`` for an unbatched env), ``T <= max_steps``."""
    batch = num_batched_envs(env)
    td = env.reset()
    steps, ended = [], torch.zeros(batch, dtype=torch.bool)
    for _ in range(max_steps):
        td.update(policy(td))
        step, td = env.step_and_maybe_reset(td)
        steps.append(step)
        ended |= step["next", "done"].reshape(batch)
        if bool(ended[:keep].all()):
            break
    return torch.stack(steps, dim=len(env.batch_size))


def run_rounds(
    env: EnvBase,
    planner,
    rounds: Sequence[int],
    num_episodes: int,
    max_steps: int,
    seed: int = 0,
    keep_rollouts: bool = False,
    progress: str | None = None,
    store: RoundStore | None = None,
) -> list[dict[str, Any]]:
    """Run evaluation rounds ``rounds`` (indices into ``ceil(num_episodes / E)`` rounds of ``E``
    batched envs) and return one record per round. With a ``store``, rounds it holds are read
    back instead of run (they carry no rollout) and each new round is saved as it finishes.

    Round ``r`` seeds the envs with ``seed + 1000 r`` and torch (the planners' sampling noise)
    with the same number, and keeps the first episode of its first ``min(E, num_episodes - r E)``
    envs, so a round's outcome does not depend on which process runs it or what ran before. A
    round stops once those episodes have ended (:func:`rollout_first_episodes`); ``seconds``
    holds the decisions made until then.
    ``planner`` may be any policy: the denoising calls and replanning intervals are recorded
    when it writes ``("planner", "denoise_steps" | "replanned")``.
    """
    batch = num_batched_envs(env)
    bar = tqdm(total=len(rounds) * max_steps, desc=progress, unit="step") if progress else None
    records = []
    for r in rounds:
        saved = store.get(r) if store is not None else None
        if saved is not None:
            records.append(saved)
            if bar is not None:
                bar.update(max_steps)
            continue
        timed = TimedPolicy(planner, bar, batch)
        env.set_seed(seed + 1000 * r)
        torch.manual_seed(seed + 1000 * r)
        keep = min(batch, num_episodes - r * batch)
        td = rollout_first_episodes(env, timed, max_steps, keep).reshape(batch, -1)
        if bar is not None:
            bar.update(max_steps - td.shape[1])
        done = td["next", "done"].reshape(batch, -1)
        end = _first_episode(done)
        record = {"round": r, "returns": [], "lengths": [], "calls": [], "intervals": [], "criteria": [],
                  "seconds": timed.seconds, "batch": batch, "cpu": cpu_model()}
        for e in range(keep):
            n = int(end[e]) + 1
            ep = td[e, :n]
            record["returns"].append(float(ep["next", "episode_reward"][-1]))
            record["lengths"].append(n)
            if ("planner", "denoise_steps") in ep.keys(include_nested=True):  # a planner (not a plain policy)
                record["calls"].extend(ep["planner", "denoise_steps"].reshape(-1).tolist())
                record["intervals"].append(n / max(int(ep["planner", "replanned"].sum()), 1))
            if ("planner", "criterion") in ep.keys(include_nested=True):
                values = ep["planner", "criterion"].reshape(-1)
                record["criteria"].extend(values[~values.isnan()].tolist())
        if store is not None:
            store.put(record)
        if keep_rollouts:
            record["rollout"] = td
        records.append(record)
    if bar is not None:
        bar.close()
    return records


def summarize_rounds(records: Sequence[dict[str, Any]], ref_scores: tuple[float, float] | None = None) -> dict[str, Any]:
    """The evaluation result of round records (from one process or gathered from several):
    episodes in round order, so a sharded evaluation gives the single-process ``returns``."""
    records = sorted(records, key=lambda rec: rec["round"])
    returns = [x for rec in records for x in rec["returns"]]
    if not returns:
        raise ValueError("no evaluation episodes: num_episodes must be >= 1")
    seconds = np.asarray([x for rec in records for x in rec["seconds"]])
    batch = records[0]["batch"]
    result = {
        **_return_stats(returns, ref_scores),
        "episode_length_mean": float(np.mean([x for rec in records for x in rec["lengths"]])),
        "decision_latency_s": float(np.median(seconds)),
        "decision_latency_mean_s": float(seconds.mean()),
        "decisions_per_s": float(batch * len(seconds) / seconds.sum()),
        "batch_envs": batch,
        "cpu": " + ".join(sorted({rec.get("cpu", "not recorded") for rec in records})),
    }
    calls = [x for rec in records for x in rec["calls"]]
    if calls:
        result["denoise_steps_per_decision"] = float(np.mean(calls))
        result["replan_interval"] = float(np.mean([x for rec in records for x in rec["intervals"]]))
    criteria = torch.tensor([x for rec in records for x in rec["criteria"]])
    if criteria.numel():
        # where to set a replanning threshold: the criterion's quantiles on these rollouts
        qs = torch.tensor(CRITERION_QUANTILES, dtype=criteria.dtype)
        result["criterion_quantiles"] = {f"q{round(100 * q)}": v for q, v in zip(CRITERION_QUANTILES,
                                                                               torch.quantile(criteria, qs).tolist())}
    return result


# what _return_stats writes, and summarize_rounds' episode length: the keys a cut episode cannot give
SCORE_KEYS = ("returns", "return_mean", "return_se", "ref_scores", "score_mean", "score_se", "episode_length_mean")


def _return_stats(returns: Sequence[float], ref_scores: tuple[float, float] | None) -> dict[str, Any]:
    """Episodes, per-episode ``returns``, their mean and standard error, and the same in
    normalized score (0-100) when ``ref_scores`` are given."""
    returns_np = np.asarray(returns, dtype=float)
    out: dict[str, Any] = {"episodes": len(returns_np), "return_mean": float(returns_np.mean()),
                           "return_se": standard_error(returns_np), "returns": [float(x) for x in returns_np]}
    if ref_scores is not None:
        scores = normalized_score(returns_np, *ref_scores)
        out.update(ref_scores=list(ref_scores), score_mean=float(scores.mean()), score_se=standard_error(scores))
    return out


def standard_error(x: np.ndarray) -> float:
    """The standard error of the mean of ``x`` (0 for a single value)."""
    return float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else 0.0


def dataset_losses(losses: Mapping[str, torch.nn.Module], dataset, batches: int, seed: int = 0) -> dict[str, list[float]]:
    """The ``loss_*`` terms of ``losses`` on ``batches`` segment batches of ``dataset`` (a
    :class:`~torchrl_tdp.data.SegmentDataset`), one value per batch, without gradients.

    Segments, noise and diffusion steps are drawn from ``seed`` alone (the global random stream
    is restored after): models of one architecture scored on one dataset with one seed see the
    same batches, so their per-batch losses pair.
    """
    if batches < 1:
        raise ValueError(f"batches must be >= 1, got {batches}")
    values: dict[str, list[float]] = {}
    with torch.random.fork_rng(), torch.no_grad():
        torch.manual_seed(seed)
        for _ in range(batches):
            batch = dataset.sample()
            for loss in losses.values():
                for key, value in loss(batch).items():
                    if key.startswith("loss_"):
                        values.setdefault(key, []).append(float(value))
    return values


def average_checkpoints(results: Mapping[int, dict[str, Any]],
                        ref_scores: tuple[float, float] | None = None) -> dict[str, Any]:
    """One result for several checkpoints of a run (``step -> result``, each evaluated on the
    same evaluation seeds): episode ``i``'s return is the mean of episode ``i``'s returns over
    the checkpoints, so the result stays paired with any other on those seeds, and its mean is
    the expected score of a checkpoint drawn from them rather than of one. ``checkpoints``:
    the steps; ``per_checkpoint``: each one's own mean score (or return)."""
    if not results:
        raise ValueError("no checkpoints to average")
    steps = sorted(results)
    counts = {len(results[s]["returns"]) for s in steps}
    if len(counts) > 1:
        raise ValueError(f"checkpoints {steps} ran different numbers of episodes ({sorted(counts)}): not paired")
    returns = np.mean([results[s]["returns"] for s in steps], axis=0)
    per_checkpoint = {str(s): {k: results[s][k] for k in ("return_mean", "score_mean", "score_se",
                                                         "episode_length_mean") if k in results[s]}
                      for s in steps}
    return {
        **_return_stats(returns, ref_scores),
        "episode_length_mean": float(np.mean([results[s]["episode_length_mean"] for s in steps])),
        "decision_latency_s": float(np.median([results[s]["decision_latency_s"] for s in steps])),
        "decisions_per_s": float(np.median([results[s]["decisions_per_s"] for s in steps])),
        "batch_envs": results[steps[0]]["batch_envs"],
        "cpu": " + ".join(sorted({results[s].get("cpu", "not recorded") for s in steps})),
        "checkpoints": steps,
        "per_checkpoint": per_checkpoint,
    }


def evaluate_planner(
    env: EnvBase,
    planner,
    num_episodes: int,
    max_steps: int,
    ref_scores: tuple[float, float] | None = None,
    seed: int = 0,
    keep_rollouts: bool = False,
    progress: str | None = None,
    shard: tuple[int, int] = (0, 1),
    store: RoundStore | None = None,
) -> dict[str, Any]:
    """Roll ``planner`` out until ``num_episodes`` episodes (first episode of each env per round).

    ``env`` may be batched (``SerialEnv``/``ParallelEnv`` of ``E`` envs): each round steps
    all of them until each kept env's first episode ends (at most ``max_steps`` steps). ``progress``: a
    label for a tqdm bar over env steps (with decisions/s); ``None`` shows none.

    ``shard=(rank, world_size)`` inside a ``torch.distributed`` job (e.g. torchrun): this process
    runs rounds ``rank, rank + world_size, ...`` and the records of all processes are gathered, so
    every process returns the result a single process would (the same ``returns``; latencies
    are those of all processes' decisions, ``decisions_per_s`` per process). ``store``: resume
    from (and save) finished rounds; ``rollouts`` then holds only the rounds run now.
    """
    rank, world_size = shard
    batch = num_batched_envs(env)
    rounds = range(rank, math.ceil(num_episodes / batch), world_size)
    records = run_rounds(env, planner, rounds, num_episodes, max_steps, seed, keep_rollouts, progress, store)
    rollouts = [rec.pop("rollout") for rec in records if "rollout" in rec]
    if world_size > 1:
        import torch.distributed as dist

        gathered: list[list[dict]] = [None] * world_size  # type: ignore[list-item]
        dist.all_gather_object(gathered, records)
        records = [rec for part in gathered for rec in part]
    result = summarize_rounds(records, ref_scores)
    if keep_rollouts:
        result["rollouts"] = rollouts
    return result


def timing_only(result: dict[str, Any], max_steps: int) -> dict[str, Any]:
    """``result`` of episodes cut at ``max_steps`` decisions, kept for its timing alone: the
    returns of cut episodes are not scores, so they are dropped (no score or paired difference
    can be read from it); ``timed_steps`` holds ``max_steps``."""
    kept = {k: v for k, v in result.items() if k not in SCORE_KEYS}
    kept["timed_steps"] = int(max_steps)
    return kept


def paired_difference(result: dict[str, Any], baseline: dict[str, Any]) -> tuple[float, float]:
    """Mean and standard error of the per-episode differences ``result - baseline``, in score
    units when both have scores (else returns), over the episodes both ran. Both must come from
    the same evaluation seeds (episode ``i`` of each starts from the same state, as
    :func:`evaluate_planner` seeds them), which is what makes the error paired; when one ran
    fewer episodes, its episodes are paired with the first ones of the other.
    """
    n = min(len(result["returns"]), len(baseline["returns"]))
    if n == 0:
        raise ValueError("no episodes to pair")
    a, b = np.asarray(result["returns"][:n]), np.asarray(baseline["returns"][:n])
    diff = a - b
    if "score_mean" in result and "score_mean" in baseline and result.get("ref_scores"):
        low, high = result["ref_scores"]
        diff = diff * 100.0 / (high - low)
    return float(diff.mean()), standard_error(diff)
