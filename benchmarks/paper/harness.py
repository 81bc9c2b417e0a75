"""The cells of the paper reproduction: what each table needs, how a cell is run, where it lands.

A cell is one evaluated number: a method (a planner on a trained model, a torchrl baseline, or
the dataset itself) on one task and training seed, possibly with a sweep value. Each finished
cell is written at once, atomically, to ``benchmarks/paper/results/cells/<task>/s<seed>/<name>.json``
(result, command, commit, date), so a killed run resumes at the first missing cell. A planner
cell records its model's training steps; once the protocol trains that task's models longer, the
cell is stale: it is not shown and the next run replaces it. A cell
being computed holds a lock file; a second harness process skips it and takes the next one,
so two processes can share one table. Models are trained (or resumed) on demand in
``runs/paper/<task>-<profile>-s<seed>``; one the zoo holds at the protocol's steps is evaluated
from there instead, unless training it was started here.
"""
from __future__ import annotations

import datetime
import functools
import json
import math
import os
import shlex
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from filelock import FileLock, Timeout

from torchrl_tdp.evaluation import CRITERION_QUANTILES, standard_error
from torchrl_tdp.files import FolderLock, write_json_atomic

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
RUNS = ROOT / "runs" / "paper"
FIG3_DD = ("dd", "dd_ref")  # Fig. 3's Decision Diffusers: the shared-model variant and the reference settings
TABLES = ("table1", "fig3", "table2", "fig5", "table4", "temperature", "model_size", "refine_depth")


def load_protocol(path: Path = HERE / "protocol.yaml") -> dict[str, Any]:
    protocol = yaml.safe_load(path.read_text())
    wanted = set(protocol["calibration"]["quantiles"]) | {protocol["calibration"]["main_quantile"]}
    if not wanted <= set(CRITERION_QUANTILES):
        raise ValueError(f"protocol calibration quantiles {sorted(wanted)} must be among those evaluations report: "
                         f"{CRITERION_QUANTILES}")
    return protocol


def load_paper_numbers(path: Path = HERE / "paper_numbers.yaml") -> dict[str, Any]:
    return yaml.safe_load(path.read_text())


@dataclass(frozen=True)
class Cell:
    """One number of a table. ``name`` is the method, with ``@variant`` for a sweep point.

    ``planner`` + ``profile``: evaluate ``planner`` of the entry config ``configs/<config>.yaml`` on the
    model of (``task``, ``profile``, ``seed``), trained with the same entry config, with hydra ``overrides``; ``calibrated``: the criterion whose
    calibrated threshold it gets (``quantile``: which one). ``algo``: a torchrl baseline.
    ``data``: the dataset's own returns. ``calibrate``: a calibration run of that criterion.
    ``calibration_overrides``: planner overrides the calibration run shares with the cell (its threshold
    then comes from rollouts of that setting, not the default's).
    ``steps``: the training steps a planner cell's model must have (``None``: any).
    ``checkpoints``: how many of a baseline's last actor checkpoints its score averages.
    ``inverse_context``: a states-only planner cell evaluates its model with the inverse dynamics retrained to read
    that many later states (``benchmarks/retrain_inverse.py``; ``None``: the model's own).
    """

    task: str
    seed: int
    name: str
    profile: str | None = None
    planner: str | None = None
    overrides: tuple[str, ...] = ()
    calibrated: str | None = None
    quantile: float | None = None
    algo: str | None = None
    data: bool = False
    calibrate: str | None = None
    calibration_overrides: tuple[str, ...] = ()
    steps: int | None = None
    checkpoints: int | None = None
    config: str = "config"
    inverse_context: int | None = None

    @property
    def id(self) -> str:
        return f"{self.task}/s{self.seed}/{self.name}"

    @property
    def path(self) -> Path:
        return RESULTS / "cells" / f"{self.id}.json"

    def dependencies(self) -> list[Cell]:
        if self.calibrated is None:
            return []
        return [calibration_cell(self.task, self.seed, self.profile, self.calibrated, self.steps,
                                 self.calibration_overrides, self.inverse_context)]


def calibration_cell(task: str, seed: int, profile: str, criterion: str, steps: int | None = None,
                     overrides: tuple[str, ...] = (), inverse_context: int | None = None) -> Cell:
    """The calibration run of ``criterion`` on the model of (``task``, ``profile``, ``seed``), with the planner
    ``overrides`` of the setting it calibrates (named by their last keys: ``calibration-cpu-value@refine_depth=4``)
    and, with ``inverse_context``, the model's inverse dynamics retrained at that context (``@inverse_context=2``)."""
    variant = ",".join([o.rpartition(".")[2] for o in overrides]
                       + ([f"inverse_context={inverse_context}"] if inverse_context else []))
    return Cell(task, seed, f"calibration-{profile}-{criterion}" + (f"@{variant}" if variant else ""), profile=profile,
                planner="tdp", overrides=tuple(overrides), calibrate=criterion, steps=steps,
                inverse_context=inverse_context)


