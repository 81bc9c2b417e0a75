# Decision Diffuser: needs a return-conditioned model (profile=cpu_dd / paper_dd)
type: dd
num_candidates: 1
target_return: ${task.dd_target_return}
condition_scale: ${task.returns_scale}
guidance_weight: 1.2
replan_interval: 1
noise_scale: ${noise_scale}
clip_denoised: ${clip_denoised}
