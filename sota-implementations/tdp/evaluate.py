"""Evaluate planners on one trained model: score, decision frequency, denoising calls, replanning.

    python sota-implementations/tdp/evaluate.py evaluate.planners=[tdp,diffuser,ddim,warm_start]
    torchrun --nproc_per_node 4 sota-implementations/tdp/evaluate.py   # the rounds shared by 4 processes

Under torchrun each process runs every ``world_size``-th round of ``evaluate.num_envs`` envs
and rank 0 gathers them: the returns equal a single process's (each round is seeded on its own).
Writes ``<evaluate.out_dir>/results.json``, a markdown table, and plots (returns with
replanning events; for mazes the carried plans over the maze at ``evaluate.plot_steps``).
Each finished round is kept in ``<out_dir>/rounds/<planner>/``: run again with the same
settings, a killed evaluation resumes at its first unfinished round (``evaluate.resume=false``
runs every round again), and a finished one reports and replots from what it kept (the plotted
episode is kept in ``<out_dir>/curves/<planner>.json``). One evaluation at a time holds
``out_dir`` (a second one is refused); ``results.json`` is merged, not replaced: the results of
planners evaluated earlier on the same checkpoint stay. ``evaluate.exploration=deterministic``
evaluates under torchrl's ``ExplorationType.DETERMINISTIC``: every decision draws the same noise.
"""
from __future__ import annotations

import contextlib
import json
import sys
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

sys.path.insert(0, str(Path(__file__).parent))

from utils import (  # noqa: E402
    Distributed,
    FolderLock,
    check_writable,
    close_logger,
    init_distributed,
    make_eval_env,
    make_logger,
    make_planners,
    seed_everything,
    validate_config,
)

from torchrl_tdp.envs import close_env  # noqa: E402
from torchrl_tdp.evaluation import RoundStore, evaluate_planner, num_batched_envs, paired_difference, timing_only  # noqa: E402
from torchrl_tdp.files import as_json, atomic_write, write_json_atomic  # noqa: E402
from torchrl_tdp.loading import load_trained  # noqa: E402
from torchrl_tdp.plots import plot_maze_plans, plot_returns  # noqa: E402

COLUMNS = [("score_mean", "score", ".1f"), ("score_se", "± se", ".1f"), ("return_mean", "return", ".1f"),
           ("decisions_per_s", "decisions/s", ".2f"), ("decision_latency_s", "latency (s)", ".4f"),
           ("denoise_steps_per_decision", "calls/decision", ".2f"), ("replan_interval", "replan interval", ".1f")]


def format_table(results: dict[str, dict]) -> str:
    """Markdown table of the paper's columns, with speed-ups against ``diffuser`` and paired
    differences (mean ± se over the shared evaluation episodes) to ``unguided``, ``bc`` and ``diffuser``."""
    controls = [c for c in ("unguided", "bc", "diffuser") if "returns" in results.get(c, {})]
    header = ("| planner | " + " | ".join(c[1] for c in COLUMNS) + " | speed-up vs diffuser | "
              + "".join(f"Δ vs {c} (paired) | " for c in controls))
    lines = [header.rstrip(), "|" + "---|" * (len(COLUMNS) + 2 + len(controls))]
    base = results.get("diffuser", {}).get("decisions_per_s")
    for name, r in results.items():
        cells = [format(r[k], f) if k in r else "-" for k, _, f in COLUMNS]
        if "timed_steps" in r:
            cells[0] = f"timed on {r['timed_steps']} steps"
        speedup = f"{r['decisions_per_s'] / base:.1f}x" if base else "-"
        paired = []
        for c in controls:
            if c == name or "returns" not in r:
                paired.append("-")
                continue
            mean, se = paired_difference(r, results[c])
            shared = min(r["episodes"], results[c]["episodes"])
            fewer = f" ({shared} ep.)" if shared < max(r["episodes"], results[c]["episodes"]) else ""
            paired.append(f"{mean:+.1f} ± {se:.1f}{fewer}")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {speedup} | " + "".join(f"{p} | " for p in paired))
    return "\n".join(line.rstrip() for line in lines)


