"""A run directory: ``run.json``, the checkpoint, and loading a run for evaluation.

``RUN_DIR/``::

    run.json        format, version, method, config, rewards and their specs, dataset fingerprint,
                    max_training_rho, status
    checkpoint.pt   model, target Qs, optimisers and metrics rows (resumable; batch k is drawn from RNG (seed, k))
    metrics.csv     per logging interval: losses and V statistics per head, terminal and collision fractions

:class:`RunDir` owns the directory: its paths, ``run.json`` as a checked :class:`RunMeta` (with typed links to
the dataset it was trained on and the run whose encoder it reuses) and ``checkpoint.pt``.
:func:`load_run` returns a :class:`planner.iql.trained.TrainedRun`, the run's heads ready to evaluate.

``method`` is ``iql`` (value, Q and actor heads per reward plus the distance head) or a baseline of
:mod:`planner.baselines` (``bc``, ``fbc``: an encoder and actors only). Version rule: version 1 runs are
IQL runs (a missing ``method`` means ``iql``) and IQL runs are still written as version 1, which readers
of version 1 open unchanged; baseline runs are version 2, so a reader that predates them refuses them by
their version instead of misreading their weights.
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from datatools.atomic import atomic_write_bytes, atomic_write_json
from planner.iql.config import IQLConfig
from planner.iql.errors import OutputExistsError, RunError
from planner.iql.networks import build_model
from planner.iql.trained import TrainedRun

if TYPE_CHECKING:
    from datatools.dataset import Dataset

RUN_FORMAT = "revind-iql-run"
RUN_VERSION = 1
"""Version of IQL runs (``method`` ``iql``)."""
BASELINE_RUN_VERSION = 2
"""Version of baseline runs (``method`` ``bc`` or ``fbc``: no value heads)."""
READ_VERSIONS = (RUN_VERSION, BASELINE_RUN_VERSION)
IQL_METHOD = "iql"
METHODS = (IQL_METHOD, "bc", "fbc")
RUN_FILE = "run.json"
CHECKPOINT_FILE = "checkpoint.pt"
METRICS_FILE = "metrics.csv"
_REQUIRED = (
    "created_at",
    "status",
    "step",
    "config",
    "reward_names",
    "head_names",
    "rewards",
    "dataset",
    "max_training_rho",
    "encoder_from",
    "image_size",
)


def run_version(method: str) -> int:
    """The version a run of ``method`` is written with (see the module docstring)."""
    return RUN_VERSION if method == IQL_METHOD else BASELINE_RUN_VERSION


@dataclass(frozen=True)
class DatasetLink:
    """The dataset a run was trained on, as recorded in ``run.json``."""

    path: str
    """Absolute path at training time."""
    fingerprint: str
    """The dataset's frames fingerprint at training time."""
    num_frames: int
    name: str | None

    @classmethod
    def of(cls, dataset: Dataset) -> DatasetLink:
        return cls(str(dataset.path.resolve()), dataset.fingerprint, dataset.num_frames, dataset.meta.name)

    def is_fresh(self, dataset: Dataset) -> bool:
        """Whether ``dataset`` holds the frames the run was trained on."""
        return dataset.fingerprint == self.fingerprint

    def to_json(self) -> dict[str, Any]:
        return {"path": self.path, "fingerprint": self.fingerprint, "num_frames": self.num_frames, "name": self.name}


@dataclass(frozen=True)
class RewardSetLink:
    """A reward set a run was trained on: its record in ``run.json`` (the set's ``spec``, ``params``,
    ``key``, ``created_at``, ``labels`` at training time)."""

    name: str
    record: dict[str, Any]

    @property
    def key(self) -> str | None:
        """The set's key (its parameters and frames) when the run was trained."""
        return self.record.get("key")

    def is_fresh(self, dataset: Dataset) -> bool:
        """Whether ``dataset`` still holds this reward set with the same key (not recomputed since)."""
        if self.name not in dataset.column_set_names("rewards"):
            return False
        return dataset.column_set("rewards", self.name).key == self.key


@dataclass(frozen=True)
class EncoderLink:
    """The run whose frozen encoder a run reuses (``--encoder-from``)."""

    run: str
    """Absolute path of the source run directory."""
    fingerprint: str
    """The source run's fingerprint (:meth:`RunDir.fingerprint`) when it was reused."""

    def to_json(self) -> dict[str, Any]:
        return {"run": self.run, "fingerprint": self.fingerprint}


