# TD3+BC (Fujimoto & Gu 2021) at CORL's Gym-MuJoCo setting (tinkoff-ai/CORL algorithms/offline/td3_bc.py and
# configs/offline/td3_bc/<env>/<dataset>_v2.yaml, the same on every locomotion dataset, at CORL commit 6afec90),
# torchrl's TD3BCLoss.
#
# | hyperparameter            | ours                  | CORL                                  |
# |---------------------------|-----------------------|---------------------------------------|
# | actor / critic MLPs       | 2x256 / 2x256 ReLU    | 2x256 / 2x256 ReLU                    |
# | lr actor / critic         | 3e-4 / 3e-4           | 3e-4 / 3e-4                           |
# | alpha (BC weight)         | 2.5                   | 2.5                                   |
# | target policy noise, clip | 0.2, 0.5              | 0.2, 0.5                              |
# | actor and target delay    | 2                     | policy_freq 2                         |
# | batch, gamma, tau         | 256, 0.99, 0.005      | 256, 0.99, 0.005                      |
# | states / rewards          | standardized / raw    | normalize true / normalize_reward false |
# | training steps            | see `steps`           | 1M                                    |
#
# Deliberate difference: training length (this machine's budget; the learning curve in BENCHMARKS.md says
# where it stops improving).
name: td3bc
actor: deterministic
hidden_sizes: [256, 256]
critic_hidden_sizes: null     # null: hidden_sizes
init: torch                   # torch: torch's default initialization | corl: CORL's (configs/algo/cql.yaml)
steps: 100000               # 100k of CORL's 1M: on Hopper medium TD3+BC is level (39-41) from 10k on, on medium-replay it
                             # rises to 70k (38.2) (BENCHMARKS.md, baseline curves)
batch_size: 256
actor_lr: 3.0e-4
critic_lr: 3.0e-4
actor_cosine: false
gamma: 0.99
tau: 0.005
loss_function: l2
alpha: 2.5
policy_noise: 0.2
noise_clip: 0.5
policy_update_delay: 2
reward_normalization: none
reward_multiplier: 1.0      # with reward_normalization=returns: r' = multiplier x 1000 / (max - min return) x r + bias
reward_bias: 0.0
normalize_observations: true