def planner_steps(protocol: dict, task: str) -> int:
    """The training steps of ``task``'s planner models: ``train.planner_steps[task]``, else its ``default``."""
    steps = protocol["train"]["planner_steps"]
    return int(steps.get(task, steps["default"]))


def method_cell(protocol: dict, task: str, seed: int, method: str, name: str | None = None,
                overrides: tuple[str, ...] = (), **changes) -> Cell:
    """The cell of ``protocol.methods[method]`` (``name``/``overrides``/fields changed for a sweep)."""
    spec = protocol["methods"][method]
    cell = Cell(task, seed, name or method, profile=spec.get("profile"), planner=spec.get("planner"),
                calibrated=spec.get("calibrated"), algo=spec.get("algo"), data=bool(spec.get("data")),
                quantile=protocol["calibration"]["main_quantile"] if spec.get("calibrated") else None,
                steps=planner_steps(protocol, task) if spec.get("profile") else None,
                checkpoints=protocol["evaluate"]["baseline_checkpoints"] if spec.get("algo") else None,
                config=spec.get("config", "config"), inverse_context=spec.get("inverse_context"))
    fields = {**asdict(cell), "overrides": (*spec.get("overrides", ()), *overrides), **changes}
    return Cell(**fields)


def seeds_for(protocol: dict, task: str, table: str) -> list[int]:
    """Training seeds of ``task`` in ``table``: table1 uses every seed, a table naming its own ``seed`` that one,
    the others the first."""
    seeds = protocol["seeds"].get(task, protocol["seeds"]["default"])
    if table == "table1":
        return list(seeds)
    own = protocol["tables"][table].get("seed")
    return [own] if own is not None else list(seeds[:1])


def table_cells(protocol: dict, table: str, tasks: list[str] | None = None,
                seeds: list[int] | None = None) -> list[Cell]:
    """Every cell ``table`` shows, for its tasks (or ``tasks``) and seeds (or ``seeds``)."""
    spec = protocol["tables"][table]
    cells: list[Cell] = []
    for task in tasks or spec["tasks"]:
        for seed in seeds if seeds is not None else seeds_for(protocol, task, table):
            cells.extend(_cells_of(protocol, table, spec, task, seed))
    return cells


