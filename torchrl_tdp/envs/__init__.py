"""Environment builders, transforms and normalized scores."""
from torchrl_tdp.envs.builders import close_env, env_action_spec, env_from_spec, make_base_env, make_env
from torchrl_tdp.envs.scores import D4RL_REF_SCORES, d4rl_ref_scores, normalized_score
from torchrl_tdp.envs.transforms import PreviousReward

__all__ = [
    "D4RL_REF_SCORES",
    "PreviousReward",
    "close_env",
    "d4rl_ref_scores",
    "env_from_spec",
    "make_base_env",
    "make_env",
    "normalized_score",
]
