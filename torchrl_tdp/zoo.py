"""The model zoo: trained planner checkpoints, slimmed for inference, with a manifest.

``zoo/manifest.json`` (at the repository root) lists each model: file, bytes, sha256, task,
profile, training seed and steps, dataset id and fingerprint, and the scores it produced.

    path = zoo_checkpoint("hopper_medium-cpu-s0")          # verified against the manifest
    planner = torchrl_tdp.load_planner(path, "tdp")
    planner = zoo_planner("hopper_medium-cpu-s0", "tdp")   # as Table 1's tdp cell ran it
    # or: python sota-implementations/tdp/evaluate.py task=hopper_medium evaluate.checkpoint=<path>
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from torchrl_tdp.checkpoint import Checkpoint, content_digest, load_checkpoint, save_checkpoint
from torchrl_tdp.files import write_json_atomic

ZOO_ENV = "TORCHRL_TDP_ZOO"
CHECKOUT_ZOO = Path(__file__).resolve().parents[1] / "zoo"
MANIFEST = "manifest.json"
TRAINING_ONLY = ("ema", "ema_state", "optimizer", "rng_state", "rng_states", "cuda_rng_state", "logger")


def default_zoo() -> Path:
    """The zoo folder: ``$TORCHRL_TDP_ZOO``, else a checkout's ``zoo/`` (an installed wheel does not
    carry the zoo's models: point the variable at a checkout's ``zoo/``).

    Examples:
        >>> from torchrl_tdp.zoo import default_zoo
        >>> (default_zoo() / "manifest.json").is_file()
        True
    """
    return Path(os.environ.get(ZOO_ENV) or CHECKOUT_ZOO)


def file_sha256(path: Path) -> str:
    """The sha256 of a file's bytes, as hex, read in 1 MiB blocks.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from torchrl_tdp.zoo import file_sha256
        >>> path = Path(tempfile.mkdtemp()) / "empty"
        >>> path.write_bytes(b"")
        0
        >>> file_sha256(path)
        'e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855'
    """
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def slim_bundle(bundle: dict[str, Any]) -> dict[str, Any]:
    """An inference checkpoint: the EMA weights as ``models``, no optimizer or RNG state.

    Examples:
        >>> from torchrl_tdp.zoo import slim_bundle
        >>> sorted(slim_bundle({"models": {"w": 1}, "ema": {"w": 2}, "optimizer": {}, "step": 5}).items())
        [('models', {'w': 2}), ('step', 5)]
    """
    slim = {k: v for k, v in bundle.items() if k not in TRAINING_ONLY and k not in ("format", "versions", "sha256")}
    if bundle.get("ema") is not None:
        slim["models"] = bundle["ema"]
    return slim


def read_manifest(zoo_dir: Path | None = None) -> dict[str, Any]:
    """The zoo's ``manifest.json`` (``{"models": {name: entry}}``; no models if there is none).

    Examples:
        >>> from torchrl_tdp.zoo import read_manifest
        >>> entry = read_manifest()["models"]["hopper_medium-cpu-s0"]
        >>> entry["profile"], entry["steps"], entry["dataset_id"]
        ('cpu', 40000, 'minari:tdp/hopper/medium-v0')
    """
    path = _folder(zoo_dir) / MANIFEST
    return json.loads(path.read_text()) if path.exists() else {"models": {}}


def _folder(zoo_dir: Path | None) -> Path:
    return Path(zoo_dir) if zoo_dir is not None else default_zoo()


def _entry(name: str, zoo_dir: Path | None) -> tuple[Path, dict[str, Any]]:
    """(the zoo folder, model ``name``'s manifest entry), or an error saying where the zoo was looked for."""
    folder = _folder(zoo_dir)
    if not (folder / MANIFEST).is_file():
        raise FileNotFoundError(
            f"no zoo at {folder} (no {MANIFEST}): an installed wheel does not carry the zoo's models; set "
            f"{ZOO_ENV} to a checkout's zoo/ folder (git clone the repository), or pass zoo_dir (tdp-evaluate --zoo)")
    models = read_manifest(folder)["models"]
    if name not in models:
        raise KeyError(f"no model {name!r} in the zoo at {folder}: it has {sorted(models)}")
    return folder, models[name]


def _write_manifest(zoo_dir: Path, manifest: dict) -> None:
    write_json_atomic(Path(zoo_dir) / MANIFEST, manifest, sort_keys=True)


def add_to_zoo(checkpoint: str | Path, name: str, info: dict[str, Any], zoo_dir: Path | None = None) -> dict[str, Any]:
    """Slim ``checkpoint`` into ``<zoo_dir>/<name>.pt`` and record it (with ``info``, e.g. the
    task and the scores it produced) in the manifest; returns the entry.

    Examples:
        >>> import tempfile
        >>> from torchrl_tdp.zoo import add_to_zoo, check_zoo, zoo_checkpoint
        >>> folder = tempfile.mkdtemp()
        >>> entry = add_to_zoo(zoo_checkpoint("hopper_medium-cpu-s0"), "my-model", {"scores": {}}, zoo_dir=folder)
        >>> entry["file"], entry["steps"], check_zoo(folder)
        ('my-model.pt', 40000, [])
    """
    zoo_dir = _folder(zoo_dir)
    zoo_dir.mkdir(parents=True, exist_ok=True)
    bundle = load_checkpoint(checkpoint)
    trained = Checkpoint.from_bundle(bundle)
    slim = slim_bundle(bundle)  # on the bundle as written: unchanged weights keep their content digest
    content = content_digest(slim)
    manifest = read_manifest(zoo_dir)
    path = zoo_dir / f"{name}.pt"
    old = manifest["models"].get(name, {})
    if not (old.get("content_sha256") == content and path.is_file() and file_sha256(path) == old.get("sha256")):
        save_checkpoint(path, slim)  # new or changed weights; unchanged ones keep their file (and its git history)
    entry = {
        "file": path.name, "bytes": path.stat().st_size, "sha256": file_sha256(path), "content_sha256": content,
        "steps": trained.step,
        "seed": trained.config.get("seed"), "profile": trained.config["profile"]["name"],
        "task": trained.config["task"]["name"], "dataset_id": trained.trained_on.dataset_id,
        "dataset_fingerprint": trained.trained_on.dataset_fingerprint, **info,
    }
    manifest["models"][name] = entry
    _write_manifest(zoo_dir, manifest)
    return entry


def check_zoo(zoo_dir: Path | None = None) -> list[str]:
    """Every way the zoo's files disagree with its manifest (empty when they agree).

    Examples:
        >>> from torchrl_tdp.zoo import check_zoo
        >>> check_zoo()                                         # the repository's zoo agrees with its manifest
        []
    """
    zoo_dir = _folder(zoo_dir)
    manifest = read_manifest(zoo_dir)
    problems = []
    listed = set()
    for name, entry in manifest["models"].items():
        path = zoo_dir / entry["file"]
        listed.add(entry["file"])
        if not path.is_file():
            problems.append(f"{name}: {entry['file']} is missing")
        elif path.stat().st_size != entry["bytes"]:
            problems.append(f"{name}: {entry['file']} has {path.stat().st_size} bytes, the manifest says {entry['bytes']}")
        elif file_sha256(path) != entry["sha256"]:
            problems.append(f"{name}: {entry['file']} does not match its sha256")
    for path in sorted(zoo_dir.glob("*.pt")):
        if path.name not in listed:
            problems.append(f"{path.name} is in the zoo but not in its manifest")
    return problems


def zoo_cell(name: str, cell: str, zoo_dir: Path | None = None) -> dict[str, Any]:
    """The manifest's record of zoo model ``name``'s evaluation ``cell`` (e.g. ``"tdp"``): its
    ``planner``, ``overrides`` (``planners.<planner>.<key>=<value>``, e.g. the calibrated
    threshold), evaluation ``seed``, ``episodes`` and ``score_mean`` / ``score_se``.

    Examples:
        >>> from torchrl_tdp.zoo import zoo_cell
        >>> cell = zoo_cell("hopper_medium-cpu-s0", "tdp")
        >>> cell["planner"], cell["episodes"], cell["overrides"][0].split("=")[0]
        ('tdp', 15, 'planners.tdp.threshold')
    """
    cells = _entry(name, zoo_dir)[1].get("scores", {})
    if cell not in cells:
        raise KeyError(f"zoo model {name} has no cell {cell!r}: it has {sorted(cells)}")
    return cells[cell]


def _value(text: str) -> Any:
    """A hydra override's value: int, float (``inf`` too), bool, null, else the string."""
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False, "null": None}.get(text.lower(), text)


