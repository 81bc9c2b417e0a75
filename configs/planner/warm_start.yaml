# Diffuser warm-started from the previous plan, re-noised to a level
defaults:
  - diffuser
  - _self_

warm_start_level: 5
