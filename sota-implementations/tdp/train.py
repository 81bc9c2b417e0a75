"""Train the temporal diffusion model, the value guide and (states-only) the inverse dynamics.

    python sota-implementations/tdp/train.py task=pointmaze_umaze profile=cpu train.steps=4000

Checkpoints (``<run_dir>/checkpoint.pt``) are written atomically every
``train.checkpoint_every`` steps; a run started again with the same ``run_dir`` resumes from
the last one (``train.resume=false`` starts afresh). ``train.init_from=<checkpoint>`` starts a
new run from another run's (or the zoo's) weights with a fresh optimizer and counts steps on from
its step, e.g. to train a 40k-step zoo model on to ``train.steps=80000``.

Data parallel on ``torch.distributed``: ``torchrun --nproc_per_node N train.py ...`` wraps the
losses in ``DistributedDataParallel`` (gloo on CPUs, nccl with one GPU per process). Each rank
samples its own segments (seed ``seed + rank``), gradients are averaged, so the effective batch is
``N * train.batch_size`` at the same ``train.lr`` (scale it yourself if you want the linear
rule); rank 0 alone logs and writes the checkpoint, which records the world size and every
rank's RNG state. A resume with another world size is refused unless
``train.allow_world_size_change=true`` (the ranks then reseed from ``seed + rank + step``).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).parent))

from utils import (  # noqa: E402
    Distributed,
    FolderLock,
    LossSum,
    apply_optimizer_settings,
    check_planners,
    close_logger,
    init_distributed,
    make_dataset,
    make_ema,
    make_eval_env,
    make_logger,
    make_losses,
    make_offline_data,
    make_optimizer,
    make_planners,
    make_update,
    model_config,
    seed_everything,
    set_cpu_math,
    validate_config,
)

from torchrl_tdp.checkpoint import Checkpoint, TrainedOn  # noqa: E402
from torchrl_tdp.envs import close_env  # noqa: E402
from torchrl_tdp.evaluation import evaluate_planner  # noqa: E402
from torchrl_tdp.factory import make_models  # noqa: E402
from torchrl_tdp.loading import load_trained  # noqa: E402
from torchrl_tdp.zoo import file_sha256  # noqa: E402


def train(cfg: DictConfig) -> Path:
    """Run (or resume) training; returns the checkpoint path. One run per ``run_dir`` at a time."""
    validate_config(cfg)
    check_planners(cfg)  # what loading the checkpoint would refuse, before any data or training
    dist_info = init_distributed(cfg)
    if dist_info.world_size == 1:
        with FolderLock(cfg.run_dir, "training run"):
            return _train(cfg, dist_info)
    import torch.distributed as dist

    try:
        if dist_info.is_main:
            with FolderLock(cfg.run_dir, "training run"):
                dist.barrier()  # the others start once the lock is held
                path = _train(cfg, dist_info)
        else:
            dist.barrier()
            path = _train(cfg, dist_info)
        dist.barrier()  # no rank leaves while another still trains or writes
        return path
    finally:
        dist.destroy_process_group()


def _train(cfg: DictConfig, dist_info: Distributed) -> Path:
    set_cpu_math(cfg.train.threads)
    seed_everything(cfg.seed + dist_info.rank)
    main_rank, world_size = dist_info.is_main, dist_info.world_size
    run_dir = Path(cfg.run_dir)
    ckpt_path = run_dir / "checkpoint.pt"
    for stale in run_dir.glob(f".{ckpt_path.name}.*.tmp") if main_rank else ():  # left by a killed write
        stale.unlink(missing_ok=True)
    stage = time.perf_counter()
    data = make_offline_data(cfg, generate_missing=True)
    fingerprint = data.fingerprint()
    dataset = make_dataset(cfg, data)
    print(f"[train] dataset {data.dataset_id}: {data.transitions.numel()} steps, {data.num_episodes} episodes "
          f"({time.perf_counter() - stage:.1f}s)")
    device = dist_info.device
    models = make_models(model_config(cfg), dataset.obs_dim, dataset.action_dim).to(device)
    loss_sum = LossSum(make_losses(cfg, models, dataset.obs_dim, dataset.action_dim).to(device))
    if world_size > 1:
        from torch.nn.parallel import DistributedDataParallel

        loss_sum = DistributedDataParallel(loss_sum, broadcast_buffers=False)  # broadcasts rank 0's weights
    optimizer = make_optimizer(cfg, models)
    ema = make_ema(cfg, models)
    update = make_update(cfg, loss_sum, models, optimizer, ema)
    run = _Run(cfg, dist_info, ckpt_path, data, fingerprint, dataset, models, optimizer, ema)
    resumed = cfg.train.resume and ckpt_path.exists()
    if resumed:
        run.resume()
    elif cfg.train.init_from:
        run.init_from(Path(cfg.train.init_from))
    logger = make_logger(cfg, f"train-{cfg.task.name}-{cfg.profile.name}", run.logger_state) if main_rank else None
    if logger is not None and not resumed:
        logger.log_hparams(cfg)

    models.train()
    step = run.step
    bar = tqdm(total=cfg.train.steps, initial=step, desc="train", unit="step", disable=not main_rank)
    window_start, window_steps = time.perf_counter(), 0
    while step < cfg.train.steps:
        try:
            metrics = update(dataset.sample().to(device), step + 1)
        except FloatingPointError as err:
            last = Checkpoint.load(ckpt_path).step if ckpt_path.exists() else None
            raise FloatingPointError(
                f"{err} (train.lr={cfg.train.lr}); nothing was written, the last checkpoint "
                f"{'is step ' + str(last) if last is not None else 'does not exist'}") from None
        step += 1
        window_steps += 1
        if step % cfg.train.log_every == 0 or step == cfg.train.steps:
            metrics["steps_per_s"] = window_steps / (time.perf_counter() - window_start)
            window_start, window_steps = time.perf_counter(), 0
            bar.set_postfix(diff=f"{metrics['loss_diffusion']:.3f}", value=f"{metrics['loss_value']:.3f}",
                            sps=f"{metrics['steps_per_s']:.1f}")
            if logger is not None:
                for key, value in metrics.items():
                    logger.log_scalar(f"train/{key}", value, step=step)
        if step % cfg.train.checkpoint_every == 0 or step == cfg.train.steps:
            run.save(step, logger)
        if main_rank and cfg.train.eval_every and step % cfg.train.eval_every == 0:
            with torch.random.fork_rng():  # building and running the planner leave the training's random stream
                quick_evaluation(cfg, ckpt_path if ckpt_path.exists() else None, logger, step)
        bar.update(1)
    bar.close()
    close_logger(logger)
    return ckpt_path


class _Run:
    """A training run's state on disk: resuming it, starting it from other weights (``init_from``)
    and writing its checkpoint (every rank's RNG state, rank 0 alone writes)."""

    def __init__(self, cfg: DictConfig, dist_info: Distributed, ckpt_path: Path, data, fingerprint: str, dataset,
                 models, optimizer, ema):
        self.cfg, self.dist_info, self.ckpt_path = cfg, dist_info, ckpt_path
        self.data, self.fingerprint, self.dataset = data, fingerprint, dataset
        self.models, self.optimizer, self.ema = models, optimizer, ema
        self.step, self.logger_state, self.init_record = 0, None, None

    def _check_compatible(self, checkpoint: Checkpoint, path: Path) -> None:
        """Refuse a checkpoint this run cannot continue: other sizes, model config or (unless
        ``train.allow_other_dataset``) dataset."""
        dataset_id, expected = self.data.dataset_id, model_config(self.cfg)
        checkpoint.check_dimensions(self.dataset.obs_dim, self.dataset.action_dim, f"dataset {dataset_id}")
        if checkpoint.model_config != expected:
            raise ValueError(
                f"checkpoint {path} was trained with model config {checkpoint.model_config}, "
                f"not {expected}: resume into another run_dir (or train.resume=false), or start "
                "(train.init_from) from a checkpoint of this profile"
            )
        checkpoint.check_dataset(path, dataset_id, self.fingerprint, self.cfg.train.allow_other_dataset)

    def resume(self) -> None:
        """Weights, EMA, optimizer (at this run's lr / weight decay), RNG, logger and step of the checkpoint."""
        cfg, path, rank, world_size = self.cfg, self.ckpt_path, self.dist_info.rank, self.dist_info.world_size
        saved = Checkpoint.load(path)
        saved.require_training_state(path, ("ema_state", "optimizer", "rng_state"))
        self._check_compatible(saved, path)
        state = saved.training
        self.models.load_state_dict(saved.models)
        self.ema.load_state_dict(state["ema_state"])
        self.optimizer.load_state_dict(state["optimizer"])
        for key, (old, new) in apply_optimizer_settings(cfg, self.optimizer).items():
            print(f"[train] resuming with train.{key}={new} (the checkpoint trained with {old} until step {saved.step})")
        saved_world = state.get("world_size", 1)
        if saved_world == world_size:
            torch.set_rng_state(state["rng_states"][rank] if "rng_states" in state else state["rng_state"])
            device = self.dist_info.device
            if device.type == "cuda" and state.get("cuda_rng_state") is not None:
                torch.cuda.set_rng_state(state["cuda_rng_state"], device)
        elif cfg.train.allow_world_size_change:
            seed_everything(cfg.seed + rank + saved.step)
        else:
            raise ValueError(
                f"checkpoint {path} was trained by {saved_world} processes, this run has {world_size}: run with "
                f"--nproc_per_node {saved_world}, or train.allow_world_size_change=true (the effective batch changes "
                f"from {saved_world * cfg.train.batch_size} to {world_size * cfg.train.batch_size})"
            )
        self.step, self.logger_state, self.init_record = saved.step, state.get("logger"), state.get("init_from")
        print(f"[train] resumed from {path} at step {self.step}")

    def init_from(self, path: Path) -> None:
        """Start from the weights of ``path`` (a training or a zoo checkpoint) with a fresh optimizer,
        counting steps on from its step; the checkpoints record where they started."""
        start = Checkpoint.load(path)
        self._check_compatible(start, path)
        if start.step >= self.cfg.train.steps:
            raise ValueError(f"train.init_from={path} was trained for {start.step} steps, not fewer than "
                             f"train.steps={self.cfg.train.steps}: nothing left to train")
        self.models.load_state_dict(start.models)  # a zoo checkpoint's models are its EMA weights
        self.ema.module.load_state_dict(start.weights(use_ema=True))
        print(f"[train] starting from the weights of {path} at step {start.step} (fresh optimizer)")
        self.step = start.step
        self.init_record = {"path": str(path), "sha256": file_sha256(path), "step": start.step,
                            "dataset_fingerprint": start.trained_on.dataset_fingerprint}

    def save(self, step: int, logger) -> None:
        """Write the checkpoint of ``step`` atomically (a collective call under torchrun)."""
        world_size, device = self.dist_info.world_size, self.dist_info.device
        rng_states = [torch.get_rng_state()]
        if world_size > 1:
            import torch.distributed as dist

            rng_states = [None] * world_size
            dist.all_gather_object(rng_states, torch.get_rng_state())
        if not self.dist_info.is_main:
            return
        cfg, dataset = self.cfg, self.dataset
        Checkpoint(
            step=step, config=OmegaConf.to_container(cfg, resolve=True), model_config=model_config(cfg),
            obs_dim=dataset.obs_dim, action_dim=dataset.action_dim, models=self.models.state_dict(),
            ema=self.ema.module.state_dict(),
            normalizers={"observation": dataset.obs_normalizer.state(),
                         "action": dataset.action_normalizer.state()},
            trained_on=TrainedOn.of(self.data, self.fingerprint),
            training={
                "ema_state": self.ema.state_dict(), "optimizer": self.optimizer.state_dict(),
                "rng_state": rng_states[0], "rng_states": rng_states, "world_size": world_size,
                "cuda_rng_state": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
                "logger": logger.state_dict() if logger is not None and hasattr(logger, "state_dict") else None,
                "init_from": self.init_record,
            },
        ).save(self.ckpt_path)


def quick_evaluation(cfg: DictConfig, ckpt_path: Path | None, logger, step: int) -> None:
    """A few TDP episodes from the latest checkpoint's EMA weights, logged under ``eval/``."""
    if ckpt_path is None:
        return
    trained, models, obs_norm, act_norm = load_trained(ckpt_path)
    env = make_eval_env(trained, num_envs=1)
    planner = make_planners(cfg, ["tdp"], models, trained, obs_norm, act_norm, env.action_spec)["tdp"]
    env = env.append_transform(planner.make_tensordict_primer())
    max_steps = cfg.evaluate.max_steps or planner.eval_env_spec.get("max_episode_steps") or 1000
    result = evaluate_planner(env, planner, cfg.train.eval_episodes, max_steps, planner.ref_scores)
    close_env(env)
    if logger is not None:
        for key in ("return_mean", "score_mean", "decisions_per_s", "replan_interval"):
            if key in result:
                logger.log_scalar(f"eval/{key}", result[key], step=step)
    print(f"[train] step {step}: TDP return {result['return_mean']:.1f}")


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    start = time.perf_counter()
    path = train(cfg)
    print(f"[train] checkpoint {path} ({time.perf_counter() - start:.1f}s)")


if __name__ == "__main__":
    main()
