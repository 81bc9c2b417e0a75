"""Environment transforms the planners need."""
from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, TensorSpec
from torchrl.envs.transforms import Transform


class PreviousReward(Transform):
    """Copies the reward just received into the next observation, as ``previous_reward``.

    TorchRL's ``step_mdp`` does not carry ``("next", "reward")`` to the next step's root, but
    TDP's value-based replanning criterion ``J(prev) - r - gamma * J(new)`` needs ``r`` when it
    makes the next decision. This transform puts it there (``0`` after a reset).
    """

    def __init__(self, in_key: NestedKey = "reward", out_key: NestedKey = "previous_reward"):
        super().__init__(in_keys=[in_key], out_keys=[out_key])

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.out_keys[0], next_tensordict.get(self.in_keys[0]).clone())
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set(self.out_keys[0], self.parent.full_reward_spec[self.in_keys[0]].zero())
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        if not isinstance(observation_spec, Composite):
            raise TypeError("PreviousReward needs a Composite observation spec")
        observation_spec[self.out_keys[0]] = self.parent.full_reward_spec[self.in_keys[0]].clone()
        return observation_spec
