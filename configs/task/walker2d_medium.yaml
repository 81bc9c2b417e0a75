# D4RL walker2d-medium-v2 (needs network on first use); datasets made here: issue 5 (tdp/walker2d/medium-v0)
name: walker2d_medium
dataset: d4rl:walker2d-medium-v2
generate: null
termination_penalty: -100.0
replan_threshold: 10.0
