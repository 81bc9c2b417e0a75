# Behaviour cloning: the same model sampling one unguided plan (nothing to choose from)
defaults:
  - unguided
  - _self_

num_candidates: 1
top_m: 1
