"""A run directory, and the Python API that loads one and evaluates its heads.

``RUN_DIR/``::

    run.json        format, version, method, config, rewards and their specs, dataset fingerprint,
                    max_training_rho, status
    checkpoint.pt   model, target Qs, optimisers and metrics rows (resumable; batch k is drawn from RNG (seed, k))
    metrics.csv     per logging interval: losses and V statistics per head, terminal and collision fractions

:func:`load_run` returns a :class:`TrainedRun`. Its evaluations take row-aligned ``features`` (from
:meth:`TrainedRun.encode`, computed once per frame) and ``goals`` (``[sin φ, cos φ, ρ]`` from
:func:`planner.geometry.relative_goal`), so a graph builder evaluates many pairs of the same frames at the
cost of the small heads only. ``policy(..., reward=None)`` uses the distance head's actor (every head has
its own actor).

``method`` is ``iql`` (value, Q and actor heads per reward plus the distance head) or a baseline of
:mod:`planner.baselines` (``bc``, ``fbc``: an encoder and actors only). Version rule: version 1 runs are
IQL runs (a missing ``method`` means ``iql``) and IQL runs are still written as version 1, which readers
of version 1 open unchanged; baseline runs are version 2, so a reader that predates them refuses them by
their version instead of misreading their weights. A baseline's :meth:`TrainedRun.policy` works like an
IQL run's; its value methods raise :class:`RunError`.
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from datatools.atomic import atomic_write_bytes, atomic_write_json
from datatools.paper_rewards import DISTANCE
from planner.geometry import steps_from_value
from planner.iql.config import IQLConfig
from planner.iql.errors import OutputExistsError, RunError
from planner.iql.frames_cache import decode_frames_rgb, resize_bgr
from planner.iql.networks import IQLModel, build_model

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
EVAL_CHUNK = 65536


def run_version(method: str) -> int:
    """The version a run of ``method`` is written with (see the module docstring)."""
    return RUN_VERSION if method == IQL_METHOD else BASELINE_RUN_VERSION


def write_run_meta(run_dir: Path, meta: dict[str, Any]) -> None:
    method = str(meta.get("method", IQL_METHOD))
    atomic_write_json(
        run_dir / RUN_FILE, {"format": RUN_FORMAT, "version": run_version(method), **meta, "method": method}
    )


def read_run_meta(run_dir: str | Path) -> dict[str, Any]:
    run_dir = Path(run_dir)
    path = run_dir / RUN_FILE
    if not path.is_file():
        raise RunError(f"no {RUN_FILE}", path=run_dir, hint="not a run directory: train one with `revind train`")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise RunError(f"invalid JSON ({err.msg})", path=path) from err
    if meta.get("format") != RUN_FORMAT or meta.get("version") not in READ_VERSIONS:
        raise RunError(
            f"format {meta.get('format')!r} v{meta.get('version')!r} is not {RUN_FORMAT!r} "
            f"v{' or v'.join(str(v) for v in READ_VERSIONS)}",
            path=path,
            field="format",
            hint="written by a newer toolkit: upgrade, or retrain the run",
        )
    method = meta.setdefault("method", IQL_METHOD)
    if method not in METHODS:
        raise RunError(f"unknown method {method!r}", path=path, field="method", hint=f"one of {', '.join(METHODS)}")
    if meta["version"] != run_version(method):
        raise RunError(
            f"method {method!r} is not a version {meta['version']} run",
            path=path,
            field="method",
            hint="the run.json was edited by hand: retrain the run",
        )
    return meta


def prepare_run_dir(
    run_dir: Path, dataset_fingerprint: str, rewards: Sequence[str], *, resume: bool, overwrite: bool
) -> tuple[dict[str, Any] | None, list[str]]:
    """Check a run directory before training: on ``resume`` its run.json (same frames, same rewards) and
    the reward names it was trained for; otherwise refuse an existing directory unless ``overwrite``
    (then remove it). Returns (the run.json of a resumed run or None, the reward names)."""
    if resume:
        meta = read_run_meta(run_dir)
        if meta["dataset"]["fingerprint"] != dataset_fingerprint:
            raise RunError(
                "was trained on other frames (dataset fingerprint differs)",
                path=run_dir,
                field="dataset.fingerprint",
                hint="resume with the dataset it was trained on",
            )
        if rewards and list(rewards) != list(meta["reward_names"]):
            raise RunError(
                f"was trained for rewards {meta['reward_names']}, not {list(rewards)}",
                path=run_dir,
                field="reward",
                hint="resume with the same --reward flags, or start a new run",
            )
        return meta, list(meta["reward_names"])
    if run_dir.exists():
        if not overwrite:
            raise OutputExistsError(
                "run directory exists",
                path=run_dir,
                hint="pass --resume to continue it, --overwrite to replace it, or another -o",
            )
        shutil.rmtree(run_dir)
    return None, list(rewards)


def save_checkpoint(run_dir: Path, state: dict[str, Any]) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(run_dir / CHECKPOINT_FILE, buf.getvalue())


def load_checkpoint(run_dir: Path) -> dict[str, Any]:
    path = run_dir / CHECKPOINT_FILE
    if not path.is_file():
        raise RunError(f"no {CHECKPOINT_FILE}", path=run_dir, hint="the run never reached its first checkpoint")
    return torch.load(path, map_location="cpu", weights_only=True)


def run_fingerprint(run_dir: Path) -> str:
    h = hashlib.sha256()
    h.update((run_dir / CHECKPOINT_FILE).read_bytes())
    h.update(json.dumps(read_run_meta(run_dir)["config"], sort_keys=True).encode())
    return h.hexdigest()


class TrainedRun:
    """A trained run, ready to evaluate (CPU, no gradients)."""

    def __init__(self, run_dir: Path, meta: dict[str, Any], model: IQLModel, fingerprint: str) -> None:
        self.run_dir = run_dir
        self.meta = meta
        self.config = IQLConfig.from_json(meta["config"])
        self.reward_names: list[str] = list(meta["reward_names"])
        self.head_names: list[str] = list(meta["head_names"])
        self.gamma = float(self.config.gamma)
        self.dataset_fingerprint: str = meta["dataset"]["fingerprint"]
        self.fingerprint = fingerprint
        self.max_training_rho = float(meta["max_training_rho"])
        self.image_size: tuple[int, int] = self.config.image_size
        self.step = int(meta.get("step", 0))
        self.method: str = str(meta.get("method", IQL_METHOD))
        self.model = model.eval()

    @property
    def has_values(self) -> bool:
        """Whether the run has value and Q heads (IQL runs do; baselines have actors only)."""
        return self.method == IQL_METHOD

    # -- frames
    def preprocess(self, jpegs: Sequence[bytes]) -> np.ndarray:
        """JPEG bytes -> uint8 RGB ``(N, h, w, 3)``, exactly as training decoded its frames."""
        return decode_frames_rgb(list(jpegs), self.image_size)

    def preprocess_bgr(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Decoded BGR images (any size, e.g. from the simulator) -> uint8 RGB ``(N, h, w, 3)``."""
        w, h = self.image_size
        out = np.empty((len(images), h, w, 3), dtype=np.uint8)
        for i, img in enumerate(images):
            out[i] = resize_bgr(img, self.image_size)
        return out

    @torch.no_grad()
    def encode(self, frames: np.ndarray, batch_size: int = 512) -> np.ndarray:
        """Encoder features ``(N, feature_dim)`` float32 of uint8 frames ``(N, h, w, 3)``."""
        frames = np.asarray(frames)
        w, h = self.image_size
        if frames.ndim != 4 or frames.shape[1:] != (h, w, 3):
            raise RunError(
                f"frames must be (N, {h}, {w}, 3) uint8, got {frames.shape}",
                path=self.run_dir,
                hint="use run.preprocess() first",
            )
        out = np.empty((len(frames), self.config.feature_dim), dtype=np.float32)
        for i in range(0, len(frames), batch_size):
            chunk = torch.from_numpy(np.array(frames[i : i + batch_size], dtype=np.uint8))  # a writable copy
            out[i : i + len(chunk)] = self.model.encoder(chunk).numpy()
        return out

    # -- heads
    def _value_head(self, name: str) -> Any:
        if not self.has_values:
            raise RunError(
                f"a {self.method} run has policies only, no value heads",
                path=self.run_dir,
                field="method",
                hint="values, step estimates and graphs need an IQL run (`revind train --method iql`)",
            )
        return self._head(name)

    def policy_head(self, reward: str | None) -> str:
        """The head whose actor :meth:`policy` runs under ``reward``.

        IQL: the reward's head (None = the distance head). BC has one actor and no reward: every reward
        runs it. fBC: its one filtered reward (None runs it too); another reward is refused.
        """
        if self.method == IQL_METHOD:
            return reward or DISTANCE
        if self.method == "bc" or reward is None or reward == DISTANCE:
            return self.head_names[0]
        return reward

    def _head(self, name: str) -> Any:
        if name not in self.model.heads:
            raise RunError(
                f"no head for reward {name!r} (have: {', '.join(self.reward_names) or 'none'})",
                path=self.run_dir,
                field="reward",
                hint="train it with `revind train --reward NAME` or `--encoder-from`"
                if self.method == IQL_METHOD
                else f"a {self.method} run is filtered by one reward: train one per reward",
            )
        return self.model.heads[name]

    @torch.no_grad()
    def _rows(self, fn: Any, *arrays: np.ndarray) -> np.ndarray:
        n = len(arrays[0])
        if any(len(a) != n for a in arrays):
            raise ValueError("features, goals (and actions) must have the same number of rows")
        outs = []
        for i in range(0, max(n, 1), EVAL_CHUNK):
            parts = [torch.from_numpy(np.ascontiguousarray(a[i : i + EVAL_CHUNK], dtype=np.float32)) for a in arrays]
            outs.append(fn(torch.cat(parts, 1)).numpy())
        return np.concatenate(outs) if outs else np.zeros((0,), np.float32)

    def value(self, features: np.ndarray, goals: np.ndarray, reward: str) -> np.ndarray:
        """V(s, g) ``(N,)`` under the named reward."""
        return self._rows(self._value_head(reward).v, features, goals)

    def distance_value(self, features: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """V of the distance head (reward −1 per step): ``-(1-γ^d)/(1-γ)`` for d steps."""
        return self.value(features, goals, DISTANCE)

    def steps(self, features: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Step estimate ``d = ln(1 + (1-γ)V_dist) / ln γ`` (finite, ≥ 0)."""
        return steps_from_value(self.distance_value(features, goals), self.gamma)

    def q_value(self, features: np.ndarray, goals: np.ndarray, actions: np.ndarray, reward: str) -> np.ndarray:
        """min(Q₁, Q₂)(s, a, g) ``(N,)``; actions are the 5 waypoints (x, y) in the robot frame, (N, 10)."""
        head = self._value_head(reward)
        return self._rows(lambda x: torch.minimum(*head.q(x)), features, goals, actions)

    def policy(self, features: np.ndarray, goals: np.ndarray, reward: str | None = None) -> np.ndarray:
        """The actor's mean action ``(N, 10)``; which actor: :meth:`policy_head`."""
        return self._rows(self._head(self.policy_head(reward)).actor, features, goals)


def load_run(run_dir: str | Path) -> TrainedRun:
    """Load a run directory (its latest checkpoint) for evaluation."""
    run_dir = Path(run_dir)
    meta = read_run_meta(run_dir)
    config = IQLConfig.from_json(meta["config"])
    if meta["method"] == IQL_METHOD:
        model: Any = build_model(config, meta["head_names"])
    else:
        from planner.baselines.bc import build_policy_model

        model = build_policy_model(config, meta["head_names"])
    state = load_checkpoint(run_dir)
    model.load_state_dict(state["learner"]["model"])
    return TrainedRun(run_dir, meta, model, run_fingerprint(run_dir))


def now_utc() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
