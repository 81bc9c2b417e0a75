name: pointmaze_medium
dataset: minari:tdp/pointmaze/medium-dense-v0
generate: [pointmaze-medium, --reward, dense]
termination_penalty: null
replan_threshold: 0.5   # q99 of the value criterion on umaze rollouts was 0.36-0.58
