# The protocol behind REPRODUCTION.md, written down once: what is trained, how each cell is
# evaluated, how replanning thresholds are calibrated, and which cells make each table.
# Run: python benchmarks/paper/run.py <table1|fig3|table2|fig5|table4|all> [--tasks ...] [--seeds ...]

train:
  planner_steps:              # per task (default: the rest); the cpu profiles (0.25M-parameter U-Net,
    default: 40000            # H = K = 20), 1 thread each. A task's cells evaluated on a model of other
                              # steps are stale: not shown, and replaced by the next run
  threads: 1                  # two 1-thread jobs side by side on the 2-core machine
evaluate:
  episodes: 15                # 3 rounds of 5 batched envs: 3 evaluation seeds (seed + 1000 r, r = 0, 1, 2)
  num_envs: 5
  threads: 1
  baseline_checkpoints: 5     # a baseline's score: each episode's return averaged over its actors of the last 5
  baseline_checkpoint_spacing: 2500   # checkpoints, 2500 steps apart (one checkpoint's score depends on which
                              # checkpoint it is: REPRODUCTION.md claim 9)
calibration:                  # replanning thresholds come from these rollouts, never from evaluation episodes
  episodes: 5
  seed_offset: 100000         # calibration rounds are seeded seed + 100000 + 1000 r: no evaluation round shares them
  quantiles: [0.5, 0.75, 0.9, 0.95, 0.99]   # Fig. 5's thresholds: these quantiles of the criterion
  main_quantile: 0.95         # the threshold of every automatically replanning TDP cell of the other tables

seeds:                        # training seeds per task; every cell of a seed is evaluated on the same seeds
  default: [0]
  hopper_medium: [0, 1]
  hopper_medium_replay: [0, 1]
  hopper_medium_expert: [0, 1]

# method -> what runs it. profile + planner: a planner cell (the model of task x profile x seed,
# evaluated with evaluate.py); algo: a torchrl baseline (sota-implementations/baselines);
# data: the dataset's own mean normalized return. overrides: hydra overrides of the method's
# recipe (a baseline's train.py; its run dir is named by the method). calibrated: the replanning criterion whose
# calibrated threshold (main_quantile) the planner gets. config: a planner's entry config (configs/<config>.yaml,
# default config), for its model's training and its evaluation. inverse_context: the states-only model's inverse
# dynamics retrained to read that many later states, its own calibration run beside it.
methods:
  data: {data: true}
  bc: {algo: bc}
  bc_nll: {algo: bc_nll}
  cql: {algo: cql}
  cql_per_state: {algo: cql, overrides: [algo.penalty=per_state]}
  iql: {algo: iql}
  td3bc: {algo: td3bc}
  diffuser: {profile: cpu, planner: diffuser}
  dd: {profile: cpu_dd, planner: dd}             # the shared-model variant (x0, mixed layouts, temperature 1)
  dd_ref: {config: dd_ref, profile: cpu_dd_ref, planner: dd}   # DD at its reference settings (configs/dd_ref.yaml)
  tdp: {profile: cpu, planner: tdp, calibrated: value}
  tdp_unguided: {profile: cpu, planner: unguided, calibrated: value}
  tdp_bc: {profile: cpu, planner: bc, calibrated: value}
  tdp_inv: {profile: cpu_inv, planner: tdp, calibrated: value}
  tdp_inv_context2: {profile: cpu_inv, planner: tdp, calibrated: value, inverse_context: 2}   # tdp_inv's model, its
                              # inverse dynamics retrained to read (s_t, s_t+1, s_t+2) (benchmarks/retrain_inverse.py)
  tdp_wide: {profile: cpu_wide, planner: tdp, calibrated: value}
  tdp_wide_unguided: {profile: cpu_wide, planner: unguided, calibrated: value}

tables:
  table1:
    tasks: [hopper_medium, hopper_medium_replay, hopper_medium_expert, walker2d_medium, walker2d_medium_replay,
            walker2d_medium_expert, halfcheetah_medium, halfcheetah_medium_replay, halfcheetah_medium_expert,
            pointmaze_umaze, pointmaze_medium]
    methods: [data, bc, bc_nll, cql, cql_per_state, iql, td3bc, tdp_bc, tdp_unguided, diffuser, dd, dd_ref, tdp, tdp_inv,
              tdp_inv_context2]
  fig3:                       # score vs fixed replanning interval n; TDP's automatic replanning as the dashed line
    tasks: [hopper_medium, hopper_medium_replay, hopper_medium_expert, pointmaze_umaze]
    intervals: [1, 2, 4, 8, 16]   # the paper's 32 outruns the cpu profiles' plans (H = 20: Diffuser's actions cover
                                  # 20 steps, DD's inverse dynamics 19), so its Diffuser and DD would repeat a last action
  table2:                     # candidate selection: all M / the best one / the top m of M carried into refinement
    tasks: [hopper_medium, hopper_medium_replay, hopper_medium_expert, pointmaze_umaze]
  fig5:                       # value vs state criterion over the calibrated thresholds, and TDP never replanning
    tasks: [hopper_medium, hopper_medium_replay, hopper_medium_expert, pointmaze_umaze]
  table4:                     # the step-count sweeps of WS, TWS (warm-start level) and DDIM (stride) vs Diffuser;
                              # each runs cheapest first and stops at its first point keeping `keep` of Diffuser's score
    tasks: [hopper_medium, hopper_medium_replay, hopper_medium_expert, pointmaze_umaze]
    warm_start_levels: [2, 5, 10, 15]
    ddim_strides: [2, 4, 5, 10]
    keep: 0.95                # the fraction of Diffuser's score a method must keep
  temperature:                # not in the paper: the planners sampled nearer their model's mode (every noise drawn times
                              # noise_scale), beside BC by likelihood, the bar a planner must clear (REPRODUCTION.md claim 9).
                              # The automatic replanning keeps the threshold calibrated at noise_scale 1
    tasks: [hopper_medium, hopper_medium_replay, hopper_medium_expert, walker2d_medium]
    noise_scales: [0.5, 0.25]
    methods: [tdp, tdp_unguided, diffuser]
    baselines: [bc, bc_nll]
  model_size:                 # not in the paper: the sanity bar's other remedy (REPRODUCTION.md claim 9), the same
                              # planners on a U-Net twice as wide (profile cpu_wide, dim 32: 1.51M parameters with the
                              # value guide and inverse dynamics, vs the cpu profile's 0.39M), trained for the same steps
    tasks: [hopper_medium_expert, hopper_medium_replay, walker2d_medium]
    seed: 1                   # both widths trained here on this machine's generation of the data (the seed-0 cpu
                              # models of these tasks trained on another's), so a pair differs in its width alone
    widths: {tdp: tdp_wide, tdp_unguided: tdp_wide_unguided}   # the cpu profile's method -> the same on cpu_wide
    noise_scales: [0.5]       # also sampled at half temperature (the temperature table's remedy), on both widths
    baselines: [bc, bc_nll]
  refine_depth:               # not in the paper: before each refinement the carried plan is re-noised `depth` levels
                              # (planners.tdp.refine_depth), each setting with the threshold calibrated on its own
                              # rollouts, so the replanning rate is the protocol's at every depth, not the depth-0 one's
    tasks: [hopper_medium, hopper_medium_replay, hopper_medium_expert]
    seed: 1                   # TDP_Inv's models (cpu_inv) are trained on seed 1
    depths: [4]
    methods: [tdp_inv, tdp]   # each at depth 0 (its Table 1 cell) and at each depth
    baselines: [bc_nll]
