"""D4RL reference returns for normalized scores: ``100 * (R - min) / (max - min)``."""
from __future__ import annotations

# (random, expert) returns from D4RL's infos.py, v2 locomotion and v1 maze2d
D4RL_REF_SCORES = {
    "hopper": (-20.272305, 3234.3),
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
    "maze2d-umaze": (23.85, 161.86),
    "maze2d-medium": (13.13, 277.39),
    "maze2d-large": (6.7, 273.99),
    "kitchen": (0.0, 4.0),
}


def d4rl_ref_scores(name: str) -> tuple[float, float] | None:
    """Reference (min, max) returns for a D4RL dataset name such as ``hopper-medium-v2``.

    Examples:
        >>> from torchrl_tdp.envs import d4rl_ref_scores
        >>> d4rl_ref_scores("hopper-medium-v2")
        (-20.272305, 3234.3)
    """
    for prefix in sorted(D4RL_REF_SCORES, key=len, reverse=True):
        if name.startswith(prefix):
            return D4RL_REF_SCORES[prefix]
    return None


def normalized_score(episode_return, ref_min: float, ref_max: float):
    """``100 * (return - ref_min) / (ref_max - ref_min)`` (works on floats and arrays).

    Examples:
        >>> from torchrl_tdp.envs import normalized_score
        >>> normalized_score(50.0, 0.0, 200.0)
        25.0
    """
    return 100 * (episode_return - ref_min) / (ref_max - ref_min)
