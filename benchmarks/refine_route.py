"""Two routes to a fresh plan from the same observation: triangular planning, and a refinement
re-noised to (nearly) pure noise (``refine_depth = K - kappa``).

    python benchmarks/refine_route.py --checkpoint zoo/hopper_medium-cpu_inv-s1.pt --states 8 --samples 40

At ``refine_depth = K - kappa`` every carried position but the conditioned first one is noised
to level K (a ``sqrt(abar_K / abar_l)`` <= 0.03 share of the carried plan survives), and the
denoising path is the triangular one but for the first position's level in the first two calls,
so both routes should give the same distribution of actions. For each of ``--states`` states (an
env reset, ``--walk`` steps on triangular plans, then one more on the plan made there, which is
carried into the comparison as a refinement would carry it), both routes plan
``--samples`` times from the state (fresh sampling noise each time): the per-dimension z of the
difference of the mean actions, the action spreads, the mean ``J`` of the chosen plans and the
distance of the mean planned next states. Prints a line per state and writes JSON (``--out``).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import torch

from torchrl_tdp.envs.builders import env_from_spec
from torchrl_tdp.loading import load_planner


def compare_routes(checkpoint: str, states: int, samples: int, walk: int, seed: int) -> list[dict]:
    """One row per state: the two routes' action and plan statistics over ``samples`` plans each."""
    default = load_planner(checkpoint, "tdp")
    planner = load_planner(checkpoint, "tdp", refine_depth=default.num_steps - default.kappa, threshold=float("inf"))
    env_id, kwargs = env_from_spec(planner.eval_env_spec)
    env = gym.make(env_id, **kwargs)
    normalize = planner.obs_normalizer.normalize
    rows = []
    for s in range(states):
        obs, _ = env.reset(seed=seed + s)
        torch.manual_seed(seed + s)
        with torch.no_grad():
            for _ in range(walk + 1):  # walk on triangular plans; the last one is carried into the comparison
                plans, _ = planner._triangular(normalize(torch.as_tensor(obs, dtype=torch.float32)[None]))
                action = planner.action_normalizer.unnormalize(planner._act(plans[:, 0]))
                obs, *_ = env.step(action[0].numpy())
            obs_n = normalize(torch.as_tensor(obs, dtype=torch.float32)[None]).repeat(samples, 1)
            fresh, fresh_j = planner._triangular(obs_n)
            refined, refined_j = planner._refine(obs_n, plans.repeat(samples, 1, 1, 1))
            a_fresh, a_refined = planner._act(fresh[:, 0]), planner._act(refined[:, 0])
        spread = torch.cat([a_fresh - a_fresh.mean(0), a_refined - a_refined.mean(0)]).std(0)
        z = (a_fresh.mean(0) - a_refined.mean(0)) / (spread * (2 / samples) ** 0.5)
        next_fresh, next_refined = fresh[:, 0, 1, : planner.obs_dim], refined[:, 0, 1, : planner.obs_dim]
        rows.append({"state": s, "action_z": z.tolist(), "action_sd_triangular": a_fresh.std(0).mean().item(),
                     "action_sd_refined": a_refined.std(0).mean().item(), "J_triangular": fresh_j[:, 0].mean().item(),
                     "J_refined": refined_j[:, 0].mean().item(),
                     "next_state_mean_distance": (next_fresh.mean(0) - next_refined.mean(0)).norm().item(),
                     "next_state_sd_norm": next_fresh.std(0).norm().item()})
    env.close()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--states", type=int, default=8)
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument("--walk", type=int, default=30, help="triangular steps from the reset before the one whose plan is carried")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = compare_routes(args.checkpoint, args.states, args.samples, args.walk, args.seed)
    for r in rows:
        print(f"state {r['state']}: max |z| {max(abs(z) for z in r['action_z']):.1f}, action sd "
              f"{r['action_sd_triangular']:.3f} / {r['action_sd_refined']:.3f}, J {r['J_triangular']:.2f} / "
              f"{r['J_refined']:.2f}, next-state mean distance {r['next_state_mean_distance']:.3f} "
              f"(spread {r['next_state_sd_norm']:.3f})")
    if args.out is not None:
        args.out.write_text(json.dumps({"checkpoint": args.checkpoint, "samples": args.samples, "walk": args.walk,
                                        "seed": args.seed, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
