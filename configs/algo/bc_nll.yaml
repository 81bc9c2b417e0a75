# Behaviour cloning by likelihood: a TanhNormal policy (256x256, std floored at 0.1) trained on the
# dataset's actions by -log pi(a|s) (torchrl's BCLoss on a stochastic actor), evaluated at its
# deterministic action (tanh of the Normal's mean); states normalized, lr 3e-4, batch 256, 50k
# steps, as bc. Not CQL's BC phase (that one adds CQL's entropy term alpha * log pi). On Hopper
# medium: 49.5 over its last 5 checkpoints (43.9-54.2 each; REPRODUCTION.md claim 9).
name: bc_nll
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
actor_cosine: false
loss_function: null       # BCLoss's likelihood path: -log pi(a|s) of the stochastic actor
reward_normalization: none
reward_multiplier: 1.0      # with reward_normalization=returns: r' = multiplier x 1000 / (max - min return) x r + bias
reward_bias: 0.0
normalize_observations: true
