"""Where a TDP refinement's time goes: cProfile over consecutive refinements of a zoo model.

    python benchmarks/profile_decision.py --model hopper_medium-cpu-s0 --envs 1 --decisions 50
    python benchmarks/profile_decision.py --model hopper_medium-cpu-s0 --envs 16 --decisions 20

The planner never replans (``replan="never"``), so every timed decision is a refinement; its carried
state is fed back, and the observations are random draws in the data's range, as in
``benchmarks/latency.py``. Prints the milliseconds per decision, then each stage's share of it: the
guided denoising step (``reverse_step``: the denoiser and the guide's value-and-gradient calls), the
value call on the finished plans (``_values``), and the rest of the decision (validation, state, selection).
"""
from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from latency import observations  # noqa: E402

from torchrl_tdp.zoo import zoo_planner  # noqa: E402

STAGES = {  # (file suffix, function) -> stage name, read from the profile's cumulative times
    ("planners/base.py", "forward"): "whole decision (planner forward)",
    ("diffusion/sampling.py", "reverse_step"): "guided step (reverse_step)",
    ("diffusion/sampling.py", "value_and_grad"): "  of which the guide's value and gradient",
    ("planners/base.py", "_values"): "value call on the finished plans (_values)",
}


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="hopper_medium-cpu-s0", help="a zoo model")
    parser.add_argument("--envs", type=int, default=1)
    parser.add_argument("--candidates", type=int, default=16, help="M")
    parser.add_argument("--decisions", type=int, default=50, help="profiled refinements (after 5 untimed)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    planner = zoo_planner(args.model, "tdp", replan="never", num_candidates=args.candidates)
    state = planner(observations(planner, args.envs, True))["next"].select("planner")

    def decide() -> None:
        nonlocal state
        state = planner(observations(planner, args.envs, False, state))["next"].select("planner")

    for _ in range(5):
        decide()
    profile = cProfile.Profile()
    start = time.perf_counter()
    profile.enable()
    for _ in range(args.decisions):
        decide()
    profile.disable()
    per_decision_ms = 1000 * (time.perf_counter() - start) / args.decisions
    stats = pstats.Stats(profile).stats
    shares = dict.fromkeys(STAGES.values(), 0.0)
    for (path, _, function), (_, _, _, cumulative, _) in stats.items():
        for (suffix, name), stage in STAGES.items():
            if path.endswith(suffix) and function == name:
                shares[stage] += 1000 * cumulative / args.decisions
    whole = shares[STAGES[("planners/base.py", "forward")]]
    rest = whole - shares[STAGES[("diffusion/sampling.py", "reverse_step")]] - shares[STAGES[("planners/base.py", "_values")]]
    shares["rest of the decision"] = rest
    print(f"{args.model}, {args.envs} envs, M={args.candidates}, {args.threads} threads: "
          f"{per_decision_ms:.1f} ms a refinement (profiled: {whole:.1f} ms)")
    print("| stage | ms per decision | share |\n|---|---|---|")
    for stage, ms in shares.items():
        print(f"| {stage} | {ms:.1f} | {ms / whole:.0%} |")
    return {"per_decision_ms": per_decision_ms, **shares}


if __name__ == "__main__":
    main()
