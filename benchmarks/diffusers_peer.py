"""Our Diffuser (and TDP's refinement) against the diffusers peer, ``ValueGuidedRLPipeline``, at
Hopper size, in one process with the same threads.

    pip install diffusers            # the peer (not a dependency of torchrl_tdp)
    python benchmarks/diffusers_peer.py --repeats 7 --out benchmarks/results/diffusers_peer.json

Both at diffusers' Hopper configuration (the configs of its ``scripts/convert_models_diffuser_to_diffusers.py``, hor32):
plans of H = 32 steps over 11 + 3 dims, K = 20 noise levels, M = 64 candidates, 2 guide steps of
scale 0.1, no gradient at levels < 2, a U-Net of channels (32, 64, 128, 256). Weights are random
(the time of a call does not depend on them). A decision is one observation in, one action out;
the peer's per-step ``tqdm`` is replaced by a plain loop so that it is not charged for a bar.
Timings alternate between the planners within each repeat; the table gives the median.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from torchrl_tdp.data import Normalizer
from torchrl_tdp.factory import make_models, make_planner

OBS, ACT, H, K, M = 11, 3, 32, 20, 64
MODEL = dict(horizon=H, num_steps=K, kappa=1, dim=32, dim_mults=[1, 2, 4, 8], kernel_size=5,
             level_conditioning="position", prediction="x0", value_hidden=256, states_only=False, condition_dim=0)
GUIDE = dict(scale=0.1, n_guide_steps=2, t_stopgrad=2, scale_grad_by_std=True, apply_to="input")
# t_stopgrad=2: no gradient at levels 1 and 2, the peer's ``grad[timesteps < 2] = 0`` (its timesteps are 0-based)


def our_planners() -> dict:
    """``diffuser`` (K guided steps a decision) and ``tdp_refinement`` (kappa = 1 guided step and
    the value call that ranks the finished plans, on a K = H = 32 model of the same sizes: a
    temporal layout needs K = H kappa; a call's time does not depend on K)."""
    torch.manual_seed(0)
    norms = Normalizer(torch.zeros(OBS), torch.ones(OBS)), Normalizer(torch.zeros(ACT), torch.ones(ACT))
    common = dict(num_candidates=M, guide=GUIDE)
    tdp_model = {**MODEL, "num_steps": H}
    return {
        "diffuser": make_planner({"type": "diffuser", **common}, make_models(MODEL, OBS, ACT).eval(), MODEL, *norms),
        "tdp_refinement": make_planner({"type": "tdp", "top_m": 8, "threshold": float("inf"), **common},
                                       make_models(tdp_model, OBS, ACT).eval(), tdp_model, *norms),
    }


class _HopperStub:
    """What the peer reads from a gym env: ``get_dataset()`` (for its normalization) and the spaces."""

    def __init__(self):
        import gymnasium as gym

        rng = np.random.default_rng(0)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS,))
        self.action_space = gym.spaces.Box(-1, 1, (ACT,))
        self._data = {"observations": rng.normal(size=(1000, OBS)), "actions": rng.uniform(-1, 1, (1000, ACT))}

    def get_dataset(self) -> dict:
        return self._data


def peer_pipeline():
    """diffusers' ``ValueGuidedRLPipeline`` with its Hopper hor32 U-Net and value function, random weights."""
    try:
        from diffusers import DDPMScheduler, UNet1DModel
        from diffusers.experimental import ValueGuidedRLPipeline
        from diffusers.experimental.rl import value_guided_sampling
    except ImportError as err:
        raise SystemExit(f"the peer needs diffusers: pip install diffusers ({err})") from err
    value_guided_sampling.tqdm.tqdm = lambda steps, *args, **kwargs: steps
    torch.manual_seed(0)
    common = dict(in_channels=OBS + ACT, out_channels=OBS + ACT, down_block_types=("DownResnetBlock1D",) * 4,
                  block_out_channels=(32, 64, 128, 256), layers_per_block=1, use_timestep_embedding=True,
                  norm_num_groups=8, extra_in_channels=0, time_embedding_type="positional", flip_sin_to_cos=False,
                  freq_shift=1, sample_size=65536, act_fn="mish")
    unet = UNet1DModel(up_block_types=("UpResnetBlock1D",) * 3, out_block_type="OutConv1DBlock",
                       downsample_each_block=False, mid_block_type="MidResTemporalBlock1D", **common)
    value = UNet1DModel(up_block_types=(), out_block_type="ValueFunction", mid_block_type="ValueFunctionMidBlock1D",
                        downsample_each_block=True, **common)
    scheduler = DDPMScheduler(num_train_timesteps=K, beta_schedule="squaredcos_cap_v2", clip_sample=False,
                              variance_type="fixed_small_log")
    return ValueGuidedRLPipeline(value_function=value.eval(), unet=unet.eval(), scheduler=scheduler, env=_HopperStub())


def time_decision(decide, repeats_done: dict, name: str) -> None:
    start = time.perf_counter()
    decide()
    repeats_done.setdefault(name, []).append(time.perf_counter() - start)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--no-peer", action="store_true", help="time our planners only (no diffusers installed)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.warmup < 0 or args.threads < 1:
        raise SystemExit("--repeats and --threads must be >= 1, --warmup >= 0")
    torch.set_num_threads(args.threads)
    planners = our_planners()
    obs = torch.randn(1, OBS)
    first = TensorDict({"observation": obs, "is_init": torch.ones(1, 1, dtype=torch.bool)}, [1])
    with torch.no_grad():
        state = planners["tdp_refinement"](first.clone())["next"].select("planner")  # a carried plan to refine
    step = TensorDict({"observation": obs, "is_init": torch.zeros(1, 1, dtype=torch.bool),
                       "previous_reward": torch.zeros(1, 1)}, [1]).update(state)
    decide = {
        "diffuser": lambda: planners["diffuser"](first.clone()),
        "tdp_refinement": lambda: planners["tdp_refinement"](step.clone()),
    }
    if not args.no_peer:
        pipeline, obs_np = peer_pipeline(), obs[0].numpy()
        decide["diffusers_peer"] = lambda: pipeline(obs_np, batch_size=M, planning_horizon=H, n_guide_steps=2, scale=0.1)
    times: dict[str, list[float]] = {}
    with torch.no_grad():
        for _ in range(args.warmup + args.repeats):
            for name, fn in decide.items():
                time_decision(fn, times, name)
    rows = {name: statistics.median(t[args.warmup:]) for name, t in times.items()}
    result = {"threads": args.threads, "repeats": args.repeats, "latency_s": rows,
              "config": {"obs": OBS, "act": ACT, "horizon": H, "num_steps": K, "candidates": M, **GUIDE}}
    base = rows.get("diffusers_peer")
    print("| planner | latency (s) | decisions/s | vs diffusers peer |\n|---|---|---|---|")
    for name, sec in rows.items():
        print(f"| {name} | {sec:.4f} | {1 / sec:.2f} | {f'{base / sec:.2f}x' if base else '-'} |")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
