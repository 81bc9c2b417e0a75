# torchrl's offline-RL methods on the planners' datasets (the sanity bar of Table 1):
#   python sota-implementations/baselines/train.py task=hopper_medium algo=iql
# algo: iql | cql | td3bc | bc | bc_nll (configs/algo/*.yaml hold each method's published hyperparameters)
defaults:
  - task: hopper_medium
  - algo: iql
  - optional algo_task: ${algo}_${task}   # a reference's per-dataset settings (configs/algo_task/<algo>_<task>.yaml)
  - _self_

seed: 0
run_dir: runs/baselines/${task.name}-${algo.name}-s${seed}
device: auto             # auto: cuda when available, else cpu

dataset:
  spec: ${task.dataset}
  download: false

train:
  steps: ${algo.steps}
  batch_size: ${algo.batch_size}
  log_every: 1000
  checkpoint_every: 10000
  resume: true
  allow_other_dataset: false
  threads: 1
  eval_every: 0          # >0: a learning-curve point every N steps (train.eval_episodes episodes, logged under
  eval_episodes: 5       # eval/; seeded seed + 100000, apart from the final evaluation's episodes)

evaluate:
  episodes: 15           # 3 rounds of 5 envs: 3 evaluation seeds (seed + 1000 r), as the planners' evaluation
  num_envs: 5
  checkpoints: 5         # the score: each episode's return averaged over the actors of the last 5 checkpoints,
  checkpoint_spacing: 2500  # 2500 steps apart (one checkpoint's score swings with it: REPRODUCTION.md claim 9)
  max_steps: null        # default: the dataset's evaluation episode length
  out_dir: ${run_dir}/eval

logger:
  backend: wandb         # wandb (offline by default) | csv | none
  project: torchrl_tdp
  mode: offline
  dir: ${run_dir}

hydra:
  run:
    dir: ${run_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
