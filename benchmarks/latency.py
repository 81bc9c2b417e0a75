"""Per-decision latency of every planner on one model and one batch, in one process.

    python benchmarks/latency.py --checkpoint runs/pointmaze_umaze-cpu/checkpoint.pt
    python benchmarks/latency.py --checkpoint zoo/hopper_medium-cpu-s0.pt --envs 1 4 16 64 --threshold 3.41 \
        --out benchmarks/results/latency_sweep/hopper_medium.json    # a sweep: table and plot of decisions/s

For each planner: the median wall time of a decision over ``--repeats`` (after warm-up), on a
batch of ``--envs`` observations, and decisions/s. Also one guided denoising step on the same
batch (the unit TDP's refinement is compared with), the value call on the finished plans that
TDP ranks and compares plans with, the refinement ranked by the guidance step's ``J`` instead
(``ranking="guide"``, no value call of its own), TDP's triangular initial plan (full-length and growing), warm start and Tree-Warm-Start (both
re-noised to level 5), and
TDP's mean decision *including its replans* measured in real rollouts of the checkpoint's
evaluation env (random observations would not replan as a real episode does). A states-only
checkpoint (``profile=cpu_inv``) times TDP_Inv; a return-conditioned one (``profile=cpu_dd``) also
Decision Diffuser (M plans, conditioned and null passes batched). When the model's K is not Diffuser's published 20,
``diffuser_k20`` times Diffuser on a uniform-layout K = 20 model of the same sizes (untrained
weights: the time of a call does not depend on them).
Prints a markdown table and writes JSON (``--out``).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sota-implementations" / "tdp"))

from utils import make_eval_env  # noqa: E402

from torchrl_tdp.diffusion import GuideConfig, condition_first_state, reverse_step  # noqa: E402
from torchrl_tdp.envs import close_env  # noqa: E402
from torchrl_tdp.evaluation import evaluate_planner  # noqa: E402
from torchrl_tdp.factory import make_models, make_planner, resolve_device  # noqa: E402
from torchrl_tdp.loading import load_trained  # noqa: E402
from torchrl_tdp.planners.diffuser import plan_action_steps  # noqa: E402

PLANNERS = {
    "tdp": {"type": "tdp", "replan": "value"},
    "diffuser": {"type": "diffuser"},
    "ddim": {"type": "diffuser", "sampler": "ddim", "stride": 4},
    "warm_start": {"type": "diffuser", "warm_start_level": 5},
    "tree_warm_start": {"type": "tree_warm_start", "warm_start_level": 5},
    "diffuser_interval": {"type": "diffuser", "replan_interval": 8},
}


def _sync() -> None:
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def median_time(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        _sync()
        start = time.perf_counter()
        fn()
        _sync()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def mean_sequence_time(planner, n: int, steps: int) -> float:
    """Mean wall time of ``steps`` consecutive decisions (state carried), after a first plan."""
    td = planner(observations(planner, n, True))
    total = 0.0
    for _ in range(steps):
        td = observations(planner, n, False, td["next"].select("planner"))
        start = time.perf_counter()
        td = planner(td)
        total += time.perf_counter() - start
    return total / steps


def observations(planner, n: int, init: bool, state=None) -> TensorDict:
    td = TensorDict({
        "observation": planner.obs_normalizer.unnormalize(torch.randn(n, planner.obs_dim) * 0.5),
        "is_init": torch.full((n, 1), init),
        "previous_reward": torch.zeros(n, 1),
    }, batch_size=[n])
    if state is not None:
        td.update(state)
    return td


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--envs", type=int, nargs="+", default=[1],
                        help="observations planned together (batch of envs); several: a sweep, plotted")
    parser.add_argument("--candidates", type=int, default=None, help="M (default: the checkpoint's config)")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threshold", type=float, default=None, help="TDP value-criterion threshold (default: config)")
    parser.add_argument("--rollout-episodes", type=int, default=2, help="episodes for TDP's average with replans")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="steps per rollout episode (default: the dataset's evaluation episode length)")
    parser.add_argument("--replan-depth", type=int, default=None,
                        help="TDP's replan_depth in the rollouts (default: the paper's replan from noise)")
    parser.add_argument("--replan-stride", type=int, default=1,
                        help="TDP's replan_stride in the rollouts (default 1: the paper's K calls)")
    parser.add_argument("--spread-calls", type=int, default=None,
                        help="TDP's spread_calls in the rollouts (default: the paper's replan at once)")
    parser.add_argument("--ranking", choices=("final", "guide"), default="final", help="TDP's candidate ranking")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="auto", help="auto (cuda when available), cpu or cuda")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "latency.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    sweep = [measure(args, n) for n in args.envs]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if len(sweep) == 1:
        args.out.write_text(json.dumps(sweep[0], indent=2))
        return sweep[0]
    out = {"sweep": sweep}
    args.out.write_text(json.dumps(out, indent=2))
    print(sweep_table(sweep))
    print(f"[latency] {args.out}, {plot_sweep(sweep, args.out.with_suffix('.png'))}")
    return out


def sweep_table(sweep: list[dict]) -> str:
    """One row per batch size: TDP's refinement and TDP with its replans against Diffuser, both in
    decisions/s ratios, TDP's decisions/s and the refinement's cost in guided denoising steps."""
    rows = ["| envs | refinement vs Diffuser | TDP with its replans vs Diffuser | decisions/s (TDP with replans) "
            "| refinement / one guided step | guide-ranked refinement / one guided step |", "|---|---|---|---|---|---|"]
    for point in sweep:
        lat, n = point["latency_s"], point["envs"]
        ranked = lat.get("tdp_refinement_guide_ranked")
        ranked = "-" if ranked is None else f"{ranked / lat['guided_step']:.2f}"
        rows.append(f"| {n} | {lat['diffuser'] / lat['tdp_refinement']:.1f}x | {lat['diffuser'] / lat['tdp_average']:.1f}x "
                    f"| {n / lat['tdp_average']:.1f} | {lat['tdp_refinement'] / lat['guided_step']:.2f} | {ranked} |")
    return "\n".join(rows)


def plot_sweep(sweep: list[dict], path: Path) -> Path:
    """Decisions/s against the number of envs (log-log): TDP with its replans, its refinement, Diffuser."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = [p["envs"] for p in sweep]
    fig, ax = plt.subplots(figsize=(5.0, 3.6))
    for key, label in (("tdp_average", "TDP with its replans (rollouts)"), ("tdp_refinement", "TDP refinement"),
                       ("diffuser", "Diffuser")):
        ax.plot(envs, [n / p["latency_s"][key] for n, p in zip(envs, sweep)], marker="o", label=label)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("envs (observations per call)")
    ax.set_ylabel("decisions/s")
    first = sweep[0]
    ax.set_title(f"M={first['candidates']}, K={first['num_steps']}, {first['threads']} threads, {first['device']}",
                 fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def measure(args: argparse.Namespace, n: int) -> dict:
    """Every timing of the module docstring on a batch of ``n`` observations; the JSON of one run."""
    torch.manual_seed(0)
    device = resolve_device(args.device)
    trained, models, obs_norm, act_norm = load_trained(args.checkpoint)
    cfg = trained.config
    model_cfg = trained.model_config
    m = args.candidates or cfg["profile"]["num_candidates"]
    guide = cfg["guide"]
    threshold = cfg["planners"]["tdp"]["threshold"] if args.threshold is None else args.threshold
    top_m = min(cfg["profile"]["top_m"], m)
    common = {"num_candidates": m, "guide": guide}
    planners = {}
    covered = plan_action_steps(model_cfg["horizon"], bool(model_cfg.get("states_only")))
    replanning = {"replan_depth": args.replan_depth, "replan_stride": args.replan_stride,
                  "spread_calls": args.spread_calls, "ranking": args.ranking}  # TDP's, in the rollouts and the JSON
    for name, options in PLANNERS.items():
        extra = {"top_m": top_m, "threshold": threshold, "gamma": cfg["dataset"]["discount"],
                 **replanning} if name == "tdp" else {}
        if name == "diffuser_interval":  # 8, or the whole plan of a shorter one
            extra = {"replan_interval": min(options["replan_interval"], covered)}
        planners[name] = make_planner({**options, **common, **extra}, models, model_cfg, obs_norm, act_norm).to(device)
    results = {}

    # one guided denoising step on the same batch of N * M plans
    tdp = planners["tdp"]
    x = torch.randn(n * m, model_cfg["horizon"], tdp.transition_dim, device=device)
    state = torch.randn(n * m, tdp.obs_dim, device=device)
    levels, next_levels = (lv.to(device) for lv in tdp.refinement.steps[0])
    step = lambda: reverse_step(  # noqa: E731
        models["denoiser"], tdp.schedule, x, levels, next_levels, value_fn=models["value"],
        guide=GuideConfig(**guide), condition=lambda z: condition_first_state(z, state))
    results["guided_step"] = median_time(step, args.repeats)

    plans = torch.randn(n * m, model_cfg["horizon"], tdp.transition_dim, device=device)
    results["value_call"] = median_time(lambda: tdp._values(plans, tdp.final_levels), args.repeats)

    init_td = observations(tdp, n, True)
    results["tdp_triangular"] = median_time(lambda: tdp(init_td.clone()), args.repeats)
    growing = make_planner({**PLANNERS["tdp"], **common, "top_m": top_m, "triangular": "growing"},
                           models, model_cfg, obs_norm, act_norm).to(device)
    results["tdp_triangular_growing"] = median_time(lambda: growing(init_td.clone()), args.repeats)
    carried = tdp(init_td.clone())["next"].select("planner")
    never = make_planner({**PLANNERS["tdp"], **common, "top_m": top_m, "replan": "never"},
                         models, model_cfg, obs_norm, act_norm).to(device)
    refine_td = observations(tdp, n, False, carried)
    results["tdp_refinement"] = median_time(lambda: never(refine_td.clone()), args.repeats)
    if guide is not None:  # ranked by the last guidance step's J: no value call of its own
        by_guide = make_planner({**PLANNERS["tdp"], **common, "top_m": top_m, "replan": "never", "ranking": "guide"},
                                models, model_cfg, obs_norm, act_norm).to(device)
        results["tdp_refinement_guide_ranked"] = median_time(lambda: by_guide(refine_td.clone()), args.repeats)
    for name in ("diffuser", "ddim", "warm_start", "tree_warm_start"):
        planner = planners[name]
        first = planner(observations(planner, n, True))["next"].select("planner")
        td = observations(planner, n, False, first)
        results[name] = median_time(lambda: planner(td.clone()), args.repeats)
    if model_cfg.get("condition_dim", 0):  # a return-conditioned model: Decision Diffuser too
        dd = make_planner({"type": "dd", "num_candidates": m, "target_return": cfg["task"]["dd_target_return"],
                           "condition_scale": cfg["task"]["returns_scale"]}, models, model_cfg, obs_norm, act_norm).to(device)
        td = observations(dd, n, False, dd(observations(dd, n, True))["next"].select("planner"))
        results["decision_diffuser"] = median_time(lambda: dd(td.clone()), args.repeats)
    if model_cfg["num_steps"] != 20:
        k20 = {**model_cfg, "num_steps": 20}
        diffuser_k20 = make_planner({**PLANNERS["diffuser"], **common}, make_models(k20, tdp.obs_dim, tdp.action_dim).eval(),
                                    k20, obs_norm, act_norm).to(device)
        td = observations(diffuser_k20, n, False, diffuser_k20(observations(diffuser_k20, n, True))["next"].select("planner"))
        results["diffuser_k20"] = median_time(lambda: diffuser_k20(td.clone()), args.repeats)
    results["diffuser_interval"] = mean_sequence_time(planners["diffuser_interval"], n, 4 * planners["diffuser_interval"].replan_interval)

    # TDP's average decision including replans, from real rollouts of the evaluation env
    max_steps = args.max_steps or trained.trained_on.eval_env_spec.get("max_episode_steps") or 1000
    env = make_eval_env(trained, num_envs=n, primer_from=tdp, max_steps=max_steps)
    rollout = evaluate_planner(env, tdp, args.rollout_episodes, max_steps)
    close_env(env)
    replan_interval = rollout["replan_interval"]
    results["tdp_average"] = rollout["decision_latency_mean_s"]

    rows = []
    for name, seconds in results.items():
        rows.append((name, seconds, n / seconds, results["diffuser"] / seconds))
    table = ["| decision | latency (s) | decisions/s | Diffuser (K steps) / this |", "|---|---|---|---|"]
    table += [f"| {r[0]} | {r[1]:.4f} | {r[2]:.2f} | {r[3]:.1f}x |" for r in rows]
    summary = {
        "refinement_over_guided_step": results["tdp_refinement"] / results["guided_step"],
        **({"guide_ranked_refinement_over_guided_step": results["tdp_refinement_guide_ranked"] / results["guided_step"]}
           if "tdp_refinement_guide_ranked" in results else {}),
        "value_call_over_refinement": results["value_call"] / results["tdp_refinement"],
        "growing_over_full_triangular": results["tdp_triangular_growing"] / results["tdp_triangular"],
        "diffuser_over_tdp_average": results["diffuser"] / results["tdp_average"],
        "tdp_replan_interval": replan_interval,
        "tdp_rollout_denoise_steps_per_decision": rollout["denoise_steps_per_decision"],
        "tdp_rollout_decisions_per_s": rollout["decisions_per_s"],
    }
    if "diffuser_k20" in results:
        summary["diffuser_k20_over_tdp_average"] = results["diffuser_k20"] / results["tdp_average"]
    text = "\n".join(table) + "\n\n" + "\n".join(f"- {k}: {v:.3f}" for k, v in summary.items())
    print(f"checkpoint {args.checkpoint}, {'TDP_Inv (states only), ' if tdp.states_only else ''}"
          f"K={model_cfg['num_steps']}, H={model_cfg['horizon']}, kappa={tdp.kappa}, "
          f"M={m}, envs={n}, threads={args.threads}, device={device}, repeats={args.repeats}")
    print(text)
    out = {"checkpoint": str(args.checkpoint), "num_steps": model_cfg["num_steps"], "horizon": model_cfg["horizon"],
           "kappa": tdp.kappa, "states_only": tdp.states_only,
           "candidates": m, "envs": n, "threads": args.threads, "device": str(device), "repeats": args.repeats,
           "threshold": threshold, **replanning, "latency_s": results, "summary": summary}
    return out


if __name__ == "__main__":
    main()
