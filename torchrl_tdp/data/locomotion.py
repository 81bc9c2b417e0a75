"""D4RL-style locomotion datasets from the behaviour policies trained here (gymnasium ``*-v5``).

Kinds: ``random`` (uniform actions), ``medium`` (the medium snapshot), ``expert`` (the best
snapshot), ``medium-replay`` (the snapshot sequence up to medium, in training order, equal
steps each) and ``medium-expert`` (medium + expert, half each). Actions are sampled from the
stochastic policies as D4RL did; episodes end at termination or the 1000-step time limit.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_tdp.data.behavior import load_behavior_policy, make_behavior_env
from torchrl_tdp.data.offline import staged_dataset
from torchrl_tdp.envs.scores import D4RL_REF_SCORES

ENVS = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5", "halfcheetah": "HalfCheetah-v5"}
KINDS = ("random", "medium", "medium-replay", "expert", "medium-expert")
POLICIES = Path(__file__).parent / "policies"


def manifest(env_name: str, policies_dir: Path = POLICIES) -> dict:
    path = Path(policies_dir) / env_name / "manifest.json"
    if not path.exists():
        raise FileNotFoundError(
            f"no behaviour policies for {env_name} at {path}: train them with "
            f"`python -m torchrl_tdp.data.behavior train {ENVS[env_name]} --out RUN`, then choose snapshots with "
            f"`python -m torchrl_tdp.data.behavior select RUN {path.parent}`"
        )
    return json.loads(path.read_text())


def _sources(env_name: str, kind: str, policies_dir: Path) -> list[Path | None]:
    """Policy files to sample from, in order (``None`` = uniform random actions)."""
    if kind == "random":
        return [None]
    roles = manifest(env_name, policies_dir)
    folder = Path(policies_dir) / env_name
    if kind == "medium":
        return [folder / roles["medium"]["file"]]
    if kind == "expert":
        return [folder / roles["expert"]["file"]]
    if kind == "medium-expert":
        return [folder / roles["medium"]["file"], folder / roles["expert"]["file"]]
    return [folder / f for f in roles["replay"]["files"]]


def collect(env_name: str, kind: str, total_steps: int, seed: int = 0, progress: bool = True,
            policies_dir: Path = POLICIES):
    """Episodes (Minari buffers dicts) of ``total_steps`` steps in all."""
    from tqdm import tqdm

    sources = _sources(env_name, kind, policies_dir)
    share = [total_steps // len(sources)] * len(sources)
    share[-1] += total_steps - sum(share)
    episodes = []
    bar = tqdm(total=total_steps, desc=f"{env_name}-{kind}", unit="step", disable=not progress)
    for source, budget in zip(sources, share):
        if source is None:
            env, actor = make_behavior_env(ENVS[env_name], torch.zeros(1), torch.ones(1)), None
        else:
            env, actor, _ = load_behavior_policy(source)
        steps = 0
        while steps < budget:
            env.set_seed(seed + len(episodes))
            torch.manual_seed(seed + len(episodes))
            with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
                td = env.rollout(min(1000, budget - steps), actor, break_when_any_done=True)
            n = td.numel()
            obs = torch.cat([td["observation"], td["next", "observation"][-1:]]).double().numpy()
            truncated = td["next", "truncated"].reshape(-1).numpy().copy()
            truncated[-1] |= not bool(td["next", "terminated"][-1])
            episodes.append({
                "observations": obs,
                "actions": td["action"].double().numpy(),
                "rewards": td["next", "reward"].reshape(-1).double().numpy(),
                "terminations": td["next", "terminated"].reshape(-1).numpy(),
                "truncations": truncated,
            })
            steps += n
            bar.update(n)
        env.close()
    bar.close()
    return episodes


def generate_locomotion(env_name: str, kind: str, total_steps: int = 200_000, seed: int = 0,
                        dataset_id: str | None = None, overwrite: bool = False, progress: bool = True,
                        policies_dir: Path = POLICIES) -> dict:
    """Write ``tdp/<env>/<kind>-v0`` as a local Minari dataset; returns its card."""
    import time

    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    if env_name not in ENVS or kind not in KINDS:
        raise ValueError(f"unknown locomotion dataset {env_name}-{kind}: envs {sorted(ENVS)}, kinds {KINDS}")
    dataset_id = dataset_id or f"tdp/{env_name}/{kind}-v0"
    with staged_dataset(dataset_id, overwrite) as path:
        start = time.perf_counter()
        episodes = collect(env_name, kind, total_steps, seed, progress, policies_dir)
        ref_min, ref_max = D4RL_REF_SCORES[env_name]
        env = gym.make(ENVS[env_name])
        minari.create_dataset_from_buffers(
            dataset_id=dataset_id,
            buffer=[EpisodeBuffer(id=i, **ep) for i, ep in enumerate(episodes)],
            env=env, algorithm_name=f"PPO behaviour policies ({kind})", author="torchrl_tdp",
            code_permalink="torchrl_tdp/data/locomotion.py", ref_min_score=ref_min, ref_max_score=ref_max,
            description=f"D4RL-style {kind} data on {ENVS[env_name]}; reference scores are D4RL's v2 ones applied to v5.",
        )
        returns = np.asarray([ep["rewards"].sum() for ep in episodes])
        normalized = 100 * (returns - ref_min) / (ref_max - ref_min)
        card = {
            "dataset_id": dataset_id, "env": ENVS[env_name], "kind": kind, "seed": seed,
            "episodes": len(episodes), "steps": int(sum(len(ep["actions"]) for ep in episodes)),
            "return_mean": float(returns.mean()), "return_std": float(returns.std()),
            "return_min": float(returns.min()), "return_max": float(returns.max()),
            "normalized_mean": float(normalized.mean()), "normalized_std": float(normalized.std()),
            "ref_min_score": ref_min, "ref_max_score": ref_max,
            "note": "reference scores are D4RL's v2 references applied to the gymnasium v5 environment",
            "generation_seconds": round(time.perf_counter() - start, 1),
        }
        (Path(path) / "card.json").write_text(json.dumps(card, indent=2))
    return card