@dataclass
class RunMeta:
    """``run.json``: what was trained, on what, and how far (fields: docs/formats.md)."""

    method: str
    created_at: str
    status: str
    """``training`` or ``complete``."""
    step: int
    """Step of the latest checkpoint."""
    config_json: dict[str, Any]
    """The ``IQLConfig`` as recorded (the run's fingerprint hashes it as is)."""
    reward_names: list[str]
    head_names: list[str]
    rewards: dict[str, dict[str, Any]]
    """Per reward: the reward set's ``spec``, ``params``, ``key``, ``created_at``, ``labels`` at training time."""
    dataset: DatasetLink
    max_training_rho: float
    encoder_from: EncoderLink | None
    image_size: list[int]
    filter: dict[str, Any] | None = None
    """fBC only: which trajectories the reward filter kept."""
    notes: dict[str, Any] = field(default_factory=dict)
    """Sentences stating conventions (``target_network``, ``awr_convention``, ``actor_loss``) and any other
    recorded key, kept in their order."""

    @classmethod
    def new(
        cls,
        method: str,
        config: IQLConfig,
        dataset: Dataset,
        *,
        reward_names: list[str],
        head_names: list[str],
        rewards: dict[str, dict[str, Any]],
        max_training_rho: float,
        encoder_from: EncoderLink | None = None,
        filter: dict[str, Any] | None = None,  # noqa: A002 - the run.json field
        notes: dict[str, Any],
    ) -> RunMeta:
        """The run.json of a run that starts training now, at step 0."""
        return cls(
            method=method,
            created_at=_now_utc(),
            status="training",
            step=0,
            config_json=config.to_json(),
            reward_names=reward_names,
            head_names=head_names,
            rewards=rewards,
            dataset=DatasetLink.of(dataset),
            max_training_rho=max_training_rho,
            encoder_from=encoder_from,
            image_size=list(config.image_size),
            filter=filter,
            notes=notes,
        )

    @property
    def version(self) -> int:
        return run_version(self.method)

    @property
    def config(self) -> IQLConfig:
        return IQLConfig.from_json(self.config_json)

    @property
    def reward_sets(self) -> list[RewardSetLink]:
        """Typed links to the reward sets the run was trained on."""
        return [RewardSetLink(name, record) for name, record in self.rewards.items()]

    @property
    def is_baseline(self) -> bool:
        return self.method != IQL_METHOD

    def to_json(self) -> dict[str, Any]:
        """The recorded key order: IQL runs write ``method`` last, baselines after ``created_at``."""
        out: dict[str, Any] = {"format": RUN_FORMAT, "version": self.version, "created_at": self.created_at}
        if self.is_baseline:
            out["method"] = self.method
        out.update(
            status=self.status,
            step=self.step,
            config=self.config_json,
            reward_names=list(self.reward_names),
            head_names=list(self.head_names),
            rewards=self.rewards,
        )
        if self.is_baseline:
            out["filter"] = self.filter
        out.update(
            dataset=self.dataset.to_json(),
            max_training_rho=self.max_training_rho,
            encoder_from=None if self.encoder_from is None else self.encoder_from.to_json(),
            image_size=list(self.image_size),
            **self.notes,
        )
        out["method"] = self.method
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any], path: Path) -> RunMeta:
        """Check format, version and method, then read every field (a one-line :class:`RunError` if not)."""
        if data.get("format") != RUN_FORMAT or data.get("version") not in READ_VERSIONS:
            raise RunError(
                f"format {data.get('format')!r} v{data.get('version')!r} is not {RUN_FORMAT!r} "
                f"v{' or v'.join(str(v) for v in READ_VERSIONS)}",
                path=path,
                field="format",
                hint="written by a newer toolkit: upgrade, or retrain the run",
            )
        method = data.get("method", IQL_METHOD)
        if method not in METHODS:
            raise RunError(f"unknown method {method!r}", path=path, field="method", hint=f"one of {', '.join(METHODS)}")
        if data["version"] != run_version(method):
            raise RunError(
                f"method {method!r} is not a version {data['version']} run",
                path=path,
                field="method",
                hint="the run.json was edited by hand: retrain the run",
            )
        for key in _REQUIRED:
            if key not in data:
                raise RunError(f"no {key!r}", path=path, field=key, hint="the run.json is incomplete: retrain the run")
        known = {"format", "version", "method", "filter", *_REQUIRED}
        encoder = data["encoder_from"]
        return cls(
            method=method,
            created_at=data["created_at"],
            status=data["status"],
            step=int(data["step"]),
            config_json=data["config"],
            reward_names=list(data["reward_names"]),
            head_names=list(data["head_names"]),
            rewards=data["rewards"],
            dataset=DatasetLink(**data["dataset"]),
            max_training_rho=float(data["max_training_rho"]),
            encoder_from=None if encoder is None else EncoderLink(**encoder),
            image_size=list(data["image_size"]),
            filter=data.get("filter"),
            notes={k: v for k, v in data.items() if k not in known},
        )


def run_fingerprint_of(checkpoint: bytes, config_json: dict[str, Any]) -> str:
    """A run's fingerprint: the checkpoint's bytes and the recorded config."""
    h = hashlib.sha256()
    h.update(checkpoint)
    h.update(json.dumps(config_json, sort_keys=True).encode())
    return h.hexdigest()


