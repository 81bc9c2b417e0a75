# CQL (Kumar et al. 2020) at CORL's Gym-MuJoCo setting (tinkoff-ai/CORL algorithms/offline/cql.py and
# configs/offline/cql/<env>/<dataset>_v2.yaml, at CORL commit 6afec90), torchrl's CQLLoss with CORL's
# penalty (utils.PerStateCQLLoss). CORL's configs differ between datasets in one key, normalize_reward:
# on for hopper-medium only (configs/algo_task/cql_hopper_medium.yaml, picked by hydra for algo x task).
#
# | hyperparameter            | ours                  | CORL hopper-medium-v2          | torchrl recipe (offline_config) |
# |---------------------------|-----------------------|--------------------------------|---------------------------------|
# | actor / critic MLPs       | 3x256 / 3x256, ReLU   | 3x256 / 3x256, ReLU            | 2x256 / 2x256                   |
# | critic init               | orthogonal, gain sqrt2, output 1e-2 | the same         | torch default                   |
# | actor init                | output xavier 1e-2, log-std bias -1 | the same (offset -1) | torch default                 |
# | actor lr / critic lr      | 3e-5 / 3e-4           | 3e-5 / 3e-4                    | 3e-4 / 3e-4                     |
# | entropy temperature lr    | 3e-5                  | 3e-5 (policy lr), auto-tuned   | 3e-4                            |
# | batch, gamma, tau         | 256, 0.99, 5e-3       | 256, 0.99, 5e-3                | 256, 0.99, 5e-3                 |
# | conservative weight       | 10, no Lagrange       | cql_alpha 10, cql_lagrange off | 1.0, Lagrange thresh 5          |
# | penalty                   | per state, importance-sampled, 10 actions | the same   | CQLLoss's per draw            |
# | entropy in the backup     | no (deterministic_backup) | no (backup_entropy false)  | yes                             |
# | BC warm-up                | 0 steps               | bc_steps 0                     | policy_eval_start 40k           |
# | states                    | standardized          | normalize true                 | raw                             |
# | rewards                   | raw (Hopper M: 5 x 1000 / (max - min return) r - 1) | the same (*)  | raw             |
# | training steps            | see `steps`           | 1M                             | 1M                              |
#
# (*) CORL's TrainConfig defines reward_scale / reward_bias twice; the second ("AntMaze hacks": 5.0, -1.0)
# is the default in force, applied after the 1000 / (max - min) scaling where normalize_reward is on.
# Deliberate differences: training length (this machine's budget; the learning curve in BENCHMARKS.md
# says where it stops improving), and CORL's learnable log-std multiplier (fixed at 1 here: the
# network's own output layer already scales it) and log-std clamp [-20, 2] (here a floor at e^-20 only).
name: cql
actor: tanh_normal
hidden_sizes: [256, 256, 256]
critic_hidden_sizes: null     # null: hidden_sizes
init: corl                    # corl: CORL's initialization (above) | torch: torch's defaults
actor_scale_mapping: exp      # the actor's std = exp(output): a log-std head, as CORL's
actor_scale_lb: 2.0e-9        # e^-20, CORL's LOG_STD_MIN
actor_log_std_offset: -1.0    # the log-std output's initial bias (CORL's log_std_offset), with init=corl
steps: 30000
batch_size: 256
actor_lr: 3.0e-5
critic_lr: 3.0e-4
alpha_lr: 3.0e-5
actor_cosine: false
gamma: 0.99
tau: 0.005
loss_function: l2
min_q_weight: 10.0
temperature: 1.0
num_random: 10
with_lagrange: false
lagrange_thresh: 5.0
penalty: per_state        # per_state: the CQL paper's and CORL's (utils.PerStateCQLLoss) | torchrl: CQLLoss's own
max_q_backup: false
deterministic_backup: true
bc_steps: 0               # actor trained by behaviour cloning (loss_actor_bc) for this many steps
reward_normalization: none    # returns: r' = multiplier x 1000 / (max - min return) x r + bias | none
reward_multiplier: 1.0
reward_bias: 0.0
normalize_observations: true
