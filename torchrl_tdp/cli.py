"""Console entry points (package code, so they work from any install): ``tdp-generate`` makes the
datasets of this project; ``tdp-evaluate`` runs a planner of a zoo model (or any checkpoint) on
its dataset's env. The train / evaluate / demo recipes are scripts of a source checkout, as
TorchRL's own are: ``python sota-implementations/tdp/train.py``."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any, Callable


def one_line_errors(prog: str, entry: Callable[[list[str]], Any], argv: list[str] | None = None) -> Any:
    """Run ``entry(argv)`` and end an error in one line on stderr (its type, message and fix) with
    exit status 1; ``--debug`` in ``argv`` or ``TDP_DEBUG=1`` shows the traceback instead."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("TDP_DEBUG", "") not in ("", "0")
    argv = [a for a in argv if a != "--debug"]
    try:
        return entry(argv)
    except Exception as err:  # noqa: BLE001  (every error: the point is one readable line)
        if debug:
            raise
        print(f"{prog}: error: {type(err).__name__}: {err} (--debug or TDP_DEBUG=1 shows the traceback)",
              file=sys.stderr)
        raise SystemExit(1) from None


def generate(argv: list[str] | None = None) -> None:
    """``tdp-generate NAME``: make a dataset here (``python -m torchrl_tdp.data.generate --help``).
    Returns nothing, so the console script exits 0 (the card is printed)."""
    from torchrl_tdp.data.generate import main

    one_line_errors("tdp-generate", main, argv)


def evaluate(argv: list[str] | None = None) -> None:
    """``tdp-evaluate MODEL``: roll a zoo model's planner out on its env (``--help`` for the options).
    Returns nothing, so the console script exits 0 (the result is printed; :func:`evaluate_model`
    returns it)."""
    one_line_errors("tdp-evaluate", evaluate_model, argv)


def evaluate_model(argv: list[str] | None = None) -> dict[str, Any]:
    """``tdp-evaluate MODEL``: MODEL is a zoo name (``zoo/manifest.json``) or a checkpoint path.
    ``--cell NAME`` takes the planner and settings a zoo model's cell was evaluated with (e.g.
    Table 1's ``tdp`` with its calibrated threshold), so the same seeds give the same episodes."""
    parser = argparse.ArgumentParser(prog="tdp-evaluate", description=evaluate_model.__doc__)
    parser.add_argument("model", help="a zoo model name or a checkpoint path")
    parser.add_argument("--cell", help="a zoo model's cell (its planner and overrides), e.g. tdp")
    parser.add_argument("--planner", default="tdp", help="a planner of the checkpoint's config (default tdp)")
    parser.add_argument("--set", nargs="*", default=[], metavar="planners.P.KEY=VALUE", help="planner settings")
    parser.add_argument("--episodes", type=int, default=15)
    parser.add_argument("--num-envs", type=int, default=5)
    parser.add_argument("--seed", type=int, default=None, help="evaluation seed (default: the cell's, else 0)")
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--zoo", type=Path, default=None, help="the zoo folder (default: $TORCHRL_TDP_ZOO, else the checkout's zoo/)")
    args = parser.parse_args(argv)
    import torch

    from torchrl_tdp.envs import close_env, env_from_spec, make_env
    from torchrl_tdp.evaluation import evaluate_planner
    from torchrl_tdp.loading import load_planner
    from torchrl_tdp.zoo import planner_overrides, zoo_cell, zoo_checkpoint

    zoo_dir = args.zoo
    path = Path(args.model)
    planner_name, overrides = args.planner, list(args.set)
    if not path.is_file():
        try:
            path = zoo_checkpoint(args.model, zoo_dir)
            cell = zoo_cell(args.model, args.cell, zoo_dir) if args.cell else None
        except (FileNotFoundError, KeyError) as err:
            parser.error(err.args[0])
        if cell is not None:
            planner_name = cell["planner"]
            overrides = [*cell["overrides"], *overrides]
            args.seed = cell["seed"] if args.seed is None else args.seed
    elif args.cell:
        parser.error("--cell needs a zoo model name, not a checkpoint path")
    for flag in ("episodes", "num_envs", "threads", "max_steps"):
        value = getattr(args, flag)
        if value is not None and value < 1:
            parser.error(f"--{flag.replace('_', '-')} must be >= 1, got {value}")
    torch.set_num_threads(args.threads)
    planner = load_planner(path, planner_name, **planner_overrides(overrides, planner_name))
    env_id, kwargs = env_from_spec(planner.eval_env_spec)
    max_steps = args.max_steps or kwargs.get("max_episode_steps") or 1000
    kwargs["max_episode_steps"] = max_steps
    env = make_env(env_id, kwargs, num_envs=min(args.num_envs, args.episodes), primer_from=planner,
                   observation_keys=planner.observation_keys)
    result = evaluate_planner(env, planner, args.episodes, max_steps, planner.ref_scores, seed=args.seed or 0,
                              progress=f"evaluate {planner_name}")
    close_env(env)
    score = f"score {result['score_mean']:.1f} ± {result['score_se']:.1f}, " if "score_mean" in result else ""
    print(f"[tdp-evaluate] {args.model} {planner_name}: {score}return {result['return_mean']:.1f} over "
          f"{result['episodes']} episodes, {result['decisions_per_s']:.1f} decisions/s")
    print(json.dumps({k: v for k, v in result.items() if k != "returns"}, indent=2))
    return result
