name: pointmaze_umaze
dataset: minari:tdp/pointmaze/umaze-dense-v0
generate: [pointmaze-umaze, --reward, dense]
termination_penalty: null
replan_threshold: 1.0
