"""Why value guidance does (or does not) steer: measurements on one trained checkpoint.

    python benchmarks/guidance.py --checkpoint runs/pointmaze_umaze-cpu/checkpoint.pt \
        --dataset minari:tdp/pointmaze/umaze-dense-heldout-v0

On ``--segments`` segments of ``--dataset`` (default: the checkpoint's own; pass a held-out
dataset made by the same generator with another seed for an out-of-sample fit), normalized with
the checkpoint's normalizers:

- the value targets' scale (mean, std of the segment-start return-to-go);
- the value net's fit per noise level ``l`` (every position at ``l``, the first state clean as
  the planners inpaint it): explained variance ``1 - Var(J - y) / Var(y)`` and correlation.
  Level ``K`` sees nothing but the first state, so ``EV(0) - EV(K)`` is the part of the return
  the plan itself explains: the only part a gradient with respect to the plan can improve;
- the guidance step against the sampling noise of the same step, per level: mean
  ``|scale * var_l * grad J|`` over ``|sqrt(var_l)|`` per element (``var_l`` the posterior
  variance of the step ``l -> l - 1``), for each ``--scales``;
- the first action's response to guidance: Diffuser with guidance vs without, same noise
  (mean |difference|), against the action's spread over sampling noise (std over ``--noise-seeds``).

Prints markdown tables and writes JSON (``--out``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]

from torchrl_tdp.checkpoint import Checkpoint  # noqa: E402
from torchrl_tdp.data import SegmentDataset, load_offline_data  # noqa: E402
from torchrl_tdp.diffusion import DiffusionSchedule, GuideConfig, value_and_grad  # noqa: E402
from torchrl_tdp.loading import load_planner, load_trained  # noqa: E402


def explained_variance(pred: torch.Tensor, target: torch.Tensor) -> float:
    return float(1 - (pred - target).var() / target.var())


def segments(trained: Checkpoint, obs_norm, act_norm, spec: str, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Clean plans ``x0 [n, H, D]`` (the checkpoint's normalization) and their targets ``[n]``."""
    cfg = trained.config
    data = load_offline_data(spec)
    ds = SegmentDataset(
        data, horizon=trained.model_config["horizon"], batch_size=n, normalizer=cfg["dataset"]["normalizer"],
        discount=cfg["dataset"]["discount"], termination_penalty=cfg["dataset"]["termination_penalty"],
        reward_scale=cfg["dataset"]["reward_scale"], value_horizon=cfg["dataset"].get("value_horizon"), generator=torch.Generator().manual_seed(seed),
    )
    batch = ds.sample()
    obs = obs_norm.normalize(ds.obs_normalizer.unnormalize(batch["observation"]))
    parts = [obs]
    if not trained.model_config["states_only"]:
        parts.append(act_norm.normalize(ds.action_normalizer.unnormalize(batch["action"])))
    return torch.cat(parts, -1), batch["value_target"][:, 0, 0]


def noised(schedule, x0: torch.Tensor, level: int, obs_dim: int, generator: torch.Generator):
    levels = torch.full(x0.shape[:2], level, dtype=torch.long)
    x = schedule.q_sample(x0, levels, torch.randn(x0.shape, generator=generator))
    x[:, 0, :obs_dim] = x0[:, 0, :obs_dim]
    return x, levels


