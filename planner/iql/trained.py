"""A trained run's heads, ready to evaluate (CPU, no gradients).

Evaluations take row-aligned ``features`` (from :meth:`TrainedRun.encode`, computed once per frame) and
``goals`` (``[sin φ, cos φ, ρ]`` from :func:`planner.geometry.relative_goal`), so a graph builder evaluates
many pairs of the same frames at the cost of the small heads only. ``policy(..., reward=None)`` uses the
distance head's actor (every head has its own actor). A baseline's :meth:`TrainedRun.policy` works like
an IQL run's; its value methods raise :class:`RunError`. Load one with :func:`planner.iql.run.load_run`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from datatools.paper_rewards import DISTANCE
from planner.geometry import steps_from_value
from planner.iql.errors import RunError
from planner.iql.frames_cache import decode_frames_rgb, resize_bgr
from planner.iql.networks import IQLModel

if TYPE_CHECKING:
    from planner.iql.run import RunDir

EVAL_CHUNK = 65536


class TrainedRun:
    """A trained run, ready to evaluate (CPU, no gradients)."""

    def __init__(self, directory: RunDir, model: IQLModel, fingerprint: str) -> None:
        meta = directory.meta
        self.directory = directory
        self.run_dir = directory.path
        self.meta = meta
        self.config = meta.config
        self.reward_names: list[str] = list(meta.reward_names)
        self.head_names: list[str] = list(meta.head_names)
        self.gamma = float(self.config.gamma)
        self.dataset_fingerprint: str = meta.dataset.fingerprint
        self.fingerprint = fingerprint
        self.max_training_rho = meta.max_training_rho
        self.image_size: tuple[int, int] = self.config.image_size
        self.step = meta.step
        self.method: str = meta.method
        self.model = model.eval()

    @property
    def has_values(self) -> bool:
        """Whether the run has value and Q heads (IQL runs do; baselines have actors only)."""
        return not self.meta.is_baseline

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
        if self.has_values:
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
                if self.has_values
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
