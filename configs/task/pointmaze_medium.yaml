name: pointmaze_medium
dataset: minari:tdp/pointmaze/medium-dense-v0
generate: [pointmaze-medium, --reward, dense]
termination_penalty: null
replan_threshold: 1.0
