#!/usr/bin/env bash
# Cheaper decisions (issue 53), each on the same 15 Hopper medium episodes as the paper's TDP run in the same chain:
# `zoo/hopper_medium-cpu-s0.pt`, M = 16, K = H = 20, kappa = 1, seed 0, 5 envs, Table 1's calibrated threshold
# (3.407), one thread. Variants: the paper's replan (a triangular plan from noise, K = 20 calls); a strided
# triangular replan from noise (`planners.tdp.replan_stride` 2 and 4: 10 and 5 calls); a warm replan, the carried
# plan re-noised (`planners.tdp.replan_depth` 9 and 4: 10 and 5 calls); and ranking by the last guidance step's J
# (`planners.tdp.ranking=guide`, no value call, at its own calibrated threshold 3.657: 5 episodes of seed 100000
# at threshold inf, q95, as the harness calibrates); and the paper's replan spread over the next decisions
# (`planners.tdp.spread_calls` 5 and 10: calls a decision, the env acting from its refined plan meanwhile). One after
# another; a killed chain
# resumes each evaluation at its first unfinished round; a row already in
# benchmarks/results/cheaper_replans_hopper_medium.json is not run again.
#   nohup bash benchmarks/cheaper_replans.sh > runs/replans/chain.log 2>&1 &
# Results: runs/replans/hopper_medium/<variant>/results.json, collected by benchmarks/cheaper_replans_table.py
# (BENCHMARKS.md, "Cheaper replans and ranking").
set -euo pipefail
cd "$(dirname "$0")/.."
export MINARI_DATASETS_PATH="${MINARI_DATASETS_PATH:-$PWD/.minari}" OMP_NUM_THREADS=1
mkdir -p runs/replans
measured() {  # the variant's row is in the committed JSON
  .venv/bin/python -c "import json, sys; sys.exit(sys.argv[2] not in json.load(open(sys.argv[1])))" \
    benchmarks/results/cheaper_replans_hopper_medium.json "$variant" 2>/dev/null
}
T=planners.tdp.threshold
for spec in "paper $T=3.4069595336914062" "stride2 $T=3.4069595336914062 planners.tdp.replan_stride=2" \
            "stride4 $T=3.4069595336914062 planners.tdp.replan_stride=4" \
            "warm9 $T=3.4069595336914062 planners.tdp.replan_depth=9" \
            "warm4 $T=3.4069595336914062 planners.tdp.replan_depth=4" \
            "guide $T=3.6567928791046143 planners.tdp.ranking=guide" \
            "spread5 $T=3.4069595336914062 planners.tdp.spread_calls=5" \
            "spread10 $T=3.4069595336914062 planners.tdp.spread_calls=10"; do
  set -- $spec
  variant=$1; shift
  if measured; then continue; fi
  .venv/bin/python sota-implementations/tdp/evaluate.py task=hopper_medium profile=cpu seed=0 "$@" \
    evaluate.checkpoint=zoo/hopper_medium-cpu-s0.pt 'evaluate.planners=[tdp]' evaluate.episodes=15 \
    evaluate.num_envs=5 'evaluate.planner_episodes={}' train.threads=1 logger.backend=none \
    evaluate.out_dir="runs/replans/hopper_medium/$variant" \
    >> "runs/replans/$variant.log" 2>&1
  .venv/bin/python benchmarks/cheaper_replans_table.py > /dev/null  # the finished row lands in the committed JSON
done
