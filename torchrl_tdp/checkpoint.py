"""Training checkpoints: :class:`Checkpoint`, the typed object every recipe writes and reads.

On disk a checkpoint is one bundle (plain containers of tensors and primitives: weights, EMA,
optimizer, normalizers, config, step, dataset identity, versions), tagged with its format.
Written atomically (a temporary file renamed over the target), so a killed run never leaves a
half-written "latest" checkpoint; read with ``torch.load(weights_only=True)``. Each bundle carries
a sha256 of its content (every tensor's bytes and every value, by key), checked on load, so a
file with flipped bytes is refused rather than run. :meth:`Checkpoint.load` reads every format
this library has written through :data:`MIGRATIONS`, so old files (the zoo's) keep loading
unchanged, bytes and sha256 included.
"""
from __future__ import annotations

import hashlib
import io
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch

from torchrl_tdp.data.offline import DEFAULT_OBSERVATION_KEYS
from torchrl_tdp.files import atomic_write
from torchrl_tdp.schema import MODEL_DEFAULTS

FORMAT = "torchrl_tdp/checkpoint/v1"
REQUIRED = ("format", "step", "config", "obs_dim", "action_dim", "models", "normalizers")


def library_versions() -> dict[str, str]:
    import tensordict
    import torchrl

    import torchrl_tdp

    return {"torch": str(torch.__version__), "torchrl": str(torchrl.__version__), "tensordict": str(tensordict.__version__),
            "torchrl_tdp": torchrl_tdp.__version__}


def content_digest(obj: Any) -> str:
    """sha256 of a bundle's content: tensors by dtype, shape and bytes; other values by ``repr``."""
    digest = hashlib.sha256()

    def visit(value: Any, key: str) -> None:
        if isinstance(value, dict):
            for k in sorted(value, key=str):
                visit(value[k], f"{key}/{k}")
        elif isinstance(value, (list, tuple)):
            for i, item in enumerate(value):
                visit(item, f"{key}[{i}]")
        elif isinstance(value, torch.Tensor):
            t = value.detach().cpu().contiguous().reshape(-1)
            digest.update(f"{key}|{t.dtype}|{tuple(t.shape)}|".encode())
            digest.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        else:
            digest.update(f"{key}|{value!r}|".encode())

    visit(obj, "")
    return digest.hexdigest()


def save_checkpoint(path: str | Path, bundle: dict[str, Any]) -> Path:
    """Atomically write ``bundle`` (plain containers of tensors and primitives) to ``path``."""
    path = Path(path)
    missing = [k for k in REQUIRED if k not in bundle and k != "format"]
    if missing:
        raise KeyError(f"checkpoint bundle is missing {missing}")
    bundle = {"format": FORMAT, "versions": library_versions(), **bundle}
    bundle["sha256"] = content_digest(bundle)
    buffer = io.BytesIO()  # serialized first: a failed file write then raises its own OSError (e.g. no space)
    torch.save(bundle, buffer)
    return atomic_write(path, buffer.getvalue())


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and validate a bundle written by :func:`save_checkpoint`."""
    return _read_bundle(path)[0]


def _read_bundle(path: str | Path) -> tuple[dict[str, Any], str]:
    """A verified bundle and its content's sha256."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        bundle = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for truncated or foreign files
        raise ValueError(f"checkpoint {path} is corrupted or not a torchrl_tdp checkpoint: {err}") from err
    if not isinstance(bundle, dict) or bundle.get("format") != FORMAT:
        raise ValueError(f"{path} is not a torchrl_tdp checkpoint (format {bundle.get('format') if isinstance(bundle, dict) else type(bundle)})")
    missing = [k for k in REQUIRED if k not in bundle]
    if missing:
        raise ValueError(f"checkpoint {path} is incomplete: missing {missing}")
    expected = bundle.pop("sha256", None)
    digest = content_digest(bundle)
    if expected is None:
        warnings.warn(f"checkpoint {path} has no checksum (written before torchrl_tdp checked them): not verified")
    elif digest != expected:
        raise ValueError(f"checkpoint {path} is corrupted: its content does not match its sha256")
    return bundle, digest


