# D4RL kitchen-partial through Minari: human demonstrations, downloaded on first use (needs network:
# add dataset.download=true). They cannot be made here; `python -m torchrl_tdp.data.generate
# kitchen-partial` writes random-action episodes in the same format (tdp/kitchen/partial-random-v0) to test
# the path: task=kitchen_partial dataset.spec=minari:tdp/kitchen/partial-random-v0.
# Evaluated on FrankaKitchen-v1 with the dataset's four tasks; score = 100 * tasks completed / 4 (D4RL's).
name: kitchen_partial
dataset: minari:D4RL/kitchen/partial-v2
generate: null
termination_penalty: null  # an episode terminates when all four tasks are done: success, not failure
replan_threshold: 10.0     # not yet calibrated on these tasks: read criterion_quantiles in evaluate's results.json
returns_scale: 4.0         # Decision Diffuser's condition = return-to-go / returns_scale (at most 4 tasks)
dd_target_return: 4.0      # all four tasks
value_horizon: null
guide_scale: 0.1
guide_t_stopgrad: 2
