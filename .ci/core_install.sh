#!/usr/bin/env bash
# The core install as a user gets it: the built wheel and its core dependencies only (no extra), in a
# fresh virtual environment outside the checkout. tdp-evaluate and the README's quickstart must run a zoo
# model (and say where the zoo is looked for when it is not there), and tdp-generate must name the extras
# it needs in one line.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 -m venv "$work/venv"
py="$work/venv/bin/python"
"$py" -m pip install --quiet --upgrade pip
"$py" -m pip wheel --quiet --no-deps --no-build-isolation -w "$work/dist" "$repo" 2>/dev/null \
  || "$py" -m pip wheel --quiet --no-deps -w "$work/dist" "$repo"
"$py" -m pip install --quiet -c "$repo/constraints.txt" "torch==2.13.0" "$work"/dist/torchrl_tdp-*.whl
for module in omegaconf hydra wandb matplotlib minari gymnasium_robotics; do
  if "$py" -c "import $module" 2>/dev/null; then echo "core install check: $module is installed, the check is void"; exit 1; fi
done
cd "$work"  # the installed package only, not the checkout's sources
"$work/venv/bin/tdp-evaluate" hopper_medium-cpu-s0 --zoo "$repo/zoo" --episodes 1 --num-envs 1 --max-steps 5
# the README's quickstart, as written, with the zoo a checkout holds
"$py" -c "import re, sys; sys.stdout.write(re.search(r'## Quickstart.*?\x60\x60\x60python\n(.*?)\x60\x60\x60', open('$repo/README.md').read(), re.S).group(1))" > quickstart.py
TORCHRL_TDP_ZOO="$repo/zoo" "$py" quickstart.py
if message="$(TORCHRL_TDP_ZOO="$work/no-zoo" "$work/venv/bin/tdp-evaluate" hopper_medium-cpu-s0 2>&1)"; then
  echo "core install check: tdp-evaluate ran without a zoo"; exit 1
fi
printf '%s\n' "$message" | grep -q "TORCHRL_TDP_ZOO" || { echo "core install check: no zoo, no hint: $message"; exit 1; }
if message="$("$work/venv/bin/tdp-generate" pointmaze-umaze 2>&1)"; then
  echo "core install check: tdp-generate ran without minari"; exit 1
fi
echo "$message"
[ "$(printf '%s\n' "$message" | wc -l)" -eq 1 ] || { echo "core install check: more than one line"; exit 1; }
printf '%s\n' "$message" | grep -q "pip install 'torchrl_tdp\[minari,robotics\]'" \
  || { echo "core install check: the message does not name the extras"; exit 1; }
echo "core install check: passed"
