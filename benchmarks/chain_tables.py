"""What the tables of the benchmark chains (``*_table.py``) share: the paired-difference cell and the
publishing of a table with its JSON."""
from __future__ import annotations

import json
from pathlib import Path

from torchrl_tdp.evaluation import paired_difference


def paired_cell(row: dict | None, base: dict | None) -> str:
    """``"+d ± se"``: ``row``'s per-episode returns less ``base``'s on the same episodes, normalized; ``"-"``
    when either is missing."""
    if row is None or base is None:
        return "-"
    return "{:+.1f} ± {:.1f}".format(*paired_difference(row, base))


def publish(name: str, table: str, payload: dict, path: Path) -> None:
    """Print ``table``, write ``payload`` as JSON to ``path`` and say where."""
    print(table)
    path.write_text(json.dumps(payload, indent=1))
    print(f"[{name}] {path}")