def _cells_of(protocol: dict, table: str, spec: dict, task: str, seed: int) -> list[Cell]:
    def cell(method, name=None, overrides=(), **changes):
        return method_cell(protocol, task, seed, method, name, tuple(overrides), **changes)

    def at_temperatures(method):  # the method's cell and its cells at each of the table's noise scales
        planner = protocol["methods"][method]["planner"]
        return [cell(method), *(cell(method, temperature_name(method, scale), [f"planners.{planner}.noise_scale={scale}"])
                                for scale in spec["noise_scales"])]

    if table == "table1":
        return [cell(m) for m in spec["methods"]]
    if table == "fig3":
        out = [cell("tdp")]
        for n in spec["intervals"]:
            if n == 1:  # replanning every step is Table 1's Diffuser and DDs
                out += [cell("diffuser"), *(cell(dd) for dd in FIG3_DD)]
            else:
                out += [cell("diffuser", fig3_name("diffuser", n), [f"planners.diffuser_interval.replan_interval={n}"],
                             planner="diffuser_interval"),
                        *(cell(dd, fig3_name(dd, n), [f"planners.dd.replan_interval={n}"]) for dd in FIG3_DD)]
            out.append(cell("tdp", fig3_name("tdp_fixed", n), ["planners.tdp.replan=interval", f"planners.tdp.interval={n}"],
                            calibrated=None, quantile=None))
        return out
    if table == "table2":
        num_candidates = _profile("cpu")["num_candidates"]
        return [cell("tdp"), cell("tdp", "tdp_all", [f"planners.tdp.top_m={num_candidates}"]),
                cell("tdp", "tdp_best", ["planners.tdp.top_m=1"])]
    if table == "fig5":  # the control: refinement only, the plan of each episode's first step never replaced
        out = [cell("tdp", NO_REPLAN, ["planners.tdp.threshold=inf"], calibrated=None, quantile=None)]
        for criterion in ("value", "state"):
            for q in protocol["calibration"]["quantiles"]:
                name = fig5_name(protocol, criterion, q)
                if name == "tdp":
                    out.append(cell("tdp"))
                    continue
                out.append(cell("tdp", name, [f"planners.tdp.replan={criterion}"], calibrated=criterion, quantile=q))
        return out
    if table == "table4":  # the sweeps' cells cheapest first: denoising calls per decision, ascending
        sweep = [cell("diffuser", f"{method}@k={level}", [f"planners.{method}.warm_start_level={level}"], planner=method)
                 for level in spec["warm_start_levels"] for method in ("warm_start", "tree_warm_start")]
        sweep += [cell("diffuser", f"ddim@stride={stride}", [f"planners.ddim.stride={stride}"], planner="ddim")
                  for stride in spec["ddim_strides"]]
        return [cell("diffuser"), cell("tdp"), *sorted(sweep, key=lambda c: sweep_calls(protocol, c.name))]
    if table == "temperature":  # each planner at its sampling temperatures, beside the BC rows
        return [cell(m) for m in spec["baselines"]] + [c for m in spec["methods"] for c in at_temperatures(m)]
    if table == "model_size":  # each planner on the cpu model and on the wider one, at each temperature, beside BC
        return [cell(m) for m in spec["baselines"]] + [c for pair in spec["widths"].items() for m in pair
                                                       for c in at_temperatures(m)]
    if table == "refine_depth":  # each planner at the paper's refinement and re-noised d levels first, beside BC
        out = [cell(m) for m in spec["baselines"]]
        for method in spec["methods"]:
            out.append(cell(method))
            for depth in spec["depths"]:
                setting = (f"planners.{protocol['methods'][method]['planner']}.refine_depth={depth}",)
                out.append(cell(method, depth_name(method, depth), setting, calibration_overrides=setting))
        return out
    raise ValueError(f"unknown table {table!r}: expected one of {TABLES}")


TABLE4_SWEEPS = {"warm_start": "k", "tree_warm_start": "k", "ddim": "stride"}  # method -> its swept setting


def sweep_calls(protocol: dict, name: str) -> int | None:
    """Denoising calls per decision of Table 4's sweep point ``name`` (``warm_start@k=5``: 5;
    ``ddim@stride=4``: ceil(K / 4)); ``None`` for any other cell."""
    method, _, setting = name.partition("@")
    if method not in TABLE4_SWEEPS or not setting:
        return None
    value = int(setting.split("=")[1])
    return math.ceil(_profile("cpu")["num_steps"] / value) if method == "ddim" else value


def decided_without(protocol: dict, cell: Cell) -> str | None:
    """Why Table 4's sweep point ``cell`` need not run, or ``None``: a point of its method with
    fewer denoising calls already keeps ``keep`` of Diffuser's score, so the cheapest point
    that keeps it is found (the sweeps run cheapest first)."""
    calls = sweep_calls(protocol, cell.name)
    diffuser = read_cell(method_cell(protocol, cell.task, cell.seed, "diffuser")) if calls is not None else None
    if diffuser is None:
        return None
    keep = protocol["tables"]["table4"]["keep"]
    bar = keep * diffuser["result"]["score_mean"]
    method = cell.name.split("@")[0]
    for other in table_cells(protocol, "table4", [cell.task], [cell.seed]):
        other_calls = sweep_calls(protocol, other.name)
        if other.name.split("@")[0] != method or other_calls is None or other_calls >= calls:
            continue
        done = read_cell(other)
        if done is not None and done["result"]["score_mean"] >= bar:
            return (f"{other.name} ({other_calls} calls) already keeps {keep:.0%} of Diffuser's score "
                    f"({done['result']['score_mean']:.1f} >= {bar:.1f})")
    return None


def fig3_name(method: str, n: int) -> str:
    """The cell name of ``method`` (diffuser, dd, dd_ref, tdp_fixed) replanning every ``n`` steps in Fig. 3."""
    return method if n == 1 and method != "tdp_fixed" else f"{method}@n={n}"


NO_REPLAN = "tdp_no_replan"  # Fig. 5's point at replanning ratio 0 (one initial plan per episode)


def depth_name(method: str, depth: int) -> str:
    """The refine-depth table's cell of ``method`` re-noising its carried plan ``depth`` levels: ``tdp_inv@depth=4``."""
    return f"{method}@depth={depth}"


def temperature_name(method: str, noise_scale: float) -> str:
    """The temperature table's cell of ``method`` sampled at ``noise_scale``: ``tdp@noise=0.5``."""
    return f"{method}@noise={noise_scale:g}"


