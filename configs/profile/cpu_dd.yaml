# Decision Diffuser on a 2-core CPU: the cpu_inv model (states only, inverse dynamics) with its
# denoiser conditioned on the return (classifier-free guidance, condition dropout loss.condition_dropout).
# Trained on mixed layouts, so TDP (with the classifier-free-guided denoiser) runs on it too.
name: cpu_dd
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
condition_dim: 1
train_steps: 6000
batch_size: 32
num_candidates: 16
top_m: 4
eval_episodes: 5
eval_envs: 5
lr: 1.0e-3
