"""How well a plan's next state predicts the state the env reaches, per replanning interval.

    python benchmarks/plan_fidelity.py --checkpoint zoo/hopper_medium-cpu_dd-s0.pt --planner dd --intervals 1 4

An inverse-dynamics planner acts ``I(s_t, s_plan_{t+1})``; a Diffuser plan carries its own
actions. Either way, a plan whose next state is no closer to the reached state than the current
state is (the "no change" guess) does not model the dynamics one step ahead. For each interval
``n``: episodes of the checkpoint's evaluation env (one env, seeds ``seed + i``), and over their
steps the RMS error of the plan's next state and of the current state against the reached next
state, in the planner's normalized units (per observation dimension and over all), and their
ratio (below 1: the plan predicts the step better than no change). Prints a markdown table and
writes JSON (``--out``).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from torchrl_tdp.envs.builders import close_env, env_from_spec, make_env
from torchrl_tdp.loading import load_planner


def fidelity(checkpoint: str, planner_name: str, interval: int, episodes: int, seed: int, max_steps: int) -> dict:
    """RMS errors ``[obs_dim]`` of the plan's next state and of the current state against the
    reached next state (normalized units), over every step of ``episodes`` episodes."""
    plan_sq, still_sq, steps, lengths = 0.0, 0.0, 0, []
    for episode in range(episodes):
        torch.manual_seed(seed + episode)
        planner = load_planner(checkpoint, planner_name, replan_interval=interval)
        env_id, kwargs = env_from_spec(planner.eval_env_spec)
        env = make_env(env_id, kwargs, primer_from=planner, observation_keys=planner.observation_keys)
        env.set_seed(seed + episode)
        with torch.no_grad():
            td = env.rollout(max_steps, policy=planner, break_when_any_done=True)
        norm = planner.obs_normalizer.normalize
        obs, reached = norm(td["observation"]), norm(td["next", "observation"])
        planned = td["planner", "plans"][:, 0, 1, : planner.obs_dim]
        plan_sq = plan_sq + ((planned - reached) ** 2).sum(0)
        still_sq = still_sq + ((obs - reached) ** 2).sum(0)
        steps += obs.shape[0]
        lengths.append(obs.shape[0])
        close_env(env)
    plan_rms, still_rms = (plan_sq / steps).sqrt(), (still_sq / steps).sqrt()
    return {"interval": interval, "episodes": episodes, "episode_lengths": lengths, "steps": steps,
            "plan_rms": plan_rms.tolist(), "no_change_rms": still_rms.tolist(),
            "plan_rms_all": float(plan_rms.pow(2).mean().sqrt()), "no_change_rms_all": float(still_rms.pow(2).mean().sqrt())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--planner", default="dd", help="a planner the checkpoint configures (dd, diffuser, tdp, ...)")
    parser.add_argument("--intervals", nargs="+", type=int, default=[1, 4])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, default=400)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if args.episodes < 1 or args.max_steps < 2 or any(n < 1 for n in args.intervals):
        parser.error("need --episodes >= 1, --max-steps >= 2 and intervals >= 1")
    torch.set_num_threads(args.threads)
    rows = [fidelity(args.checkpoint, args.planner, n, args.episodes, args.seed, args.max_steps) for n in args.intervals]
    print(f"{args.planner} on {args.checkpoint} (normalized units; ratio < 1: the plan predicts the next state "
          "better than no change)\n\n| interval | steps | episode lengths | plan RMS | no-change RMS | ratio |\n"
          "|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['interval']} | {r['steps']} | {r['episode_lengths']} | {r['plan_rms_all']:.3f} | "
              f"{r['no_change_rms_all']:.3f} | {r['plan_rms_all'] / r['no_change_rms_all']:.2f} |")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"checkpoint": args.checkpoint, "planner": args.planner, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
