"""Network calls per decision of TDP (or TDP_Inv) in real rollouts of a checkpoint's evaluation env.

    python benchmarks/call_counts.py runs/umaze-inv/checkpoint.pt runs/hopper-inv/checkpoint.pt

Replans every ``--interval`` decisions (and at each episode start), so both kinds of decision
occur; prints how many decisions made each number of denoiser calls (``("planner",
"denoise_steps")``): a triangular plan should cost K and a refinement kappa.
"""
from __future__ import annotations

import argparse
import collections

import torch

import torchrl_tdp
from torchrl_tdp.envs import close_env, env_from_spec, make_env


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--interval", type=int, default=50)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    counts = {}
    for ckpt in args.checkpoints:
        planner = torchrl_tdp.load_planner(ckpt, "tdp", replan="interval", interval=args.interval)
        env = make_env(*env_from_spec(planner.eval_env_spec), primer_from=planner, observation_keys=planner.observation_keys)
        env.set_seed(0)
        td = env.rollout(args.steps, planner, break_when_any_done=False)
        close_env(env)
        calls = dict(collections.Counter(td["planner", "denoise_steps"].reshape(-1).tolist()))
        counts[ckpt] = calls
        print(f"{ckpt}: {'TDP_Inv' if planner.states_only else 'TDP'} K={planner.num_steps} kappa={planner.kappa} "
              f"H={planner.horizon}; decisions by denoiser calls: {calls}")
    return counts


if __name__ == "__main__":
    main()
