"""Behaviour policies for the locomotion datasets, trained here with TorchRL's PPO.

``python -m torchrl_tdp.data.behavior train Hopper-v5 --frames 1000000 --out behavior_runs/hopper``
trains a 64x64 Gaussian (tanh) policy with ``ClipPPOLoss``, ``GAE``, a ``Collector`` and a
replay buffer, saving a snapshot (policy weights and observation statistics, well under 1 MB)
every ``--snapshot-every`` frames and a resumable checkpoint beside them. Snapshots are what the
datasets are sampled from: ``python -m torchrl_tdp.data.behavior select behavior_runs/hopper
torchrl_tdp/data/policies/hopper`` evaluates them and copies the chosen ones with a manifest, and
``python -m torchrl_tdp.data.generate hopper-medium`` samples the data.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import Compose, DoubleToFloat, GymEnv, ObservationNorm, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from tqdm import tqdm

HIDDEN = (64, 64)


def make_behavior_env(env_id: str, loc: torch.Tensor | None = None, scale: torch.Tensor | None = None) -> TransformedEnv:
    """``GymEnv(env_id)`` plus ``policy_observation``, the observation normalized with fixed
    ``loc``/``scale`` (fitted on random steps when None); ``observation`` stays raw for datasets."""
    env = TransformedEnv(GymEnv(env_id), Compose(
        DoubleToFloat(),
        ObservationNorm(loc=loc, scale=scale, in_keys=["observation"], out_keys=["policy_observation"],
                        standard_normal=True),
        StepCounter(), RewardSum(),
    ))
    if loc is None:
        env.transform[1].init_stats(num_iter=2000, reduce_dim=0, cat_dim=0)
    return env


def make_actor(env) -> ProbabilisticActor:
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    net = nn.Sequential(MLP(in_features=obs_dim, out_features=act_dim, num_cells=HIDDEN, activation_class=nn.Tanh),
                        AddStateIndependentNormalScale(act_dim))
    module = TensorDictModule(net, in_keys=["policy_observation"], out_keys=["loc", "scale"])
    spec = env.action_spec
    return ProbabilisticActor(module, in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal,
                              distribution_kwargs={"low": spec.space.low, "high": spec.space.high}, return_log_prob=True)


def make_critic(env) -> ValueOperator:
    obs_dim = env.observation_spec["observation"].shape[-1]
    return ValueOperator(MLP(in_features=obs_dim, out_features=1, num_cells=HIDDEN, activation_class=nn.Tanh),
                         in_keys=["policy_observation"])


def load_behavior_policy(path: str | Path) -> tuple[TransformedEnv, ProbabilisticActor, dict]:
    """A snapshot's env (with its observation statistics) and stochastic actor."""
    snapshot = torch.load(path, map_location="cpu", weights_only=True)
    env = make_behavior_env(snapshot["env_id"], snapshot["obs_loc"], snapshot["obs_scale"])
    actor = make_actor(env)
    actor.load_state_dict(snapshot["actor"])
    return env, actor, snapshot


def evaluate_behavior(env, actor, episodes: int = 10, seed: int = 0) -> tuple[float, float]:
    """Mean and std of the return of the stochastic policy over ``episodes``."""
    returns = []
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        for i in range(episodes):
            env.set_seed(seed + i)
            td = env.rollout(1000, actor)
            returns.append(float(td["next", "episode_reward"][-1]))
    t = torch.tensor(returns)
    return float(t.mean()), float(t.std())


