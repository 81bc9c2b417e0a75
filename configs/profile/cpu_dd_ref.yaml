# Decision Diffuser at its reference point where it matters for an inverse-dynamics actor, at cpu
# sizes: epsilon prediction (DD: predict_epsilon=True), states only, return-conditioned. Use it with
# the dd_ref entry config (python sota-implementations/tdp/train.py --config-name dd_ref task=...),
# which also sets DD's uniform-only training layouts, CDF normalizer, clamping and temperature;
# the point-by-point table against anuragajay/decision-diffuser is in configs/dd_ref.yaml.
name: cpu_dd_ref
horizon: 20
num_steps: 20
kappa: 2
dim: 16
dim_mults: [1, 2, 4]
kernel_size: 5
level_conditioning: position
prediction: epsilon
value_hidden: 128
states_only: true
inverse_hidden: 256
inverse_context: 1        # the later plan states the inverse dynamics reads: I(s_t, s_{t+1}) (2: also s_{t+2})
condition_dim: 1
train_steps: 40000
batch_size: 32
num_candidates: 1
top_m: 1
eval_episodes: 15
eval_envs: 5
lr: 1.0e-3
