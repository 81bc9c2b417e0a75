# halfcheetah medium, made here from the committed PPO behaviour policies (gymnasium v5 env);
# D4RL's own data instead (needs network on first use): task.dataset=d4rl:halfcheetah-medium-v2
name: halfcheetah_medium
dataset: minari:tdp/halfcheetah/medium-v0
generate: [halfcheetah-medium]
termination_penalty: -100.0
replan_threshold: 10.0   # not yet calibrated on these tasks: read criterion_quantiles in evaluate's results.json
returns_scale: 400.0      # Decision Diffuser's condition = return-to-go / returns_scale
dd_target_return: 73.0    # Decision Diffuser conditions on this return-to-go (the data's q99)
value_horizon: null
guide_scale: 0.001       # Diffuser's halfcheetah override (config/locomotion.py)
guide_t_stopgrad: 4      # no gradient at levels <= 4 (the same override)
