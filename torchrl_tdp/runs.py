"""What every recipe run shares: seeding, CPU math and the logger (the config schema is
:mod:`torchrl_tdp.schema`, the folder lock and atomic writes are :mod:`torchrl_tdp.files`).

Used by the TDP recipes (``sota-implementations/tdp``) and the offline-RL baselines
(``sota-implementations/baselines``), so both seed and log the same way.
"""
from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import Logger, get_logger


def set_cpu_math(threads: int) -> None:
    """``threads`` intra-op threads, and subnormal floats flushed to zero: Adam's moments of
    units whose gradient stays zero decay through the subnormal range, and a CPU multiplies a
    matrix holding them tens of times slower (a 256x256 CQL moment, 10 % subnormal: 28x)."""
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def check_writable(out_dir: Path) -> None:
    """Create ``out_dir`` and prove a file can be written there, or fail now with a clear error."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".write_probe"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        raise PermissionError(f"evaluate.out_dir {out_dir} is not writable ({err}): choose another out_dir") from err


def make_logger(cfg: DictConfig, name: str, state: dict | None = None) -> Logger | None:
    """wandb (offline unless ``logger.mode=online``), csv, or none; resumed from ``state`` (a
    logger's ``state_dict``) when the same backend wrote it, else a fresh log."""
    backend = cfg.logger.backend
    if backend in ("none", None, ""):
        return None
    if backend not in ("wandb", "csv"):
        raise ValueError(f"unknown logger backend {backend!r}: expected wandb, csv or none")
    log_dir = Path(cfg.logger.dir) / backend
    saved_backend = Path(state.get("log_dir") or "").name if state is not None else backend  # log_dir is named by it
    if saved_backend != backend:
        print(f"[logger] the saved logger state is {saved_backend!r}'s, not {backend!r}'s: "
              f"a fresh {backend} log starts in {log_dir}")
        state = None
    kwargs = {}
    if backend == "wandb":
        kwargs["wandb_kwargs"] = {"project": cfg.logger.project, "offline": cfg.logger.mode == "offline",
                                  "config": OmegaConf.to_container(cfg, resolve=True)}
    logger = get_logger(backend, logger_name=str(log_dir), experiment_name=name,
                        state_dict=state, **kwargs)
    return logger


def close_logger(logger: Logger | None) -> None:
    """End the logger's run (a wandb run is finished, so the next recipe stage starts its own)."""
    finish = getattr(getattr(logger, "experiment", None), "finish", None)
    if callable(finish):
        finish()
