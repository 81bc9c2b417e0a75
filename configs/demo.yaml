# The main job (make demo): the UMaze task whose data sometimes stays on reached goals, so that
# choosing plans by value has something to choose; 10 evaluation episodes (paired over shared
# seeds), Diffuser on the first 3 of them (it is 15x slower; 3 envs in its one round). Budget:
# 15 minutes on 2 CPU cores.
defaults:
  - config
  - override task: pointmaze_umaze_dwell
  - _self_

evaluate:
  episodes: 10
  planner_episodes: {diffuser: 3}
