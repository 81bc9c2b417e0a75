# CQL (Kumar et al. 2020) with torchrl's own offline settings (pytorch/rl sota-implementations/cql/
# offline_config.yaml, on Hopper): SAC with the conservative penalty min_q_weight 1.0 and a Lagrange
# multiplier holding the CQL gap at 5.0, 10 random actions, entropy backup, lr 3e-4 for actor and
# critic, 2x256 MLPs, batch 128, tau 0.005, the actor trained by behaviour cloning for the first
# 40 % of the steps (policy_eval_start 40k of 100k). Published: 100k steps; 30k fit a 2-core CPU
# (~9 steps/s on one thread). The CQL paper's own setting (alpha 5.0 fixed, 3x256, batch 256) fell
# to 5.7 on Hopper medium within 10k steps, unstable along the way (REPRODUCTION.md claim 9).
# torchrl's CQLLoss learns the Lagrange multiplier alpha' without weighting Q's penalty by it (its
# loss_cql is min_q_weight x the penalty), so Q's penalty weight stays min_q_weight, as in torchrl's
# recipe; the recipe keeps alpha''s term from training Q (sota-implementations/baselines/utils.py).
# torchrl's penalty also differs from the paper's: its log-sum-exp runs over the 3 actions of each of
# the num_random draws (uniform, pi(s), pi(s')), not over a state's 3 x num_random actions, and it
# scores pi(s')'s actions by Q at s'; penalty=per_state is the paper's (utils.PerStateCQLLoss).
name: cql
actor: tanh_normal
hidden_sizes: [256, 256]
steps: 30000
batch_size: 128
actor_lr: 3.0e-4
critic_lr: 3.0e-4
actor_cosine: false
gamma: 0.99
tau: 0.005
loss_function: l2
min_q_weight: 1.0
temperature: 1.0
num_random: 10
with_lagrange: true
lagrange_thresh: 5.0
penalty: torchrl          # torchrl: CQLLoss's penalty | per_state: the CQL paper's (utils.PerStateCQLLoss)
max_q_backup: false
deterministic_backup: false
bc_steps: 12000          # actor trained by behaviour cloning (loss_actor_bc) for this many steps (40 % of the steps)
reward_normalization: none
normalize_observations: false
