# @package algo
# CORL's CQL on hopper-medium-v2 (configs/offline/cql/hopper/medium_v2.yaml): normalize_reward true, i.e.
# r' = 5 x 1000 / (max - min episode return) x r - 1 (CORL's reward_scale 5.0 and reward_bias -1.0 defaults).
reward_normalization: returns
reward_multiplier: 5.0
reward_bias: -1.0