class RunDir:
    """A run directory: owns its paths; reads ``run.json`` once (checked) and ``checkpoint.pt`` once per load."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._meta: RunMeta | None = None

    @property
    def meta_path(self) -> Path:
        return self.path / RUN_FILE

    @property
    def checkpoint_path(self) -> Path:
        return self.path / CHECKPOINT_FILE

    @property
    def metrics_path(self) -> Path:
        return self.path / METRICS_FILE

    def exists(self) -> bool:
        """Whether the directory holds a ``run.json``."""
        return self.meta_path.is_file()

    def has_checkpoint(self) -> bool:
        return self.checkpoint_path.is_file()

    @property
    def meta(self) -> RunMeta:
        """``run.json``, read and checked on first use."""
        if self._meta is None:
            self._meta = self._read_meta()
        return self._meta

    def _read_meta(self) -> RunMeta:
        if not self.exists():
            raise RunError(f"no {RUN_FILE}", path=self.path, hint="not a run directory: train one with `revind train`")
        try:
            data = json.loads(self.meta_path.read_text())
        except json.JSONDecodeError as err:
            raise RunError(f"invalid JSON ({err.msg})", path=self.meta_path) from err
        return RunMeta.from_json(data, self.meta_path)

    def status(self) -> str | None:
        """The run's status (``training``, ``complete``), or None where no ``run.json`` was written yet."""
        return self.meta.status if self.exists() else None

    def is_fresh(self, dataset: Dataset) -> bool:
        """Whether ``dataset`` holds the frames this run was trained on and its reward sets unchanged."""
        meta = self.meta
        return meta.dataset.is_fresh(dataset) and all(link.is_fresh(dataset) for link in meta.reward_sets)

    def write_meta(self, meta: RunMeta) -> None:
        atomic_write_json(self.meta_path, meta.to_json())
        self._meta = meta

    def prepare(
        self, dataset: Dataset, rewards: Sequence[str], *, resume: bool, overwrite: bool
    ) -> tuple[RunMeta | None, list[str]]:
        """Check the directory before training: on ``resume`` its run.json (same frames, same rewards) and the
        reward names it was trained for; otherwise refuse an existing directory unless ``overwrite`` (then
        remove it). Returns (the run.json of a resumed run or None, the reward names)."""
        if resume:
            meta = self.meta
            if not meta.dataset.is_fresh(dataset):
                raise RunError(
                    "was trained on other frames (dataset fingerprint differs)",
                    path=self.path,
                    field="dataset.fingerprint",
                    hint="resume with the dataset it was trained on",
                )
            if rewards and list(rewards) != meta.reward_names:
                raise RunError(
                    f"was trained for rewards {meta.reward_names}, not {list(rewards)}",
                    path=self.path,
                    field="reward",
                    hint="resume with the same --reward flags, or start a new run",
                )
            return meta, list(meta.reward_names)
        if self.path.exists():
            if not overwrite:
                raise OutputExistsError(
                    "run directory exists",
                    path=self.path,
                    hint="pass --resume to continue it, --overwrite to replace it, or another -o",
                )
            shutil.rmtree(self.path)
        self._meta = None
        return None, list(rewards)

    def save_checkpoint(self, state: dict[str, Any]) -> None:
        buf = io.BytesIO()
        torch.save(state, buf)
        atomic_write_bytes(self.checkpoint_path, buf.getvalue())

    def _checkpoint_bytes(self) -> bytes:
        if not self.has_checkpoint():
            raise RunError(f"no {CHECKPOINT_FILE}", path=self.path, hint="the run never reached its first checkpoint")
        return self.checkpoint_path.read_bytes()

    def load_checkpoint(self) -> dict[str, Any]:
        return _torch_state(self._checkpoint_bytes())

    def fingerprint(self) -> str:
        """Hash of ``checkpoint.pt`` and the recorded config (what a graph records of its run)."""
        return run_fingerprint_of(self._checkpoint_bytes(), self.meta.config_json)

    def load(self) -> TrainedRun:
        """The latest checkpoint's model, ready to evaluate."""
        meta = self.meta
        config = meta.config
        if meta.method == IQL_METHOD:
            model: Any = build_model(config, meta.head_names)
        else:
            from planner.baselines.bc import build_policy_model

            model = build_policy_model(config, meta.head_names)
        data = self._checkpoint_bytes()
        model.load_state_dict(_torch_state(data)["learner"]["model"])
        return TrainedRun(self, model, run_fingerprint_of(data, meta.config_json))


def _torch_state(data: bytes) -> dict[str, Any]:
    return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)


def load_run(run_dir: str | Path) -> TrainedRun:
    """Load a run directory (its latest checkpoint) for evaluation."""
    return RunDir(run_dir).load()


def _now_utc() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
