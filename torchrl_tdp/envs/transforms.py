"""Environment transforms the planners need."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Unbounded
from torchrl.envs.transforms import TensorDictPrimer


class PreviousReward(TensorDictPrimer):
    """Copies the reward just received into the next observation, as ``previous_reward``.

    TorchRL's ``step_mdp`` does not carry ``("next", "reward")`` to the next step's root, but
    TDP's value-based replanning criterion ``J(prev) - r - gamma * J(new)`` needs ``r`` when it
    makes the next decision. This transform puts it there (``0`` after a reset). It is a
    :class:`~torchrl.envs.TensorDictPrimer` of ``out_key``, so TorchRL's auto-wiring of policy
    transforms adds it only to envs that lack it.

    Examples:
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from torchrl_tdp.envs import PreviousReward
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"), PreviousReward())
        >>> td = env.reset()
        >>> float(td["previous_reward"])                          # 0 after a reset
        0.0
        >>> td = env.rand_step(td)
        >>> bool(td["next", "previous_reward"] == td["next", "reward"])
        True
    """

    def __init__(self, in_key: NestedKey = "reward", out_key: NestedKey = "previous_reward", shape: tuple[int, ...] = (1,)):
        super().__init__({out_key: Unbounded(shape=shape, dtype=torch.float32)}, expand_specs=True)
        self.reward_key, self.previous_reward_key = in_key, out_key

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.get(self.reward_key)
        next_tensordict.set(self.previous_reward_key, reward.to(torch.float32).reshape(reward.shape))
        return next_tensordict
