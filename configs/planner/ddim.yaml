# Diffuser sampled by DDIM with a stride
defaults:
  - diffuser
  - _self_

sampler: ddim
stride: 4
