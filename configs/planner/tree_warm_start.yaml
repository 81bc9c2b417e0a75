# Tree-Warm-Start (Feng et al. 2024): warm start from the aggregation tree of past plans
defaults:
  - diffuser
  - _self_

type: tree_warm_start
warm_start_level: 5
tree_lambda: 0.99
merge_distance: 0.005
