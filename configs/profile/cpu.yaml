# fits a 2-core CPU: a 0.25M-parameter U-Net, K = H = 20 (kappa 1)
name: cpu
horizon: 20
num_steps: 20
kappa: 1
dim: 16
dim_mults: [1, 2, 4]
kernel_size: 5
level_conditioning: position
prediction: x0          # Diffuser: predict_epsilon=False (epsilon amplifies errors 30x at level K)
value_hidden: 128
states_only: false
inverse_hidden: 256
inverse_context: 1        # the later plan states the inverse dynamics reads: I(s_t, s_{t+1}) (2: also s_{t+2})
condition_dim: 0          # 1: a return-conditioned denoiser (Decision Diffuser, profile cpu_dd)
train_steps: 6000
batch_size: 32
num_candidates: 16
top_m: 4
eval_episodes: 5
eval_envs: 5
lr: 1.0e-3           # short CPU runs learn faster with a higher rate than Diffuser's 2e-4
