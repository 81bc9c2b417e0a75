"""Plot the scalars that training runs logged with the CSV logger, runs side by side.

    python benchmarks/training_logs.py --run torchrl=runs/cql/torchrl --run per_state=runs/cql/per_state \
        --keys train/q_data train/q_policy train/loss_qvalue eval/score_mean --out benchmarks/results/cql_penalty

Reads ``<run_dir>/csv/<experiment>/scalars/<key>.csv`` (lines ``step,value``, as torchrl's
``CSVLogger`` writes them) for each ``--run label=run_dir`` and each ``--keys`` entry, and writes
``<out>.csv`` (``run,key,step,value``, every point) and ``<out>.png`` (one panel per key, one line
per run). A key a run did not log is left out of its panel, and named on stdout.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path


def read_scalar(run_dir: Path, key: str) -> list[tuple[int, float]]:
    """The ``(step, value)`` points of ``key`` in ``run_dir``'s CSV logs, by step; ``[]`` if never logged."""
    files = sorted(Path(run_dir).glob(f"csv/*/scalars/{key}.csv"))
    if len(files) > 1:
        raise ValueError(f"{run_dir} holds {len(files)} CSV experiments logging {key} ({[str(f) for f in files]}): "
                         "point --run at one run directory per experiment")
    if not files:
        return []
    points = {}
    for line in files[0].read_text().split():
        step, value = line.split(",")[:2]
        points[int(float(step))] = float(value)  # a resumed run may log a step again: the last one wins
    return sorted(points.items())


def collect(runs: dict[str, Path], keys: list[str]) -> dict[str, dict[str, list[tuple[int, float]]]]:
    """``key -> run label -> points`` for every run that logged the key."""
    out = {}
    for key in keys:
        out[key] = {label: points for label, run_dir in runs.items() if (points := read_scalar(run_dir, key))}
    return out


def write_csv(path: Path, series: dict[str, dict[str, list[tuple[int, float]]]]) -> Path:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["run", "key", "step", "value"])
        for key, by_run in series.items():
            for label, points in by_run.items():
                writer.writerows([label, key, step, value] for step, value in points)
    return path


def plot(path: Path, series: dict[str, dict[str, list[tuple[int, float]]]]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(label for by_run in series.values() for label in by_run))
    colors = {label: f"C{i}" for i, label in enumerate(labels)}  # a run keeps its colour in every panel
    fig, axes = plt.subplots(1, len(series), figsize=(4.0 * len(series), 3.6), squeeze=False)
    for ax, (key, by_run) in zip(axes[0], series.items()):
        for label, points in by_run.items():
            steps, values = zip(*points)
            ax.plot(steps, values, marker="o" if len(points) < 30 else None, markersize=3, label=label,
                    color=colors[label])
        ax.set_title(key)
        ax.set_xlabel("training steps")
        ax.grid(alpha=0.3)
    handles = [plt.Line2D([], [], color=colors[label], label=label) for label in labels]
    if handles:  # one legend under the panels, where it hides no point
        fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.1 if handles else 0, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _run_arg(text: str) -> tuple[str, Path]:
    label, sep, run_dir = text.partition("=")
    if not sep or not label or not run_dir:
        raise argparse.ArgumentTypeError(f"--run {text!r}: expected label=run_dir")
    if not Path(run_dir).is_dir():
        raise argparse.ArgumentTypeError(f"--run {text!r}: {run_dir} is not a directory")
    return label, Path(run_dir)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=_run_arg, action="append", required=True, help="label=run_dir (repeat)")
    parser.add_argument("--keys", nargs="+", required=True, help="logged scalar names, e.g. train/q_data")
    parser.add_argument("--out", type=Path, required=True, help="path stem of the .csv and .png written")
    args = parser.parse_args(argv)
    runs = dict(args.run)
    if len(runs) != len(args.run):
        parser.error("--run labels must differ")
    series = collect(runs, args.keys)
    for key, by_run in series.items():
        for label in sorted(set(runs) - set(by_run)):
            print(f"[logs] {label} logged no {key}")
    if not any(series.values()):
        parser.error(f"none of the runs logged any of {args.keys} (CSV logs: logger.backend=csv)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    print(f"[logs] {write_csv(args.out.with_suffix('.csv'), series)}, {plot(args.out.with_suffix('.png'), series)}")
    return series


if __name__ == "__main__":
    main()
