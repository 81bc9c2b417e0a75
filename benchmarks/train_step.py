"""Training steps per second of the TDP recipe with each AdamW implementation, A/B in one process;
or, with ``--batch-sizes``, the recipe's step at each batch size.

    python benchmarks/train_step.py --task hopper_medium --profile cpu --rounds 6 --steps 30
    python benchmarks/train_step.py --task pointmaze_umaze_dwell --batch-sizes 32 128 256 512 --threads 2

The recipe's training step (``Update.gradients`` on a segment batch, then the optimizer step) on
one model, alternating PyTorch's per-tensor AdamW (its CPU default), ``foreach=True`` (the
recipe's, ``make_optimizer``) and ``fused=True`` round by round, so that every implementation sees
the same machine load. Prints the median steps/s of each, its ratio to the per-tensor loop, and
the optimizer step alone in ms. With ``--batch-sizes``: the recipe's step (``foreach``) at each
batch size, alternated round by round, in ms per step and per sample (``--steps`` is then the
number of samples per round, at least 3 steps). Needs the task's dataset.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sota-implementations" / "tdp"))

from utils import LossSum, Update, make_dataset, make_losses, make_offline_data, make_optimizer, model_config  # noqa: E402

from torchrl_tdp.factory import make_models  # noqa: E402

IMPLEMENTATIONS = {"per-tensor": {"foreach": False}, "foreach": {"foreach": True}, "fused": {"fused": True}}


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="hopper_medium")
    parser.add_argument("--profile", default="cpu")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--steps", type=int, default=30, help="training steps per implementation per round")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=None,
                        help="compare these batch sizes (the recipe's optimizer) instead of the AdamW implementations")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    with initialize_config_dir(str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("config", overrides=[f"task={args.task}", f"profile={args.profile}", "run_dir=/tmp/train_step"])
    data = make_offline_data(cfg)
    dataset = make_dataset(cfg, data)
    models = make_models(model_config(cfg), dataset.obs_dim, dataset.action_dim)
    loss_sum = LossSum(make_losses(cfg, models, dataset.obs_dim, dataset.action_dim))
    if args.batch_sizes:
        return _batch_sizes(args, dataset, loss_sum, models, cfg)
    optimizers = {name: torch.optim.AdamW(models.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay,
                                          **kwargs) for name, kwargs in IMPLEMENTATIONS.items()}
    gradients = Update(loss_sum, models, optimizer=None, ema=None, grad_clip=cfg.train.grad_clip).gradients
    optimizer_ms: dict[str, list[float]] = {}

    def step(name: str) -> None:
        gradients(dataset.sample())
        start = time.perf_counter()
        optimizers[name].step()
        optimizer_ms.setdefault(name, []).append(1000 * (time.perf_counter() - start))

    for name in optimizers:  # warm-up, and every optimizer has its state; not timed
        for _ in range(3):
            step(name)
    optimizer_ms.clear()
    rates = {name: [] for name in optimizers}
    for _ in range(args.rounds):
        for name in optimizers:
            start = time.perf_counter()
            for _ in range(args.steps):
                step(name)
            rates[name].append(args.steps / (time.perf_counter() - start))
    base = rates["per-tensor"]
    out = {name: {"steps_per_s": statistics.median(r), "ratio": statistics.median(b / a for a, b in zip(base, r)),
                  "optimizer_step_ms": statistics.median(optimizer_ms[name])} for name, r in rates.items()}
    print(f"| AdamW | steps/s ({args.task}, {args.profile}) | vs per-tensor | optimizer step ms |\n|---|---|---|---|")
    for name, row in out.items():
        print(f"| {name} | {row['steps_per_s']:.2f} | {row['ratio']:.2f}x | {row['optimizer_step_ms']:.1f} |")
    return out


def _batch_sizes(args, dataset, loss_sum, models, cfg) -> dict[int, dict[str, float]]:
    """The recipe's training step at each of ``args.batch_sizes``, alternated round by round."""
    update = Update(loss_sum, models, make_optimizer(cfg, models), ema=None, grad_clip=cfg.train.grad_clip)
    steps = {size: max(3, args.steps // size) for size in args.batch_sizes}
    ms = {size: [] for size in args.batch_sizes}
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Got conflicting batch_sizes")  # each size asked of the one buffer
        for size in args.batch_sizes:  # warm-up, not timed
            update(dataset.buffer.sample(size), 1)
        for _ in range(args.rounds):
            for size in args.batch_sizes:
                start = time.perf_counter()
                for _ in range(steps[size]):
                    update(dataset.buffer.sample(size), 1)
                ms[size].append(1000 * (time.perf_counter() - start) / steps[size])
    out = {size: {"ms_per_step": statistics.median(m), "ms_per_sample": statistics.median(m) / size}
           for size, m in ms.items()}
    print(f"| batch | ms/step ({args.task}, {args.profile}, {args.threads} threads) | ms/sample |\n|---|---|---|")
    for size, row in out.items():
        print(f"| {size} | {row['ms_per_step']:.0f} | {row['ms_per_sample']:.2f} |")
    return out


if __name__ == "__main__":
    main()