def fig5_name(protocol: dict, criterion: str, q: float) -> str:
    """The cell name of TDP with ``criterion`` at calibrated quantile ``q`` in Fig. 5 (the value
    criterion at the main quantile is Table 1's TDP itself)."""
    main = protocol["calibration"]["main_quantile"]
    return "tdp" if criterion == "value" and q == main else f"tdp_{criterion}@q={q}"


@functools.lru_cache(maxsize=None)
def _profile(name: str) -> dict:
    """``configs/profile/<name>.yaml``, read once per process."""
    return yaml.safe_load((ROOT / "configs" / "profile" / f"{name}.yaml").read_text())


def _stored(cell: Cell) -> dict | None:
    return json.loads(cell.path.read_text()) if cell.path.exists() else None


def stale(cell: Cell, payload: dict) -> str | None:
    """Why a stored cell no longer is what the protocol asks (``None``: it is): a planner cell's model
    trained for other steps than ``cell.steps``, a baseline's score over another number of checkpoints."""
    result = payload["result"]
    step = result.get("checkpoint_step")
    if cell.steps is not None and step != cell.steps:
        return f"evaluated on a model of {step} steps (the protocol trains {cell.steps})"
    averaged = len(result.get("checkpoints", [step]))
    if cell.checkpoints is not None and averaged != cell.checkpoints:
        return f"averaged {averaged} checkpoint(s) (the protocol averages {cell.checkpoints})"
    return None


def read_cell(cell: Cell) -> dict | None:
    """The stored result of ``cell``; ``None`` when it is missing or stale."""
    payload = _stored(cell)
    return None if payload is None or stale(cell, payload) is not None else payload


