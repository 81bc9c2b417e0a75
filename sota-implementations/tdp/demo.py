"""The main job (``make demo``): make the default dataset, train the ``cpu`` profile, then run
TDP and Diffuser on the same model and print the comparison table.

    python sota-implementations/tdp/demo.py            # hydra overrides work as in train.py
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig

sys.path.insert(0, str(Path(__file__).parent))

from evaluate import evaluate  # noqa: E402
from train import train  # noqa: E402
from utils import make_offline_data  # noqa: E402


def verdict(results: dict) -> str:
    """Says plainly whether TDP reached 10x Diffuser's decisions/s at a score within 10%."""
    tdp, diffuser = results["tdp"], results["diffuser"]
    speedup = tdp["decisions_per_s"] / diffuser["decisions_per_s"]
    key = "score_mean" if "score_mean" in tdp else "return_mean"
    gap = (tdp[key] - diffuser[key]) / max(abs(diffuser[key]), 1e-9)
    fast = "at least" if speedup >= 10 else "LESS than"
    close = "within" if gap >= -0.10 else "NOT within"
    return (f"TDP makes {speedup:.1f}x Diffuser's decisions per second ({fast} 10x); its {key.split('_')[0]} "
            f"{tdp[key]:.1f} is {gap:+.1%} of Diffuser's {diffuser[key]:.1f} ({close} 10% below it).")


@hydra.main(config_path="../../configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    timings = {}
    start = time.perf_counter()
    make_offline_data(cfg, generate_missing=True)
    timings["dataset"] = time.perf_counter() - start
    start = time.perf_counter()
    train(cfg)
    timings["train"] = time.perf_counter() - start
    start = time.perf_counter()
    results = evaluate(cfg)
    timings["evaluate"] = time.perf_counter() - start
    print("\n[demo] " + verdict(results))
    print("[demo] stage times: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in timings.items()))
    print(f"[demo] results and plots in {cfg.evaluate.out_dir}")


if __name__ == "__main__":
    main()
