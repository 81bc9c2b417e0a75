"""Score vs training steps of one run: train to each step count, evaluate, plot.

    python benchmarks/learning_curve.py --run-dir runs/curve --steps 1000 2000 4000 6000 \
        -- task=pointmaze_umaze profile=cpu

Trains (resuming) ``train.py`` up to each ``--steps`` value in one run directory, evaluates the
checkpoint of that step with ``evaluate.py`` (the planners of ``evaluate.planners``, the same
evaluation seeds at every point) into ``<run-dir>/curve/step_<n>/``, and appends the point to
``<run-dir>/curve/curve.json`` as soon as it exists: a killed run resumes at the first missing
point. Renders ``curve.png`` (score ± se per planner vs steps) and ``curve.md``. Hydra overrides
after ``--`` go to both scripts.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "sota-implementations" / "tdp"


def _run(script: str, overrides: list[str]) -> None:
    subprocess.run([sys.executable, str(RECIPES / script), *overrides], check=True, env=os.environ)


def _planners_and_key(points: list[dict]) -> tuple[list[str], str]:
    """The planners of the curve and the metric it shows (normalized score when there is one)."""
    names = list(points[0]["results"])
    return names, "score_mean" if "score_mean" in points[0]["results"][names[0]] else "return_mean"


def plot_curve(path: Path, points: list[dict]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    names, key = _planners_and_key(points)
    for name in names:
        steps = [p["step"] for p in points]
        mean = [p["results"][name][key] for p in points]
        se = [p["results"][name][key.replace("mean", "se")] for p in points]
        ax.errorbar(steps, mean, yerr=se, marker="o", capsize=3, label=name)
    ax.set_xlabel("training steps")
    ax.set_ylabel("normalized score" if key == "score_mean" else "return")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def table(points: list[dict]) -> str:
    names, key = _planners_and_key(points)
    lines = ["| steps | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for p in points:
        cells = [f"{p['results'][n][key]:.1f} ± {p['results'][n][key.replace('mean', 'se')]:.1f}" for n in names]
        lines.append(f"| {p['step']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> list[dict]:
    argv = sys.argv[1:] if argv is None else argv
    overrides = argv[argv.index("--") + 1:] if "--" in argv else []
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-dir", type=Path, required=True)
    parser.add_argument("--steps", type=int, nargs="+", required=True)
    args = parser.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    if sorted(args.steps) != args.steps or len(set(args.steps)) != len(args.steps) or args.steps[0] < 1:
        parser.error(f"--steps must be increasing positive step counts, got {args.steps}")
    out = args.run_dir / "curve"
    out.mkdir(parents=True, exist_ok=True)
    curve_file = out / "curve.json"
    points = json.loads(curve_file.read_text()) if curve_file.exists() else []
    done = {p["step"] for p in points}
    for step in args.steps:
        if step in done:
            continue
        _run("train.py", [f"run_dir={args.run_dir}", f"train.steps={step}", *overrides])
        eval_dir = out / f"step_{step}"
        _run("evaluate.py", [f"run_dir={args.run_dir}", f"evaluate.out_dir={eval_dir}", *overrides])
        results = json.loads((eval_dir / "results.json").read_text())
        if results["step"] != step:
            raise RuntimeError(f"{eval_dir} evaluated step {results['step']}, expected {step}")
        points.append({"step": step, "results": results["results"]})
        points.sort(key=lambda p: p["step"])
        tmp = curve_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(points, indent=2))
        tmp.replace(curve_file)
        print(f"[curve] step {step}: " + ", ".join(
            f"{k} {r.get('score_mean', r['return_mean']):.1f}" for k, r in results["results"].items()))
    (out / "curve.md").write_text(table(points) + "\n")
    print(table(points))
    print(f"[curve] plot: {plot_curve(out / 'curve.png', points)}")
    return points


if __name__ == "__main__":
    main()
