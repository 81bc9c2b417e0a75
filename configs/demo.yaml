# The main job (make demo): the UMaze task whose data sometimes stays on reached goals, so that
# choosing plans by value has something to choose; 10 evaluation episodes in one batch of 10 envs
# (paired over shared seeds); Diffuser timed on its first 10 steps in the same batch (it replans
# at every step, 15x slower: whole episodes would take most of the budget), not scored.
# Training at one thread: a batch-32 step took 191 ms at 1 thread and 281 ms at 2 on a slow 2-core
# machine of this project's kind (benchmarks/train_step.py --batch-sizes, BENCHMARKS.md "Main job").
defaults:
  - config
  - override task: pointmaze_umaze_dwell
  - _self_

train:
  threads: 1

evaluate:
  episodes: 10
  num_envs: 10
  planner_max_steps: {diffuser: 10}
  threads: 2
