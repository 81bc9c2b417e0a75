# IQL (Kostrikov et al. 2022) on D4RL locomotion: expectile 0.7, temperature 3.0, 256x256 MLPs,
# batch 256, lr 3e-4, tau 0.005, rewards scaled by 1000 / (max - min episode return), the
# actor's learning rate on a cosine schedule. Published: 1M steps; the default 50k fits a 2-core CPU (~60 steps/s on one thread).
name: iql
actor: tanh_normal
hidden_sizes: [256, 256]
critic_hidden_sizes: null     # null: hidden_sizes
init: torch                   # torch: torch's default initialization | corl: CORL's (configs/algo/cql.yaml)
actor_scale_mapping: biased_softplus_1.0   # the TanhNormal's std: softplus biased to 1 at 0 (torchrl's default)
actor_scale_lb: 0.1
actor_log_std_offset: 0.0
steps: 50000
batch_size: 256
actor_lr: 3.0e-4
critic_lr: 3.0e-4
actor_cosine: true
gamma: 0.99
tau: 0.005
loss_function: l2
expectile: 0.7
temperature: 3.0
reward_normalization: returns   # returns: r * 1000 / (max - min episode return) | none
reward_multiplier: 1.0      # with reward_normalization=returns: r' = multiplier x 1000 / (max - min return) x r + bias
reward_bias: 0.0
normalize_observations: false