def commit() -> str:
    """The commit the code ran at (``+dirty`` when tracked files differ from it, leaving out the
    rendered tables and cells under ``results/``: another run's outputs, not code)."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    outputs = [f":(exclude){RESULTS.relative_to(ROOT)}"] if RESULTS.is_relative_to(ROOT) else []
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", *outputs], cwd=ROOT,
                           capture_output=True, text=True).stdout.strip()
    return f"{head}+dirty" if dirty else head or "unknown"


class CellLock:
    """``<cell>.json.lock`` while a process computes the cell, an OS lock (``filelock``) that ends
    with its process; ``taken`` when another live process holds it."""

    def __init__(self, cell: Cell):
        self.path = cell.path.with_name(cell.path.name + ".lock")
        self._lock = FileLock(self.path, timeout=0)
        self.taken = False

    def __enter__(self) -> CellLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._lock.acquire()
        except Timeout:
            self.taken = True
        return self

    def __exit__(self, *exc) -> None:
        if not self.taken:
            self._lock.release()


class Runner:
    """Runs cells: trains what is missing, evaluates, writes each result as it exists."""

    def __init__(self, protocol: dict, python: str = sys.executable, dry_run: bool = False,
                 planner_overrides: tuple[str, ...] = (), baseline_overrides: tuple[str, ...] = (),
                 zoo_dir: Path | None = None):
        self.protocol, self.python, self.dry_run = protocol, python, dry_run
        self.planner_overrides = tuple(planner_overrides)  # e.g. tiny models in tests
        self.baseline_overrides = tuple(baseline_overrides)
        self.zoo_dir = zoo_dir
        self.commands: list[list[str]] = []

    def run(self, cells: list[Cell]) -> tuple[int, int, int]:
        """Compute the missing ``cells`` (dependencies first); returns (computed, skipped, failed).

        A cell another process holds is skipped; a cell whose command fails is reported and
        the run goes on with the next one (nothing is written for it, so a rerun retries it).
        A Table 4 sweep point that a cheaper point has made unnecessary is passed over."""
        computed = skipped = failed = 0
        for cell in cells:
            if read_cell(cell) is not None:
                continue
            reason = decided_without(self.protocol, cell)
            if reason is not None:
                print(f"[paper] {cell.id}: not needed, {reason}")
                continue
            try:
                for dep in cell.dependencies():
                    if read_cell(dep) is None and not self._compute(dep):
                        raise _Busy(dep.id)
                if self._compute(cell):
                    computed += 1
                else:
                    skipped += 1
            except _Busy as busy:
                print(f"[paper] {cell.id}: waits on {busy} (another process is computing it)")
                skipped += 1
            except subprocess.CalledProcessError as err:
                print(f"[paper] {cell.id}: FAILED (exit {err.returncode}): {shlex.join(err.cmd[1:])}")
                failed += 1
        return computed, skipped, failed

    def _compute(self, cell: Cell) -> bool:
        with CellLock(cell) as lock:
            if lock.taken:
                return False
            stored = _stored(cell)
            if stored is not None:
                reason = stale(cell, stored)
                if reason is None:  # finished by another process meanwhile
                    return True
                print(f"[paper] {cell.id}: replacing its result, {reason}")
            start, code = time.perf_counter(), commit()  # the code the cell runs with, not the code at its end
            print(f"[paper] {cell.id} ...")
            result, commands = self._result(cell)
            if self.dry_run:
                return True
            payload = {"cell": asdict(cell), "result": result, "commands": commands, "commit": code,
                       "date": datetime.date.today().isoformat(), "seconds": time.perf_counter() - start}
            write_json_atomic(cell.path, payload)
            score = result.get("score_mean", result.get("return_mean"))
            print(f"[paper] {cell.id}: {score if score is None else round(score, 2)} ({payload['seconds']:.0f}s)")
            return True

    @staticmethod
    def _rel(path: Path) -> str:
        return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)

    def _exec(self, args: list[str]) -> str:
        """Run ``python args`` in the repo root (unless a dry run); returns the command line."""
        self.commands.append([self.python, *args])
        if not self.dry_run:
            env = {**os.environ, "OMP_NUM_THREADS": str(self.protocol["train"]["threads"])}
            subprocess.run([self.python, *args], check=True, cwd=ROOT, env=env)
        return shlex.join(["python", *args])

    def _result(self, cell: Cell) -> tuple[dict, list[str]]:
        if cell.data:
            ev = self.protocol["evaluate"]
            return ({} if self.dry_run else dataset_result(cell.task, cell.seed, ev["episodes"], ev["num_envs"])), []
        if cell.algo is not None:
            return self._baseline(cell)
        return self._planner(cell)

    def _baseline(self, cell: Cell) -> tuple[dict, list[str]]:
        run_dir = RUNS / "baselines" / f"{cell.task}-{cell.name}-s{cell.seed}"
        if FolderLock.is_held(run_dir):
            raise _Busy(f"baseline {run_dir.name}")
        ev = self.protocol["evaluate"]
        command = self._exec([
            "sota-implementations/baselines/train.py", f"task={cell.task}", f"algo={cell.algo}", f"seed={cell.seed}",
            f"run_dir={self._rel(run_dir)}", f"train.threads={self.protocol['train']['threads']}",
            f"evaluate.episodes={ev['episodes']}", f"evaluate.num_envs={ev['num_envs']}",
            f"evaluate.checkpoints={ev['baseline_checkpoints']}",
            f"evaluate.checkpoint_spacing={ev['baseline_checkpoint_spacing']}", *cell.overrides,
            *self.baseline_overrides])
        return self._read_eval(run_dir / "eval" / "results.json", cell.algo), [command]

    @staticmethod
    def model_dir(cell: Cell) -> Path:
        return RUNS / f"{cell.task}-{cell.profile}-s{cell.seed}"

    def _model(self, cell: Cell, common: list[str]) -> tuple[list[str], list[str]]:
        """The cell's model: (the evaluate overrides naming its checkpoint, the commands run to make it).

        With ``cell.inverse_context``, the trained model's inverse dynamics is retrained at that context once
        (``benchmarks/retrain_inverse.py``, into ``<model dir>-inverse<c>.pt``, denoiser and value unchanged), and
        again when the file holds a model of other steps than the protocol's."""
        from torchrl_tdp.checkpoint import load_checkpoint

        checkpoint, train = self._trained_model(cell, common)
        if cell.inverse_context is None:
            return checkpoint, train
        source = checkpoint[0].partition("=")[2] if checkpoint else self._rel(self.model_dir(cell) / "checkpoint.pt")
        derived = RUNS / f"{self.model_dir(cell).name}-inverse{cell.inverse_context}.pt"
        if not derived.exists() or load_checkpoint(derived)["step"] != cell.steps:
            train.append(self._exec(["benchmarks/retrain_inverse.py", "--checkpoint", source, "--context",
                                     str(cell.inverse_context), "--threads", str(self.protocol["train"]["threads"]),
                                     "--out", self._rel(derived)]))
        return [f"evaluate.checkpoint={self._rel(derived)}", f"profile.inverse_context={cell.inverse_context}"], train

    def _trained_model(self, cell: Cell, common: list[str]) -> tuple[list[str], list[str]]:
        """The trained model: (the evaluate override naming its checkpoint, the training command run).

        A model started here (its run dir has a checkpoint) is trained or resumed to
        the task's ``train.planner_steps``. One never started here is taken from the zoo when the zoo has it
        at those steps (checked against the manifest), so a fresh clone evaluates the committed
        models without retraining them; one the zoo holds at fewer steps is trained on from the zoo's
        weights (``train.init_from``, a fresh optimizer); otherwise it is trained."""
        from torchrl_tdp.checkpoint import load_checkpoint

        run_dir, steps = self.model_dir(cell), cell.steps
        if FolderLock.is_held(run_dir):
            raise _Busy(f"model {run_dir.name}")
        ckpt = run_dir / "checkpoint.pt"
        start = []
        if not ckpt.exists():
            zoo, zoo_steps = zoo_model(run_dir.name, self.zoo_dir) or (None, None)
            if zoo_steps == steps:
                return [f"evaluate.checkpoint={self._rel(zoo)}"], []
            start = [f"train.init_from={self._rel(zoo)}"] if zoo is not None and zoo_steps < steps else []
        elif (trained := load_checkpoint(ckpt)["step"]) > steps:
            raise ValueError(f"{ckpt} was trained for {trained} steps, more than the protocol's {steps} for "
                             f"{cell.task}: its cells would be stale; move it away or raise train.planner_steps")
        elif trained == steps:
            return [], []
        return [], [self._exec([*_script("train.py", cell), *common, f"seed={cell.seed}",
                                f"train.steps={steps}", f"train.threads={self.protocol['train']['threads']}", *start])]

    def _planner(self, cell: Cell) -> tuple[dict, list[str]]:
        run_dir = self.model_dir(cell)
        common = [f"task={cell.task}", f"profile={cell.profile}", f"run_dir={self._rel(run_dir)}", *self.planner_overrides]
        checkpoint, train = self._model(cell, common)
        out_dir = RUNS / "eval" / cell.task / f"s{cell.seed}" / cell.name.replace("@", "_").replace("=", "")  # hydra-safe
        if cell.calibrate is not None:
            cal = self.protocol["calibration"]
            episodes, seed = cal["episodes"], cell.seed + cal["seed_offset"]
            overrides = [f"planners.{cell.planner}.replan={cell.calibrate}", f"planners.{cell.planner}.threshold=inf",
                         *cell.overrides]
        else:
            episodes, seed = self.protocol["evaluate"]["episodes"], cell.seed
            overrides = list(cell.overrides)
            if cell.calibrated is not None:
                overrides.append(f"planners.{cell.planner}.threshold={self.threshold(cell)}")
        evaluate = self._exec([
            *_script("evaluate.py", cell), *common, f"seed={seed}", f"evaluate.planners=[{cell.planner}]",
            f"evaluate.episodes={episodes}", f"evaluate.num_envs={self.protocol['evaluate']['num_envs']}",
            "evaluate.planner_episodes={}", f"evaluate.out_dir={self._rel(out_dir)}",
            f"train.threads={self.protocol['evaluate']['threads']}", *checkpoint, *overrides])
        return self._read_eval(out_dir / "results.json", cell.planner), [*train, evaluate]

    def threshold(self, cell: Cell) -> float:
        """The calibrated threshold of ``cell``: its criterion's ``quantile`` on the calibration run."""
        calibration = read_cell(cell.dependencies()[0])
        if self.dry_run and calibration is None:
            return math.nan
        quantiles = calibration["result"].get("criterion_quantiles")
        if not quantiles:
            raise ValueError(f"calibration {cell.dependencies()[0].id} recorded no criterion values")
        return quantiles[f"q{round(100 * cell.quantile)}"]

    def _read_eval(self, path: Path, name: str) -> dict:
        if self.dry_run:
            return {}
        payload = json.loads(path.read_text())
        result = dict(payload["results"][name])
        result.pop("rollouts", None)
        result["checkpoint_step"] = payload["step"]
        if payload.get("dataset_fingerprint"):  # the data the model or policy trained on
            result["dataset_fingerprint"] = payload["dataset_fingerprint"]
        return result


