# The paper's own numbers (shared/paper, "Efficient Diffusion Planning with Temporal Diffusion"),
# on D4RL v2 data with Diffuser-size models. They sit beside ours, labelled, never mixed with them.
# Table 1 (normalized score; TDP and TDP_Inv: mean over 5 seeds). Our method names.
table1:
  hopper_medium_expert: {bc: 52.5, cql: 105.4, iql: 91.5, diffuser: 103.3, dd: 111.8, tdp: 112.4, tdp_inv: 110.1}
  hopper_medium: {bc: 52.9, cql: 58.5, iql: 66.3, diffuser: 74.3, dd: 79.3, tdp: 74.0, tdp_inv: 96.3}
  hopper_medium_replay: {bc: 18.1, cql: 95.0, iql: 94.7, diffuser: 93.6, dd: 100.0, tdp: 94.9, tdp_inv: 96.1}
  walker2d_medium_expert: {bc: 107.5, cql: 108.8, iql: 109.6, diffuser: 106.9, dd: 108.8, tdp: 108.2, tdp_inv: 108.4}
  walker2d_medium: {bc: 75.3, cql: 72.5, iql: 78.3, diffuser: 79.6, dd: 82.5, tdp: 78.8, tdp_inv: 80.1}
  walker2d_medium_replay: {bc: 26.0, cql: 77.2, iql: 73.9, diffuser: 70.6, dd: 75.0, tdp: 71.2, tdp_inv: 70.5}
  halfcheetah_medium_expert: {bc: 55.2, cql: 91.6, iql: 86.7, diffuser: 88.9, dd: 90.6, tdp: 91.6, tdp_inv: 93.9}
  halfcheetah_medium: {bc: 42.6, cql: 44.0, iql: 47.4, diffuser: 42.8, dd: 49.1, tdp: 43.9, tdp_inv: 43.6}
  halfcheetah_medium_replay: {bc: 36.6, cql: 45.5, iql: 44.2, diffuser: 37.7, dd: 39.3, tdp: 39.2, tdp_inv: 39.7}
  kitchen_mixed: {bc: 51.5, cql: 52.4, iql: 51.0, diffuser: 50.0, dd: 65.0, tdp: 57.5, tdp_inv: 57.5}
  kitchen_partial: {bc: 38.0, cql: 50.1, iql: 46.3, diffuser: 56.2, dd: 57.0, tdp: 65.0, tdp_inv: 60.0}
# Table 3: runtime per decision (s) on Gym-MuJoCo, GPU
table3_runtime_s: {diffuser: 0.734, dd: 1.65, tdp: 0.086, tdp_inv: 0.125}
# Table 2: candidate selection on Hopper
table2:
  hopper_medium_expert: {tdp_all: 39.6, tdp_best: 111.5, tdp: 112.4}
  hopper_medium: {tdp_all: 56.4, tdp_best: 73.3, tdp: 74.0}
  hopper_medium_replay: {tdp_all: 86.2, tdp_best: 94.9, tdp: 94.9}
# Table 4: minimal runtime per decision (s) keeping >= 95 % of Diffuser's score (null: none does)
table4:
  hopper_medium_expert: {warm_start: 0.156, tree_warm_start: 0.214, ddim: 0.379, tdp: 0.049}
  hopper_medium: {warm_start: 0.267, tree_warm_start: 0.309, ddim: null, tdp: 0.11}
  hopper_medium_replay: {warm_start: 0.28, tree_warm_start: 0.298, ddim: 0.185, tdp: 0.067}
