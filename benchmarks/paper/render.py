"""Tables (markdown) and figures (PNG) of the paper reproduction, from the finished cells.

Every table puts our number (mean ± standard error over every evaluation episode of every
training seed, on the gymnasium-v5 / gymnasium-robotics data made here) beside the paper's
(D4RL v2 data), labelled as such; cells not run yet read "not run".
"""
from __future__ import annotations

import math
from pathlib import Path

import harness
from harness import (
    NO_REPLAN,
    TABLE4_SWEEPS,
    Pooled,
    depth_name,
    fig3_name,
    fig5_name,
    load_paper_numbers,
    paired,
    pool,
    sweep_calls,
    table_cells,
    temperature_name,
)

NAMES = {
    "data": "dataset (its own episodes)", "bc": "BC (torchrl BCLoss, MSE)", "bc_nll": "BC (torchrl BCLoss, likelihood)",
    "cql": "CQL (torchrl CQLLoss)", "cql_per_state": "CQL, the paper's per-state penalty (CQLLoss subclass)",
    "iql": "IQL (torchrl IQLLoss)", "td3bc": "TD3+BC (torchrl TD3BCLoss)",
    "tdp_bc": "control: one unguided TDP sample (M = 1)", "tdp_unguided": "control: TDP without guidance",
    "diffuser": "Diffuser (replans every step)", "dd": "Decision Diffuser (cpu_dd: x0, mixed layouts)",
    "dd_ref": "Decision Diffuser, reference settings (dd_ref)", "tdp": "TDP", "tdp_inv": "TDP_Inv",
    "tdp_inv_context2": "TDP_Inv, inverse dynamics retrained on (s_t, s_t+1, s_t+2)",
    "tdp_all": "TDP_All (all M carried)", "tdp_best": "TDP_Best (best 1 carried)",
    "warm_start": "Warm-Start", "tree_warm_start": "Tree-Warm-Start", "ddim": "DDIM",
    "tdp_wide": "TDP (cpu_wide)", "tdp_wide_unguided": "control: TDP without guidance (cpu_wide)",
}
BEHAVIOUR_NAME = "behaviour policy (the data's controller, evaluated)"  # a dataset row whose returns have no score
NOT_RUN = "not run"
DATA_NOTE = ("Ours: data made here (gymnasium v5 MuJoCo from the committed PPO behaviour policies; "
             "PointMaze on gymnasium-robotics), `cpu` profiles on 2 CPU cores. Paper: D4RL v2 data, "
             "Diffuser-size models. Only orderings and ratios are comparable.")


def _score(p: Pooled | None) -> str:
    if p is None:
        return NOT_RUN
    if "not_comparable" in p.results[0] and "behaviour" not in p.results[0]:
        return "not comparable ¶"
    mean, se, n = p.mean_se()
    return f"{mean:.1f} ± {se:.1f}" + (" ¶" if "behaviour" in p.results[0] else "")


def _by_seed(p: Pooled | None) -> str:
    """Each training seed's own mean score, in seed order (``-`` for one seed or the dataset's row):
    how far apart two trainings land, which the episodes' standard error does not show."""
    if p is None or len(p.seeds) < 2 or all("returns" not in r for r in p.results):
        return "-"
    return " / ".join(f"{Pooled([r]).scores().mean():.1f}" for r in p.results)


def _delta(a: Pooled | None, b: Pooled | None) -> str:
    if a is None or b is None or a is b:
        return "-"
    d = paired(a, b)
    return "-" if d is None else f"{d[0]:+.1f} ± {d[1]:.1f}"


def _num(value: float | None, fmt: str) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, fmt)


def _trained_steps(p: Pooled | None) -> str:
    """``, 100k steps`` for a baseline row: each seed's last checkpoint step (by seed when they differ;
    nothing when a seed's is not recorded)."""
    steps = [r.get("checkpoint_step") for r in p.results] if p else []
    if not steps or None in steps:
        return ""
    shown = [f"{step // 1000}k" if step >= 1000 and step % 1000 == 0 else str(step) for step in steps]
    return f", {shown[0] if len(set(shown)) == 1 else ' / '.join(shown)} steps"


def _paper(value) -> str:
    return "-" if value is None else (f"{value:.1f}" if isinstance(value, (int, float)) else str(value))


