#!/usr/bin/env bash
# Decision Diffuser's settings, one at a time (Hopper medium, seed 0): the dd_ref model (configs/dd_ref.yaml)
# with x0 prediction instead of epsilon; with DD's own 200 diffusion steps (dd_ref: 20); and, from the x0
# model, cpu_dd's other training departures (the Gaussian normalizer without the clamp: its data do not lie
# in [-1, 1]; mixed layouts). Each is trained 40k steps on one thread, then evaluated replanning every step
# and every 4 steps on Table 1's episodes (15; 5 for 200 steps, ten times the calls). One after another; a
# killed chain resumes each training at its last checkpoint and each evaluation at its first unfinished
# round; a row already in benchmarks/results/dd_ref_departures.json is not run again.
#   nohup bash benchmarks/dd_ref_departures.sh > runs/dd_ref/departures.log 2>&1 &
# Results: runs/dd_ref/hopper_medium-dd_ref_<variant>-s0/eval_n<1|4>/results.json, collected with the committed
# rows by benchmarks/dd_ref_departures_table.py into benchmarks/results/dd_ref_departures.json (BENCHMARKS.md,
# "Decision Diffuser at its reference settings").
set -euo pipefail
cd "$(dirname "$0")/.."
export MINARI_DATASETS_PATH="${MINARI_DATASETS_PATH:-$PWD/.minari}" OMP_NUM_THREADS=1
mkdir -p runs/dd_ref
measured() {  # interval: the variant's row is in the committed JSON
  .venv/bin/python -c "import json, sys; rows = json.load(open(sys.argv[1])).get(sys.argv[2], {}); sys.exit(sys.argv[3] not in rows)" \
    benchmarks/results/dd_ref_departures.json "$variant" "n$1" 2>/dev/null
}
for spec in "x0 15 profile.prediction=x0" "k200 5 profile.num_steps=200" \
            "x0_gaussian 15 profile.prediction=x0 dataset.normalizer=gaussian clip_denoised=null" \
            "x0_mixed 15 profile.prediction=x0 loss.layout=mixed"; do
  set -- $spec
  variant=$1 episodes=$2; shift 2
  run_dir="runs/dd_ref/hopper_medium-dd_ref_$variant-s0"
  if measured 1 && measured 4; then continue; fi
  .venv/bin/python sota-implementations/tdp/train.py --config-name dd_ref task=hopper_medium seed=0 "$@" \
    run_dir="$run_dir" train.threads=1 logger.backend=csv >> "$run_dir.log" 2>&1
  for n in 1 4; do
    if measured "$n"; then continue; fi
    .venv/bin/python sota-implementations/tdp/evaluate.py --config-name dd_ref task=hopper_medium seed=0 "$@" \
      run_dir="$run_dir" 'evaluate.planners=[dd]' evaluate.episodes="$episodes" evaluate.num_envs=5 \
      'evaluate.planner_episodes={}' train.threads=1 logger.backend=none planners.dd.replan_interval="$n" \
      evaluate.out_dir="$run_dir/eval_n$n" >> "$run_dir.log" 2>&1
    .venv/bin/python benchmarks/dd_ref_departures_table.py > /dev/null  # the finished row lands in the committed JSON
  done
done
