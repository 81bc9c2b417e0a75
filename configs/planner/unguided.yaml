# The control: TDP on the same model without value guidance
defaults:
  - tdp
  - _self_

guide: null
