"""Offline dataset specs -> transitions in TorchRL's TED layout.

Specs: ``minari:<dataset id>`` (local, or remote through minari's own download) and
``d4rl:<name>`` (through :class:`torchrl.data.datasets.D4RLExperienceReplay`). Dictionary
observations (goal-conditioned mazes) are flattened in ``observation_keys`` order, so the goal
becomes part of the observation the planner conditions on; keys whose values are themselves
dictionaries (FrankaKitchen's per-task goals, fixed for a dataset) are left out. The keys used
are recorded (``OfflineData.observation_keys``) so the evaluation env concatenates the same.
"""
from __future__ import annotations

import hashlib
import json
import os
import urllib.error
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
import torch
from tensordict import TensorDict

from torchrl_tdp.envs.scores import d4rl_ref_scores, normalized_score

DEFAULT_OBSERVATION_KEYS = ("observation", "desired_goal")


@dataclass
class OfflineData:
    """Flat transitions ``[N]``: ``observation``, ``action``, ``episode``, ``step`` and
    ``("next", observation | reward | terminated | truncated | done)``, plus metadata.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.data import OfflineData
        >>> n = 20                                              # 2 episodes of 10 steps
        >>> last = (torch.arange(n) % 10 == 9).unsqueeze(-1)
        >>> steps = TensorDict({"observation": torch.randn(n, 3), "action": torch.rand(n, 2), "episode": torch.arange(n) // 10,
        ...     "step": torch.arange(n) % 10, "next": {"observation": torch.randn(n, 3), "reward": torch.ones(n, 1),
        ...     "terminated": torch.zeros(n, 1, dtype=torch.bool), "truncated": last, "done": last}}, [n])
        >>> data = OfflineData(steps, dataset_id="toy", ref_min_score=0.0, ref_max_score=20.0)
        >>> data.obs_dim, data.action_dim, data.num_episodes, data.episode_returns().tolist()
        (3, 2, 2, [10.0, 10.0])
        >>> float(data.normalized_score(10.0))
        50.0
    """

    transitions: TensorDict
    dataset_id: str
    ref_min_score: float | None = None
    ref_max_score: float | None = None
    eval_env_spec: dict | None = None
    metadata: dict = field(default_factory=dict)
    observation_keys: tuple[str, ...] = ("observation",)

    @property
    def obs_dim(self) -> int:
        """The observation size."""
        return self.transitions["observation"].shape[-1]

    @property
    def action_dim(self) -> int:
        """The action size."""
        return self.transitions["action"].shape[-1]

    @property
    def ref_scores(self) -> tuple[float, float] | None:
        """The ``(min, max)`` reference returns scores are normalized with (``None`` without them)."""
        return None if self.ref_min_score is None or self.ref_max_score is None else (self.ref_min_score, self.ref_max_score)

    @property
    def num_episodes(self) -> int:
        """How many episodes the transitions hold."""
        return int(self.transitions["episode"].unique().numel())

    def episode_returns(self) -> torch.Tensor:
        """Undiscounted return of each episode ``[num_episodes]``, in episode-index order."""
        t = self.transitions
        rewards = t["next", "reward"].reshape(-1).double()
        return torch.zeros(int(t["episode"].max()) + 1, dtype=torch.float64).index_add_(0, t["episode"], rewards)

    def fingerprint(self) -> str:
        """A short hash of the content (sizes and per-key sums), to tell datasets apart."""
        t = self.transitions
        digest = hashlib.sha256(f"{self.dataset_id}|{t.numel()}|{self.num_episodes}".encode())
        for key in ("observation", "action", ("next", "reward")):
            values = t.get(key).double()
            digest.update(f"{key}|{float(values.sum()):.10e}|{float((values ** 2).sum()):.10e}".encode())
        return digest.hexdigest()[:16]

    def normalized_score(self, episode_return: float | np.ndarray) -> float | np.ndarray:
        """``100 * (return - ref_min) / (ref_max - ref_min)``, as D4RL reports scores."""
        if self.ref_min_score is None or self.ref_max_score is None:
            raise ValueError(f"dataset {self.dataset_id} has no reference scores to normalize with")
        return normalized_score(episode_return, self.ref_min_score, self.ref_max_score)


