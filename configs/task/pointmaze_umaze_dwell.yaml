# PointMaze UMaze with data that sometimes stays on a reached goal (0-100 steps) before the next
# goal: the evaluation (one fixed goal for 300 steps) rewards staying, which the data does only
# some of the time, so choosing plans by value has something to choose (see BENCHMARKS.md).
name: pointmaze_umaze_dwell
dataset: minari:tdp/pointmaze/umaze-dense-dwell-v0
generate: [pointmaze-umaze, --reward, dense, --max-dwell, "100"]
termination_penalty: null
replan_threshold: 0.5
returns_scale: 20.0      # Decision Diffuser's condition = 20-step return / returns_scale
dd_target_return: 18.0   # Decision Diffuser conditions on this 20-step return (data: q90 18.09, max 18.20)
value_horizon: 20        # the value guide's target: the return over the plan's 20 steps
guide_scale: 0.1         # guidance (Diffuser's 0.1): 0.1-3 score the same on umaze_dwell, 10 lowers it (BENCHMARKS.md)
guide_t_stopgrad: 2      # no gradient at levels <= 2 (Diffuser's t_stopgrad)