def planner_overrides(overrides: list[str], planner: str) -> dict[str, Any]:
    """``planners.<planner>.<key>=<value>`` hydra overrides -> ``{key: value}``.

    Examples:
        >>> from torchrl_tdp.zoo import planner_overrides
        >>> planner_overrides(["planners.tdp.threshold=3.5", "planners.tdp.replan=state"], "tdp")
        {'threshold': 3.5, 'replan': 'state'}
    """
    out = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        parts = key.split(".")
        if not sep or len(parts) != 3 or parts[0] != "planners" or parts[1] != planner:
            raise ValueError(f"override {item!r} is not of the form planners.{planner}.<key>=<value>")
        out[parts[2]] = _value(value)
    return out


def zoo_planner(name: str, cell: str = "tdp", zoo_dir: Path | None = None, **overrides: Any):
    """Zoo model ``name``'s planner with the settings its evaluation ``cell`` ran with (the
    cell's planner and overrides, e.g. Table 1's ``tdp`` with its calibrated threshold), then
    ``overrides``; a ready :class:`~torchrl_tdp.planners.DiffusionPlannerBase` (see
    :func:`~torchrl_tdp.load_planner`).

    Examples:
        >>> from torchrl_tdp.zoo import zoo_planner
        >>> planner = zoo_planner("hopper_medium-cpu-s0", "tdp", num_candidates=8, top_m=2)
        >>> type(planner).__name__, planner.num_candidates, planner.eval_env_spec["id"]
        ('TemporalDiffusionPlanner', 8, 'Hopper-v5')
    """
    from torchrl_tdp.loading import load_planner

    record = zoo_cell(name, cell, zoo_dir)
    settings = {**planner_overrides(record["overrides"], record["planner"]), **overrides}
    return load_planner(zoo_checkpoint(name, zoo_dir), record["planner"], **settings)


def zoo_checkpoint(name: str, zoo_dir: Path | None = None) -> Path:
    """The path of zoo model ``name``, after checking it against its manifest entry.

    Examples:
        >>> from torchrl_tdp.zoo import zoo_checkpoint
        >>> zoo_checkpoint("hopper_medium-cpu-s0").name
        'hopper_medium-cpu-s0.pt'
    """
    folder, entry = _entry(name, zoo_dir)
    path = folder / entry["file"]
    if not path.is_file() or file_sha256(path) != entry["sha256"]:
        raise ValueError(f"zoo model {name} ({path}) is missing or does not match the manifest's sha256")
    return path
