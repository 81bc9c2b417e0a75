# TD3+BC (Fujimoto & Gu 2021): alpha 2.5, policy noise 0.2 clipped at 0.5, actor and targets
# updated every 2 critic steps, lr 3e-4, tau 0.005, 256x256 MLPs, batch 256, states normalized
# with the dataset's mean and std. Published: 1M steps; the default 50k fits a 2-core CPU.
name: td3bc
actor: deterministic
hidden_sizes: [256, 256]
critic_hidden_sizes: null     # null: hidden_sizes
init: torch                   # torch: torch's default initialization | corl: CORL's (configs/algo/cql.yaml)
steps: 50000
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