def _maze_snapshots(td, steps, obs_norm) -> list:
    """(step, carried plans x-y [m, H, 2], executed states [t, obs]) of env 0 at ``steps``."""
    env0 = td[0]
    obs = env0["observation"]
    shots = []
    for step in steps:
        if step >= env0.shape[0]:
            continue
        plans = obs_norm.unnormalize(env0["next", "planner", "plans"][step][..., : obs_norm.dim])
        shots.append((step, plans[..., :2].numpy(), obs[: step + 1].numpy()))
    return shots


def evaluate(cfg: DictConfig) -> dict[str, dict]:
    validate_config(cfg)
    dist_info = init_distributed(cfg)
    try:
        if dist_info.is_main:
            check_writable(Path(cfg.evaluate.out_dir))  # before the lock creates it, and before any rollout
        with FolderLock(cfg.evaluate.out_dir, "evaluation") if dist_info.is_main else contextlib.nullcontext():
            return _evaluate(cfg, dist_info)
    finally:
        if dist_info.world_size > 1:
            import torch.distributed as dist

            dist.barrier()
            dist.destroy_process_group()


def _evaluate(cfg: DictConfig, dist_info: Distributed) -> dict[str, dict]:
    torch.set_num_threads(cfg.evaluate.threads)
    seed_everything(cfg.seed)
    main = dist_info.is_main
    out_dir = Path(cfg.evaluate.out_dir)
    trained, models, obs_norm, act_norm = load_trained(cfg.evaluate.checkpoint)
    trained_task = trained.config["task"]["name"]
    if trained.trained_on.dataset_id != cfg.dataset.spec:  # the task's settings (e.g. its threshold) would not be the model's
        raise ValueError(f"checkpoint {cfg.evaluate.checkpoint} was trained on {trained.trained_on.dataset_id} (task="
                         f"{trained_task}), but task={cfg.task.name} names {cfg.dataset.spec}: "
                         f"evaluate it with task={trained_task}")
    probe = make_eval_env(trained, num_envs=1)
    action_spec, spec = probe.action_spec, trained.trained_on.eval_env_spec
    close_env(probe)
    planners = make_planners(cfg, list(cfg.evaluate.planners), models, trained, obs_norm, act_norm, action_spec,
                             device=dist_info.device)
    max_steps = cfg.evaluate.max_steps or spec.get("max_episode_steps") or 1000
    ref = trained.trained_on.ref_scores
    is_maze = spec["id"].startswith("PointMaze")
    results, curves, snapshots = {}, {}, {}
    digest = trained.sha256

    results_path = out_dir / "results.json"
    earlier = _earlier_results(results_path, digest) if main else {}

    def write_results() -> None:
        write_json_atomic(results_path, {
            "checkpoint": str(cfg.evaluate.checkpoint), "checkpoint_sha256": digest, "dataset": trained.trained_on.dataset_id,
            "dataset_fingerprint": trained.trained_on.dataset_fingerprint, "step": trained.step,
            "max_steps": max_steps, "results": {**earlier, **results}})

    for name, planner in planners.items():
        start = time.perf_counter()
        episodes = cfg.evaluate.planner_episodes.get(name, cfg.evaluate.episodes)
        steps = min(cfg.evaluate.planner_max_steps.get(name, max_steps), max_steps)  # fewer: a timing-only row
        # no env runs an episode that is thrown away; env i of a round starts where it would in a larger batch
        num_envs = min(cfg.evaluate.num_envs, episodes)
        env = make_eval_env(trained, num_envs=num_envs, primer_from=planner, max_steps=steps)
        # what a saved round depends on: the weights, the planner's settings, seeds, envs and where it ran
        key = {"checkpoint_sha256": digest, "planner": OmegaConf.to_container(cfg.planners[name], resolve=True),
               "seed": cfg.seed, "episodes": episodes, "num_envs": num_envs, "max_steps": steps,
               "device": str(dist_info.device), "threads": cfg.evaluate.threads, "exploration": cfg.evaluate.exploration}
        store = RoundStore(out_dir / "rounds" / name, key) if cfg.evaluate.resume else None
        with set_exploration_type(ExplorationType[cfg.evaluate.exploration.upper()]):  # the schema admits random | deterministic
            result = evaluate_planner(env, planner, episodes, steps, ref, seed=cfg.seed, keep_rollouts=main,
                                      progress=f"evaluate {name}" if main else None,
                                      shard=(dist_info.rank, dist_info.world_size), store=store)
        close_env(env)
        if steps < max_steps:
            result = timing_only(result, steps)
        result["seconds"] = time.perf_counter() - start
        results[name] = result
        if not main:
            continue
        rollouts = result.pop("rollouts")
        curve_path = out_dir / "curves" / f"{name}.json"
        if rollouts:  # the plots show the first round run now, kept for a re-run that reads every round back
            td = rollouts[0].reshape(num_batched_envs(env), -1)
            curve = {"reward": td[0]["next", "reward"].reshape(-1).tolist(),
                     "replanned": td[0]["planner", "replanned"].reshape(-1).tolist(),
                     "snapshots": [[step, plans.tolist(), states.tolist()] for step, plans, states in
                                   _maze_snapshots(td, list(cfg.evaluate.plot_steps), obs_norm)] if is_maze else []}
            write_json_atomic(curve_path, {"key": as_json(key), "curve": curve}, indent=None)
        else:
            curve = _kept_curve(curve_path, key)
        if curve is not None:
            curves[name] = {"reward": np.asarray(curve["reward"]), "replanned": np.asarray(curve["replanned"])}
            if is_maze:
                snapshots[name] = [(step, np.asarray(plans), np.asarray(states)) for step, plans, states in
                                   curve["snapshots"]]
        write_results()  # each planner's result lands as soon as it exists
        scored = f"return {result['return_mean']:.1f}" if "returns" in result else f"timed on {steps} steps, not scored"
        print(f"[evaluate] {name}: {scored}, {result['decisions_per_s']:.2f} decisions/s ({result['seconds']:.0f}s)")
    if not main:
        return results
    table = format_table({**earlier, **results})
    atomic_write(out_dir / "table.md", (table + "\n").encode())
    plots = [plot_returns(out_dir / "returns.png", curves)] if curves else []
    if is_maze and any(snapshots.values()):
        plots.append(plot_maze_plans(out_dir / "plans.png", spec["kwargs"]["maze_map"], snapshots))
    logger = make_logger(cfg, f"eval-{cfg.task.name}-{cfg.profile.name}")
    if logger is not None:
        for name, r in results.items():
            for key in ("score_mean", "return_mean", "decisions_per_s", "denoise_steps_per_decision", "replan_interval"):
                if key in r:
                    logger.log_scalar(f"eval/{name}/{key}", r[key], step=trained.step)
    close_logger(logger)
    print(table)
    print("[evaluate] plots: " + (", ".join(str(p) for p in plots) or "none (no plotted episode was kept)"))
    return results


def _earlier_results(path: Path, digest: str) -> dict[str, dict]:
    """The per-planner results an earlier evaluation of the same checkpoint wrote to ``path``
    (``{}`` when there is none, or it was of another checkpoint: then it is replaced, and said)."""
    if not path.exists():
        return {}
    try:
        earlier = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON ({err}): move it away, or choose another evaluate.out_dir") from err
    if earlier.get("checkpoint_sha256") != digest:
        print(f"[evaluate] {path} holds results of another checkpoint: they are replaced")
        return {}
    return earlier.get("results", {})


def _kept_curve(path: Path, key: dict) -> dict | None:
    """The plotted episode an earlier run of the same settings kept, or ``None``."""
    if not path.exists():
        return None
    try:
        kept = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None  # a plot is not worth failing a finished evaluation for: it is drawn again on the next full run
    return kept.get("curve") if kept.get("key") == as_json(key) else None


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    evaluate(cfg)


if __name__ == "__main__":
    main()
