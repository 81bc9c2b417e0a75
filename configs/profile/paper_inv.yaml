# TDP_Inv at Diffuser sizes (dim 32, dim_mults (1,2,4,8), H = 32); K = H / 2 * kappa = 32, kappa = 2
name: paper_inv
horizon: 32
num_steps: 32
kappa: 2
dim: 32
dim_mults: [1, 2, 4, 8]
kernel_size: 5
level_conditioning: position
prediction: x0
value_hidden: 256
states_only: true
inverse_hidden: 256
inverse_context: 1        # the later plan states the inverse dynamics reads: I(s_t, s_{t+1}) (2: also s_{t+2})
condition_dim: 0          # 1: a return-conditioned denoiser (Decision Diffuser, profile cpu_dd)
train_steps: 1000000
batch_size: 32
num_candidates: 64
top_m: 8
eval_episodes: 15
eval_envs: 15
lr: 2.0e-4
