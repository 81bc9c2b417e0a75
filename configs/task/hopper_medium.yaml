# hopper medium, made here from the committed PPO behaviour policies (gymnasium v5 env);
# D4RL's own data instead (needs network on first use): task.dataset=d4rl:hopper-medium-v2
name: hopper_medium
dataset: minari:tdp/hopper/medium-v0
generate: [hopper-medium]
termination_penalty: -100.0
replan_threshold: 10.0   # not yet calibrated on these tasks: read criterion_quantiles in evaluate's results.json
returns_scale: 400.0      # Decision Diffuser's condition = return-to-go / returns_scale
dd_target_return: 350.0   # Decision Diffuser conditions on this return-to-go (the data's q99: 350.4)
value_horizon: null
guide_scale: 0.1         # Diffuser's Hopper/Walker2d setting
guide_t_stopgrad: 2      # no gradient at levels <= 2 (Diffuser's t_stopgrad)
