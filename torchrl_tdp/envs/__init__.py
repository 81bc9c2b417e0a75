"""Environment builders, transforms and normalized scores."""
from torchrl_tdp.envs.scores import D4RL_REF_SCORES, d4rl_ref_scores, normalized_score
from torchrl_tdp.envs.transforms import PreviousReward

__all__ = ["D4RL_REF_SCORES", "PreviousReward", "d4rl_ref_scores", "normalized_score"]
