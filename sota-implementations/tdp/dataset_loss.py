"""The training losses of checkpoints on datasets: is a model under- or overfitting its data?

    python sota-implementations/tdp/dataset_loss.py task=hopper_medium_expert \\
        'dataset_loss.checkpoints=[zoo/hopper_medium_expert-cpu-s0-40k.pt,zoo/hopper_medium_expert-cpu-s0-80k.pt]' \\
        'dataset_loss.datasets=[minari:tdp/hopper/medium-expert-v0,minari:tdp/hopper/medium-expert-heldout-v0]'

A held-out dataset is another generation from the same behaviour policies
(``tdp-generate hopper-medium-expert --seed 1000 --steps 50000 --dataset-id tdp/hopper/medium-expert-heldout-v0``).
Each checkpoint is scored with its own (EMA) weights, normalizers and loss settings on
``dataset_loss.batches`` batches per dataset; every checkpoint sees the same segments and noise
on a dataset, so the differences between checkpoints are paired. Writes
``dataset_loss.out`` (JSON with the per-batch values) and prints a markdown table.
"""
from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).parent))

from utils import make_dataset, make_losses, set_cpu_math, validate_config  # noqa: E402

from torchrl_tdp.data import load_offline_data  # noqa: E402
from torchrl_tdp.evaluation import dataset_losses, standard_error  # noqa: E402
from torchrl_tdp.files import write_json_atomic  # noqa: E402
from torchrl_tdp.loading import load_trained  # noqa: E402


def _mean_se(values) -> tuple[float, float]:
    x = np.asarray(values, dtype=float)
    return float(x.mean()), standard_error(x)


def score_checkpoints(checkpoints: Sequence[str | Path], datasets: Sequence[str], batches: int, batch_size: int,
                      seed: int) -> list[dict]:
    """One row per (checkpoint, dataset): its step, the dataset's fingerprint, whether the
    checkpoint trained on it, and each ``loss_*`` term per batch."""
    loaded = {spec: load_offline_data(spec) for spec in datasets}
    fingerprints = {spec: data.fingerprint() for spec, data in loaded.items()}
    rows = []
    for path in checkpoints:
        trained, models, obs_norm, act_norm = load_trained(path)
        cfg = OmegaConf.create(trained.config)
        losses = make_losses(cfg, models, trained.obs_dim, trained.action_dim)
        for spec, data in loaded.items():
            dataset = make_dataset(cfg, data, normalizers=(obs_norm, act_norm), batch_size=batch_size)
            rows.append({
                "checkpoint": str(path), "step": trained.step, "dataset": spec,
                "dataset_fingerprint": fingerprints[spec],
                "trained_on": fingerprints[spec] == trained.trained_on.dataset_fingerprint,
                "losses": dataset_losses(losses, dataset, batches, seed),
            })
    return rows


def format_table(rows: list[dict]) -> str:
    """Markdown: mean ± se per loss term, and on each dataset the paired difference to its first checkpoint."""
    keys = sorted({k for row in rows for k in row["losses"]})
    lines = ["| checkpoint | step | dataset | trained on it | " + " | ".join(f"{k} ± se" for k in keys)
             + " | " + " | ".join(f"Δ {k} vs first (paired)" for k in keys) + " |",
             "|---|---|---|---|" + "---|" * (2 * len(keys))]
    first = {}
    for row in rows:
        base = first.setdefault(row["dataset"], row)
        cells = [f"{m:.4f} ± {s:.4f}" for m, s in (_mean_se(row["losses"][k]) for k in keys)]
        deltas = ["-" if base is row else "{:+.4f} ± {:.4f}".format(*_mean_se(
            np.subtract(row["losses"][k], base["losses"][k]))) for k in keys]
        lines.append(f"| {row['checkpoint']} | {row['step']} | {row['dataset']} ({row['dataset_fingerprint']}) | "
                     f"{'yes' if row['trained_on'] else 'no'} | " + " | ".join(cells + deltas) + " |")
    return "\n".join(lines)


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    validate_config(cfg)
    opts = cfg.dataset_loss
    if not opts.checkpoints or not opts.datasets:
        raise ValueError("dataset_loss.checkpoints and dataset_loss.datasets must each name at least one")
    set_cpu_math(cfg.train.threads)
    rows = score_checkpoints(list(opts.checkpoints), list(opts.datasets), opts.batches, opts.batch_size, opts.seed)
    write_json_atomic(Path(opts.out), {"batches": opts.batches, "batch_size": opts.batch_size, "seed": opts.seed,
                                       "rows": rows})
    print(format_table(rows))
    print(f"[dataset_loss] wrote {opts.out}")


if __name__ == "__main__":
    main()
