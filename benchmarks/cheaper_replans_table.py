"""The table of ``benchmarks/cheaper_replans.sh``: TDP with a cheaper replan (or ranking) on Hopper medium, each
variant paired over the same 15 episodes with the paper's TDP run in the same chain.

    python benchmarks/cheaper_replans_table.py    # markdown table; writes benchmarks/results/cheaper_replans_hopper_medium.json

Rows measured earlier are kept from the committed JSON; an evaluation under ``runs/replans`` replaces its row.
"""
from __future__ import annotations

import json
from pathlib import Path

from chain_tables import paired_cell, publish

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "cheaper_replans_hopper_medium.json"
VARIANTS = {"paper": ("the paper's replan (triangular plan from noise)", 20),
            "stride2": ("strided replan from noise, `replan_stride=2`", 10),
            "stride4": ("strided replan from noise, `replan_stride=4`", 5),
            "warm9": ("warm replan, the carried plan re-noised, `replan_depth=9`", 10),
            "warm4": ("warm replan, the carried plan re-noised, `replan_depth=4`", 5),
            "guide": ("the paper's replan, ranked by the guidance step's J, `ranking=guide`", 20),
            "spread5": ("the paper's replan spread over 5 decisions, `spread_calls=5`", 24),
            "spread10": ("the paper's replan spread over 3 decisions, `spread_calls=10`", 22)}
CONTROL = "paper"
KEEP = ("score_mean", "score_se", "returns", "ref_scores", "denoise_steps_per_decision", "decisions_per_s",
        "replan_interval", "episode_length_mean", "cpu")


def collect(runs: Path = ROOT / "runs" / "replans" / "hopper_medium", kept: Path = RESULTS) -> dict:
    """``{variant: row}``: the rows of ``kept`` updated with every finished ``runs/.../<variant>/results.json``."""
    rows = json.loads(kept.read_text()) if kept.exists() else {}
    for variant in VARIANTS:
        path = runs / variant / "results.json"
        if path.exists():
            row = json.loads(path.read_text())["results"]["tdp"]
            rows[variant] = {k: row[k] for k in KEEP if k in row}
    return {v: rows[v] for v in VARIANTS if v in rows}


def table(rows: dict) -> str:
    lines = ["| TDP replan | calls a replan | score (15 episodes) | paired vs the paper's replan | denoiser calls "
             "per decision | replan interval |", "|---|---|---|---|---|---|"]
    control = rows.get(CONTROL)
    for variant, row in rows.items():
        name, calls = VARIANTS[variant]
        paired = "-" if variant == CONTROL else paired_cell(row, control)
        lines.append(f"| {name} | {calls} | {row['score_mean']:.1f} ± {row['score_se']:.1f} | {paired} | "
                     f"{row['denoise_steps_per_decision']:.2f} | {row['replan_interval']:.1f} |")
    return "\n".join(lines)


def main() -> dict:
    rows = collect()
    publish("cheaper_replans_table", table(rows), rows, RESULTS)
    return rows


if __name__ == "__main__":
    main()
