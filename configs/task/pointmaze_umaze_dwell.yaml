# PointMaze UMaze with data that sometimes stays on a reached goal (0-100 steps) before the next
# goal: the evaluation (one fixed goal for 300 steps) rewards staying, which the data does only
# some of the time, so choosing plans by value has something to choose (see BENCHMARKS.md).
name: pointmaze_umaze_dwell
dataset: minari:tdp/pointmaze/umaze-dense-dwell-v0
generate: [pointmaze-umaze, --reward, dense, --max-dwell, "100"]
termination_penalty: null
replan_threshold: 0.5
returns_scale: 40.0      # Decision Diffuser's condition = return-to-go / returns_scale
dd_target_return: 36.0   # Decision Diffuser conditions on this return-to-go (about the data's q99)
value_horizon: 20        # the value guide's target: the return over the plan's 20 steps
