"""Environment builders and transforms."""
from torchrl_tdp.envs.transforms import PreviousReward

__all__ = ["PreviousReward"]
