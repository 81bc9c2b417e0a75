#!/usr/bin/env bash
# Learning curves of the offline-RL baselines at CORL's settings (configs/algo/*.yaml) on Hopper: each run
# trains to train.steps with a 10-episode score every 10k steps (seeds apart from the final evaluation's),
# checkpointing every 10k, one after another on one thread; a killed chain resumes each run where it stopped.
#   nohup bash benchmarks/baseline_curves.sh > runs/curves/chain.log 2>&1 &
# Plot: python benchmarks/training_logs.py --run iql=runs/curves/hopper_medium-iql-s0 ... --keys eval/score_mean
#   --out benchmarks/results/baseline_curves/hopper_medium
set -euo pipefail
cd "$(dirname "$0")/.."
export MINARI_DATASETS_PATH="${MINARI_DATASETS_PATH:-$PWD/.minari}"
STEPS="${STEPS:-100000}"
mkdir -p runs/curves
for spec in "iql hopper_medium" "iql hopper_medium_replay" "td3bc hopper_medium" "td3bc hopper_medium_replay"; do
  set -- $spec
  .venv/bin/python sota-implementations/baselines/train.py task="$2" algo="$1" seed=0 train.steps="$STEPS" \
    run_dir="runs/curves/$2-$1-s0" train.threads=1 train.eval_every=10000 train.eval_episodes=10 \
    train.checkpoint_every=10000 logger.backend=csv >> "runs/curves/$2-$1-s0.log" 2>&1
done
