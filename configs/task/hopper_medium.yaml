# D4RL hopper-medium-v2 (needs network on first use); datasets made here: issue 5 (tdp/hopper/medium-v0)
name: hopper_medium
dataset: d4rl:hopper-medium-v2
generate: null
termination_penalty: -100.0
replan_threshold: 10.0
