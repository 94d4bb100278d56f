"""Goal relabelling (hindsight goals from the same trajectory), reusable by IQL and BC-style baselines.

Per sample, a frame ``t`` (with a next frame ``t+1`` in its trajectory) and a goal frame:

* with probability ``p_reach`` the goal is frame ``t`` or ``t+1`` (``t`` any frame of a trajectory of
  at least 2 frames; at its last frame the goal and ``s'`` are ``t`` itself): terminal, reward 0, mask 0;
* otherwise the goal is ``goal_min_steps..goal_max_steps`` frames ahead (uniform; ``t`` is drawn among the
  frames that have at least ``goal_min_steps`` frames after them): reward ``r(s_t)``, mask 1;
* a collision flag anywhere in frames ``t..t+collision_window`` makes it terminal with reward ``-C``
  instead (``C`` above the cost of the farthest goal, :meth:`IQLConfig.collision_cost_floor`; never 0, so a
  crash never looks like arriving).

Goals are ``[sin φ, cos φ, ρ]`` in the robot frame at ``t`` (``goal``) and at ``t+1`` (``next_goal``, for
``V(s', g)``); the action is the next ``num_waypoints`` positions in the robot frame at ``t``, flattened
``(x1, y1, x2, y2, ...)``, repeating the last frame of the trajectory past its end. Poses come from the
odometry (x, y, yaw) or, with ``goal_source='gps'``, from (east, north, heading); frames without a finite
pose split a trajectory into segments and goals never cross a split.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from datatools.dataset import Dataset
from datatools.paper_rewards import DISTANCE
from planner.geometry import relative_goal, to_robot_frame
from planner.iql.config import IQLConfig
from planner.iql.errors import TrainingInputError

POSE_COLUMNS = {"odometry": ("x", "y", "yaw"), "gps": ("east", "north", "heading")}


@dataclass
class RelabelledBatch:
    """One batch of relabelled transitions (numpy; images are fetched by the caller from ``frame``)."""

    frame: NDArray[np.int64]
    next_frame: NDArray[np.int64]
    goal_frame: NDArray[np.int64]
    goal: NDArray[np.float32]
    next_goal: NDArray[np.float32]
    action: NDArray[np.float32]
    reward: NDArray[np.float32]
    """(B, heads) in the sampler's ``head_names`` order."""
    mask: NDArray[np.float32]
    """0 on terminal samples (reached or collided), 1 otherwise."""
    reached: NDArray[np.bool_]
    collided: NDArray[np.bool_]

    @property
    def terminal_fraction(self) -> float:
        return float(1.0 - self.mask.mean())

    @property
    def collision_fraction(self) -> float:
        return float(self.collided.mean())


@dataclass
class TrajectoryData:
    """Per-frame arrays the sampler needs, in dataset row order."""

    traj_id: Sequence[str] | NDArray
    px: NDArray[np.float64]
    py: NDArray[np.float64]
    heading: NDArray[np.float64]
    collision: NDArray[np.bool_]

    @classmethod
    def from_dataset(cls, dataset: Dataset, goal_source: str = "odometry") -> TrajectoryData:
        cols = POSE_COLUMNS[goal_source]
        t = dataset.read_columns(["traj_id", *cols, "collision"])

        def col(name: str) -> NDArray:
            return t.column(name).to_numpy(zero_copy_only=False)

        return cls(
            traj_id=np.asarray(t.column("traj_id").to_pylist(), dtype=object),
            px=col(cols[0]).astype(np.float64),
            py=col(cols[1]).astype(np.float64),
            heading=col(cols[2]).astype(np.float64),
            collision=col("collision").astype(bool),
        )


def segment_bounds(traj_id: Sequence[str] | NDArray, valid: NDArray[np.bool_]) -> tuple[NDArray, NDArray]:
    """Per frame, the first and last frame of its segment (same trajectory, consecutive valid poses).

    Invalid frames get ``first = last = -1``.
    """
    n = len(valid)
    ids = np.asarray(traj_id, dtype=object)
    new_seg = np.ones(n, dtype=bool)
    if n > 1:
        new_seg[1:] = (ids[1:] != ids[:-1]) | ~valid[:-1]
    seg = np.cumsum(new_seg) - 1
    idx = np.arange(n)
    first = np.full(seg[-1] + 1 if n else 0, n, dtype=np.int64)
    last = np.full_like(first, -1)
    np.minimum.at(first, seg[valid], idx[valid])
    np.maximum.at(last, seg[valid], idx[valid])
    out_first = np.where(valid, first[seg], -1)
    out_last = np.where(valid, last[seg], -1)
    return out_first.astype(np.int64), out_last.astype(np.int64)


