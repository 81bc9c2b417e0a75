"""Train and evaluate one of torchrl's offline-RL methods on a planner dataset.

    python sota-implementations/baselines/train.py task=hopper_medium algo=iql
    python sota-implementations/baselines/train.py task=hopper_medium_replay algo=td3bc seed=1

``algo``: iql (torchrl ``IQLLoss``), cql (``CQLLoss``), td3bc (``TD3BCLoss``), bc (``BCLoss``, mean
squared error), bc_nll (``BCLoss``, likelihood of a TanhNormal actor);
each config in ``configs/algo/`` gives the method's published hyperparameters. The data are the
task's dataset (the same transitions the planners train on; a task's own dataset missing here is made
first, as the planners' ``train.py`` does), in a torchrl replay buffer.
Checkpoints (``<run_dir>/checkpoint.pt``) are written atomically every
``train.checkpoint_every`` steps and a run started again resumes; a finished run only evaluates.
The evaluation (``<evaluate.out_dir>/results.json``, the same format and evaluation seeds as the
planners' ``evaluate.py``) runs the actor's deterministic action on ``evaluate.num_envs``
batched envs until ``evaluate.episodes`` episodes; ``train.eval_every`` adds a learning curve
(``eval/score_mean`` every N steps on episodes of their own seeds). The score averages the actors of
the last ``evaluate.checkpoints`` checkpoints (``evaluate.checkpoint_spacing`` steps apart, kept in
``<run_dir>/actors/``) episode by episode: one checkpoint's score depends on which checkpoint it is.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).parent))

from utils import (  # noqa: E402
    BC_ALGOS,
    Update,
    evaluated_steps,
    make_actor_schedule,
    make_eval_env,
    make_loss,
    make_models,
    make_optimizers,
    make_replay_buffer,
    observation_stats,
    q_diagnostics,
    reward_transform,
    validate_config,
)

from torchrl_tdp.checkpoint import Checkpoint, TrainedOn, check_sizes  # noqa: E402
from torchrl_tdp.data.generate import load_or_generate  # noqa: E402
from torchrl_tdp.envs import close_env  # noqa: E402
from torchrl_tdp.evaluation import average_checkpoints, evaluate_planner  # noqa: E402
from torchrl_tdp.factory import resolve_device  # noqa: E402
from torchrl_tdp.files import FolderLock, write_json_atomic  # noqa: E402
from torchrl_tdp.runs import check_writable, close_logger, make_logger, seed_everything, set_cpu_math  # noqa: E402

LEARNING_CURVE_SEED_OFFSET = 100_000  # the curve's episodes share no seed with the final evaluation's


def train(cfg: DictConfig) -> dict:
    """Train (or resume) ``cfg.algo`` on ``cfg.dataset.spec``, then evaluate; returns the result."""
    validate_config(cfg)
    with FolderLock(cfg.run_dir, "training run"):
        return _train(cfg)


def _train(cfg: DictConfig) -> dict:
    set_cpu_math(cfg.train.threads)
    seed_everything(cfg.seed)
    run_dir, out_dir = Path(cfg.run_dir), Path(cfg.evaluate.out_dir)
    check_writable(out_dir)  # before training, not after it
    ckpt_path, actors_dir = run_dir / "checkpoint.pt", run_dir / "actors"
    for stale in [*run_dir.glob(f".{ckpt_path.name}.*.tmp"), *actors_dir.glob(".*.tmp")]:  # left by a killed write
        stale.unlink(missing_ok=True)
    actor_steps = evaluated_steps(cfg)
    device = resolve_device(cfg.device)
    data = load_or_generate(cfg.dataset.spec, cfg.task, cfg.dataset.download)  # the task's own is made when missing
    fingerprint = data.fingerprint()
    obs_loc, obs_scale = observation_stats(data) if cfg.algo.normalize_observations else (None, None)
    rew_scale, rew_bias = reward_transform(cfg, data)
    buffer = make_replay_buffer(data, cfg.train.batch_size, obs_loc, obs_scale, (rew_scale, rew_bias))
    print(f"[baselines] {cfg.algo.name} on {data.dataset_id}: {data.transitions.numel()} transitions, "
          f"reward {rew_scale:.4g} r + {rew_bias:.4g}")
    probe = make_eval_env(data, 1, obs_loc, obs_scale)
    action_spec = probe.action_spec_unbatched
    check_sizes((data.obs_dim, data.action_dim), (probe.observation_spec["observation"].shape[-1], action_spec.shape[-1]),
                "the evaluation env")
    close_env(probe)
    models = make_models(cfg, data.obs_dim, action_spec).to(device)
    loss, target_update = make_loss(cfg, models, action_spec)
    loss = loss.to(device)
    optimizers = make_optimizers(cfg, loss)
    schedule = make_actor_schedule(cfg, optimizers["actor"])
    update = Update(cfg, loss, optimizers, schedule, target_update)
    step, logger_state = 0, None
    if cfg.train.resume and ckpt_path.exists():
        step, logger_state = _resume(cfg, ckpt_path, loss, optimizers, schedule, data.dataset_id, fingerprint,
                                     actors_dir, actor_steps)
    logger = make_logger(cfg, f"baseline-{cfg.task.name}-{cfg.algo.name}-s{cfg.seed}", logger_state)
    if logger is not None and step == 0:
        logger.log_hparams(cfg)

    run_fields = {  # what every checkpoint of this run (the training's, each kept actor) says of the run
        "config": OmegaConf.to_container(cfg, resolve=True), "obs_dim": data.obs_dim, "action_dim": data.action_dim,
        "normalizers": {"observation": {"loc": obs_loc, "scale": obs_scale}, "reward_scale": rew_scale,
                        "reward_bias": rew_bias},
        "trained_on": TrainedOn.of(data, fingerprint),
    }

    def checkpoint(at_step: int) -> None:
        Checkpoint(step=at_step, **run_fields, models=loss.state_dict(), training={
            "algo": OmegaConf.to_container(cfg.algo, resolve=True),
            "optimizers": {name: opt.state_dict() for name, opt in optimizers.items()},
            "schedule": schedule.state_dict() if schedule is not None else None,
            "rng_state": torch.get_rng_state(),
            "logger": logger.state_dict() if logger is not None and hasattr(logger, "state_dict") else None,
        }).save(ckpt_path)

    bar = tqdm(total=cfg.train.steps, initial=step, desc=f"train {cfg.algo.name}", unit="step")
    window_start, window_steps = time.perf_counter(), 0
    while step < cfg.train.steps:
        batch = buffer.sample().to(device)
        try:
            terms = update(batch, step + 1)
        except FloatingPointError as err:
            raise FloatingPointError(f"{err}; nothing was written") from None
        step += 1
        window_steps += 1
        if step % cfg.train.log_every == 0 or step == cfg.train.steps:
            metrics = {k: float(v.detach()) for k, v in terms.items()}
            metrics["steps_per_s"] = window_steps / (time.perf_counter() - window_start)
            if cfg.algo.name not in BC_ALGOS:
                metrics.update(q_diagnostics(loss, batch))
            window_start, window_steps = time.perf_counter(), 0
            bar.set_postfix({k: f"{v:.3g}" for k, v in metrics.items() if k in ("loss_actor", "loss_qvalue", "loss_bc")})
            if logger is not None:
                for key, value in metrics.items():
                    logger.log_scalar(f"train/{key}", value, step=step)
        if step in actor_steps:  # before the checkpoint: a run resumed past this step finds its actor
            Checkpoint(step=step, **run_fields, models={"actor": loss.actor_network.state_dict()}).save(
                actor_path(actors_dir, step))
        if step % cfg.train.checkpoint_every == 0 or step == cfg.train.steps:
            checkpoint(step)
        if cfg.train.eval_every and step % cfg.train.eval_every == 0 and step < cfg.train.steps:
            with torch.random.fork_rng():  # the training's random stream stays as without the curve
                point = evaluate(cfg, loss.actor_network, data, obs_loc, obs_scale, device,
                                 episodes=cfg.train.eval_episodes, seed=cfg.seed + LEARNING_CURVE_SEED_OFFSET)
            loss.actor_network.train()
            if logger is not None:
                for key in ("score_mean", "return_mean"):
                    if key in point:
                        logger.log_scalar(f"eval/{key}", point[key], step=step)
            bar.write(f"[baselines] step {step}: return {point['return_mean']:.1f}"
                      + (f", score {point['score_mean']:.1f}" if "score_mean" in point else ""))
        bar.update(1)
    bar.close()
    per_step = {}
    for at in actor_steps:  # the final step last: the actor ends as trained
        loss.actor_network.load_state_dict(Checkpoint.load(actor_path(actors_dir, at)).models["actor"])
        per_step[at] = evaluate(cfg, loss.actor_network, data, obs_loc, obs_scale, device)
    max_steps = per_step[step].pop("max_steps")
    result = average_checkpoints(per_step, data.ref_scores)
    write_json_atomic(out_dir / "results.json", {
        "checkpoint": str(ckpt_path), "dataset": data.dataset_id, "dataset_fingerprint": fingerprint,
        "step": step, "max_steps": max_steps,
        "results": {cfg.algo.name: result}})
    if logger is not None:
        for key in ("score_mean", "return_mean", "decisions_per_s"):
            if key in result:
                logger.log_scalar(f"eval/{key}", result[key], step=step)
    close_logger(logger)
    score = f"score {result['score_mean']:.1f} ± {result['score_se']:.1f}, " if "score_mean" in result else ""
    print(f"[baselines] {cfg.algo.name}: {score}return {result['return_mean']:.1f} over {result['episodes']} episodes, "
          f"averaged over the actors of steps {actor_steps}")
    return result


def _resume(cfg: DictConfig, ckpt_path: Path, loss, optimizers: dict, schedule, dataset_id: str, fingerprint: str,
            actors_dir: Path, actor_steps: list[int]) -> tuple[int, dict | None]:
    """Load the run's checkpoint into the loss, optimizers and schedule, and the RNG; returns (its
    step, the logger's state). Refused for another algo or dataset, or with kept actors missing."""
    saved = Checkpoint.load(ckpt_path)
    state = saved.training
    saved_algo, algo = state.get("algo") or {}, OmegaConf.to_container(cfg.algo, resolve=True)
    differ = sorted(k for k in {*saved_algo, *algo} - {"steps"} if saved_algo.get(k) != algo.get(k))
    if differ:  # the length alone may change: a finished run resumed with more steps trains on
        raise ValueError(f"checkpoint {ckpt_path} was trained with other algo settings ("
                         + ", ".join(f"algo.{k}: {saved_algo.get(k)!r}, not {algo.get(k)!r}" for k in differ)
                         + "): use another run_dir or train.resume=false")
    saved.check_dataset(ckpt_path, dataset_id, fingerprint, cfg.train.allow_other_dataset)
    saved.require_training_state(ckpt_path, ("optimizers", "rng_state"))
    loss.load_state_dict(saved.models)
    for name, opt_state in state["optimizers"].items():
        optimizers[name].load_state_dict(opt_state)
    if schedule is not None:
        schedule.load_state_dict(state["schedule"])
    torch.set_rng_state(state["rng_state"])
    missing = [s for s in actor_steps if s <= saved.step and not actor_path(actors_dir, s).exists()]
    if missing:
        raise ValueError(f"checkpoint {ckpt_path} is at step {saved.step} but {actors_dir} lacks the actors of steps "
                         f"{missing} that the evaluation averages (evaluate.checkpoints={cfg.evaluate.checkpoints}, "
                         f"evaluate.checkpoint_spacing={cfg.evaluate.checkpoint_spacing}): train again with "
                         "train.resume=false (or another run_dir), or evaluate the steps it has")
    print(f"[baselines] resumed from {ckpt_path} at step {saved.step}")
    return saved.step, state.get("logger")


