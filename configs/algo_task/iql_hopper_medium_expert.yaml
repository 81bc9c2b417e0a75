# @package algo
# CORL's IQL on hopper-medium-expert-v2 (configs/offline/iql/hopper/medium_expert_v2.yaml): expectile 0.5,
# temperature (beta) 6.0.
expectile: 0.5
temperature: 6.0
