"""A states-only checkpoint with a newly trained inverse-dynamics model, the rest of it unchanged.

    python benchmarks/retrain_inverse.py --checkpoint zoo/hopper_medium-cpu_inv-s1.pt --context 2 \
        --out runs/inverse/hopper_medium-cpu_inv-s1-context2.pt

Trains ``I(s_t, s_{t+1}, ..., s_{t+c})`` (``--context`` c) from fresh weights on the checkpoint's own
dataset (made first when it is the task's own and missing; refused unless its fingerprint is the
checkpoint's) and normalizers, as the recipe trains it (its batch size, AdamW lr and weight decay, gradient
clipping and EMA, ``--steps`` default the checkpoint's training steps), and writes the checkpoint with
that model in place of its inverse dynamics (its EMA weights where the file holds EMA weights) and ``inverse_context`` = c in
its model config. The denoiser and value weights are the checkpoint's. Retraining at the checkpoint's
own context is the control: it separates what the context changes from what a second training
changes. ``--noise-matched`` trains on each input state at the noise level TDP_Inv's finished plan holds it
(``s_{t+2}`` at level ``kappa``: :func:`~torchrl_tdp.diffusion.plan_levels`), the inputs the planner acts on.
Evaluate the result with ``evaluate.py evaluate.checkpoint=<out> profile.inverse_context=<c>``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sota-implementations" / "tdp"))

from utils import LossSum, Update, make_dataset, make_ema, make_offline_data, make_optimizer  # noqa: E402

from torchrl_tdp.checkpoint import Checkpoint  # noqa: E402
from torchrl_tdp.diffusion import DiffusionSchedule, derive_kappa, plan_levels  # noqa: E402
from torchrl_tdp.loading import load_trained  # noqa: E402
from torchrl_tdp.modules import InverseDynamics  # noqa: E402
from torchrl_tdp.objectives import InverseDynamicsLoss  # noqa: E402

PREFIX = "inverse_dynamics."
FIT_BATCHES = 50


def acting_levels(model_cfg: dict, context: int) -> list[int]:
    """The noise levels of ``s_t .. s_t+context`` in TDP_Inv's finished plan (two positions per level)."""
    horizon, num_steps = model_cfg["horizon"], model_cfg["num_steps"]
    kappa = model_cfg["kappa"] or derive_kappa(horizon, num_steps, 2)
    return plan_levels(horizon, kappa, num_steps, 2)[: context + 1].tolist()


def load_states_only(checkpoint: str | Path, seed: int = 0):
    """A states-only ``checkpoint`` (its :class:`Checkpoint`, its models, its config) and its own dataset's segments
    (the dataset made first when it is the task's own and missing; refused unless its fingerprint is the
    checkpoint's), sampled from ``seed``."""
    trained, models, obs_norm, act_norm = load_trained(checkpoint)
    if not trained.model_config["states_only"]:
        raise ValueError(f"checkpoint {checkpoint} plans states and actions: it has no inverse dynamics")
    cfg = OmegaConf.create(trained.config)
    data = make_offline_data(cfg, generate_missing=True)
    fingerprint = data.fingerprint()
    if fingerprint != trained.trained_on.dataset_fingerprint:
        raise ValueError(f"the dataset {data.dataset_id} here (fingerprint {fingerprint}) is not the one checkpoint "
                         f"{checkpoint} was trained on ({trained.trained_on.dataset_fingerprint})")
    torch.manual_seed(seed)
    return trained, models, cfg, make_dataset(cfg, data, normalizers=(obs_norm, act_norm))


