"""Horizon-H segments of offline episodes, sampled through a TorchRL replay buffer.

Segments start at any step of any episode; those that run past the episode end are padded by
repeating its last step (Diffuser pads the same places) and carry ``mask [B, H]``, ``False`` on
padding.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage

from torchrl_tdp.data.normalizers import DataNormalizer, fit_normalizer


class SegmentSampler(Sampler):
    """Samples ``[B, H]`` segment indices; ``batch_size`` counts segments.

    Episode boundaries are read once from the storage's ``traj_key`` entry (the dataset is
    static). Writes ``mask [B, H]`` into the sampled tensordict.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.data import make_segment_buffer
        >>> steps = TensorDict({"episode": torch.tensor([0, 0, 0, 1, 1]), "x": torch.arange(5.0)}, [5])
        >>> buffer = make_segment_buffer(steps, horizon=2, batch_size=3, generator=torch.Generator().manual_seed(0))
        >>> type(buffer.sampler).__name__, buffer.sample().shape
        ('SegmentSampler', torch.Size([3, 2]))
    """

    def __init__(self, horizon: int, traj_key: str = "episode", generator: torch.Generator | None = None):
        super().__init__()
        self.horizon = horizon
        self.traj_key = traj_key
        self.generator = generator
        self._episode_end = None

    def _boundaries(self, storage: Storage) -> torch.Tensor:
        if self._episode_end is None:
            episode = storage[: len(storage)].get(self.traj_key).reshape(-1)
            change = torch.ones_like(episode, dtype=torch.bool)
            change[:-1] = episode[1:] != episode[:-1]
            ends = change.nonzero().squeeze(-1)
            # for every step, the index of the last step of its episode
            counts = torch.diff(torch.cat([ends.new_tensor([-1]), ends]))
            self._episode_end = ends.repeat_interleave(counts)
        return self._episode_end

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        """Indices ``[batch_size, horizon]`` of ``batch_size`` segments (repeating an episode's last step past its end) and their ``mask``."""
        episode_end = self._boundaries(storage)
        starts = torch.randint(0, episode_end.numel(), (batch_size,), generator=self.generator)
        raw = starts.unsqueeze(-1) + torch.arange(self.horizon)
        last = episode_end[starts].unsqueeze(-1)
        return torch.minimum(raw, last), {"mask": raw <= last}

    def _empty(self):
        self._episode_end = None

    def dumps(self, path):
        """Nothing to save: the sampler's state is its episode table, read from the storage."""
        pass

    def loads(self, path):
        """Nothing to load (see :meth:`dumps`)."""
        pass

    def state_dict(self) -> dict[str, Any]:
        """An empty state (see :meth:`dumps`)."""
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Nothing to load (see :meth:`dumps`)."""
        pass


def flat_steps(data) -> TensorDictBase:
    """Flat step data ``[N]`` in one layout: ``observation``, ``action`` (float32), ``episode``
    and ``("next", "reward" | "terminated")``.

    ``data``: an :class:`~torchrl_tdp.data.OfflineData`, one of TorchRL's offline datasets (a
    replay buffer such as ``MinariExperienceReplay`` or ``D4RLExperienceReplay``, read whole),
    or a TensorDict in their layout (float64 entries, ``[N, 1]`` rewards and flags, and no
    ``episode`` entry as D4RL's: episodes are then cut where ``("next", "done")`` is set).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.data import flat_steps
        >>> d4rl_like = TensorDict({"observation": torch.randn(4, 3, dtype=torch.float64), "action": torch.rand(4, 2, dtype=torch.float64),
        ...     "next": {"reward": torch.ones(4, 1), "terminated": torch.zeros(4, 1, dtype=torch.bool),
        ...              "done": torch.tensor([[False], [True], [False], [True]])}}, [4])
        >>> steps = flat_steps(d4rl_like)                       # episodes cut where done is set
        >>> steps["episode"].tolist(), steps["observation"].dtype
        ([0, 0, 1, 1], torch.float32)
    """
    if hasattr(data, "transitions"):
        data = data.transitions
    elif isinstance(data, ReplayBuffer):
        data = data[:]
    if not isinstance(data, TensorDictBase):
        raise TypeError(f"expected OfflineData, a TorchRL replay buffer or a TensorDict, got {type(data).__name__}")
    data = data.reshape(-1)
    keys = data.keys(include_nested=True)
    missing = [k for k in ("observation", "action", ("next", "reward")) if k not in keys]
    if missing:
        raise KeyError(f"offline data lacks {missing} (keys: {sorted(map(str, data.keys(True, True)))})")
    flags = {k: data.get(("next", k)).reshape(-1).bool() for k in ("done", "terminated", "truncated") if ("next", k) in keys}
    if "terminated" not in flags and "done" not in flags:
        raise KeyError("offline data needs ('next', 'terminated') or ('next', 'done') to find episode ends")
    done = flags.get("done", flags.get("terminated", None))
    if "truncated" in flags and "done" not in flags:
        done = flags["terminated"] | flags["truncated"]
    if "episode" in keys:
        episode = data.get("episode").reshape(-1).long()
    else:
        episode = torch.cat([done.new_zeros(1, dtype=torch.long), done[:-1].long().cumsum(0)])
    return TensorDict(
        {
            "observation": data.get("observation").float(),
            "action": data.get("action").float(),
            "episode": episode,
            "next": {
                "reward": data.get(("next", "reward")).reshape(-1, 1).float(),
                "terminated": flags.get("terminated", done).reshape(-1, 1),
            },
        },
        batch_size=data.batch_size,
    )


def discounted_returns(
    reward: torch.Tensor,
    episode: torch.Tensor,
    terminated: torch.Tensor,
    discount: float,
    termination_penalty: float | None = None,
    horizon: int | None = None,
) -> torch.Tensor:
    """Return-to-go ``G_t = sum_k discount^k r_{t+k}`` to the end of each episode, ``[N]``,
    or over the next ``horizon`` steps only (``k < horizon``, cut at the episode's end).

    ``termination_penalty`` is added to the reward of steps that terminate an episode (Diffuser
    uses -100 on locomotion); truncated episodes are not bootstrapped.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.data import discounted_returns
        >>> reward, episode = torch.ones(4), torch.tensor([0, 0, 1, 1])
        >>> discounted_returns(reward, episode, torch.zeros(4, dtype=torch.bool), discount=0.5)
        tensor([1.5000, 1.0000, 1.5000, 1.0000])
    """
    if horizon is not None and (int(horizon) != horizon or horizon < 1):
        raise ValueError(f"the return horizon must be an integer >= 1 (or None: to the episode's end), got {horizon}")
    r = reward.reshape(-1).double().numpy().copy()
    ep = episode.reshape(-1).numpy()
    if termination_penalty is not None:
        r[terminated.reshape(-1).numpy().astype(bool)] += termination_penalty
    out = np.empty_like(r)
    running = 0.0
    for t in range(len(r) - 1, -1, -1):
        if t == len(r) - 1 or ep[t + 1] != ep[t]:
            running = 0.0
        running = r[t] + discount * running
        out[t] = running
    if horizon is not None and horizon < len(r):
        # G^N_t = G_t - discount^N G_{t+N} where step t + N is still in the episode
        same = np.zeros(len(r), dtype=bool)
        same[:-horizon] = ep[horizon:] == ep[:-horizon]
        tail = np.zeros_like(out)
        tail[:-horizon] = out[horizon:]
        out = out - np.where(same, discount**horizon * tail, 0.0)
    return torch.from_numpy(out).float()


def make_segment_buffer(
    data: TensorDict,
    horizon: int,
    batch_size: int,
    generator: torch.Generator | None = None,
) -> TensorDictReplayBuffer:
    """A replay buffer over flat step data ``[N]`` (with ``episode``) that samples ``[B, H]`` segments.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.data import make_segment_buffer
        >>> steps = TensorDict({"episode": torch.tensor([0, 0, 0, 1, 1]), "x": torch.arange(5.0)}, [5])
        >>> batch = make_segment_buffer(steps, horizon=3, batch_size=4, generator=torch.Generator().manual_seed(0)).sample()
        >>> batch.shape, batch["mask"].shape        # mask: False on the padding past an episode's end
        (torch.Size([4, 3]), torch.Size([4, 3]))
    """
    if "episode" not in data.keys():
        raise KeyError("segment data needs an 'episode' entry identifying each step's episode")
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(data.numel()),
        sampler=SegmentSampler(horizon, generator=generator),
        batch_size=batch_size,
    )
    buffer.extend(data)
    return buffer


def check_rewards_finite(steps: TensorDict) -> None:
    """Refuse step data ``[N]`` whose ``("next", "reward")`` holds NaN or inf, naming the first step."""
    bad = ~torch.isfinite(steps["next", "reward"].reshape(-1))
    if bool(bad.any()):
        first = int(bad.nonzero()[0])
        raise ValueError(f"the data's rewards hold {int(bad.sum())} non-finite values (first at step {first}, episode "
                         f"{int(steps['episode'][first])}): the value targets would be NaN; clean or drop those episodes")


class SegmentDataset:
    """An offline dataset ready for training: normalizers, value targets and a segment buffer.

    ``data`` is anything :func:`flat_steps` reads (our loaders' :class:`OfflineData`, TorchRL's
    ``MinariExperienceReplay`` / ``D4RLExperienceReplay`` or their TensorDicts). The buffer stores
    normalized ``observation`` and ``action``, the per-step return-to-go ``value_target [N, 1]``
    (rewards times ``reward_scale``, discounted by ``discount``, plus ``termination_penalty`` on
    terminal steps, to the episode's end or over ``value_horizon`` steps) and ``episode``; it samples ``[batch_size, horizon]`` segments with a
    ``mask``. TDP_Inv reads the same segments and ignores ``action`` in its diffusion loss
    (``states_only=True``). ``normalizers`` (observation, action) replace the ones fitted on
    ``data``: a checkpoint's, to score its model on other data (:func:`dataset_losses`).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.data import SegmentDataset
        >>> n = 30                                              # 3 episodes of 10 steps, in D4RL's layout
        >>> steps = TensorDict({"observation": torch.randn(n, 3), "action": torch.rand(n, 2), "episode": torch.arange(n) // 10,
        ...     "next": {"reward": torch.ones(n, 1), "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])
        >>> data = SegmentDataset(steps, horizon=4, batch_size=8, generator=torch.Generator().manual_seed(0))
        >>> batch = data.sample()                               # normalized segments from a TorchRL replay buffer
        >>> batch.shape, batch["observation"].shape, batch["value_target"].shape
        (torch.Size([8, 4]), torch.Size([8, 4, 3]), torch.Size([8, 4, 1]))
    """

    def __init__(
        self,
        data,
        horizon: int,
        batch_size: int,
        *,
        normalizer: str = "gaussian",
        discount: float = 0.99,
        termination_penalty: float | None = None,
        reward_scale: float = 1.0,
        value_horizon: int | None = None,
        generator: torch.Generator | None = None,
        normalizers: tuple[DataNormalizer, DataNormalizer] | None = None,
    ):
        for name, value in (("horizon", horizon), ("batch_size", batch_size)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"SegmentDataset {name} must be an integer >= 1, got {value!r}")
        t = flat_steps(data)
        check_rewards_finite(t)
        longest = int(torch.bincount(t["episode"] - t["episode"].min()).max()) if t.numel() else 0
        if horizon > longest:
            raise ValueError(f"horizon {horizon} is longer than every episode of the data (the longest has {longest} "
                             f"steps): its segments would be mostly padding; use a horizon <= {longest}")
        self.data = data
        self.horizon = horizon
        self.discount = discount
        self.reward_scale = reward_scale
        if normalizers is None:
            normalizers = (fit_normalizer(t["observation"], normalizer), fit_normalizer(t["action"], normalizer))
        for name, norm in zip(("observation", "action"), normalizers):
            if norm.dim != t[name].shape[-1]:
                raise ValueError(f"the {name} normalizer has size {norm.dim}, the data's {name}s {t[name].shape[-1]}")
        self.obs_normalizer, self.action_normalizer = normalizers
        values = discounted_returns(
            t["next", "reward"] * reward_scale, t["episode"], t["next", "terminated"], discount, termination_penalty,
            value_horizon,
        )
        steps = TensorDict(
            {
                "observation": self.obs_normalizer.normalize(t["observation"]),
                "action": self.action_normalizer.normalize(t["action"]),
                "value_target": values.unsqueeze(-1),
                "episode": t["episode"],
            },
            batch_size=t.batch_size,
        )
        self.buffer = make_segment_buffer(steps, horizon, batch_size, generator)

    @property
    def obs_dim(self) -> int:
        """The observation size."""
        return self.obs_normalizer.dim

    @property
    def action_dim(self) -> int:
        """The action size."""
        return self.action_normalizer.dim

    def sample(self) -> TensorDict:
        """One ``[batch_size, horizon]`` batch of segments."""
        return self.buffer.sample()
