"""The main job (``make demo``): make the demo's dataset, train the ``cpu`` profile, then run
TDP, its controls (unguided, behaviour cloning) and Diffuser on the same model and print the
comparison table and a plain verdict. Settings: ``configs/demo.yaml`` (task
``pointmaze_umaze_dwell``, 10 paired evaluation episodes in one batch, Diffuser timed on its
first 10 steps).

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

from torchrl_tdp.evaluation import paired_difference  # noqa: E402


def verdict(results: dict) -> str:
    """Says plainly: TDP's speed-up over Diffuser, TDP's score against Diffuser's, whether value
    guidance beat the same model unguided, and whether planning beat behaviour cloning (the same
    model sampling one unguided plan); differences paired over the shared episodes."""
    tdp, diffuser = results["tdp"], results["diffuser"]
    speedup = tdp["decisions_per_s"] / diffuser["decisions_per_s"]
    key = "score_mean" if "score_mean" in tdp else "return_mean"
    unit = key.split("_")[0]
    lines = [f"speed-up: TDP makes {speedup:.1f}x Diffuser's decisions per second "
             f"({'at least' if speedup >= 10 else 'LESS than'} 10x)."]
    if "returns" in diffuser:
        mean, se = paired_difference(tdp, diffuser)
        lines.append(f"TDP vs Diffuser: {unit} {tdp[key]:.1f} vs {diffuser[key]:.1f}, paired difference {mean:+.1f} ± "
                     f"{se:.1f} ({'within' if abs(mean) <= 2 * se else 'beyond'} two standard errors).")
    else:
        lines.append(f"TDP vs Diffuser: Diffuser was timed on its first {diffuser['timed_steps']} steps, not scored "
                     f"(evaluate.planner_max_steps={{}} scores it on whole episodes).")
    if "unguided" in results:
        for name, r in (("TDP", tdp), ("Diffuser", diffuser)):
            if "returns" not in r:
                continue
            mean, se = paired_difference(r, results["unguided"])
            beats = mean > 2 * se
            lines.append(f"guided vs unguided: {name} {'BEATS' if beats else 'does NOT beat'} unguided TDP by more than two "
                         f"paired standard errors ({mean:+.1f} ± {se:.1f}): guidance "
                         f"{'steers' if beats else 'is not shown to steer'} here.")
    if "bc" in results:
        mean, se = paired_difference(tdp, results["bc"])
        beats = mean > 2 * se
        lines.append(f"planning vs behaviour cloning: TDP {'BEATS' if beats else 'does NOT beat'} one unguided sample of "
                     f"the same model by more than two paired standard errors ({mean:+.1f} ± {se:.1f}).")
    return "\n[demo] ".join(lines)


@hydra.main(config_path="../../configs", config_name="demo", version_base="1.3")
def main(cfg: DictConfig) -> None:
    timings = {}
    start = time.perf_counter()
    print(f"[demo] 1/3 dataset {cfg.dataset.spec} (made here if missing)")
    make_offline_data(cfg, generate_missing=True)
    timings["dataset"] = time.perf_counter() - start
    start = time.perf_counter()
    print(f"[demo] 2/3 training {cfg.train.steps} steps of batch {cfg.train.batch_size} in {cfg.run_dir}")
    train(cfg)
    timings["train"] = time.perf_counter() - start
    start = time.perf_counter()
    print(f"[demo] 3/3 evaluation of {', '.join(cfg.evaluate.planners)} on {cfg.evaluate.episodes} episodes")
    results = evaluate(cfg)
    timings["evaluate"] = time.perf_counter() - start
    print("\n[demo] " + verdict(results))
    print("[demo] stage times: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in timings.items()))
    print(f"[demo] results and plots in {cfg.evaluate.out_dir}")


if __name__ == "__main__":
    main()
