# TDP_Inv on a 2-core CPU: states-only plans, actions from inverse dynamics. The level falls by
# kappa every two positions, so K = H / 2 * kappa: H = K = 20, kappa = 2 (refinement: 2 calls)
name: cpu_inv
horizon: 20
num_steps: 20
kappa: 2
dim: 16
dim_mults: [1, 2, 4]
kernel_size: 5
level_conditioning: position
prediction: x0
value_hidden: 128
states_only: true
inverse_hidden: 256
inverse_context: 1        # the later plan states the inverse dynamics reads: I(s_t, s_{t+1}) (2: also s_{t+2})
condition_dim: 0          # 1: a return-conditioned denoiser (Decision Diffuser, profile cpu_dd)
train_steps: 6000
batch_size: 32
num_candidates: 16
top_m: 4
eval_episodes: 5
eval_envs: 5
lr: 1.0e-3
