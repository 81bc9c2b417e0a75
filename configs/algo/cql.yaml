# CQL (Kumar et al. 2020) on D4RL locomotion: SAC with the conservative penalty alpha = 5.0
# (no Lagrange), 10 random actions, entropy backup, policy lr 1e-4, critic lr 3e-4, 3x256 MLPs,
# batch 256, tau 0.005, behaviour cloning of the actor for the first steps (policy_eval_start,
# 40k of 1M published; scaled here with the step count). Published: 1M steps; the default 10k
# fits a 2-core CPU (~5 steps/s on one thread: 30 Q evaluations per sample).
name: cql
actor: tanh_normal
hidden_sizes: [256, 256, 256]
steps: 10000
batch_size: 256
actor_lr: 1.0e-4
critic_lr: 3.0e-4
actor_cosine: false
gamma: 0.99
tau: 0.005
loss_function: l2
min_q_weight: 5.0
temperature: 1.0
num_random: 10
with_lagrange: false
lagrange_thresh: 5.0
max_q_backup: false
deterministic_backup: false
bc_steps: 400            # actor trained by behaviour cloning (loss_actor_bc) for this many steps (40k of 1M published)
reward_normalization: none
normalize_observations: false
