# Decision Diffuser as its reference code runs it (anuragajay/decision-diffuser, code/config/
# locomotion_config.py and diffuser/models/diffusion.py), within a 2-core CPU's budget:
#   python sota-implementations/tdp/train.py --config-name dd_ref task=hopper_medium
#   python sota-implementations/tdp/evaluate.py --config-name dd_ref task=hopper_medium
#
# | setting                         | here (dd_ref)              | DD reference            | cpu_dd (shared model) |
# |---------------------------------|----------------------------|-------------------------|-----------------------|
# | prediction                      | epsilon                    | epsilon                 | x0                    |
# | training layouts                | uniform only               | uniform                 | mixed (half temporal) |
# | normalizer (states, actions)    | cdf (2048 knots)           | CDFNormalizer (exact)   | gaussian              |
# | clamp of predicted clean plan   | [-1, 1]                    | [-1, 1] (clip_denoised) | none                  |
# | sampling temperature            | 0.5                        | 0.5                     | 1.0                   |
# | return condition                | task.dd_target_return / returns_scale (the data's q99: Hopper medium 0.875) | test_ret 0.9 | same as here |
# | returns_scale, discount         | 400, 0.99                  | 400, 0.99               | same                  |
# | guidance weight, dropout        | 1.2, 0.25                  | 1.2, 0.25               | same                  |
# | termination penalty             | -100                       | -100                    | same                  |
# | replanning                      | every step, first state inpainted after each step | same | same           |
# | horizon H, steps K              | 20, 20 (budget)            | 100, 200                | 20, 20                |
# | U-Net dim, mults                | 16, (1, 2, 4) (budget)     | 128, (1, 4, 8)          | same as here          |
# | lr, batch, steps                | 1e-3, 32, 40k (budget)     | 2e-4, 32 x 2 accum., 1M | same as here          |
# | EMA                             | 0.995 every 10 from 1000   | 0.995 every 10 from 2000| same as here          |
# | loss on the inpainted s_0       | excluded                   | included (eps of noise never added) | excluded  |
# The value guide is trained too (the recipe trains one for every profile); DD never reads it.
defaults:
  - config
  - override profile: cpu_dd_ref
  - _self_

dataset:
  normalizer: cdf

loss:
  layout: uniform

noise_scale: 0.5
clip_denoised: 1.0

evaluate:
  planners: [dd]