def actor_path(actors_dir: Path, step: int) -> Path:
    """Where the actor of training step ``step`` is kept for the final evaluation."""
    return actors_dir / f"step_{step}.pt"


def evaluate(cfg: DictConfig, actor, data, obs_loc, obs_scale, device, episodes: int | None = None,
             seed: int | None = None) -> dict:
    """The actor's deterministic action on the dataset's env: ``evaluate.episodes`` episodes on the
    planners' evaluation seeds, unless ``episodes`` / ``seed`` say otherwise."""
    episodes = episodes or cfg.evaluate.episodes
    seed = cfg.seed if seed is None else seed
    max_steps = cfg.evaluate.max_steps or (data.eval_env_spec or {}).get("max_episode_steps") or 1000
    num_envs = min(cfg.evaluate.num_envs, episodes)
    env = make_eval_env(data, num_envs, obs_loc, obs_scale, max_steps=max_steps)
    actor.eval()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        result = evaluate_planner(env, actor.to(device), episodes, max_steps, data.ref_scores, seed=seed,
                                  progress=f"evaluate {cfg.algo.name}")
    close_env(env)
    return {**result, "max_steps": max_steps}


@hydra.main(config_path="../../configs", config_name="baselines", version_base="1.3")
def main(cfg: DictConfig) -> None:
    train(cfg)


if __name__ == "__main__":
    main()
