# @package algo
# CORL's IQL on hopper-medium-v2 (configs/offline/iql/hopper/medium_v2.yaml): a deterministic actor,
# target tau 0.001, rewards scaled by 1000 / (max - min episode return).
actor: deterministic
tau: 0.001
reward_normalization: returns
