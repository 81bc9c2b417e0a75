"""Bad inputs against the planners, losses, configs, generators and checkpoints: which are refused
with a clear error, which are not.

    python benchmarks/reliability.py            # prints the table, writes benchmarks/results/reliability.json
    python benchmarks/reliability.py --check    # CI: exit 1 on any unclear or silent case

Each case is a call that must fail; it counts as *clear* when it raises and the message names
what was wrong (a word the case lists), *unclear* when it raises something else, and *silent*
when it is accepted. A fault that must be handled rather than refused (a leftover lock file, a
Ctrl-C mid-write, actions past the env's bounds) counts as *correct* when its call returns True. The files cases damage a dataset, fill a file past ``ulimit -f`` (as a full
disk fails a write) and take a folder another run holds. Data-loss cases (a failed write, a killed generation, a diverged run) are
tests in ``tests/`` (``test_failed_or_killed_overwrite_keeps_the_old_dataset``,
``test_diverged_run_stops_and_keeps_the_last_good_checkpoint``,
``test_failed_write_keeps_previous_checkpoint``); this script covers refusals.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sota-implementations" / "tdp"))

from torchrl_tdp import cli  # noqa: E402
from torchrl_tdp.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from torchrl_tdp.data import Normalizer, SegmentDataset, fit_normalizer, normalizer_from_state  # noqa: E402
from torchrl_tdp.data.generate import main as generate_main  # noqa: E402
from torchrl_tdp.diffusion import DiffusionSchedule, GuideConfig, LevelSampler  # noqa: E402
from torchrl_tdp.files import FolderLock, atomic_write  # noqa: E402
from torchrl_tdp.modules import InverseDynamics, TemporalUnet, ValueNetwork  # noqa: E402
from torchrl_tdp.objectives import InverseDynamicsLoss, TemporalDiffusionLoss, ValueGuideLoss  # noqa: E402
from torchrl_tdp.planners import DecisionDiffuserPlanner, DiffuserPlanner, TemporalDiffusionPlanner  # noqa: E402

OBS, ACT, H, K = 4, 2, 8, 8


def _nets(k: int = K):
    return (TemporalUnet(OBS + ACT, k, dim=8, dim_mults=(1, 2)),
            ValueNetwork(OBS + ACT, k, dim=8, dim_mults=(1, 2), hidden_dim=8))


def _norms():
    return Normalizer(torch.zeros(OBS), torch.ones(OBS)), Normalizer(torch.zeros(ACT), torch.ones(ACT))


def tdp(**kw):
    return TemporalDiffusionPlanner(*_nets(), DiffusionSchedule(K), *_norms(), horizon=H, num_candidates=4, top_m=2, **kw)


def diffuser(**kw):
    return DiffuserPlanner(*_nets(), DiffusionSchedule(K), *_norms(), horizon=H, num_candidates=4, **kw)


def _step(planner, **entries):
    td = TensorDict({"observation": torch.zeros(1, OBS), "is_init": torch.ones(1, 1, dtype=torch.bool),
                     "previous_reward": torch.zeros(1, 1)}, [1])
    nxt = planner(td)["next"].select("planner").clone()
    step = TensorDict({"observation": torch.zeros(1, OBS), "is_init": torch.zeros(1, 1, dtype=torch.bool),
                       "previous_reward": torch.zeros(1, 1)}, [1]).update(nxt)
    for key, value in entries.items():
        step.set(tuple(key.split("/")), value)
    return planner(step)


def _state_without_is_init():
    planner = tdp()
    first = planner(TensorDict({"observation": torch.zeros(1, OBS), "is_init": torch.ones(1, 1, dtype=torch.bool)}, [1]))
    return planner(TensorDict({"observation": torch.zeros(1, OBS), "planner": first["next", "planner"]}, [1]))


def _batch(**entries):
    td = TensorDict({"observation": torch.randn(4, H, OBS), "action": torch.randn(4, H, ACT),
                     "value_target": torch.randn(4, H, 1)}, [4, H])
    for key, value in entries.items():
        td.set(key, value)
    return td


def _loss(**kw):
    return TemporalDiffusionLoss(_nets()[0], K, OBS, ACT, **kw)


def _nan_plans():
    plans = torch.zeros(1, 2, H, OBS + ACT)
    plans[0, 0, 3, 1] = math.nan
    return plans


def _train(tmp: Path, *overrides: str):
    from hydra import compose, initialize_config_dir

    import train

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("config", overrides=[f"run_dir={tmp}", "logger.backend=none", *overrides])
    return train.train(cfg)


def _checkpoint_with(tmp: Path, **changes) -> Path:
    path = tmp / "c.pt"
    save_checkpoint(path, {"step": 1, "config": {}, "obs_dim": 1, "action_dim": 1, "models": {"w": torch.ones(64)},
                           "normalizers": {}, **changes})
    return path


def _flip_bytes(tmp: Path) -> Path:
    path = _checkpoint_with(tmp, models={"w": torch.arange(512.0)})
    raw = bytearray(path.read_bytes())
    at = raw.find(torch.arange(512.0)[100:101].numpy().tobytes())
    raw[at : at + 32] = bytes(b ^ 0xFF for b in raw[at : at + 32])
    path.write_bytes(bytes(raw))
    return path


def cases(tmp: Path) -> list[tuple[str, Callable[[], object], tuple[str, ...] | None]]:
    """``(what, call, words the error must name)``; ``None``: a fault the call must handle."""
    return [
        # planners
        ("TDP threshold NaN", lambda: tdp(threshold=math.nan), ("threshold",)),
        ("TDP gamma NaN", lambda: tdp(gamma=math.nan), ("gamma",)),
        ("TDP gamma 2", lambda: tdp(gamma=2.0), ("gamma",)),
        ("TDP interval 0", lambda: tdp(interval=0), ("interval",)),
        ("TDP kappa > K", lambda: tdp(kappa=K + 1), ("num_steps", "kappa")),
        ("TDP kappa inconsistent with H, K", lambda: tdp(kappa=2), ("num_steps",)),
        ("TDP top_m 0", lambda: tdp(top_m=0), ("top_m",)),
        ("TDP unknown criterion", lambda: tdp(replan="sometimes"), ("criterion",)),
        ("TDP unknown triangular mode", lambda: tdp(triangular="square"), ("triangular",)),
        ("TDP unknown ranking", lambda: tdp(ranking="best"), ("ranking",)),
        ("TDP guide ranking without a guide", lambda: tdp(ranking="guide", guide=None), ("ranking", "guide")),
        ("TDP replan_depth 0", lambda: tdp(replan_depth=0), ("replan_depth",)),
        ("TDP replan_depth past K", lambda: tdp(replan_depth=K), ("depth",)),
        ("TDP replan_stride 0", lambda: tdp(replan_stride=0), ("replan_stride",)),
        ("TDP replan_stride with replan_depth", lambda: tdp(replan_stride=2, replan_depth=2), ("replan_depth", "replan_stride")),
        ("TDP spread_calls not above kappa", lambda: tdp(spread_calls=1), ("spread_calls", "kappa")),
        ("planner clip_denoised 0", lambda: diffuser(clip_denoised=0.0), ("clip_denoised",)),
        ("CDF normalizer fitted on NaN", lambda: fit_normalizer(torch.tensor([[0.0], [math.nan]]), "cdf"), ("NaN",)),
        ("checkpoint normalizer of an unknown kind", lambda: normalizer_from_state({"kind": "minmax"}), ("minmax",)),
        ("guide scale NaN", lambda: GuideConfig(scale=math.nan), ("scale",)),
        ("guide scale negative", lambda: GuideConfig(scale=-1.0), ("scale",)),
        ("guide steps -1", lambda: GuideConfig(n_guide_steps=-1), ("n_guide_steps",)),
        ("Diffuser stride 0", lambda: diffuser(stride=0), ("stride",)),
        ("Diffuser stride > K", lambda: diffuser(stride=100), ("stride",)),
        ("Diffuser interval 0", lambda: diffuser(replan_interval=0), ("replan_interval",)),
        ("Diffuser warm start level > K", lambda: diffuser(warm_start_level=K + 1), ("warm_start_level",)),
        ("K = 16 schedule on a K = 8 net", lambda: DiffuserPlanner(*_nets(), DiffusionSchedule(2 * K), *_norms(), horizon=H,
                                                                   num_candidates=4), ("K = 8",)),
        ("observation of the wrong size", lambda: tdp()(TensorDict({"observation": torch.zeros(1, OBS + 1)}, [1])), ("size",)),
        ("NaN observation", lambda: tdp()(TensorDict({"observation": torch.full((1, OBS), math.nan)}, [1])), ("NaN",)),
        ("NaN previous reward", lambda: _step(tdp(), previous_reward=torch.full((1, 1), math.nan)), ("reward",)),
        ("NaN in the carried plans", lambda: _step(tdp(), **{"planner/plans": _nan_plans()}), ("NaN", "plans")),
        ("state without is_init", _state_without_is_init, ("is_init",)),
        ("carried state of another batch size", lambda: tdp()._read_state(
            TensorDict({"planner": tdp()(TensorDict({"observation": torch.zeros(2, OBS)}, [2]))["next", "planner"]}, [2]), 3),
         ("expected [3",)),
        ("non-initial step without state", lambda: tdp()(TensorDict({"observation": torch.zeros(1, OBS),
                                                                      "is_init": torch.zeros(1, 1, dtype=torch.bool)}, [1])),
         ("make_tensordict_primer",)),
        # losses and layouts
        ("loss on an inconsistent (H, K, kappa)", lambda: _loss(kappa=2)(_batch()), ("num_steps",)),
        ("loss uniform_prob 2", lambda: _loss(uniform_prob=2.0)(_batch()), ("uniform_prob",)),
        ("loss crop_prob -1", lambda: _loss(crop_prob=-1.0)(_batch()), ("crop_prob",)),
        ("loss unknown layout", lambda: _loss(layout="zigzag"), ("layout",)),
        ("loss unknown reduction", lambda: _loss(reduction="max"), ("reduction",)),
        ("loss NaN action", lambda: _loss()(_batch(action=torch.full((4, H, ACT), math.nan))), ("NaN", "action")),
        ("loss observation of the wrong size", lambda: _loss()(_batch(observation=torch.randn(4, H, OBS + 1))),
         ("observation",)),
        ("loss without actions", lambda: _loss()(_batch().exclude("action")), ("action",)),
        ("loss on an empty batch", lambda: _loss()(_batch()[:0]), ("empty",)),
        ("loss on an all-padding batch", lambda: _loss()(_batch(mask=torch.zeros(4, H, dtype=torch.bool))), ("padding",)),
        ("value loss without targets", lambda: ValueGuideLoss(_nets()[1], K, OBS, ACT)(_batch().exclude("value_target")),
         ("value_target",)),
        ("scalar conditioning with mixed layouts", lambda: TemporalDiffusionLoss(
            TemporalUnet(OBS + ACT, K, dim=8, dim_mults=(1, 2), level_conditioning="scalar"), K, OBS, ACT, layout="mixed"),
         ("scalar",)),
        ("layout sampler on odd TDP_Inv horizon", lambda: LevelSampler(7, 8, 2, positions_per_level=2), ("horizon",)),
        # configs (refused before any work)
        ("train.steps=-5", lambda: _train(tmp / "a", "train.steps=-5"), ("train.steps",)),
        ("train.steps=abc", lambda: _train(tmp / "b", "train.steps=abc"), ("train.steps",)),
        ("train.lr=nan", lambda: _train(tmp / "c", "train.lr=nan"), ("train.lr",)),
        ("train.batch_size=0", lambda: _train(tmp / "d", "train.batch_size=0"), ("train.batch_size",)),
        ("train.log_every=0", lambda: _train(tmp / "e", "train.log_every=0"), ("train.log_every",)),
        ("dataset.normalizer=minmax", lambda: _train(tmp / "e2", "dataset.normalizer=minmax"), ("dataset.normalizer",)),
        ("profile.horizon=0", lambda: _train(tmp / "f", "profile.horizon=0"), ("profile.horizon",)),
        ("evaluate.num_envs=0", lambda: _train(tmp / "g", "evaluate.num_envs=0"), ("evaluate.num_envs",)),
        ("evaluate.episodes=0", lambda: _train(tmp / "h", "evaluate.episodes=0"), ("evaluate.episodes",)),
        ("evaluate.planner_max_steps.diffuser=0", lambda: _train(tmp / "h2", "+evaluate.planner_max_steps.diffuser=0"),
         ("evaluate.planner_max_steps.diffuser",)),
        ("evaluate.exploration=greedy", lambda: _train(tmp / "h3", "evaluate.exploration=greedy"), ("evaluate.exploration",)),
        ("misspelled Minari id", lambda: _train(tmp / "i", "dataset.spec=minari:does/not/exist-v0"), ("does/not/exist",)),
        ("unknown dataset source", lambda: _train(tmp / "j", "dataset.spec=hf:foo"), ("spec",)),
        # generators
        ("generate --steps 0", lambda: generate_main(["pointmaze-umaze", "--steps", "0"]), ("--steps",)),
        ("generate --steps -5", lambda: generate_main(["pointmaze-umaze", "--steps", "-5"]), ("--steps",)),
        ("generate --action-noise nan", lambda: generate_main(["pointmaze-umaze", "--action-noise", "nan"]),
         ("--action-noise",)),
        ("profile.value_hidden=0", lambda: _train(tmp / "k", "profile.value_hidden=0"), ("profile.value_hidden",)),
        ("profile.kernel_size=0", lambda: _train(tmp / "l", "profile.kernel_size=0"), ("profile.kernel_size",)),
        ("profile.dim_mults=[]", lambda: _train(tmp / "m", "profile.dim_mults=[]"), ("profile.dim_mults",)),
        ("profile.inverse_context=0", lambda: _train(tmp / "m2", "profile.inverse_context=0"), ("profile.inverse_context",)),
        ("seed=-1", lambda: _train(tmp / "n", "seed=-1"), ("seed",)),
        # planner outputs and the data pipeline
        ("observation 1e30 (non-finite actions)", lambda: tdp()(TensorDict({"observation": torch.full((1, OBS), 1e30)}, [1])),
         ("non-finite",)),
        ("inverse dynamics loss on an empty batch", lambda: _inverse_loss()(_batch()[:0]), ("empty",)),
        ("inverse dynamics loss, input levels of the wrong length", lambda: InverseDynamicsLoss(
            InverseDynamics(OBS, ACT, hidden_dim=8, context=2), OBS, ACT, input_levels=(0, 2), schedule=DiffusionSchedule(K)),
         ("input_levels",)),
        ("inverse dynamics loss, input level above the schedule", lambda: InverseDynamicsLoss(
            InverseDynamics(OBS, ACT, hidden_dim=8), OBS, ACT, input_levels=(0, K + 1), schedule=DiffusionSchedule(K)),
         ("input_levels",)),
        ("inverse dynamics reading 2 later states, plans of 2", lambda: TemporalDiffusionPlanner(
            TemporalUnet(OBS, 2, dim=8, dim_mults=(1, 2)), ValueNetwork(OBS, 2, dim=8, dim_mults=(1, 2), hidden_dim=8),
            DiffusionSchedule(2), *_norms(), horizon=2, num_candidates=4, top_m=2, kappa=2,
            inverse_dynamics=InverseDynamics(OBS, ACT, hidden_dim=8, context=2)), ("horizon",)),
        ("segments of horizon 0", lambda: SegmentDataset(_steps([5, 9]), horizon=0, batch_size=2), ("horizon",)),
        ("segments of batch_size 0", lambda: SegmentDataset(_steps([5, 9]), horizon=4, batch_size=0), ("batch_size",)),
        ("horizon past every episode", lambda: SegmentDataset(_steps([5, 9]), horizon=12, batch_size=2),
         ("longer than every episode",)),
        ("a NaN reward in the data", lambda: SegmentDataset(_steps([5, 9], nan_at=3), horizon=4, batch_size=2),
         ("non-finite",)),
        ("Decision Diffuser on an unconditioned model", lambda: DecisionDiffuserPlanner(
            TemporalUnet(OBS, K, dim=8, dim_mults=(1, 2)), DiffusionSchedule(K), *_norms(), horizon=H,
            inverse_dynamics=InverseDynamics(OBS, ACT, hidden_dim=8), target_return=1.0), ("return-conditioned",)),
        # console scripts
        ("tdp-evaluate --max-steps 0", lambda: cli.evaluate(["hopper_medium-cpu-s0", "--max-steps", "0"]), ("--max-steps",)),
        ("tdp-evaluate --threads 0", lambda: cli.evaluate(["hopper_medium-cpu-s0", "--threads", "0"]), ("--threads",)),
        ("tdp-evaluate --max-steps -5", lambda: cli.evaluate(["hopper_medium-cpu-s0", "--max-steps", "-5"]), ("--max-steps",)),
        # files: damaged datasets, a full disk, a folder another run holds
        ("truncated dataset file", lambda: _damaged_dataset(tmp, "truncate"), ("damaged",)),
        ("dataset folder without data/", lambda: _damaged_dataset(tmp, "no_data"), ("no data/ folder",)),
        ("write past the file size limit", lambda: _write_past_limit(tmp / "big.pt"), ("file size limit",)),
        ("second run into a held folder", lambda: _second_holder(tmp / "held"), ("in use",)),
        # faults that must be handled, not refused (``None``: the call returns True when handled correctly)
        ("lock file naming a live, unrelated pid", lambda: _lock_file_of_a_live_pid(tmp / "stale"), None),
        ("SIGINT during a checkpoint write", lambda: _interrupted_write(tmp / "kept.pt"), None),
        ("zoo planner without an action_spec", _clipped_to_env_bounds, None),
        # checkpoints
        ("checkpoint with flipped bytes", lambda: load_checkpoint(_flip_bytes(tmp)), ("corrupted",)),
        ("checkpoint that is not one", lambda: load_checkpoint(_write(tmp / "x.pt", b"junk")), ("corrupted",)),
        ("missing checkpoint", lambda: load_checkpoint(tmp / "nothing.pt"), ("no checkpoint",)),
    ]


def _inverse_loss():
    return InverseDynamicsLoss(InverseDynamics(OBS, ACT, hidden_dim=8), obs_dim=OBS, action_dim=ACT)


def _steps(lengths: list[int], nan_at: int | None = None) -> TensorDict:
    """Flat step data ``[N]`` of episodes of ``lengths`` (a NaN reward at step ``nan_at``)."""
    episode = torch.cat([torch.full((n,), i) for i, n in enumerate(lengths)])
    reward = torch.ones(len(episode), 1)
    if nan_at is not None:
        reward[nan_at] = math.nan
    return TensorDict({"observation": torch.randn(len(episode), OBS), "action": torch.rand(len(episode), ACT),
                       "episode": episode, "next": {"reward": reward,
                                                    "terminated": torch.zeros(len(episode), 1, dtype=torch.bool)}},
                      [len(episode)])


def _damaged_dataset(tmp: Path, how: str):
    """Load a small PointMaze dataset made under ``tmp`` after damaging it (``truncate`` its HDF5
    file, or remove its ``data/`` folder, as a killed copy leaves it)."""
    import os
    import shutil

    from torchrl_tdp.data import load_offline_data
    from torchrl_tdp.data.generate import generate_pointmaze

    os.environ["MINARI_DATASETS_PATH"] = str(tmp / f"minari_{how}")
    card = generate_pointmaze("umaze", total_steps=200, episode_steps=100, ref_episodes=1, progress=False)
    from minari.storage import get_dataset_path

    folder = get_dataset_path(card["dataset_id"])
    if how == "truncate":
        (h5,) = (folder / "data").glob("*.hdf5")
        h5.write_bytes(h5.read_bytes()[:1000])
    else:
        shutil.rmtree(folder / "data")
    return load_offline_data(f"minari:{card['dataset_id']}")


def _write_past_limit(path: Path):
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, hard))  # ulimit -f: as a full disk, the write fails mid-file
    try:
        return atomic_write(path, bytes(10_000))
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))


def _second_holder(folder: Path):
    with FolderLock(folder, "training run"):
        with FolderLock(folder, "training run"):
            return None


def _lock_file_of_a_live_pid(folder: Path) -> bool:
    """A lock file left naming a live process that holds nothing (this one's parent) is no lock."""
    import os

    folder.mkdir(parents=True)
    (folder / ".lock").write_text(str(os.getppid()))
    with FolderLock(folder, "training run"):
        return True


def _interrupted_write(path: Path) -> bool:
    """Ctrl-C (KeyboardInterrupt) in the middle of a write keeps the previous file and no temporary."""
    import os
    from unittest import mock

    atomic_write(path, b"previous")
    with mock.patch.object(os, "fsync", side_effect=KeyboardInterrupt):
        try:
            atomic_write(path, b"next")
        except KeyboardInterrupt:
            pass
    return path.read_bytes() == b"previous" and sorted(p.name for p in path.parent.iterdir() if p.name.startswith(".kept")) == []


def _clipped_to_env_bounds() -> bool:
    """``load_planner`` without an ``action_spec`` (as ``tdp-evaluate`` builds it) clips to the env's bounds."""
    from torchrl_tdp import load_planner
    from torchrl_tdp.zoo import zoo_checkpoint

    planner = load_planner(zoo_checkpoint("hopper_medium-cpu-s0"), "tdp")
    td = TensorDict({"observation": torch.randn(8, 11) * 5, "is_init": torch.ones(8, 1, dtype=torch.bool),
                     "previous_reward": torch.zeros(8, 1)}, [8])
    return float(planner(td)["action"].abs().max()) <= 1.0


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def classify(call: Callable[[], object], words: tuple[str, ...] | None, capture) -> tuple[str, str]:
    if words is None:  # a fault to handle: "correct" when the call says it was handled
        try:
            handled = call()
        except Exception as err:  # noqa: BLE001
            return "unclear", f"{type(err).__name__}: {err}"[:160]
        return ("correct", "handled") if handled is True else ("silent", "not handled")
    try:
        call()
    except SystemExit:  # argparse: the message went to stderr
        message = capture()
    except Exception as err:  # noqa: BLE001 - classifying every failure is the point
        message = f"{type(err).__name__}: {err}"
    else:
        return "silent", "accepted"
    clear = any(w.lower() in message.lower() for w in words)
    return ("clear" if clear else "unclear"), message.splitlines()[-1][:160] if message else ""


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "reliability.json")
    parser.add_argument("--check", action="store_true", help="exit 1 if any case is unclear or silent (CI)")
    args = parser.parse_args(argv)
    import contextlib
    import io

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for what, call, words in cases(Path(tmp)):
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                verdict, message = classify(call, words, err.getvalue)
            rows.append({"case": what, "verdict": verdict, "message": message})
            print(f"{verdict:8s} {what}: {message}")
    counts = {v: sum(r["verdict"] == v for r in rows) for v in ("clear", "correct", "unclear", "silent")}
    print(f"\n{len(rows)} inputs tried: {counts['clear']} clear errors, {counts['correct']} handled correctly, "
          f"{counts['unclear']} unclear, {counts['silent']} silent")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"counts": counts, "cases": rows}, indent=2))
    if args.check and (counts["unclear"] or counts["silent"]):
        raise SystemExit(f"{counts['unclear']} unclear and {counts['silent']} silent cases")
    return counts


if __name__ == "__main__":
    main()
