#!/usr/bin/env bash
# TDP_Inv with an inverse dynamics that also reads the state after next (issue 51, item 2), against the
# same model's own inverse dynamics and one retrained the same way at context 1 (the control for the
# retraining): Table 1's Hopper medium TDP_Inv cell (zoo/hopper_medium-cpu_inv-s1.pt, seed 1, its
# calibrated threshold, 15 paired episodes), one thread per job. Each step is skipped when its output
# exists, so a killed chain resumes at the unfinished step.
#   nohup bash benchmarks/inverse_context.sh > runs/inverse/chain.log 2>&1 &
# Results: runs/inverse/eval_<variant>/results.json (BENCHMARKS.md, "TDP_Inv with the state after next").
set -euo pipefail
cd "$(dirname "$0")/.."
export MINARI_DATASETS_PATH="${MINARI_DATASETS_PATH:-$PWD/.minari}" OMP_NUM_THREADS=1
source=zoo/hopper_medium-cpu_inv-s1.pt
mkdir -p runs/inverse
evaluate() {  # variant checkpoint context
  [ -f "runs/inverse/eval_$1/results.json" ] && return
  .venv/bin/python sota-implementations/tdp/evaluate.py task=hopper_medium profile=cpu_inv profile.inverse_context="$3" \
    evaluate.checkpoint="$2" run_dir=runs/inverse/run seed=1 'evaluate.planners=[tdp]' evaluate.episodes=15 \
    evaluate.num_envs=5 'evaluate.planner_episodes={}' evaluate.out_dir="runs/inverse/eval_$1" train.threads=1 \
    planners.tdp.threshold=5.212469100952148 logger.backend=none
}
retrain() {  # context
  out="runs/inverse/hopper_medium-cpu_inv-s1-context$1.pt"
  [ -f "$out" ] || .venv/bin/python benchmarks/retrain_inverse.py --checkpoint "$source" --context "$1" --out "$out"
}
retrain 2
evaluate context2 runs/inverse/hopper_medium-cpu_inv-s1-context2.pt 2
evaluate original "$source" 1
retrain 1
evaluate context1 runs/inverse/hopper_medium-cpu_inv-s1-context1.pt 1
