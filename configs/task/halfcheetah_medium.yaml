# D4RL halfcheetah-medium-v2 (needs network on first use); datasets made here: issue 5 (tdp/halfcheetah/medium-v0)
name: halfcheetah_medium
dataset: d4rl:halfcheetah-medium-v2
generate: null
termination_penalty: -100.0
replan_threshold: 10.0
