name: pointmaze_large
dataset: minari:tdp/pointmaze/large-dense-v0
generate: [pointmaze-large, --reward, dense]
termination_penalty: null
replan_threshold: 1.0