@contextmanager
def staged_dataset(dataset_id: str, overwrite: bool = False) -> Iterator[Path]:
    """Write a Minari dataset atomically: yields the folder to create it in (under a staging
    root, with ``MINARI_DATASETS_PATH`` pointing there meanwhile); on success the finished
    folder replaces any old one by renames, and on any failure or kill the old one is untouched.
    """
    import shutil

    from minari.storage import get_dataset_path

    final = get_dataset_path(dataset_id)
    if final.exists() and not overwrite:
        raise FileExistsError(f"dataset {dataset_id} already exists at {final}; pass overwrite=True (--overwrite)")
    root = get_dataset_path()
    for stale in root.glob(".staging-*"):  # left by a killed generation
        pid = stale.name.removeprefix(".staging-")
        if not (pid.isdigit() and Path(f"/proc/{pid}").exists()):
            shutil.rmtree(stale, ignore_errors=True)
    staging = root / f".staging-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(staging)
    try:
        yield get_dataset_path(dataset_id)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
    built = staging / dataset_id
    for meta in staging.rglob("namespace_metadata.json"):  # namespaces the real root lacks
        target = root / meta.relative_to(staging)
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(meta, target)
    final.parent.mkdir(parents=True, exist_ok=True)
    trash = final.with_name(f".{final.name}.old-{os.getpid()}")
    if final.exists():
        os.replace(final, trash)
    os.replace(built, final)
    shutil.rmtree(trash, ignore_errors=True)
    shutil.rmtree(staging, ignore_errors=True)


def parse_spec(spec: str) -> tuple[str, str]:
    """``"minari:D4RL/pointmaze/umaze-v2"`` -> ``("minari", "D4RL/pointmaze/umaze-v2")``."""
    source, sep, name = spec.partition(":")
    if not sep or source not in ("minari", "d4rl") or not name:
        raise ValueError(
            f"unknown dataset spec {spec!r}: expected 'minari:<dataset id>' (e.g. minari:tdp/pointmaze/umaze-dense-v0) "
            "or 'd4rl:<name>' (e.g. d4rl:hopper-medium-v2)"
        )
    return source, name


def load_offline_data(spec: str, *, download: bool = False, observation_keys=DEFAULT_OBSERVATION_KEYS) -> OfflineData:
    """Load a dataset spec as :class:`OfflineData` (see module docstring).

    Examples:
        >>> from torchrl_tdp.data import load_offline_data
        >>> load_offline_data("nope:hopper")
        Traceback (most recent call last):
            ...
        ValueError: unknown dataset spec 'nope:hopper': expected 'minari:<dataset id>' (e.g. minari:tdp/pointmaze/umaze-dense-v0) or 'd4rl:<name>' (e.g. d4rl:hopper-medium-v2)
    """
    source, name = parse_spec(spec)
    if source == "minari":
        return load_minari(name, download=download, observation_keys=observation_keys)
    return load_d4rl(name)


def flattened_keys(observations, keys=DEFAULT_OBSERVATION_KEYS) -> tuple[str, ...]:
    """The keys of ``keys`` that a dictionary observation has with array values, in order
    (``("observation",)`` for a plain array observation)."""
    if not isinstance(observations, dict):
        return ("observation",)
    present = tuple(k for k in keys if k in observations and not isinstance(observations[k], dict))
    if not present:
        raise KeyError(f"none of the observation keys {keys} are array entries of the dataset's {sorted(observations)}")
    return present


def _flatten_observations(observations, keys) -> np.ndarray:
    if isinstance(observations, dict):
        present = flattened_keys(observations, keys)
        return np.concatenate([np.asarray(observations[k]).reshape(len(observations[k]), -1) for k in present], -1)
    return np.asarray(observations).reshape(len(observations), -1)


def episodes_to_ted(episodes, observation_keys=DEFAULT_OBSERVATION_KEYS) -> TensorDict:
    """Minari ``EpisodeData`` (observations hold ``T + 1`` entries) -> one flat TED TensorDict."""
    parts = []
    for index, ep in enumerate(episodes):
        obs = torch.as_tensor(_flatten_observations(ep.observations, observation_keys), dtype=torch.float32)
        steps = len(ep.actions)
        if obs.shape[0] != steps + 1:
            raise ValueError(f"episode {ep.id} has {obs.shape[0]} observations for {steps} actions (expected {steps + 1})")
        terminated = torch.as_tensor(np.asarray(ep.terminations), dtype=torch.bool).reshape(steps, 1)
        truncated = torch.as_tensor(np.asarray(ep.truncations), dtype=torch.bool).reshape(steps, 1)
        parts.append(TensorDict(
            {
                "observation": obs[:-1],
                "action": torch.as_tensor(np.asarray(ep.actions), dtype=torch.float32).reshape(steps, -1),
                "episode": torch.full((steps,), index, dtype=torch.long),
                "step": torch.arange(steps),
                "next": {
                    "observation": obs[1:],
                    "reward": torch.as_tensor(np.asarray(ep.rewards), dtype=torch.float32).reshape(steps, 1),
                    "terminated": terminated,
                    "truncated": truncated,
                    "done": terminated | truncated,
                },
            },
            batch_size=[steps],
        ))
    if not parts:
        raise ValueError("the dataset holds no episodes")
    return torch.cat(parts)