def _script(name: str, cell: Cell) -> list[str]:
    """``sota-implementations/tdp/<name>`` and the ``--config-name`` of the cell's entry config (none for ``config``)."""
    return [f"sota-implementations/tdp/{name}", *(["--config-name", cell.config] if cell.config != "config" else [])]


class _Busy(Exception):
    pass


def dataset_result(task: str, seed: int, episodes: int, num_envs: int) -> dict:
    """The task dataset's own episodes: mean (± se) return and normalized score, as a cell result.

    No score where the episodes outrun the evaluation's (PointMaze data are 1000-step streams with
    goals redrawn as reached, its evaluation 300-800 steps toward one goal): a longer episode's
    return is not on the reference scores' scale. For data made here by the waypoint controller
    (its card beside the data), the row is then the behaviour instead: that controller, at the data's
    action noise, on the planners' ``episodes`` evaluation episodes (seed ``seed``, ``num_envs`` batched,
    the same start states), scored as they are (``behaviour`` says so)."""
    from omegaconf import OmegaConf

    from torchrl_tdp.data.generate import load_or_generate

    config = OmegaConf.load(ROOT / "configs" / "task" / f"{task}.yaml")
    data = load_or_generate(config.dataset, config)
    returns = data.episode_returns().numpy()
    longest = int(np.bincount(data.transitions["episode"].numpy()).max())
    eval_steps = (data.eval_env_spec or {}).get("max_episode_steps")
    result = {"episodes": int(returns.size), "return_mean": float(returns.mean()),
              "return_se": standard_error(returns), "dataset": data.dataset_id,
              "fingerprint": data.fingerprint(), "episode_steps": longest, "eval_episode_steps": eval_steps}
    if eval_steps is not None and longest > eval_steps:
        result["not_comparable"] = (f"its episodes run up to {longest} steps, the evaluation's {eval_steps}: "
                                    "their returns are not on the scale of the reference scores")
        card = _card(data.dataset_id)
        if card is not None and str(card.get("env", "")).startswith("PointMaze"):
            result.update(_waypoint_behaviour(data, card["action_noise"], seed, episodes, num_envs))
    elif data.ref_min_score is not None:
        scores = data.normalized_score(returns)
        result.update(score_mean=float(scores.mean()), score_se=standard_error(scores))
    return result


