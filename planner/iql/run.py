"""A run directory, and the Python API that loads one and evaluates its heads.

``RUN_DIR/``::

    run.json        format, config, rewards and their specs, dataset fingerprint, max_training_rho, status
    checkpoint.pt   model, target Qs, optimisers and metrics rows (resumable; batch k is drawn from RNG (seed, k))
    metrics.csv     per logging interval: losses and V statistics per head, terminal and collision fractions

:func:`load_run` returns a :class:`TrainedRun`. Its evaluations take row-aligned ``features`` (from
:meth:`TrainedRun.encode`, computed once per frame) and ``goals`` (``[sin φ, cos φ, ρ]`` from
:func:`planner.geometry.relative_goal`), so a graph builder evaluates many pairs of the same frames at the
cost of the small heads only. ``policy(..., reward=None)`` uses the distance head's actor (every head has
its own actor).
"""

from __future__ import annotations

import hashlib
import io
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from datatools.atomic import atomic_write_bytes, atomic_write_json
from planner.geometry import steps_from_value
from planner.iql.config import IQLConfig
from planner.iql.errors import RunError
from planner.iql.frames_cache import decode_frames, resize_bgr
from planner.iql.networks import IQLModel, build_model
from planner.iql.sampler import DISTANCE_HEAD

RUN_FORMAT = "revind-iql-run"
RUN_VERSION = 1
RUN_FILE = "run.json"
CHECKPOINT_FILE = "checkpoint.pt"
METRICS_FILE = "metrics.csv"
EVAL_CHUNK = 65536


def write_run_meta(run_dir: Path, meta: dict[str, Any]) -> None:
    atomic_write_json(run_dir / RUN_FILE, {"format": RUN_FORMAT, "version": RUN_VERSION, **meta})


def read_run_meta(run_dir: str | Path) -> dict[str, Any]:
    run_dir = Path(run_dir)
    path = run_dir / RUN_FILE
    if not path.is_file():
        raise RunError(f"no {RUN_FILE}", path=run_dir, hint="not a run directory: train one with `revind train`")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise RunError(f"invalid JSON ({err.msg})", path=path) from err
    if meta.get("format") != RUN_FORMAT or meta.get("version") != RUN_VERSION:
        raise RunError(
            f"format {meta.get('format')!r} v{meta.get('version')!r} is not {RUN_FORMAT!r} v{RUN_VERSION}",
            path=path,
            field="format",
        )
    return meta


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
        self.model = model.eval()

    # -- frames
    def preprocess(self, jpegs: Sequence[bytes]) -> np.ndarray:
        """JPEG bytes -> uint8 RGB ``(N, h, w, 3)``, exactly as training decoded its frames."""
        return decode_frames(list(jpegs), self.image_size)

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
    def _head(self, name: str) -> Any:
        if name not in self.model.heads:
            raise RunError(
                f"no head for reward {name!r} (have: {', '.join(self.reward_names)})",
                path=self.run_dir,
                field="reward",
                hint="train it with `revind train --reward NAME` or `--encoder-from`",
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
        return self._rows(self._head(reward).v, features, goals)

    def distance_value(self, features: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """V of the distance head (reward −1 per step): ``-(1-γ^d)/(1-γ)`` for d steps."""
        return self.value(features, goals, DISTANCE_HEAD)

    def steps(self, features: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Step estimate ``d = ln(1 + (1-γ)V_dist) / ln γ`` (finite, ≥ 0)."""
        return steps_from_value(self.distance_value(features, goals), self.gamma)

    def q_value(self, features: np.ndarray, goals: np.ndarray, actions: np.ndarray, reward: str) -> np.ndarray:
        """min(Q₁, Q₂)(s, a, g) ``(N,)``; actions are the 5 waypoints (x, y) in the robot frame, (N, 10)."""
        head = self._head(reward)
        return self._rows(lambda x: torch.minimum(*head.q(x)), features, goals, actions)

    def policy(self, features: np.ndarray, goals: np.ndarray, reward: str | None = None) -> np.ndarray:
        """The actor's mean action ``(N, 10)``; ``reward=None`` = the distance head's actor."""
        return self._rows(self._head(reward or DISTANCE_HEAD).actor, features, goals)


def load_run(run_dir: str | Path) -> TrainedRun:
    """Load a run directory (its latest checkpoint) for evaluation."""
    run_dir = Path(run_dir)
    meta = read_run_meta(run_dir)
    config = IQLConfig.from_json(meta["config"])
    model = build_model(config, meta["head_names"])
    state = load_checkpoint(run_dir)
    model.load_state_dict(state["learner"]["model"])
    return TrainedRun(run_dir, meta, model, run_fingerprint(run_dir))


def now_utc() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
