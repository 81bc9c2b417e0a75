"""The README's promises: its quickstart runs, its headline table is the cells' numbers, its size."""
import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _section(title: str) -> str:
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", README, flags=re.S | re.M)
    assert match, f"README.md has no section {title!r}"
    return match.group(1)


def test_readme_is_a_product_page():
    assert len(README) <= 10_000, f"README.md is {len(README)} characters: move details to docs/"
    for title in ("Results", "Install", "The two commands", "Quickstart", "Documentation"):
        _section(title)


def test_headline_table_is_rendered_from_the_cells():
    spec = importlib.util.spec_from_file_location("headline", ROOT / "benchmarks" / "headline.py")
    headline = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(headline)
    table = headline.table()
    assert table in _section("Results")
    for path in re.findall(r"\]\((benchmarks/paper/results/cells/[^)]+)\)", table):
        assert (ROOT / path).is_file(), path


def test_quickstart_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", _section("Quickstart"), flags=re.S)
    assert len(blocks) == 1 and len(blocks[0].splitlines()) <= 20
    exec(compile(blocks[0], "README quickstart", "exec"), {})
    printed = capsys.readouterr().out
    match = re.search(r"return (-?\d+) over (\d+) decisions, ([\d.]+) decisions/s, ([\d.]+) denoiser calls", printed)
    assert match, printed
    assert 1 <= int(match.group(2)) <= 100
    assert float(match.group(3)) > 0 and 1.0 <= float(match.group(4)) <= 20.0
