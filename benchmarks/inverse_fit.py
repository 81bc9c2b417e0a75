"""How well a states-only checkpoint's inverse dynamics fits its dataset, on clean states and on the states
as TDP_Inv's finished plan holds them (``s_t+2`` at level ``kappa``).

    python benchmarks/inverse_fit.py runs/inverse/hopper_medium_expert-s1/context2.pt [more checkpoints]

Prints, per checkpoint, the inverse-dynamics loss (mean squared error in normalized action units) on the
same fresh batches of the checkpoint's own dataset with every input clean and with each input at its plan
level; ``--json`` writes the numbers.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from retrain_inverse import acting_levels, load_states_only, mean_losses  # noqa: E402

from torchrl_tdp.diffusion import DiffusionSchedule  # noqa: E402
from torchrl_tdp.objectives import InverseDynamicsLoss  # noqa: E402


def inverse_fit(checkpoint: str | Path, batches: int = 30, seed: int = 0) -> dict:
    """``{"context", "plan_levels", "loss_clean", "loss_at_plan_levels"}`` of ``checkpoint``'s inverse dynamics."""
    trained, models, _, dataset = load_states_only(checkpoint, seed)
    inverse = models["inverse_dynamics"]
    context = getattr(inverse, "context", 1)
    levels = acting_levels(trained.model_config, context)
    losses = {"loss_clean": InverseDynamicsLoss(inverse, dataset.obs_dim, dataset.action_dim),
              "loss_at_plan_levels": InverseDynamicsLoss(inverse, dataset.obs_dim, dataset.action_dim, input_levels=levels,
                                                         schedule=DiffusionSchedule(trained.model_config["num_steps"]))}
    return {"checkpoint": str(checkpoint), "context": context, "plan_levels": levels,
            **mean_losses(losses, dataset, batches)}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--batches", type=int, default=30)
    parser.add_argument("--json", type=Path, help="write the rows here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for path in args.checkpoints:
        rows.append(inverse_fit(path, args.batches))
        row = rows[-1]
        print(f"[inverse_fit] {path}: context {row['context']}, plan levels {row['plan_levels']}: loss "
              f"{row['loss_clean']:.4f} clean, {row['loss_at_plan_levels']:.4f} at the plan levels", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
