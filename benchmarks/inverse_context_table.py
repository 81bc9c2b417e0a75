"""The table of ``benchmarks/inverse_context.sh``: TDP_Inv with its own inverse dynamics, one retrained at
context 1 and two at context 2 (reading the state after next: trained on it clean, or at the noise level the
plan holds it; acting on the plan, or on the denoiser's clean estimate of it), per Table 1 cell, with paired
differences.

    python benchmarks/inverse_context_table.py    # markdown table; writes benchmarks/results/tdp_inv_inverse_context.{json,png}

Every row's 15 episodes start from the same states as the Table 1 cell's (same evaluation seed), so each
difference is paired per episode: against the model's own inverse dynamics run here, against the retrained
context-1 control, and against TDP's Table 1 cell of the same task and seed (run at its own commit).
Rows measured earlier are kept from the committed JSON; an evaluation under ``runs/inverse`` replaces its row.
"""
from __future__ import annotations

import json
from pathlib import Path

from chain_tables import paired_cell, publish

ROOT = Path(__file__).resolve().parents[1]

DRAWS = (2, 3)  # further retrainings (seeds 1, 2) of the control and of context 2
VARIANTS = ("original", "context1", "context2", "context2_matched",
            *(f"context{c}_draw{k}" for k in DRAWS for c in (1, 2)),
            *(f"context2_draw{k}_denoised" for k in DRAWS), "context1_long")
LABELS = {"original": "its own I(s_t, s_t+1)", "context1": "I(s_t, s_t+1), retrained",
          "context2": "I(s_t, s_t+1, s_t+2), retrained",
          "context2_matched": "I(s_t, s_t+1, s_t+2), retrained with s_t+2 at its plan level",
          **{f"context1_draw{k}": f"I(s_t, s_t+1), retrained, draw {k}" for k in DRAWS},
          **{f"context2_draw{k}": f"I(s_t, s_t+1, s_t+2), retrained, draw {k}" for k in DRAWS},
          **{f"context2_draw{k}_denoised": f"I(s_t, s_t+1, s_t+2), retrained, draw {k}, on the denoised plan"
             for k in DRAWS},
          "context1_long": "I(s_t, s_t+1), retrained 4x longer (160k steps)"}


def _draw(variant: str) -> str:
    """``"_draw<k>"`` of a variant of a further draw, ``""`` of the first."""
    return next((f"_draw{k}" for k in DRAWS if f"_draw{k}" in variant), "")


def control_of(variant: str) -> str | None:
    """The context-1 retraining a variant pairs with: the one of the same draw (of the same length for the
    longer one)."""
    if variant == "context1_long":
        return "context1"
    return "context1" + _draw(variant) if variant.startswith("context2") else None


def clean_trained_of(variant: str) -> str | None:
    """The context-2 model trained on clean s_t+2 and acting on the plan that a variant of it pairs with: the
    same training acting on the denoised plan, or the plan-level training of the first draw."""
    if variant == "context2_matched" or variant.endswith("_denoised"):
        return "context2" + _draw(variant)
    return None


RESULTS = ROOT / "benchmarks" / "results" / "tdp_inv_inverse_context.json"
KEEP = ("score_mean", "score_se", "returns", "ref_scores", "denoise_steps_per_decision", "replan_interval",
        "decisions_per_s", "episode_length_mean", "cpu")