def _card(spec: str) -> dict | None:
    """The card a dataset made here carries beside its Minari files (``None`` for any other data)."""
    from minari.storage import get_dataset_path

    from torchrl_tdp.data.offline import parse_spec

    source, name = parse_spec(spec)
    path = get_dataset_path(name) / "card.json" if source == "minari" else None
    return json.loads(path.read_text()) if path is not None and path.exists() else None


def _waypoint_behaviour(data, action_noise: float, seed: int, episodes: int, num_envs: int) -> dict:
    """The waypoint controller's evaluation: ``returns``, ``score_mean``, ``score_se``, ``ref_scores``, ``behaviour``."""
    from torchrl_tdp.data.pointmaze import WaypointPolicy
    from torchrl_tdp.envs import close_env, env_from_spec, make_env
    from torchrl_tdp.evaluation import evaluate_planner

    env_id, kwargs = env_from_spec(data.eval_env_spec)
    env = make_env(env_id, kwargs, num_envs=min(num_envs, episodes), observation_keys=data.observation_keys)
    try:
        result = evaluate_planner(env, WaypointPolicy.for_env_id(env_id, kwargs, action_noise), episodes,
                                  kwargs["max_episode_steps"], (data.ref_min_score, data.ref_max_score), seed)
    finally:
        close_env(env)
    keep = ("returns", "lengths", "ref_scores", "score_mean", "score_se")  # return_mean stays the data's
    return {**{k: result[k] for k in keep if k in result},
            "behaviour": f"the data's waypoint controller (action noise {action_noise}) on the evaluation episodes"}


def select_methods(cells: list[Cell], methods: list[str]) -> list[Cell]:
    """The ``cells`` of ``methods``: a method's name (all points of a sweep: ``diffuser``) or one
    cell's (``diffuser@n=16``), in the order ``methods`` names them (a sweep's points, tasks and
    seeds in table order), so a run computes the cells its caller wants first, first."""
    chosen: list[Cell] = []
    for method in methods:
        chosen += [c for c in cells if (method in (c.name, c.name.split("@")[0])) and c not in chosen]
    return chosen