def load_minari(dataset_id: str, *, download: bool = False, observation_keys=DEFAULT_OBSERVATION_KEYS) -> OfflineData:
    """A Minari dataset, local or (``download=True``) remote, through minari's own API.

    torchrl 0.14.1's ``MinariExperienceReplay`` is not used: it stores all-zero data (its
    ``memmap_like`` copy has no content) and fails on one-episode datasets.
    """
    from torchrl_tdp.extras import require

    (minari,) = require("minari", feature=f"the Minari dataset {dataset_id}")
    from minari.storage import get_dataset_path

    path = get_dataset_path(dataset_id)
    if path.exists() and not (path / "data").exists() and not download:
        raise ValueError(f"Minari dataset {dataset_id!r}: {path} exists but holds no data/ folder (an interrupted copy "
                         "or generation?): remove that folder, then make the dataset again or copy it anew")
    if not (path / "data").exists():
        if not download:
            raise FileNotFoundError(
                f"Minari dataset {dataset_id!r} is not at {path}. Make it here (e.g. "
                "`python -m torchrl_tdp.data.generate pointmaze-umaze`), point MINARI_DATASETS_PATH at a "
                "folder that has it, or pass download=True for a remote id (needs network access)."
            )
        try:
            minari.download_dataset(dataset_id)
        except (OSError, ConnectionError, urllib.error.URLError, TimeoutError) as err:
            raise ConnectionError(
                f"could not download Minari dataset {dataset_id!r}: {err}. This needs network access; "
                "on a machine without it, copy the dataset folder under MINARI_DATASETS_PATH instead."
            ) from err
    try:
        dataset = minari.load_dataset(dataset_id)
        metadata = dataset.storage.metadata
        first = next(iter(dataset.iterate_episodes()), None)
        transitions = episodes_to_ted(dataset.iterate_episodes(), observation_keys)
    except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as err:
        raise ValueError(f"Minari dataset {dataset_id!r} at {path} is damaged or incomplete ({type(err).__name__}: "
                         f"{err}): make it again (tdp-generate ... --overwrite) or copy it anew") from err
    eval_spec = metadata.get("eval_env_spec") or metadata.get("env_spec")
    refs = (metadata.get("ref_min_score"), metadata.get("ref_max_score"))
    if refs[0] is None and dataset_id.startswith("D4RL/"):  # Minari's D4RL ports: D4RL's references
        refs = d4rl_ref_scores(dataset_id.split("/")[1]) or refs
    return OfflineData(
        observation_keys=flattened_keys(first.observations, observation_keys) if first is not None else ("observation",),
        transitions=transitions,
        dataset_id=f"minari:{dataset_id}",
        ref_min_score=refs[0],
        ref_max_score=refs[1],
        eval_env_spec=json.loads(eval_spec) if isinstance(eval_spec, str) else eval_spec,
        metadata={k: v for k, v in metadata.items() if isinstance(v, (str, int, float))},
    )


def load_d4rl(name: str, root: str | None = None) -> OfflineData:
    """A D4RL dataset through torchrl's ``D4RLExperienceReplay`` (direct download: needs network)."""
    from torchrl.data.datasets import D4RLExperienceReplay
    from torchrl.data.datasets.d4rl_infos import D4RL_DATASETS

    if name not in D4RL_DATASETS:
        raise ValueError(f"unknown D4RL dataset {name!r}; known names include {sorted(D4RL_DATASETS)[:4]} ...")
    try:
        replay = D4RLExperienceReplay(name, batch_size=1, direct_download=True, terminate_on_end=True, root=root)
    except (OSError, ConnectionError, urllib.error.URLError, TimeoutError) as err:
        raise ConnectionError(
            f"could not download D4RL dataset {name!r}: {err}. D4RL data is fetched from the network on first "
            "use; on a machine without network access use a Minari dataset made here "
            "(python -m torchrl_tdp.data.generate ...) or copy the D4RL file into torchrl's d4rl cache."
        ) from err
    data = replay[:]
    done = data["next", "done"].reshape(-1)
    episode = torch.cat([torch.zeros(1, dtype=torch.long), done[:-1].long().cumsum(0)])
    first = torch.cat([torch.ones(1, dtype=torch.bool), episode[1:] != episode[:-1]])
    start_of_episode = torch.cummax(torch.where(first, torch.arange(len(episode)), 0), 0).values
    transitions = TensorDict(
        {
            "observation": data["observation"].float(),
            "action": data["action"].float(),
            "episode": episode,
            "step": torch.arange(len(episode)) - start_of_episode,
            "next": {k: data["next", k] for k in ("observation", "reward", "terminated", "truncated", "done")},
        },
        batch_size=data.batch_size,
    )
    ref_min, ref_max = d4rl_ref_scores(name) or (None, None)
    return OfflineData(transitions, f"d4rl:{name}", ref_min, ref_max)
