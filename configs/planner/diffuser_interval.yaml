# Diffuser executing each plan for replan_interval steps
defaults:
  - diffuser
  - _self_

replan_interval: 8