@dataclass
class Pooled:
    """A method's cells over training seeds: per-episode returns, in seed order, and the results."""

    results: list[dict] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)

    def add(self, seed: int, result: dict) -> None:
        self.seeds.append(seed)
        self.results.append(result)

    def scores(self) -> np.ndarray:
        out = []
        for r in self.results:
            returns = np.asarray(r.get("returns", []))
            if r.get("ref_scores"):
                low, high = r["ref_scores"]
                returns = 100.0 * (returns - low) / (high - low)
            out.append(returns)
        return np.concatenate(out) if out else np.zeros(0)

    def mean_se(self) -> tuple[float, float, int]:
        """Mean and standard error over every episode of every seed (or the dataset's own)."""
        if self.results and all("returns" not in r for r in self.results):  # the dataset row: one per seed
            fingerprints = {r.get("fingerprint") for r in self.results}
            if len(fingerprints) > 1:
                raise ValueError(f"the dataset cells of seeds {self.seeds} hold different datasets: "
                                 f"fingerprints {sorted(map(str, fingerprints))}")
            r = self.results[0]
            if "not_comparable" in r:
                return math.nan, math.nan, r["episodes"]
            return r.get("score_mean", r["return_mean"]), r.get("score_se", r["return_se"]), r["episodes"]
        s = self.scores()
        return float(s.mean()), standard_error(s), int(s.size)

    def mean(self, key: str) -> float | None:
        values = [r[key] for r in self.results if key in r]
        return float(np.mean(values)) if values else None


def paired(a: Pooled, b: Pooled) -> tuple[float, float] | None:
    """Mean ± se of per-episode score differences ``a - b`` over the seeds both have (same
    evaluation seeds per training seed: episode ``i`` of both starts from the same state)."""
    diffs = []
    for seed, ra in zip(a.seeds, a.results):
        if seed not in b.seeds or "returns" not in ra:
            continue
        rb = b.results[b.seeds.index(seed)]
        if "returns" not in rb:
            continue
        n = min(len(ra["returns"]), len(rb["returns"]))
        sa, sb = Pooled([ra]).scores()[:n], Pooled([rb]).scores()[:n]
        diffs.append(sa - sb)
    if not diffs:
        return None
    d = np.concatenate(diffs)
    return float(d.mean()), standard_error(d)


def pool(cells: list[Cell]) -> dict[tuple[str, str], Pooled]:
    """``(task, name) -> Pooled`` over the finished ``cells``."""
    out: dict[tuple[str, str], Pooled] = {}
    for cell in cells:
        payload = read_cell(cell)
        if payload is not None:
            out.setdefault((cell.task, cell.name), Pooled()).add(cell.seed, payload["result"])
    return out


def zoo_model(name: str, zoo_dir: Path | None = None) -> tuple[Path, int] | None:
    """The zoo's checkpoint of model ``name`` and the steps it was trained for, or None."""
    from torchrl_tdp.zoo import read_manifest, zoo_checkpoint

    entry = read_manifest(zoo_dir)["models"].get(name)
    return None if entry is None else (zoo_checkpoint(name, zoo_dir), entry["steps"])


def update_zoo(protocol: dict, zoo_dir: Path | None = None) -> list[str]:
    """Add every model that produced a finished planner cell to the zoo, with the scores of its
    cells; returns the names added or refreshed. A cell on a retrained inverse dynamics is not a score of
    the zoo's model: ``benchmarks/retrain_inverse.py`` makes its model again from the zoo's."""
    from torchrl_tdp.zoo import add_to_zoo

    scores: dict[Path, dict[str, dict]] = {}
    for table in TABLES:
        for cell in table_cells(protocol, table):
            payload = read_cell(cell)
            if payload is None or cell.profile is None or cell.calibrate is not None or cell.inverse_context:
                continue
            r = payload["result"]
            evaluated = shlex.split(payload["commands"][-1])  # the planner settings it ran with (tdp-evaluate --cell)
            scores.setdefault(Runner.model_dir(cell), {})[cell.name] = {
                "score_mean": round(r.get("score_mean", r["return_mean"]), 2),
                "score_se": round(r.get("score_se", r["return_se"]), 2), "episodes": r["episodes"],
                "checkpoint_step": r["checkpoint_step"], "planner": cell.planner, "seed": cell.seed,
                "overrides": [a for a in evaluated if a.startswith(f"planners.{cell.planner}.")]}
    added = []
    for run_dir, cell_scores in sorted(scores.items()):
        steps = {s["checkpoint_step"] for s in cell_scores.values()}
        if len(steps) != 1:
            raise ValueError(f"the cells of {run_dir.name} were evaluated at different steps {sorted(steps)}")
        source = run_dir / "checkpoint.pt"
        if not source.exists():  # evaluated from the zoo
            zoo, zoo_steps = zoo_model(run_dir.name, zoo_dir) or (None, None)
            source = zoo if zoo_steps == steps.pop() else None
        if source is None:
            raise FileNotFoundError(f"the model behind the cells of {run_dir.name} is neither in {run_dir} nor in the zoo")
        add_to_zoo(source, run_dir.name, {"scores": cell_scores}, zoo_dir)
        added.append(run_dir.name)
    return added
