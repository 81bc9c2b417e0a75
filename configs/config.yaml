# torchrl_tdp: hydra entry config. Pick a task and a compute profile:
#   python sota-implementations/tdp/train.py task=pointmaze_umaze profile=cpu
# Every planner runs the same trained model; evaluate.planners picks which to run. Each is a file of
# configs/planner/ (variants extend their base there: unguided and bc extend tdp, ddim / warm_start / ...
# extend diffuser), placed under planners.<name>; override one with planners.<name>.<key>=<value>.
defaults:
  - task: pointmaze_umaze
  - profile: cpu
  - planner@planners.tdp: tdp
  - planner@planners.unguided: unguided
  - planner@planners.bc: bc
  - planner@planners.diffuser: diffuser
  - planner@planners.ddim: ddim
  - planner@planners.warm_start: warm_start
  - planner@planners.tree_warm_start: tree_warm_start
  - planner@planners.diffuser_interval: diffuser_interval
  - planner@planners.dd: dd
  - _self_

seed: 0
run_dir: runs/${task.name}-${profile.name}
device: auto             # auto: cuda when available, else cpu (training, evaluation, demo)

dataset:
  spec: ${task.dataset}
  normalizer: gaussian   # gaussian (Diffuser) | limits | cdf (Decision Diffuser: marginal CDFs onto [-1, 1])
  discount: 0.99
  termination_penalty: ${task.termination_penalty}
  reward_scale: 1.0
  value_horizon: ${task.value_horizon}  # the value guide's target: return over this many steps (null: to the episode's end)
  download: false

loss:
  layout: mixed          # temporal | uniform | mixed (one model every planner can run)
  uniform_prob: 0.5
  action_weight: 10.0
  crop_prob: 0.0         # >0 (e.g. 0.25) trains the short plans of planners.tdp.triangular=growing
  condition_dropout: 0.25  # return-conditioned denoisers (profile.condition_dim=1): classifier-free guidance

train:
  steps: ${profile.train_steps}
  batch_size: ${profile.batch_size}
  lr: ${profile.lr}
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.995
  ema_every: 10
  ema_start: 1000
  log_every: 100
  checkpoint_every: 1000
  eval_every: 0           # >0: quick TDP evaluation every N steps
  eval_episodes: 2
  resume: true
  init_from: null         # a checkpoint (training or zoo) whose weights a new run starts from, fresh optimizer, its step on
  allow_other_dataset: false   # true: resume a checkpoint on another dataset (fine-tuning)
  allow_world_size_change: false  # true: resume a torchrun checkpoint with another number of processes
  threads: 2

noise_scale: 1.0         # sampling temperature of every planner, in (0, 1]: each noise drawn is multiplied by it
                         # (1: the model's distribution; Decision Diffuser's reference code samples at 0.5)
clip_denoised: null      # c > 0: clamp every predicted clean plan to [-c, c] in normalized units (Decision Diffuser:
                         # 1.0, with its cdf normalizer whose data lie in [-1, 1]); null: no clamp (Diffuser's locomotion)

guide:                   # per task: task.guide_scale, task.guide_t_stopgrad
  scale: ${task.guide_scale}
  n_guide_steps: 2
  t_stopgrad: ${task.guide_t_stopgrad}
  scale_grad_by_std: true
  apply_to: input        # input: Diffuser's (shift x_k before the denoiser) | mean: the paper's eq. 1 (shift the posterior mean)

evaluate:
  checkpoint: ${run_dir}/checkpoint.pt
  planners: [tdp, unguided, bc, diffuser]
  episodes: ${profile.eval_episodes}
  planner_episodes: {}   # fewer (or more) episodes for some planners, e.g. {diffuser: 5}; paired on the shared first ones
  planner_max_steps: {}  # some planners timed on their first N steps only, e.g. {diffuser: 10}: their row has no score
  num_envs: ${profile.eval_envs}
  max_steps: null        # default: the dataset's evaluation episode length
  out_dir: ${run_dir}/eval
  resume: true           # finished rounds are kept in out_dir/rounds/<planner>: a killed evaluation resumes there
  plot_steps: [0, 10, 50]
  threads: ${train.threads}  # torch threads of the evaluation (train.threads: the training's)
  exploration: random    # random: fresh noise every decision | deterministic: torchrl's ExplorationType.DETERMINISTIC,
                         # every decision draws the same noise (each planner's deterministic_seed): a planner then
                         # acts as a fixed function of what it observes and carries

dataset_loss:            # dataset_loss.py: checkpoints' training losses on datasets (held-out data of the same policies tests overfitting)
  checkpoints: ["${evaluate.checkpoint}"]
  datasets: ["${dataset.spec}"]
  batches: 64
  batch_size: 256
  seed: 0
  out: ${run_dir}/dataset_loss.json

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
