"""The README's headline table, rendered from the harness's Table 1 cells (training seed 0).

    python benchmarks/headline.py            # prints the table's markdown
    python benchmarks/headline.py --check    # exits 1 if README.md does not hold it as printed

Each cell is a method's normalized score (mean ± standard error over the same 15 evaluation
episodes) and decisions/s on one task, linked to the JSON file of ``benchmarks/paper/results/cells/``
that holds it, with its command, commit and date. TDP, Diffuser and the unguided controls run on
one model per task; Decision Diffuser on a return-conditioned model of the same data.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CELLS = ROOT / "benchmarks" / "paper" / "results" / "cells"
TASKS = {"hopper_medium": "Hopper medium", "pointmaze_umaze": "PointMaze UMaze"}
METHODS = {
    "tdp": "TDP",
    "diffuser": "Diffuser (replans every step)",
    "dd": "Decision Diffuser",
    "bc": "BC (torchrl `BCLoss`)",
    "tdp_unguided": "control: TDP without guidance",
    "tdp_bc": "control: one unguided sample (M = 1)",
    "data": "the data (Hopper: its episodes; PointMaze: its controller)",
}


def cell(task: str, method: str, seed: int = 0) -> tuple[dict, str]:
    """A cell's result and its path relative to the repository root."""
    path = CELLS / task / f"s{seed}" / f"{method}.json"
    if not path.is_file():
        raise FileNotFoundError(f"no cell {path.relative_to(ROOT)}: run benchmarks/paper/run.py table1 --tasks {task}")
    return json.loads(path.read_text())["result"], str(path.relative_to(ROOT))


def table() -> str:
    """The headline table's markdown lines."""
    header = "| method | " + " | ".join(f"{name}: score | decisions/s" for name in TASKS.values()) + " |"
    lines = [header, "|---|" + "---|---|" * len(TASKS)]
    for method, label in METHODS.items():
        row = [label]
        for task in TASKS:
            result, path = cell(task, method)
            row.append(f"[{result['score_mean']:.1f} ± {result['score_se']:.1f}]({path})")
            speed = result.get("decisions_per_s")
            row.append("-" if speed is None else f"{speed:.1f}")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="check README.md holds the table as rendered")
    args = parser.parse_args()
    rendered = table()
    if not args.check:
        print(rendered)
        return
    if rendered not in (ROOT / "README.md").read_text():
        sys.exit("README.md's headline table differs from the cells: paste the output of benchmarks/headline.py")
    print("README.md's headline table matches the cells")


if __name__ == "__main__":
    main()
