# TDP (the paper's planner): triangular initial plan, refinement of the top-m candidates, automatic replanning
type: tdp
triangular: full     # full: full-length plans, pending positions at pure noise | growing: the paper's
num_candidates: ${profile.num_candidates}
top_m: ${profile.top_m}
refine_depth: 0      # >0 (not in the paper): re-noise the carried plan this many levels before refining
replan_depth: null   # null: the paper's replan (triangular, K calls) | d: re-noise the carried plan d levels and refine (kappa + d)
replan_stride: 1     # 1: the paper's replan | s: a triangular replan from noise, s levels a call (ceil(K / s) calls)
spread_calls: null   # null: the paper's replan at once | c: spread it over the next decisions, c calls each (the env acts from its plan meanwhile)
replan: value        # value | state | interval | never
ranking: final       # final: J of the finished plans (one value call) | guide: the last guidance step's J
inverse_input: plan  # TDP_Inv, context >= 2: plan (its states as they are) | denoised (the denoiser's clean estimate, +1 call)
threshold: ${task.replan_threshold}
interval: 10
gamma: ${dataset.discount}
guide: ${guide}
noise_scale: ${noise_scale}
clip_denoised: ${clip_denoised}
