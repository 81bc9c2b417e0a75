# IQL (Kostrikov et al. 2022) at CORL's Gym-MuJoCo setting (tinkoff-ai/CORL algorithms/offline/iql.py and
# configs/offline/iql/<env>/<dataset>_v2.yaml, at CORL commit 6afec90), torchrl's IQLLoss. These are CORL's
# Walker2d and HalfCheetah values; CORL's Hopper configs differ, and configs/algo_task/iql_hopper_*.yaml
# hold those (hydra picks the file of algo x task).
#
# | hyperparameter            | ours (Walker2d, HalfCheetah) | CORL walker2d / halfcheetah | torchrl recipe (iql offline_config) |
# |---------------------------|------------------------------|-----------------------------|-------------------------------------|
# | actor                     | TanhNormal, state-dependent std | Normal(tanh mean), state-independent std | TanhNormal          |
# | Hopper medium, medium-replay | deterministic tanh MLP (algo_task) | iql_deterministic true     | -                                 |
# | MLPs                      | 2x256 ReLU, torch init       | 2x256 ReLU, torch init      | 2x256                               |
# | lr actor / Q / V          | 3e-4 / 3e-4 / 3e-4           | 3e-4 / 3e-4 / 3e-4          | 3e-4                                |
# | actor lr schedule         | cosine over 1M steps         | cosine over max_timesteps 1M | -                                  |
# | expectile, temperature    | 0.7, 3.0                     | iql_tau 0.7, beta 3.0 (Hopper ME: 0.5, 6.0) | 0.7, 3.0            |
# | advantage weight clip     | 100                          | EXP_ADV_MAX 100             | 100                                 |
# | batch, gamma, target tau  | 256, 0.99, 0.005             | 256, 0.99, 0.005 (Hopper M / MR: 0.001) | 256, 0.99, 0.005        |
# | states                    | standardized                 | normalize true              | raw                                 |
# | rewards                   | raw                          | normalize_reward false (Hopper M / MR: 1000 / (max - min return)) | raw |
# | training steps            | see `steps`                  | 1M                          | 1M                                  |
#
# Deliberate differences: training length (this machine's budget; the learning curve in BENCHMARKS.md
# says where it stops improving), and the stochastic actor of the Walker2d / HalfCheetah rows
# (torchrl's TanhNormal with a state-dependent std, not CORL's Gaussian around a tanh mean).
name: iql
actor: tanh_normal
hidden_sizes: [256, 256]
critic_hidden_sizes: null     # null: hidden_sizes
init: torch                   # torch: torch's default initialization | corl: CORL's CQL initialization (cql.yaml)
actor_scale_mapping: biased_softplus_1.0   # the TanhNormal's std: softplus biased to 1 at 0 (torchrl's default)
actor_scale_lb: 0.1
actor_log_std_offset: 0.0
steps: 100000               # 100k of CORL's 1M: on Hopper medium IQL falls from 42.6 at 10k to 29-32 from 50k on, on
                             # medium-replay it is level to 70k and 26-28 from 80k (BENCHMARKS.md, baseline curves)
batch_size: 256
actor_lr: 3.0e-4
critic_lr: 3.0e-4
actor_cosine: true
actor_cosine_steps: 1000000   # the cosine's period: CORL's max_timesteps (null: train.steps)
gamma: 0.99
tau: 0.005
loss_function: l2
expectile: 0.7
temperature: 3.0
reward_normalization: none    # returns: r * 1000 / (max - min episode return) | none
reward_multiplier: 1.0        # with reward_normalization=returns: r' = multiplier x 1000 / (max - min return) x r + bias
reward_bias: 0.0
normalize_observations: true
