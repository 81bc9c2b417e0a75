# Diffuser: a fresh guided plan of K denoising steps at every decision
type: diffuser
num_candidates: ${profile.num_candidates}
guide: ${guide}
noise_scale: ${noise_scale}
clip_denoised: ${clip_denoised}