def collect(runs: Path = ROOT / "runs" / "inverse", kept: Path = RESULTS) -> dict:
    """The rows of ``kept`` updated with every finished evaluation under ``runs/<task>-s<seed>/eval_<variant>``,
    in the order of ``VARIANTS``, with the TDP cell beside each."""
    rows_by_cell = {name: cell["rows"] for name, cell in json.loads(kept.read_text()).items()} if kept.exists() else {}
    for folder in sorted(p for p in runs.glob("*-s[0-9]*") if p.is_dir()):
        for variant in VARIANTS:
            path = folder / f"eval_{variant}" / "results.json"
            if path.exists():
                row = json.loads(path.read_text())["results"]["tdp"]
                rows_by_cell.setdefault(folder.name, {})[variant] = {k: row[k] for k in KEEP if k in row}
    cells = {}
    for name in sorted(rows_by_cell):
        task, seed = name.rsplit("-s", 1)
        tdp_cell = ROOT / "benchmarks" / "paper" / "results" / "cells" / task / f"s{seed}" / "tdp.json"
        cells[name] = {"task": task, "seed": int(seed),
                       "rows": {v: rows_by_cell[name][v] for v in VARIANTS if v in rows_by_cell[name]},
                       "tdp_cell": json.loads(tdp_cell.read_text())["result"] if tdp_cell.exists() else None}
    return cells


def table(cells: dict) -> str:
    lines = ["| cell | inverse dynamics | score ± se | calls / decision | replan interval | paired vs its own "
             "| paired vs retrained context 1 | paired vs context 2 trained on clean s_t+2, on the plan | paired vs TDP's cell |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, cell in cells.items():
        rows, tdp = cell["rows"], cell["tdp_cell"]
        for variant, row in rows.items():
            own = paired_cell(row, rows.get("original") if variant != "original" else None)
            c1 = paired_cell(row, rows.get(control_of(variant)))
            c2 = paired_cell(row, rows.get(clean_trained_of(variant)))
            lines.append(
                f"| {name} | {LABELS[variant]} | {row['score_mean']:.1f} ± {row['score_se']:.1f} | "
                f"{row['denoise_steps_per_decision']:.2f} | {row['replan_interval']:.0f} | {own} | {c1} | "
                f"{c2} | {paired_cell(row, tdp)} |")
        if tdp:
            lines.append(f"| {name} | TDP's Table 1 cell (state-action plans) | {tdp['score_mean']:.1f} ± "
                         f"{tdp['score_se']:.1f} | {tdp['denoise_steps_per_decision']:.2f} | "
                         f"{tdp['replan_interval']:.0f} | | | | |")
    return "\n".join(lines)


def plot(cells: dict, path: Path) -> Path:
    """Each cell's score ± se per inverse dynamics, with TDP's Table 1 cell beside them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = [v for v in VARIANTS if any(v in c["rows"] for c in cells.values())] + ["tdp"]
    labels = {**LABELS, "tdp": "TDP's Table 1 cell"}
    fig, ax = plt.subplots(figsize=(1.6 + 1.7 * len(cells), 3.6))
    width = 0.8 / len(series)
    for i, variant in enumerate(series):
        rows = [c["tdp_cell"] if variant == "tdp" else c["rows"].get(variant) for c in cells.values()]
        xs = [k + (i - (len(series) - 1) / 2) * width for k, row in enumerate(rows) if row]
        ax.bar(xs, [r["score_mean"] for r in rows if r], width, yerr=[r["score_se"] for r in rows if r],
               capsize=2, label=labels[variant], color=f"C{i}")
    ax.set_xticks(range(len(cells)), [name.replace("_", " ") for name in cells], fontsize=8)
    ax.set_ylabel("normalized score (15 episodes)")
    ax.set_title("TDP_Inv: its own inverse dynamics, retrained at context 1 and 2 (s_t+2 clean or at its plan level;\n"
                 "on the plan or on its denoised estimate)", fontsize=9)
    ax.grid(alpha=0.3, axis="y")
    ax.set_ylim(0, 1.4 * ax.get_ylim()[1])  # room for the legend above the bars
    ax.legend(fontsize=7, loc="upper left", ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> dict:
    cells = collect()
    publish("inverse_context_table", table(cells), {name: {"task": c["task"], "seed": c["seed"], "command":
            "bash benchmarks/inverse_context.sh", "rows": c["rows"]} for name, c in cells.items()}, RESULTS)
    print(f"[inverse_context_table] {plot(cells, RESULTS.with_suffix('.png'))}")
    return cells


if __name__ == "__main__":
    main()
