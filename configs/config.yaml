# torchrl_tdp: hydra entry config. Pick a task and a compute profile:
#   python sota-implementations/tdp/train.py task=pointmaze_umaze profile=cpu
defaults:
  - task: pointmaze_umaze
  - profile: cpu
  - _self_

seed: 0
run_dir: runs/${task.name}-${profile.name}
device: auto             # auto: cuda when available, else cpu (training, evaluation, demo)

dataset:
  spec: ${task.dataset}
  normalizer: gaussian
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

# every planner runs the same trained model; evaluate.planners picks which to run
planners:
  tdp:
    type: tdp
    triangular: full     # full: full-length plans, pending positions at pure noise | growing: the paper's
    num_candidates: ${profile.num_candidates}
    top_m: ${profile.top_m}
    refine_depth: 0      # >0 (not in the paper): re-noise the carried plan this many levels before refining
    replan: value
    threshold: ${task.replan_threshold}
    interval: 10
    gamma: ${dataset.discount}
    guide: ${guide}
    noise_scale: ${noise_scale}
  unguided:              # the control: TDP on the same model without value guidance
    type: tdp
    triangular: ${planners.tdp.triangular}
    num_candidates: ${profile.num_candidates}
    top_m: ${profile.top_m}
    refine_depth: ${planners.tdp.refine_depth}
    replan: ${planners.tdp.replan}
    threshold: ${planners.tdp.threshold}
    interval: ${planners.tdp.interval}
    gamma: ${dataset.discount}
    guide: null
    noise_scale: ${noise_scale}
  bc:                    # behaviour cloning: the same model sampling one unguided plan (nothing to choose from)
    type: tdp
    triangular: ${planners.tdp.triangular}
    num_candidates: 1
    top_m: 1
    refine_depth: ${planners.tdp.refine_depth}
    replan: ${planners.tdp.replan}
    threshold: ${planners.tdp.threshold}
    interval: ${planners.tdp.interval}
    gamma: ${dataset.discount}
    guide: null
    noise_scale: ${noise_scale}
  diffuser:
    type: diffuser
    num_candidates: ${profile.num_candidates}
    guide: ${guide}
    noise_scale: ${noise_scale}
  ddim:
    type: diffuser
    sampler: ddim
    stride: 4
    num_candidates: ${profile.num_candidates}
    guide: ${guide}
    noise_scale: ${noise_scale}
  warm_start:
    type: diffuser
    warm_start_level: 5
    num_candidates: ${profile.num_candidates}
    guide: ${guide}
    noise_scale: ${noise_scale}
  tree_warm_start:        # Tree-Warm-Start (Feng et al. 2024): warm start from the aggregation tree of past plans
    type: tree_warm_start
    warm_start_level: 5
    tree_lambda: 0.99
    merge_distance: 0.005
    num_candidates: ${profile.num_candidates}
    guide: ${guide}
    noise_scale: ${noise_scale}
  diffuser_interval:
    type: diffuser
    replan_interval: 8
    num_candidates: ${profile.num_candidates}
    guide: ${guide}
    noise_scale: ${noise_scale}
  dd:                    # Decision Diffuser: needs a return-conditioned model (profile=cpu_dd / paper_dd)
    type: dd
    num_candidates: 1
    target_return: ${task.dd_target_return}
    condition_scale: ${task.returns_scale}
    guidance_weight: 1.2
    replan_interval: 1
    noise_scale: ${noise_scale}

noise_scale: 1.0         # sampling temperature of every planner, in (0, 1]: each noise drawn is multiplied by it
                         # (1: the model's distribution; Decision Diffuser's reference code samples at 0.5)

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
  num_envs: ${profile.eval_envs}
  max_steps: null        # default: the dataset's evaluation episode length
  out_dir: ${run_dir}/eval
  resume: true           # finished rounds are kept in out_dir/rounds/<planner>: a killed evaluation resumes there
  plot_steps: [0, 10, 50]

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
