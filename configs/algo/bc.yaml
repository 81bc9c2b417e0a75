# Behaviour cloning: a deterministic tanh MLP (256x256) regressing the dataset's actions
# (mean squared error, torchrl's BCLoss), states normalized, lr 3e-4, batch 256, 50k steps.
name: bc
actor: deterministic
hidden_sizes: [256, 256]
critic_hidden_sizes: null     # null: hidden_sizes
init: torch                   # torch: torch's default initialization | corl: CORL's (configs/algo/cql.yaml)
steps: 50000
batch_size: 256
actor_lr: 3.0e-4
actor_cosine: false
loss_function: l2
reward_normalization: none
reward_multiplier: 1.0      # with reward_normalization=returns: r' = multiplier x 1000 / (max - min return) x r + bias
reward_bias: 0.0
normalize_observations: true
