"""The paper reproduction harness: one command per table or figure.

    python benchmarks/paper/run.py table1 --tasks hopper_medium      # train what is missing, evaluate, render
    python benchmarks/paper/run.py fig3 --seeds 0                    # Fig. 3 / 4 on the Hopper tasks
    python benchmarks/paper/run.py all --render-only                 # re-render every table from the cells
    python benchmarks/paper/run.py zoo                               # commit-ready zoo/ of the models behind the cells
    python benchmarks/paper/run.py table1 --dry-run                  # list the missing cells and their commands
    python benchmarks/paper/run.py table1 --methods tdp bc iql       # only some methods' cells, in this order

Tables: table1 (Table 1 / 3: scores and decisions/s), fig3 (Fig. 3 / 4: fixed replanning
intervals), table2 (candidate selection), fig5 (value vs state criterion), table4 (WS / TWS /
DDIM step sweeps), temperature (not in the paper: the planners at lower sampling temperatures,
beside BC), model_size (not in the paper: the planners on a U-Net twice as wide, beside BC). The protocol (steps, seeds, episodes, calibration) is
``benchmarks/paper/protocol.yaml``. Each finished cell is written to
``benchmarks/paper/results/cells/`` at once (a killed run resumes at the first missing cell);
the tables go to ``benchmarks/paper/results/<table>.md`` with the figures beside them. Two
processes may run side by side (e.g. one per task, one thread each): a cell or model another
process is computing is skipped and left to it.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from harness import ROOT, TABLES, Runner, load_protocol, read_cell, select_methods, table_cells, update_zoo  # noqa: E402
from render import render  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("table", choices=[*TABLES, "all", "zoo"],
                        help="a table or figure, all of them, or zoo: add the models behind finished cells to zoo/")
    parser.add_argument("--tasks", nargs="+", help="only these tasks (default: the table's own)")
    parser.add_argument("--seeds", nargs="+", type=int, help="only these training seeds (default: the protocol's)")
    parser.add_argument("--methods", nargs="+", help="only the cells of these methods (a sweep's cells: its name "
                        "before '@', e.g. diffuser, tdp_fixed, warm_start; one point: its cell name, e.g. diffuser@n=16), "
                        "run in the order named")
    parser.add_argument("--render-only", action="store_true", help="render the tables from the finished cells")
    parser.add_argument("--dry-run", action="store_true", help="print the missing cells' commands, run nothing")
    parser.add_argument("--protocol", type=Path, help="another protocol file (default: benchmarks/paper/protocol.yaml)")
    args = parser.parse_args(argv)
    os.environ.setdefault("MINARI_DATASETS_PATH", str(ROOT / ".minari"))  # where `make` keeps the datasets made here
    protocol = load_protocol(args.protocol) if args.protocol else load_protocol()
    if args.table == "zoo":
        print(f"[paper] zoo: {', '.join(update_zoo(protocol)) or 'no finished planner cells'}")
        return 0
    tables = list(TABLES) if args.table == "all" else [args.table]
    for name in args.tasks or []:
        if not any(name in protocol["tables"][t]["tasks"] for t in tables):
            parser.error(f"task {name!r} is in none of {tables}' task lists")
    if args.methods:
        every_cell = [c for table in tables for c in table_cells(protocol, table)]
        unknown = [m for m in args.methods if not select_methods(every_cell, [m])]
        if unknown:
            parser.error(f"--methods {unknown} name no cell of {tables}")
    skipped = 0
    for table in tables:
        tasks = [t for t in args.tasks if t in protocol["tables"][table]["tasks"]] if args.tasks else None
        if tasks == []:
            continue
        if not args.render_only:
            cells = table_cells(protocol, table, tasks, args.seeds)
            if args.methods:
                cells = select_methods(cells, args.methods)
            runner = Runner(protocol, dry_run=args.dry_run)
            missing = [c for c in cells if read_cell(c) is None]  # missing, or stale: replaced
            print(f"[paper] {table}: {len(cells) - len(missing)} of {len(cells)} cells done")
            done, busy, failed = runner.run(missing)
            skipped += busy + failed
            if args.dry_run:
                for command in runner.commands:
                    print("  " + " ".join(command[1:]))
                continue
        print(f"[paper] {table}: {render(protocol, table)}")
    return 1 if skipped else 0


if __name__ == "__main__":
    sys.exit(main())
