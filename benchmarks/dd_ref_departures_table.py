"""The table of ``benchmarks/dd_ref_departures.sh``: the ``dd_ref`` model with one setting changed (x0
prediction; DD's 200 diffusion steps; from the x0 model, ``cpu_dd``'s Gaussian normalizer or mixed layouts),
replanning every step and every 4 steps, each paired over the same Hopper medium episodes with the model it
departs from at that interval (``dd_ref``'s own cell, or the x0 row).

    python benchmarks/dd_ref_departures_table.py    # markdown table; writes benchmarks/results/dd_ref_departures.json

Rows measured earlier are kept from the committed JSON; an evaluation under ``runs/dd_ref`` replaces its row.
"""
from __future__ import annotations

import json
from pathlib import Path

from chain_tables import paired_cell, publish

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "dd_ref_departures.json"
CELLS = ROOT / "benchmarks" / "paper" / "results" / "cells" / "hopper_medium" / "s0"
VARIANTS = {"x0": "x0 prediction (dd_ref: epsilon)", "k200": "200 diffusion steps, DD's (dd_ref: 20)",
            "x0_gaussian": "x0 prediction, Gaussian normalizer, no clamp (dd_ref: CDF, clamped)",
            "x0_mixed": "x0 prediction, mixed layouts (dd_ref: uniform only)"}
BASE = {"x0_gaussian": "x0", "x0_mixed": "x0"}  # the model a variant departs from (default: dd_ref's cell)
INTERVALS = (1, 4)
KEEP = ("score_mean", "score_se", "returns", "ref_scores", "denoise_steps_per_decision", "decisions_per_s",
        "episode_length_mean", "cpu")


def reference_cell(n: int, cells: Path = CELLS) -> dict:
    """``dd_ref``'s own Table 1 (n = 1) or Fig. 3 (n = 4) cell."""
    return json.loads((cells / ("dd_ref.json" if n == 1 else f"dd_ref@n={n}.json")).read_text())["result"]


def collect(runs: Path = ROOT / "runs" / "dd_ref", kept: Path = RESULTS) -> dict:
    """``{variant: {"n1": row, "n4": row}}``: the rows of ``kept`` updated with every finished evaluation
    ``runs/hopper_medium-dd_ref_<variant>-s0/eval_n<n>/results.json``."""
    rows = json.loads(kept.read_text()) if kept.exists() else {}
    for variant in VARIANTS:
        for n in INTERVALS:
            path = runs / f"hopper_medium-dd_ref_{variant}-s0" / f"eval_n{n}" / "results.json"
            if path.exists():
                row = json.loads(path.read_text())["results"]["dd"]
                rows.setdefault(variant, {})[f"n{n}"] = {k: row[k] for k in KEEP if k in row}
    return {v: {f"n{n}": rows[v][f"n{n}"] for n in INTERVALS if f"n{n}" in rows[v]} for v in VARIANTS if v in rows}


def table(rows: dict, cells: Path = CELLS) -> str:
    lines = ["| model | replan every | episodes | score ± se | episode length | paired vs the model it departs from |",
             "|---|---|---|---|---|---|"]
    for n in INTERVALS:
        ref = reference_cell(n, cells)
        lines.append(f"| `dd_ref` (its cell) | {n} | {len(ref['returns'])} | {ref['score_mean']:.1f} ± "
                     f"{ref['score_se']:.1f} | {ref['episode_length_mean']:.0f} | - |")
        for variant, by_n in rows.items():
            base = rows.get(BASE[variant], {}).get(f"n{n}") if variant in BASE else ref
            if f"n{n}" in by_n:
                row = by_n[f"n{n}"]
                paired = paired_cell(row, base)
                lines.append(f"| `dd_ref` with {VARIANTS[variant]} | {n} | {len(row['returns'])} | {row['score_mean']:.1f} ± "
                             f"{row['score_se']:.1f} | {row['episode_length_mean']:.0f} | {paired} |")
    return "\n".join(lines)


def main() -> dict:
    rows = collect()
    publish("dd_ref_departures_table", table(rows), rows, RESULTS)
    return rows


if __name__ == "__main__":
    main()