def train_ppo(env_id: str, frames: int, out: Path, snapshot_every: int = 50_000, seed: int = 0,
              frames_per_batch: int = 2048, epochs: int = 10, minibatch: int = 64, lr: float = 3e-4) -> Path:
    """PPO on ``env_id``; resumes from ``out/checkpoint.pt`` if present. Returns ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    torch.manual_seed(seed)
    resume = torch.load(ckpt_path, weights_only=True) if ckpt_path.exists() else None
    env = make_behavior_env(env_id, *((resume["obs_loc"], resume["obs_scale"]) if resume else (None, None)))
    env.set_seed(seed)
    norm = env.transform[1]
    actor, critic = make_actor(env), make_critic(env)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.0, critic_coeff=0.5, normalize_advantage=True)
    advantage = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)
    optim = torch.optim.Adam(loss.parameters(), lr=lr)
    done_frames = 0
    if resume:
        loss.load_state_dict(resume["loss"])
        optim.load_state_dict(resume["optimizer"])
        done_frames = resume["frames"]
        torch.set_rng_state(resume["rng_state"])
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=max(frames - done_frames, frames_per_batch))
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(), batch_size=minibatch)
    log = out / "training_log.jsonl"
    bar = tqdm(total=frames, initial=done_frames, desc=f"ppo {env_id}", unit="frame")
    next_snapshot = (done_frames // snapshot_every + 1) * snapshot_every
    for data in collector:
        with torch.no_grad():
            advantage(data)
        for _ in range(epochs):
            buffer.extend(data.reshape(-1))
            for _ in range(frames_per_batch // minibatch):
                batch = buffer.sample()
                losses = loss(batch)
                total = losses["loss_objective"] + losses["loss_critic"] + losses.get("loss_entropy", 0.0)
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                optim.step()
        collector.update_policy_weights_()
        done_frames += data.numel()
        finished = data["next", "done"].reshape(-1)
        episode_returns = data["next", "episode_reward"].reshape(-1)[finished]
        record = {"frames": done_frames, "time": time.time()}
        if episode_returns.numel():
            record["train_return"] = float(episode_returns.mean())
            bar.set_postfix(ret=f"{record['train_return']:.0f}")
        with log.open("a") as f:
            f.write(json.dumps(record) + "\n")
        bar.update(data.numel())
        state = {"env_id": env_id, "frames": done_frames, "obs_loc": norm.loc, "obs_scale": norm.scale,
                 "actor": actor.state_dict()}
        if done_frames >= next_snapshot or done_frames >= frames:
            snap = out / f"snapshot_{done_frames:08d}.pt"
            torch.save(state, snap)
            next_snapshot += snapshot_every
        save_checkpoint_plain(ckpt_path, {**state, "loss": loss.state_dict(), "optimizer": optim.state_dict(),
                                          "rng_state": torch.get_rng_state()})
        if done_frames >= frames:
            break
    collector.shutdown()
    bar.close()
    return out


def save_checkpoint_plain(path: Path, state: dict) -> None:
    """Atomic ``torch.save`` (write a temporary file, then rename)."""
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def select_snapshots(run: Path, dest: Path, episodes: int = 10, medium_fraction: tuple[float, float] = (1 / 3, 1 / 2)) -> dict:
    """Evaluate every snapshot of a PPO run; copy the expert (best mean return), the medium (mean
    closest to the middle of ``medium_fraction`` of the best) and the replay sequence (all
    snapshots up to the medium) into ``dest`` with a ``manifest.json`` (sizes, returns, sha256)."""
    snapshots = sorted(run.glob("snapshot_*.pt"))
    if not snapshots:
        raise FileNotFoundError(f"no snapshots in {run}")
    scores = {}
    for path in tqdm(snapshots, desc="evaluate snapshots"):
        env, actor, snap = load_behavior_policy(path)
        scores[path] = (*evaluate_behavior(env, actor, episodes), snap["frames"])
        env.close()
    best = max(scores, key=lambda p: scores[p][0])
    target = scores[best][0] * sum(medium_fraction) / 2
    medium = min((p for p in scores if scores[p][2] <= scores[best][2]), key=lambda p: abs(scores[p][0] - target))
    replay = [p for p in snapshots if scores[p][2] <= scores[medium][2]]
    dest.mkdir(parents=True, exist_ok=True)
    entries = {}
    for path in sorted({best, medium, *replay}):
        (dest / path.name).write_bytes(path.read_bytes())
        mean, std, frames = scores[path]
        entries[path.name] = {"frames": frames, "return_mean": mean, "return_std": std, "episodes": episodes,
                              "bytes": path.stat().st_size, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    env_id = torch.load(best, weights_only=True)["env_id"]
    manifest = {
        "env": env_id, "algorithm": "PPO (torchrl ClipPPOLoss + GAE), 64x64 tanh MLPs, TanhNormal policy",
        "frames_trained": max(s[2] for s in scores.values()),
        "expert": {"file": best.name}, "medium": {"file": medium.name},
        "replay": {"files": [p.name for p in replay]},
        "files": entries,
        "all_snapshots": {p.name: {"frames": s[2], "return_mean": s[0], "return_std": s[1]} for p, s in scores.items()},
    }
    (dest / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train PPO and save snapshots")
    train.add_argument("env_id")
    train.add_argument("--frames", type=int, default=1_000_000)
    train.add_argument("--out", type=Path, required=True)
    train.add_argument("--snapshot-every", type=int, default=50_000)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--threads", type=int, default=1)
    select = sub.add_parser("select", help="evaluate snapshots and copy the chosen ones with a manifest")
    select.add_argument("run", type=Path)
    select.add_argument("dest", type=Path)
    select.add_argument("--episodes", type=int, default=10)
    select.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.command == "train":
        train_ppo(args.env_id, args.frames, args.out, args.snapshot_every, args.seed)
    else:
        print(json.dumps(select_snapshots(args.run, args.dest, args.episodes), indent=2))


if __name__ == "__main__":
    main()