def _finished(protocol: dict, table: str, tasks: list[str] | None) -> tuple[dict, list[str], dict]:
    """``table``'s spec, its tasks (or ``tasks``) and its finished cells pooled by ``(task, name)``."""
    spec = protocol["tables"][table]
    tasks = tasks or spec["tasks"]
    return spec, tasks, pool(table_cells(protocol, table, tasks))


def render_table1(protocol: dict, tasks: list[str] | None = None) -> str:
    paper = load_paper_numbers()["table1"]
    spec = protocol["tables"]["table1"]
    cells = table_cells(protocol, "table1", tasks)
    pooled = pool(cells)
    lines = ["## Table 1: normalized score and decision frequency", "", DATA_NOTE,
             "Δ columns: paired differences over the shared evaluation episodes (same start states). decisions/s: "
             "5 batched envs, 1 thread, beside another 1-thread job (see BENCHMARKS.md for controlled timings).", ""]
    for task in tasks or spec["tasks"]:
        rows = {m: pooled.get((task, m)) for m in spec["methods"]}
        if not any(rows.values()):
            lines += [f"### {task}: {NOT_RUN}", ""]
            continue
        seeds = sorted({seed for m, p in rows.items() if p and m != "data" for seed in p.seeds})
        bc = _stronger_bc(rows)
        lines += [f"### {task} (training seeds {seeds})", "",
                  *([f"Δ vs BC: against {NAMES[bc]}, the higher-scoring BC here.", ""] if bc else []),
                  "| method | ours: score ± se | by seed | episodes | Δ vs BC | Δ vs TDP unguided | Δ vs Diffuser "
                  "| decisions/s | calls/decision | replan interval | paper (D4RL v2) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        data_print, other_data = _trained_on_other_data(rows)
        for m, p in rows.items():
            episodes = str(p.mean_se()[2]) if p else "-"
            mark = " ‡" if m in other_data else ""
            steps = _trained_steps(p) if protocol["methods"].get(m, {}).get("algo") else ""  # a baseline's length
            name = BEHAVIOUR_NAME if p is not None and "behaviour" in p.results[0] else NAMES.get(m, m) + steps
            lines.append(
                f"| {name}{mark} | {_score(p)} | {_by_seed(p)} | {episodes} | {_delta(p, rows.get(bc))} | "
                f"{_delta(p, rows.get('tdp_unguided'))} | {_delta(p, rows.get('diffuser'))} | "
                f"{_num(p and p.mean('decisions_per_s'), '.2f')} | "
                f"{_num(p and p.mean('denoise_steps_per_decision'), '.2f')} | {_num(p and p.mean('replan_interval'), '.1f')} | "
                f"{_paper(paper.get(task, {}).get(m))} |")
        lines.append("")
        data = rows.get("data")
        if data is not None and "not_comparable" in data.results[0]:
            first = data.results[0]
            behaviour = (f" The row is the behaviour instead: {first['behaviour']} (the planners' start states)."
                         if "behaviour" in first else "")
            lines += [f"¶ The dataset's own return, {first['return_mean']:.1f}, has no score: "
                      f"{first['not_comparable']}.{behaviour}", ""]
        if other_data:
            lines += ["‡ trained on another generation of this dataset than the dataset row's (fingerprint "
                      f"`{data_print}`): " + "; ".join(f"{NAMES.get(m, m)} seed {seed} on `{fp}`"
                                                      for m, pairs in other_data.items() for seed, fp in pairs)
                      + ". The generator rerun on another CPU gives the same policies, seeds and episode count with "
                      "float-level different trajectories (REPRODUCTION.md, protocol).", ""]
    measured = [t for t in tasks or spec["tasks"] if any(pooled.get((t, m)) for m in spec["methods"])]
    if measured:
        path = _figure(harness.RESULTS / "table1.png", measured, lambda ax, task: _bars(ax, task, spec["methods"], pooled, paper),
                       "", width=1.0 + 0.55 * len(spec["methods"]))
        lines += [f"![Table 1]({path.name})", ""]
    return "\n".join(lines)


def _trained_on_other_data(rows: dict[str, Pooled | None]) -> tuple[str | None, dict[str, list[tuple[int, str]]]]:
    """The dataset row's fingerprint and the rows whose cells record training data (a fingerprint)
    other than it: method -> [(seed, fingerprint)]. Cells recording none (planner cells before
    evaluate.py wrote it, older baselines) are not flagged, nor is anything when the dataset row
    records no fingerprint."""
    data = rows.get("data")
    expected = data.results[0].get("fingerprint") if data is not None and data.results else None
    if expected is None:
        return None, {}
    out = {}
    for m, p in rows.items():
        if p is None or m == "data":
            continue
        pairs = [(seed, r["dataset_fingerprint"]) for seed, r in zip(p.seeds, p.results)
                 if r.get("dataset_fingerprint", expected) != expected]
        if pairs:
            out[m] = pairs
    return expected, out


def _stronger_bc(rows: dict[str, Pooled | None]) -> str | None:
    """Of the measured BC rows (MSE, likelihood), the one of the higher mean score: the bar a planner must clear."""
    measured = [m for m in ("bc", "bc_nll") if rows.get(m)]
    return max(measured, key=lambda m: rows[m].mean_se()[0]) if measured else None


def _bars(ax, task: str, methods: list[str], pooled: dict, paper: dict) -> None:
    """Our score ± se per method as bars, the paper's as black markers."""
    xs = range(len(methods))
    ours = [pooled.get((task, m)) for m in methods]
    ax.bar(xs, [p.mean_se()[0] if p else math.nan for p in ours], yerr=[p.mean_se()[1] if p else math.nan for p in ours],
           capsize=3, label="ours (data made here)")
    ref = [(x, paper.get(task, {}).get(m)) for x, m in zip(xs, methods)]
    ax.plot([x for x, v in ref if v is not None], [v for _, v in ref if v is not None], "k_", markersize=14,
            markeredgewidth=2, label="paper (D4RL v2)")
    ax.set_xticks(list(xs), methods, rotation=60, fontsize=8)


def _figure(path: Path, tasks: list[str], draw, xlabel: str, xscale: str = "linear", width: float = 4.2,
            xticks: list[float] | None = None) -> Path:
    """One panel per task, drawn by ``draw(ax, task)``; ``xticks``: the sweep's x values, labelled,
    spanning every panel alike (else the axis fits the data)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fig, axes = plt.subplots(1, len(tasks), figsize=(width * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        ax.set_xscale(xscale)
        draw(ax, task)
        if xscale == "log":  # no minor labels: they overlap on a narrow range
            ax.xaxis.set_minor_formatter(NullFormatter())
        if xticks is not None:
            ax.set_xticks(xticks, [f"{x:g}" for x in xticks])
            if xscale == "log":
                ax.set_xlim(min(xticks) / 1.5, max(xticks) * 1.5)
        elif xscale == "log":
            lo, hi = ax.dataLim.intervalx
            if 0 < lo <= hi < 1.5 * lo:  # one x value: a log axis autoscales to nothing visible
                ax.set_xlim(lo / 3, hi * 3)
        ax.set_title(task if ax.has_data() else f"{task} (not run yet)")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("normalized score")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # a panel of unlabelled lines (a reference alone) gets none
            ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def render_fig3(protocol: dict, tasks: list[str] | None = None) -> str:
    spec, tasks, pooled = _finished(protocol, "fig3", tasks)
    ns = spec["intervals"]
    lines = ["## Fig. 3 / 4: score vs fixed replanning interval n", "", DATA_NOTE, "",
             "| task | method | " + " | ".join(f"n = {n}" for n in ns) + " | automatic (TDP) |",
             "|---|---|" + "---|" * (len(ns) + 1)]
    for task in tasks:
        auto = _score(pooled.get((task, "tdp")))
        for method, label in (("diffuser", "Diffuser"), ("dd", "Decision Diffuser (cpu_dd)"),
                              ("dd_ref", "Decision Diffuser (dd_ref)"), ("tdp_fixed", "TDP, fixed n")):
            cells = [_score(pooled.get((task, fig3_name(method, n)))) for n in ns]
            lines.append(f"| {task} | {label} | " + " | ".join(cells) + f" | {auto} |")

    def draw(ax, task):
        for method, label, color in (("diffuser", "Diffuser", "C0"), ("dd", "DD (cpu_dd)", "C1"),
                                     ("dd_ref", "DD (dd_ref)", "C3"), ("tdp_fixed", "TDP fixed n", "C2")):
            points = [(n, pooled[(task, fig3_name(method, n))]) for n in ns if (task, fig3_name(method, n)) in pooled]
            if points:  # one colour per method in every panel, whichever methods a panel has
                ax.errorbar([n for n, _ in points], [p.mean_se()[0] for _, p in points],
                            yerr=[p.mean_se()[1] for _, p in points], marker="o", capsize=3, label=label, color=color)
        if (task, "tdp") in pooled:
            ax.axhline(pooled[(task, "tdp")].mean_se()[0], linestyle="--", color="k", label="TDP automatic")

    return "\n".join(lines + _figure_lines("fig3.png", "Fig. 3", tasks, pooled, draw, "replanning interval n", ns))


def _figure_lines(file: str, title: str, tasks: list[str], pooled: dict, draw, xlabel: str,
                  xticks: list[float] | None = None) -> list[str]:
    """A sweep's log-x figure (one panel per task) and its markdown link, once any of its cells exist."""
    if not any(task in tasks for task, _ in pooled):
        return []
    path = _figure(harness.RESULTS / file, tasks, draw, xlabel, "log", xticks=xticks)
    return ["", f"![{title}]({path.name})"]


def render_table2(protocol: dict, tasks: list[str] | None = None) -> str:
    paper = load_paper_numbers()["table2"]
    _, tasks, pooled = _finished(protocol, "table2", tasks)
    lines = ["## Table 2: candidate selection", "", DATA_NOTE, "",
             "| task | TDP_All | paper | TDP_Best | paper | TDP (top m) | paper | TDP_Best - TDP_All (paired) | TDP - TDP_Best (paired) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for task in tasks:
        a, b, t = (pooled.get((task, n)) for n in ("tdp_all", "tdp_best", "tdp"))
        ref = paper.get(task, {})
        lines.append(f"| {task} | {_score(a)} | {_paper(ref.get('tdp_all'))} | {_score(b)} | {_paper(ref.get('tdp_best'))} | "
                     f"{_score(t)} | {_paper(ref.get('tdp'))} | {_delta(b, a)} | {_delta(t, b)} |")
    return "\n".join(lines)


def render_fig5(protocol: dict, tasks: list[str] | None = None) -> str:
    tasks = tasks or protocol["tables"]["fig5"]["tasks"]
    cells = table_cells(protocol, "fig5", tasks)
    pooled = pool(cells)
    qs = protocol["calibration"]["quantiles"]

    def name(criterion, q):
        return fig5_name(protocol, criterion, q)

    def cell_text(p):
        ratio = p and p.mean("replan_interval")
        return _score(p) + (f" ({1 / ratio:.3f})" if ratio else "")

    lines = ["## Fig. 5: value vs state criterion", "", DATA_NOTE,
             "Thresholds: the criterion's quantiles q on calibration rollouts (5 episodes, seeds apart from the "
             "evaluation's, plans carried without replanning). Cells: score ± se (replanning ratio). 'never': the "
             "control that only refines each episode's first plan (threshold ∞, the same cell for both criteria); "
             "Δ: the main TDP (value, q = " f"{protocol['calibration']['main_quantile']}) minus it, paired.", "",
             "| task | criterion | " + " | ".join(f"q = {q}" for q in qs) + " | never | Δ TDP - never |",
             "|---|---|" + "---|" * (len(qs) + 2)]
    for task in tasks:
        never = pooled.get((task, NO_REPLAN))
        for criterion in ("value", "state"):
            row = [cell_text(pooled.get((task, name(criterion, q)))) for q in qs]
            lines.append(f"| {task} | {criterion} | " + " | ".join(row) + f" | {cell_text(never)} | "
                         f"{_delta(pooled.get((task, 'tdp')), never)} |")

    def plot(ax, points, **style):  # score ± se against the replanning ratio
        ax.errorbar([1 / p.mean("replan_interval") for p in points], [p.mean_se()[0] for p in points],
                    yerr=[p.mean_se()[1] for p in points], capsize=3, **style)

    def draw(ax, task):
        for criterion, color in (("value", "C0"), ("state", "C1")):
            points = [(pooled[(task, name(criterion, q))]) for q in qs if (task, name(criterion, q)) in pooled]
            if points:
                plot(ax, points, marker="o", label=f"{criterion} criterion", color=color)
        never = pooled.get((task, NO_REPLAN))
        if never:
            plot(ax, [never], marker="s", color="black", linestyle="none", label="never replans")

    return "\n".join(lines + _figure_lines("fig5.png", "Fig. 5", tasks, pooled, draw, "replanning ratio (replans per step)"))


def render_table4(protocol: dict, tasks: list[str] | None = None) -> str:
    paper = load_paper_numbers()["table4"]
    spec, tasks, pooled = _finished(protocol, "table4", tasks)
    keep = spec["keep"]
    lines = ["## Table 4: minimal runtime keeping >= 95 % of Diffuser's score", "", DATA_NOTE,
             "Runtime: mean seconds per decision of the 5-env batch (1 thread) of the cheapest sweep point (fewest "
             f"denoising calls per decision) that keeps {keep:.0%} of Diffuser's mean score; the sweeps run cheapest "
             "first and stop there. A dash: no point keeps it; 'not run': no point run yet keeps it and the sweep "
             "is incomplete.", "",
             "| task | Diffuser score | WS | paper | TWS | paper | DDIM | paper | TDP | paper |", "|---|---|---|---|---|---|---|---|---|---|"]
    detail = ["", "Sweep points run: score ± se, denoising calls per decision, runtime (s).", "",
              "| task | method | point | calls | score | runtime (s) |", "|---|---|---|---|---|---|"]
    for task in tasks:
        diffuser = pooled.get((task, "diffuser"))
        bar = diffuser.mean_se()[0] * keep if diffuser else None
        cells, task_cells = [], table_cells(protocol, "table4", [task])
        for method in TABLE4_SWEEPS:
            sweep = [c for c in task_cells if c.name.split("@")[0] == method]
            points = [(sweep_calls(protocol, c.name), pooled.get((task, c.name))) for c in sweep]
            for c, (calls, p) in zip(sweep, points):
                if p is not None:
                    detail.append(f"| {task} | {NAMES[method]} | {c.name.split('@')[1]} | {calls} | {_score(p)} | "
                                  f"{_num(p.mean('decision_latency_mean_s'), '.4f')} |")
            cells.append(_minimal_runtime(points, bar))
        tdp = pooled.get((task, "tdp"))
        cells.append(_minimal_runtime([(0, tdp)], bar))
        ref = paper.get(task, {})
        refs = [ref.get(m) for m in ("warm_start", "tree_warm_start", "ddim", "tdp")]
        lines.append(f"| {task} | {_score(diffuser)} | " + " | ".join(
            f"{c} | {'-' if r is None else r}" for c, r in zip(cells, refs)) + " |")
    return "\n".join(lines + detail)


def _minimal_runtime(points: list[tuple[int, Pooled | None]], bar: float | None) -> str:
    """The runtime of the first point (in ascending cost) that keeps ``bar``: ``points`` are
    (denoising calls, pooled cell or ``None`` when not run) sorted by calls."""
    if bar is None:
        return NOT_RUN
    for i, (_, p) in enumerate(points):
        if p is not None and p.mean_se()[0] >= bar:
            runtime = f"{p.mean('decision_latency_mean_s'):.4f}"
            return runtime if all(q is not None for _, q in points[:i]) else f"<= {runtime} (cheaper points not run)"
    return "-" if all(p is not None for _, p in points) else NOT_RUN


def render_temperature(protocol: dict, tasks: list[str] | None = None) -> str:
    spec, tasks, pooled = _finished(protocol, "temperature", tasks)
    scales = spec["noise_scales"]
    lines = ["## Sampling temperature (not in the paper)", "", DATA_NOTE,
             "Each planner on its Table 1 model with every noise it draws multiplied by noise_scale (1: the model's "
             "distribution, as the paper samples); TDP keeps the replanning threshold calibrated at 1. Δ: paired "
             "against the same planner at 1. Behaviour cloning by likelihood is the bar (REPRODUCTION.md claim 9).", "",
             "| task | method | 1 | " + " | ".join(f"{s:g} | Δ {s:g} vs 1" for s in scales) + " |",
             "|---|---|---|" + "---|---|" * len(scales)]
    for task in tasks:
        for method in spec["baselines"]:
            lines.append(f"| {task} | {NAMES[method]} | {_score(pooled.get((task, method)))} |" + " - | - |" * len(scales))
        for method in spec["methods"]:
            base = pooled.get((task, method))
            points = [pooled.get((task, temperature_name(method, s))) for s in scales]
            lines.append(f"| {task} | {NAMES[method]} | {_score(base)} | "
                         + " | ".join(f"{_score(p)} | {_delta(p, base)}" for p in points) + " |")
    return "\n".join(lines)


def render_model_size(protocol: dict, tasks: list[str] | None = None) -> str:
    spec, tasks, pooled = _finished(protocol, "model_size", tasks)
    bar = "bc_nll"
    lines = ["## Model size (not in the paper)", "", DATA_NOTE,
             "Each planner on the cpu profile's model (U-Net dim 16) and on one twice as wide (profile cpu_wide, dim 32), "
             "same data, seed and steps, each with its own calibrated threshold; at the model's own sampling temperature "
             "(1) and with every noise halved (0.5). Δ: paired over the shared evaluation episodes. BC rows: the "
             f"policy's score (no U-Net). The bar is {NAMES[bar]} (REPRODUCTION.md claim 9).", "",
             f"| task | method | noise scale | cpu | cpu_wide | Δ wide vs cpu | Δ wide vs {NAMES[bar]} |",
             "|---|---|---|---|---|---|---|"]
    for task in tasks:
        for method in spec["baselines"]:
            lines.append(f"| {task} | {NAMES[method]} | - | {_score(pooled.get((task, method)))} | - | - | - |")
        for method, wide in spec["widths"].items():
            for scale in (1, *spec["noise_scales"]):
                on_cpu, on_wide = (pooled.get((task, m if scale == 1 else temperature_name(m, scale))) for m in (method, wide))
                lines.append(f"| {task} | {NAMES[method]} | {scale:g} | {_score(on_cpu)} | {_score(on_wide)} | "
                             f"{_delta(on_wide, on_cpu)} | {_delta(on_wide, pooled.get((task, bar)))} |")
    return "\n".join(lines)


def render_refine_depth(protocol: dict, tasks: list[str] | None = None) -> str:
    spec, tasks, pooled = _finished(protocol, "refine_depth", tasks)
    bar = spec["baselines"][0]
    lines = ["## Re-noising the carried plan before refining (not in the paper)", "", DATA_NOTE,
             "Each planner on its Table 1 model (training seed "
             f"{spec['seed']}): depth 0 is the paper's refinement (its Table 1 cell); depth d re-noises the carried plan "
             "d levels before each refinement (`planners.tdp.refine_depth=d`, kappa + d calls), with the value threshold "
             "calibrated on rollouts at that depth. Δ: paired over the shared evaluation episodes. The bar is "
             f"{NAMES[bar]} (REPRODUCTION.md claim 9).", "",
             f"| task | method | depth | score ± se | Δ vs depth 0 | Δ vs {NAMES[bar]} | calls/decision | replan interval |",
             "|---|---|---|---|---|---|---|---|"]
    for task in tasks:
        lines.append(f"| {task} | {NAMES[bar]} | - | {_score(pooled.get((task, bar)))} | - | - | - | - |")
        for method in spec["methods"]:
            base = pooled.get((task, method))
            for depth, p in [(0, base), *((d, pooled.get((task, depth_name(method, d)))) for d in spec["depths"])]:
                lines.append(f"| {task} | {NAMES[method]} | {depth} | {_score(p)} | {_delta(p, base)} | "
                             f"{_delta(p, pooled.get((task, bar)))} | {_num(p and p.mean('denoise_steps_per_decision'), '.2f')} | "
                             f"{_num(p and p.mean('replan_interval'), '.1f')} |")
    return "\n".join(lines)


RENDERERS = {"table1": render_table1, "fig3": render_fig3, "table2": render_table2, "fig5": render_fig5,
             "table4": render_table4, "temperature": render_temperature, "model_size": render_model_size,
             "refine_depth": render_refine_depth}


def render(protocol: dict, table: str, tasks: list[str] | None = None) -> Path:
    """Write ``results/<table>.md`` (and its figure) from the finished cells; returns the path."""
    text = RENDERERS[table](protocol, tasks) + "\n"
    path = harness.RESULTS / f"{table}.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path

