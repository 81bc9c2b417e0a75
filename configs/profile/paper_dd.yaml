# Decision Diffuser's own sizes (anuragajay/decision-diffuser): H = 100, K = 200 (its code; 100 in
# its paper), dim 128, dim_mults (1,4,8), epsilon prediction; states only, return-conditioned.
# K = H / 2 * kappa holds with kappa = 4 (so TDP can run on the same model).
name: paper_dd
horizon: 100
num_steps: 200
kappa: 4
dim: 128
dim_mults: [1, 4, 8]
kernel_size: 5
level_conditioning: position
prediction: epsilon
value_hidden: 256
states_only: true
inverse_hidden: 256
inverse_context: 1        # the later plan states the inverse dynamics reads: I(s_t, s_{t+1}) (2: also s_{t+2})
condition_dim: 1
train_steps: 1000000
batch_size: 32
num_candidates: 64
top_m: 8
eval_episodes: 15
eval_envs: 15
lr: 2.0e-4