class GoalSampler:
    """Draws relabelled batches; see the module docstring for the distribution."""

    def __init__(
        self,
        data: TrajectoryData,
        rewards: Mapping[str, NDArray[np.float32]],
        config: IQLConfig,
        *,
        with_distance_head: bool = True,
    ) -> None:
        self.config = config
        self.px, self.py, self.heading = data.px, data.py, data.heading
        n = len(self.px)
        valid = np.isfinite(self.px) & np.isfinite(self.py) & np.isfinite(self.heading)
        self.first, self.last = segment_bounds(data.traj_id, valid)
        self.head_names = [name for name in rewards]
        if with_distance_head:
            self.head_names.append(DISTANCE)
        table = np.empty((n, len(self.head_names)), dtype=np.float32)
        for k, name in enumerate(self.head_names):
            table[:, k] = -1.0 if name == DISTANCE else np.asarray(rewards[name], dtype=np.float32)
        self.reward_table = table
        frames = np.arange(n)
        # A trajectory's last frame can be reached too (its s' is itself, unused under mask 0); without
        # it, V(s', g = s') at a trajectory's end would be trained by nothing.
        self.reach_pool = frames[valid & (self.last > self.first)]
        self.transition_pool = frames[valid & (frames < self.last)]
        self.far_pool = frames[valid & (frames + config.goal_min_steps <= self.last)]
        if len(self.reach_pool) == 0:
            raise TrainingInputError(
                "no trajectory has 2 frames with a pose",
                field=POSE_COLUMNS[config.goal_source][0],
                hint="the dataset needs trajectories of at least 2 frames with finite poses",
            )
        self.collision_ahead = self._collision_ahead(np.asarray(data.collision, dtype=bool))

    def _collision_ahead(self, collision: NDArray[np.bool_]) -> NDArray[np.bool_]:
        n = len(collision)
        ahead = collision.copy()
        for k in range(1, self.config.collision_window + 1):
            j = np.minimum(np.arange(n) + k, n - 1)
            ahead |= collision[j] & (np.arange(n) + k <= self.last)
        return ahead

    # -- sampling
    def sample_indices(self, rng: np.random.Generator, size: int) -> tuple[NDArray, NDArray, NDArray]:
        """(frame t, goal frame, reached flag) for ``size`` samples."""
        cfg = self.config
        reached = rng.random(size) < cfg.p_reach
        if len(self.far_pool) == 0:
            reached[:] = True
        t = np.empty(size, dtype=np.int64)
        goal = np.empty(size, dtype=np.int64)
        n_reach = int(reached.sum())
        t_reach = self.reach_pool[rng.integers(0, len(self.reach_pool), n_reach)]
        t[reached] = t_reach
        goal[reached] = np.minimum(t_reach + rng.integers(0, 2, n_reach), self.last[t_reach])
        far = ~reached
        n_far = size - n_reach
        if n_far:
            t_far = self.far_pool[rng.integers(0, len(self.far_pool), n_far)]
            hi = np.minimum(cfg.goal_max_steps, self.last[t_far] - t_far)
            offset = cfg.goal_min_steps + np.floor(rng.random(n_far) * (hi - cfg.goal_min_steps + 1)).astype(np.int64)
            t[far] = t_far
            goal[far] = t_far + offset
        return t, goal, reached

    def sample(self, rng: np.random.Generator, size: int) -> RelabelledBatch:
        t, g, reached = self.sample_indices(rng, size)
        return self.batch_for(t, g, reached)

    def batch_for(self, t: NDArray, g: NDArray, reached: NDArray[np.bool_]) -> RelabelledBatch:
        """The relabelled transitions for given frame / goal frame / reached choices."""
        cfg = self.config
        nxt = np.minimum(t + 1, self.last[t])
        px, py, hd = self.px, self.py, self.heading
        goal = relative_goal(px[t], py[t], hd[t], px[g], py[g])
        next_goal = relative_goal(px[nxt], py[nxt], hd[nxt], px[g], py[g])
        ahead = np.minimum(t[:, None] + np.arange(1, cfg.num_waypoints + 1), self.last[t][:, None])
        waypoints = to_robot_frame(px[t][:, None], py[t][:, None], hd[t][:, None], px[ahead], py[ahead])
        collided = self.collision_ahead[t]
        reward = self.reward_table[t].copy()
        reward[reached] = 0.0
        reward[collided] = -cfg.collision_cost
        mask = (~(reached | collided)).astype(np.float32)
        return RelabelledBatch(
            frame=t,
            next_frame=nxt,
            goal_frame=g,
            goal=goal,
            next_goal=next_goal,
            action=waypoints.reshape(len(t), -1).astype(np.float32),
            reward=reward,
            mask=mask,
            reached=reached,
            collided=collided,
        )

    def goal_distance_percentile(self, q: float = 99.0, samples: int = 100_000, seed: int = 0) -> float:
        """The ``q``-th percentile of ρ (metres) of the training goals (deterministic for ``seed``)."""
        t, g, _ = self.sample_indices(np.random.default_rng(seed), samples)
        rho = np.hypot(self.px[g] - self.px[t], self.py[g] - self.py[t])
        return float(np.percentile(rho, q))


def random_crop(images: NDArray[np.uint8], pad: int, rng: np.random.Generator) -> NDArray[np.uint8]:
    """DrQ-style shift augmentation: pad ``(B, h, w, C)`` by ``pad`` (edge replicate), crop back at random."""
    if pad <= 0:
        return np.ascontiguousarray(images)
    b, h, w, _ = images.shape
    padded = np.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    oy = rng.integers(0, 2 * pad + 1, size=(b,))
    ox = rng.integers(0, 2 * pad + 1, size=(b,))
    rows = (oy[:, None] + np.arange(h))[:, :, None]
    cols = (ox[:, None] + np.arange(w))[:, None, :]
    return padded[np.arange(b)[:, None, None], rows, cols]
