#!/usr/bin/env bash
# TDP_Inv with an inverse dynamics that also reads the state after next (issue 51, item 2), against the
# same model's own inverse dynamics and one retrained the same way at context 1 (the control for the
# retraining), and one at context 2 trained on s_t+2 at the noise level TDP_Inv's plan holds it (level
# kappa), on Table 1's TDP_Inv cells: each cell's zoo model, seed, calibrated threshold and 15 paired
# episodes, one thread per job. Each step is skipped when its output exists, so a killed chain resumes
# at the unfinished step. Give the cells to run as arguments (default: all four below, in order);
# INVERSE_DRAWS="2 3" adds draws 2 and 3 of context 2 and of its control (retraining seeds 1 and 2);
# INVERSE_DENOISED="2" evaluates context 2 of draw 2 acting on the denoiser's clean estimate of the finished plan
# (planners.tdp.inverse_input=denoised); INVERSE_LONG_STEPS=160000 retrains the context-1 control that long.
#   nohup bash benchmarks/inverse_context.sh hopper_medium_replay > runs/inverse/chain.log 2>&1 &
# Results: runs/inverse/<task>-s<seed>/eval_<original|context1|context2|context2_matched>/results.json (BENCHMARKS.md,
# "TDP_Inv with an inverse dynamics that reads the state after next"). A row already in
# benchmarks/results/tdp_inv_inverse_context.json (written by inverse_context_table.py) is not run again.
set -euo pipefail
cd "$(dirname "$0")/.."
export MINARI_DATASETS_PATH="${MINARI_DATASETS_PATH:-$PWD/.minari}" OMP_NUM_THREADS=1
declare -A SEED=([hopper_medium]=1 [hopper_medium_replay]=1 [hopper_medium_expert]=1 [walker2d_medium]=0)
declare -A THRESHOLD=([hopper_medium]=5.212469100952148 [hopper_medium_replay]=9.002264022827148
                      [hopper_medium_expert]=4.108478546142578 [walker2d_medium]=11.075542449951172)
measured() {  # variant: its evaluation is under runs/ or in the committed table
  [ -f "$dir/eval_$1/results.json" ] || .venv/bin/python -c "import json, sys; rows = json.load(open(sys.argv[1])).get(
    sys.argv[2], {}).get('rows', {}); sys.exit(sys.argv[3] not in rows)" benchmarks/results/tdp_inv_inverse_context.json \
    "$task-s$seed" "$1" 2>/dev/null
}
evaluate() {  # variant checkpoint context [overrides]
  measured "$1" && return
  .venv/bin/python sota-implementations/tdp/evaluate.py task="$task" profile=cpu_inv profile.inverse_context="$3" \
    evaluate.checkpoint="$2" run_dir="$dir/run" seed="$seed" 'evaluate.planners=[tdp]' evaluate.episodes=15 \
    evaluate.num_envs=5 'evaluate.planner_episodes={}' evaluate.out_dir="$dir/eval_$1" train.threads=1 \
    planners.tdp.threshold="${THRESHOLD[$task]}" logger.backend=none "${@:4}"
  .venv/bin/python benchmarks/inverse_context_table.py > /dev/null  # the finished row lands in the committed table
}
retrain() {  # variant context [flags] (not needed once its evaluation is done)
  [ -f "$dir/$1.pt" ] || measured "$1" || .venv/bin/python benchmarks/retrain_inverse.py --checkpoint "$source" \
    --context "$2" "${@:3}" --out "$dir/$1.pt"
}
tasks=("$@")
[ ${#tasks[@]} -gt 0 ] || tasks=(hopper_medium hopper_medium_replay hopper_medium_expert walker2d_medium)
for task in "${tasks[@]}"; do
  seed=${SEED[$task]}
  source="zoo/$task-cpu_inv-s$seed.pt"
  dir="runs/inverse/$task-s$seed"
  mkdir -p "$dir"
  retrain context2 2
  evaluate context2 "$dir/context2.pt" 2
  retrain context1 1
  evaluate context1 "$dir/context1.pt" 1
  evaluate original "$source" 1  # on this machine kind the Table 1 cell's own episodes, to the bit
  if [ -n "${INVERSE_LONG_STEPS:-}" ]; then  # the context-1 retraining, INVERSE_LONG_STEPS steps instead of 40k
    retrain context1_long 1 --steps "$INVERSE_LONG_STEPS"
    evaluate context1_long "$dir/context1_long.pt" 1
  fi
  retrain context2_matched 2 --noise-matched  # s_t+2 trained at the noise level the plan holds it
  evaluate context2_matched "$dir/context2_matched.pt" 2
  for k in ${INVERSE_DRAWS:-}; do  # further draws of context 2 and its control: retraining seeds k - 1
    retrain "context2_draw$k" 2 --seed $((k - 1))
    evaluate "context2_draw$k" "$dir/context2_draw$k.pt" 2
    retrain "context1_draw$k" 1 --seed $((k - 1))
    evaluate "context1_draw$k" "$dir/context1_draw$k.pt" 1
  done
  for k in ${INVERSE_DENOISED:-}; do  # context 2 of draw k acting on the denoiser's clean estimate of the plan
    retrain "context2_draw$k" 2 --seed $((k - 1))
    evaluate "context2_draw${k}_denoised" "$dir/context2_draw$k.pt" 2 planners.tdp.inverse_input=denoised
  done
done