def check_sizes(trained: tuple[int, int], found: tuple[int, int], where: str = "the environment") -> None:
    """Refuse observation/action sizes ``found`` in ``where`` other than the ``trained`` ones."""
    if tuple(trained) != tuple(found):
        raise ValueError(
            f"checkpoint was trained on observations of size {trained[0]} and actions of size {trained[1]}, "
            f"but {where} has observations of size {found[0]} and actions of size {found[1]}"
        )


@dataclass
class TrainedOn:
    """What a model was trained on, as a planner built from it carries it: the dataset's id and
    content fingerprint, the env its data came from (a gymnasium ``EnvSpec`` dict), the
    dictionary observation entries concatenated into ``observation``, and the ``(min, max)``
    reference returns that normalize scores.

    Examples:
        >>> from torchrl_tdp.checkpoint import Checkpoint
        >>> from torchrl_tdp.zoo import zoo_checkpoint
        >>> trained_on = Checkpoint.load(zoo_checkpoint("hopper_medium-cpu-s0")).trained_on
        >>> trained_on.dataset_id, trained_on.eval_env_spec["id"], trained_on.ref_scores
        ('minari:tdp/hopper/medium-v0', 'Hopper-v5', (-20.272305, 3234.3))
    """

    dataset_id: str | None = None
    dataset_fingerprint: str | None = None
    eval_env_spec: dict | None = None
    observation_keys: tuple[str, ...] = DEFAULT_OBSERVATION_KEYS
    ref_scores: tuple[float, float] | None = None

    @classmethod
    def of(cls, data: Any, fingerprint: str | None = None) -> "TrainedOn":
        """What training on ``data`` (an :class:`~torchrl_tdp.data.OfflineData`) records;
        ``fingerprint`` when already computed (else ``data.fingerprint()``)."""
        return cls(data.dataset_id, fingerprint or data.fingerprint(), data.eval_env_spec,
                   tuple(data.observation_keys), data.ref_scores)