def first_action_response(checkpoint: str, x0: torch.Tensor, obs_norm, states: int, seeds: int) -> dict:
    """First actions of Diffuser with and without guidance on ``states`` data states."""
    obs = obs_norm.unnormalize(x0[:states, 0, : obs_norm.dim])
    actions = {}
    for name, guide in (("guided", "config"), ("unguided", None)):
        overrides = {} if guide == "config" else {"guide": None}
        planner = load_planner(checkpoint, "diffuser", **overrides)
        runs = []
        for s in range(seeds):
            torch.manual_seed(1000 + s)
            td = TensorDict({"observation": obs, "is_init": torch.ones(states, 1, dtype=torch.bool)}, [states])
            runs.append(planner(td)["action"])
        actions[name] = torch.stack(runs)  # [seeds, states, act]
    diff = (actions["guided"] - actions["unguided"]).abs().mean()
    spread = actions["unguided"].std(0).mean()
    return {"guided_minus_unguided_abs": float(diff), "noise_std": float(spread),
            "ratio": float(diff / spread)}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--dataset", default=None, help="dataset spec (default: the checkpoint's)")
    parser.add_argument("--segments", type=int, default=1024)
    parser.add_argument("--scales", type=float, nargs="+", default=None, help="guide scales (default: the config's)")
    parser.add_argument("--action-states", type=int, default=32)
    parser.add_argument("--noise-seeds", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "guidance.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    trained, models, obs_norm, act_norm = load_trained(args.checkpoint)
    cfg, model_cfg = trained.config, trained.model_config
    spec = args.dataset or cfg["dataset"]["spec"]
    x0, y = segments(trained, obs_norm, act_norm, spec, args.segments, args.seed)
    value, schedule = models["value"], DiffusionSchedule(model_cfg["num_steps"])
    obs_dim = obs_norm.dim
    guide = GuideConfig(**cfg["guide"])
    scales = args.scales or [guide.scale]
    gen = torch.Generator().manual_seed(args.seed)
    k = model_cfg["num_steps"]
    rows = []
    for level in range(k + 1):
        x, levels = noised(schedule, x0, level, obs_dim, gen)
        j, grad = value_and_grad(value, x, levels)
        row = {"level": level, "ev": explained_variance(j, y),
               "corr": float(torch.corrcoef(torch.stack([j, y]))[0, 1]),
               "grad_abs_obs": float(grad[:, 1:, :obs_dim].abs().mean()),
               "grad_abs_action": float(grad[:, :, obs_dim:].abs().mean()) if grad.shape[-1] > obs_dim else 0.0}
        if level > 1:  # the step 1 -> 0 adds no noise (posterior variance 0)
            var = schedule.posterior(x, x, levels, levels - 1)[1][0, 0, 0]
            row["posterior_std"] = float(var.sqrt())
            for s in scales:
                row[f"step_over_noise@{s:g}"] = float((s * var * grad[:, 1:]).abs().mean() / var.sqrt())
        rows.append(row)
    response = first_action_response(args.checkpoint, x0, obs_norm, args.action_states, args.noise_seeds)
    plan_ev = rows[0]["ev"] - rows[k]["ev"]
    head = ["level", "EV", "corr", "|dJ/ds|", "|dJ/da|", "post. std"] + [f"step/noise @{s:g}" for s in scales]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r["level"]), f"{r['ev']:.3f}", f"{r['corr']:.3f}", f"{r['grad_abs_obs']:.4f}",
                 f"{r['grad_abs_action']:.4f}", f"{r.get('posterior_std', 0):.3f}"]
        cells += [f"{r.get(f'step_over_noise@{s:g}', 0):.5f}" for s in scales]
        lines.append("| " + " | ".join(cells) + " |")
    print(f"checkpoint {args.checkpoint}, dataset {spec}, {args.segments} segments")
    print(f"value targets: mean {float(y.mean()):.3f}, std {float(y.std()):.3f}, "
          f"min {float(y.min()):.3f}, max {float(y.max()):.3f}")
    print("\n".join(lines))
    print(f"\nEV explained by the plan beyond its first state: EV(0) - EV(K) = {plan_ev:.3f}")
    print(f"first action (Diffuser, {args.action_states} states x {args.noise_seeds} noise seeds): "
          f"|guided - unguided| {response['guided_minus_unguided_abs']:.4f}, noise std {response['noise_std']:.4f} "
          f"(ratio {response['ratio']:.3f})")
    out = {"checkpoint": str(args.checkpoint), "dataset": spec, "segments": args.segments, "guide": cfg["guide"],
           "targets": {"mean": float(y.mean()), "std": float(y.std())}, "levels": rows, "plan_ev": plan_ev,
           "first_action": response}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    sys.exit(main() and 0)
