name: pointmaze_umaze
dataset: minari:tdp/pointmaze/umaze-dense-v0
generate: [pointmaze-umaze, --reward, dense]
termination_penalty: null
replan_threshold: 0.5   # q99 of the value criterion on umaze rollouts was 0.36-0.58
returns_scale: 40.0      # Decision Diffuser's condition = return-to-go / returns_scale
dd_target_return: 36.0   # Decision Diffuser conditions on this return-to-go (the data's q99: 35.6)
value_horizon: null
guide_scale: 0.1         # guidance (Diffuser's 0.1): 0.1-3 score the same on umaze_dwell, 10 lowers it (BENCHMARKS.md)
guide_t_stopgrad: 2      # no gradient at levels <= 2 (Diffuser's t_stopgrad)