@dataclass
class Checkpoint:
    """A trained model: what :func:`save_checkpoint` writes, as typed fields.

    Args:
        step: training steps done.
        config: the run's resolved config (a plain dict).
        obs_dim, action_dim: the data's observation and action sizes.
        models: state dicts by network name (``denoiser``, ``value``, ``inverse``; a baseline's
            ``actor``, ``qvalue``, ...).
        normalizers: ``{"observation" | "action": {"loc", "scale", "kind"}}``.
        model_config: the networks' settings (planner checkpoints; ``None`` for baselines).
        trained_on: the dataset and env, see :class:`TrainedOn`.
        ema: the EMA weights (``None`` when not kept, e.g. a baseline).
        training: what resuming needs and inference does not (optimizer, EMA and RNG states,
            logger, world size, ``init_from``), by key, as written.
        sha256: the content digest of the bundle it was read from (``None`` before it is saved):
            what evaluation results name a checkpoint by.

    Examples:
        >>> import tempfile, torch
        >>> from torchrl_tdp.checkpoint import Checkpoint, TrainedOn
        >>> ckpt = Checkpoint(step=3, config={}, obs_dim=2, action_dim=1, models={"w": {"x": torch.ones(2)}},
        ...                   normalizers={}, trained_on=TrainedOn(dataset_id="minari:toy-v0"))
        >>> path = ckpt.save(tempfile.mkdtemp() + "/checkpoint.pt")
        >>> again = Checkpoint.load(path)
        >>> again.step, again.trained_on.dataset_id, again.models["w"]["x"].tolist()
        (3, 'minari:toy-v0', [1.0, 1.0])
    """

    step: int
    config: dict
    obs_dim: int
    action_dim: int
    models: dict[str, Any]
    normalizers: dict[str, dict]
    model_config: dict | None = None
    trained_on: TrainedOn = field(default_factory=TrainedOn)
    ema: dict[str, Any] | None = None
    training: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    sha256: str | None = None

    @classmethod
    def load(cls, path: str | Path) -> "Checkpoint":
        """Read, verify and migrate the checkpoint at ``path``."""
        bundle, digest = _read_bundle(path)
        checkpoint = cls.from_bundle(bundle)
        checkpoint.sha256 = digest
        return checkpoint

    @classmethod
    def from_bundle(cls, bundle: dict[str, Any]) -> "Checkpoint":
        """A checkpoint from a bundle of any format in :data:`MIGRATIONS`."""
        migrate = MIGRATIONS.get(bundle.get("format", FORMAT))
        if migrate is None:
            raise ValueError(f"checkpoint format {bundle.get('format')!r} is not one this version of torchrl_tdp reads "
                             f"({sorted(MIGRATIONS)}): upgrade torchrl_tdp")
        return migrate(bundle)

    def to_bundle(self) -> dict[str, Any]:
        """The bundle :func:`save_checkpoint` writes (today's format, :data:`FORMAT`)."""
        t = self.trained_on
        bundle = {
            "step": self.step, "config": self.config, "model_config": self.model_config,
            "obs_dim": self.obs_dim, "action_dim": self.action_dim, "models": self.models, "ema": self.ema,
            "normalizers": self.normalizers, "dataset_id": t.dataset_id, "dataset_fingerprint": t.dataset_fingerprint,
            "ref_scores": list(t.ref_scores) if t.ref_scores is not None else None,
            "eval_env_spec": t.eval_env_spec,
            "observation_keys": list(t.observation_keys),
        }
        return {**bundle, **self.training}

    def save(self, path: str | Path) -> Path:
        """Write atomically to ``path`` (see :func:`save_checkpoint`)."""
        return save_checkpoint(path, self.to_bundle())

    def check_dimensions(self, obs_dim: int, action_dim: int, where: str = "the environment") -> None:
        """Refuse ``where``'s observation/action sizes when they are not the trained ones."""
        check_sizes((self.obs_dim, self.action_dim), (obs_dim, action_dim), where)

    def check_dataset(self, path: str | Path, dataset_id: str, fingerprint: str, allow_other: bool = False) -> None:
        """Refuse to continue training on another dataset (id or content fingerprint) than this
        checkpoint's, unless ``allow_other`` (``train.allow_other_dataset``: fine-tuning on it)."""
        trained_on = (self.trained_on.dataset_id, self.trained_on.dataset_fingerprint)
        if trained_on != (dataset_id, fingerprint) and not allow_other:
            raise ValueError(
                f"checkpoint {path} was trained on {trained_on[0]} (fingerprint {trained_on[1]}), not on "
                f"{dataset_id} (fingerprint {fingerprint}): use another run_dir, or train.allow_other_dataset=true "
                "to fine-tune on it"
            )

    def weights(self, use_ema: bool = True) -> dict[str, Any]:
        """The EMA weights when there are (and ``use_ema``), else the trained ones."""
        return self.ema if use_ema and self.ema is not None else self.models

    def require_training_state(self, path: str | Path, keys: tuple[str, ...]) -> None:
        """Refuse to resume from a checkpoint without the training state ``keys`` (e.g. a zoo one)."""
        missing = [k for k in keys if k not in self.training]
        if missing:
            raise ValueError(f"checkpoint {path} cannot be resumed: it lacks {missing} (not a training checkpoint)")


_FIELDS = ("step", "config", "model_config", "obs_dim", "action_dim", "models", "ema", "normalizers", "dataset_id",
           "dataset_fingerprint", "ref_scores", "eval_env_spec", "observation_keys", "format", "versions")


def _from_v1(bundle: dict[str, Any]) -> Checkpoint:
    """``torchrl_tdp/checkpoint/v1``: one flat dict (older files may lack the dataset identity,
    the observation keys, read as the loaders' default then, or the EMA; a model config written before a
    key existed reads that key's :data:`~torchrl_tdp.schema.MODEL_DEFAULTS` value)."""
    keys = bundle.get("observation_keys")
    ref = bundle.get("ref_scores")
    model_config = bundle.get("model_config")
    return Checkpoint(
        step=bundle["step"], config=bundle["config"], obs_dim=bundle["obs_dim"], action_dim=bundle["action_dim"],
        models=bundle["models"], normalizers=bundle["normalizers"],
        model_config=None if model_config is None else {**MODEL_DEFAULTS, **model_config},
        trained_on=TrainedOn(bundle.get("dataset_id"), bundle.get("dataset_fingerprint"), bundle.get("eval_env_spec"),
                             tuple(keys) if keys else DEFAULT_OBSERVATION_KEYS, tuple(ref) if ref else None),
        ema=bundle.get("ema"), training={k: v for k, v in bundle.items() if k not in _FIELDS},
        versions=bundle.get("versions") or {},
    )


#: Readers of every checkpoint format this library has written, by format tag.
MIGRATIONS: dict[str, Callable[[dict[str, Any]], Checkpoint]] = {FORMAT: _from_v1}