def retrain_inverse(checkpoint: str | Path, context: int, out: str | Path, steps: int | None = None,
                    seed: int = 0, noise_matched: bool = False) -> Path:
    """Write ``checkpoint`` with a new ``InverseDynamics(context=context)`` trained ``steps`` steps to ``out``
    (on inputs at TDP_Inv's acting levels with ``noise_matched``)."""
    trained, trained_models, cfg, dataset = load_states_only(checkpoint, seed)
    model_cfg = trained.model_config
    inverse = InverseDynamics(dataset.obs_dim, dataset.action_dim, hidden_dim=model_cfg["inverse_hidden"], context=context)
    models = torch.nn.ModuleDict({"inverse_dynamics": inverse})
    input_levels = acting_levels(model_cfg, context) if noise_matched else [0] * (context + 1)
    loss = LossSum(torch.nn.ModuleDict({"inverse_dynamics": InverseDynamicsLoss(
        inverse, dataset.obs_dim, dataset.action_dim, input_levels=input_levels,
        schedule=DiffusionSchedule(model_cfg["num_steps"]))}))
    ema = make_ema(cfg, models)
    train = cfg.train
    update = Update(loss, models, make_optimizer(cfg, models), ema, train.grad_clip, train.ema_every, train.ema_start)
    steps = steps or int(train.steps)
    bar = tqdm(range(1, steps + 1), desc=f"inverse dynamics, context {context}", unit="step")
    for step in bar:
        metrics = update(dataset.sample(), step)
        if step % 500 == 0:
            bar.set_postfix(loss=f"{metrics['loss_inverse_dynamics']:.4f}")

    def replaced(weights: dict, new: dict) -> dict:
        kept = {k: v for k, v in weights.items() if not k.startswith(PREFIX)}
        return {**kept, **{PREFIX + k: v.detach().clone() for k, v in new.items()}}

    averaged = ema.module["inverse_dynamics"].state_dict()
    fit = _fit(trained_models["inverse_dynamics"], ema.module["inverse_dynamics"], dataset)
    if trained.ema is None:  # a zoo file: its weights are the EMA weights
        weights, ema_weights = replaced(trained.models, averaged), None
    else:
        weights, ema_weights = replaced(trained.models, inverse.state_dict()), replaced(trained.ema, averaged)
    result = Checkpoint(
        step=trained.step, config={**trained.config, "profile": {**trained.config["profile"], "inverse_context": context}},
        obs_dim=trained.obs_dim, action_dim=trained.action_dim, models=weights, ema=ema_weights,
        normalizers=trained.normalizers, model_config={**model_cfg, "inverse_context": context},
        trained_on=trained.trained_on, versions=trained.versions,
        training={"inverse_retrained": {"from": str(checkpoint), "from_sha256": trained.sha256, "context": context,
                                        "steps": steps, "seed": seed, "input_levels": input_levels, **fit}},
    )
    path = result.save(out)
    print(f"[retrain_inverse] {path}: context {context}, input levels {input_levels}, {steps} steps; inverse-dynamics loss on "
          f"{FIT_BATCHES} fresh batches: {fit['loss_new']:.4f} (the checkpoint's own: {fit['loss_checkpoint']:.4f})")
    return path


def mean_losses(losses: dict[str, InverseDynamicsLoss], dataset, batches: int) -> dict[str, float]:
    """Each inverse-dynamics loss averaged over the same ``batches`` fresh batches of ``dataset``."""
    totals = dict.fromkeys(losses, 0.0)
    with torch.no_grad():
        for _ in range(batches):
            batch = dataset.sample()
            for name, loss in losses.items():
                totals[name] += float(loss(batch)["loss_inverse_dynamics"]) / batches
    return totals


def _fit(old: torch.nn.Module, new: torch.nn.Module, dataset) -> dict[str, float]:
    """The loss of the checkpoint's inverse dynamics and of the new one (EMA) on the same fresh batches."""
    return mean_losses({name: InverseDynamicsLoss(module, dataset.obs_dim, dataset.action_dim)
                        for name, module in (("loss_checkpoint", old), ("loss_new", new))}, dataset, FIT_BATCHES)


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--context", type=int, default=1, help="later states the new inverse dynamics reads")
    parser.add_argument("--steps", type=int, default=None, help="training steps (default: the checkpoint's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise-matched", action="store_true",
                        help="train on each input state at the noise level TDP_Inv's plan holds it")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    return retrain_inverse(args.checkpoint, args.context, args.out, args.steps, args.seed, args.noise_matched)


if __name__ == "__main__":
    main()
