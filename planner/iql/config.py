"""Every hyperparameter of goal-conditioned IQL in one dataclass, with the ``paper`` and ``cpu`` presets.

AWR convention (multiply form): the actor's sample weight is ``min(exp(beta * (Q - V)), awr_weight_cap)``.
The ReViND code's ``A_scaling = 1.0`` is ``beta = 1``; rlkit's IQL divides by 0.1, which is ``beta = 10``
here. Default ``beta = 1.0``: with reward −1 per step an advantage of 1 is one step saved, and
``exp(1)`` per step already ranks actions while rarely hitting the cap (β = 10 saturates the cap at
half a step of advantage, so the actor would copy only the luckiest samples).

Value propagation: the Polyak target moves a fraction ``polyak`` per step, so a value needs roughly
``1 / polyak`` steps to pass one Bellman backup into the target and ``total_steps * polyak`` (both phases
move the target) ≳ the goal horizon for values to reach the farthest goals. ``paper``: 0.005 x its 1M
default steps = 5000 ≫ 50. ``cpu``: 0.02 x (3000 + 3000) = 120 ≥ 25 (its goal horizon).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

PRESETS = ("paper", "cpu")
GOAL_SOURCES = ("odometry", "gps")


@dataclass
class IQLConfig:
    """Hyperparameters of one training run (the defaults are the ``paper`` preset)."""

    # -- encoder and heads
    encoder_channels: tuple[int, ...] = (16, 32, 32)
    """Impala stages: conv 3x3, max-pool 3x3 stride 2, then ``encoder_blocks`` residual blocks each."""
    encoder_blocks: int = 2  # residual blocks per Impala stage
    feature_dim: int = 50
    """Impala output -> Dense(feature_dim) -> LayerNorm -> tanh; concatenated with the goal."""
    hidden_dims: tuple[int, ...] = (256, 256)
    """MLP of every value, Q and actor head."""
    image_width: int = 64  # frames are resized to this width
    image_height: int = 48  # and this height
    crop_pad: int = 4
    """Random-crop augmentation: pad by this many pixels (edge replicate) and crop back."""

    # -- relabelling (planner.iql.sampler)
    p_reach: float = 0.1
    """Probability that the goal is the current or next frame: a terminal sample with reward 0."""
    goal_min_steps: int = 10  # nearest goal ahead, in frames (see goal_max_steps)
    goal_max_steps: int = 50
    """Other goals are uniformly goal_min_steps..goal_max_steps frames ahead in the same trajectory."""
    collision_window: int = 2
    """A collision flag at frames t..t+collision_window makes the sample terminal with reward -C."""
    collision_cost: float = 100.0
    """C: a crash within the window is terminal with reward -C; above :meth:`IQLConfig.collision_cost_floor`."""
    num_waypoints: int = 5
    """Action = the next num_waypoints positions (x, y) in the robot frame."""
    goal_source: str = "odometry"
    """'odometry' (x, y, yaw: locally consistent) or 'gps' (east, north, heading)."""

    # -- IQL
    gamma: float = 0.99  # discount
    expectile: float = 0.9  # tau of the expectile loss of V
    beta: float = 1.0
    """AWR inverse temperature, multiply form: weight = exp(beta * (Q - V)) (see the module docstring)."""
    awr_weight_cap: float = 100.0  # AWR weights are clipped to this
    polyak: float = 0.005
    """Target Q <- (1 - polyak) * target + polyak * Q after every step."""
    learning_rate: float = 3e-4  # Adam, every network
    batch_size: int = 256  # samples per update
    steps: int = 1_000_000  # gradient updates end to end (phase 1: the encoder learns)
    phase2_steps: int = 0
    """Phase 2: this many more updates of the heads and actors on cached crop features of the phase-1 encoder."""

    # -- frozen encoder (--encoder-from)
    feature_crops: int = 4
    """Random crops per frame whose features are cached when training heads on a frozen encoder."""

    # -- bookkeeping
    seed: int = 0  # seeds sampling, initialisation and augmentation
    log_every: int = 100  # metrics line every this many updates
    checkpoint_every: int = 1000  # checkpoint.pt every this many updates (resume point)
    threads: int | None = None
    """torch.set_num_threads; None = leave torch's default."""
    preset: str = "paper"

    @property
    def image_size(self) -> tuple[int, int]:
        return (self.image_width, self.image_height)

    @property
    def total_steps(self) -> int:
        """Updates of both phases: the run is complete at this step."""
        return self.steps + self.phase2_steps

    def collision_cost_floor(self, k_max: float = 1.0) -> float:
        """The largest discounted cost of a goal this config trains on: ``goal_max_steps`` ahead at ``k_max``
        per step, ``k_max * (1 - γ^goal_max_steps) / (1 - γ)``. C must exceed it, or a crash would look no
        worse than a far goal."""
        return float(k_max * (1.0 - self.gamma**self.goal_max_steps) / (1.0 - self.gamma))

    def check_collision_cost(self, k_max: float) -> None:
        """Refuse a C at or below :meth:`collision_cost_floor` for rewards whose largest per-step cost is ``k_max``."""
        from planner.iql.errors import TrainingInputError

        floor = self.collision_cost_floor(k_max)
        if not self.collision_cost > floor:
            raise TrainingInputError(
                f"collision cost {self.collision_cost:g} is not above {floor:.4g}, the discounted cost of a goal "
                f"{self.goal_max_steps} steps ahead at k_max {k_max:.4g}",
                field="collision_cost",
                hint=f"pass --collision-cost above {floor:.4g}, or a smaller --goal-max-steps",
            )

    def validate(self) -> None:
        from planner.iql.errors import TrainingInputError

        checks = [
            (0.0 <= self.p_reach <= 1.0, "p_reach", "must be in [0, 1]"),
            (1 <= self.goal_min_steps <= self.goal_max_steps, "goal_min_steps", "need 1 <= min <= max"),
            (0.0 < self.gamma < 1.0, "gamma", "must be in (0, 1)"),
            (0.0 < self.expectile < 1.0, "expectile", "must be in (0, 1)"),
            (0.0 < self.polyak <= 1.0, "polyak", "must be in (0, 1]"),
            (self.batch_size >= 1, "batch_size", "must be positive"),
            (self.steps >= 0, "steps", "must be >= 0"),
            (self.phase2_steps >= 0, "phase2_steps", "must be >= 0"),
            (self.goal_source in GOAL_SOURCES, "goal_source", f"one of {GOAL_SOURCES}"),
            (self.collision_window >= 0, "collision_window", "must be >= 0"),
            (self.num_waypoints >= 1, "num_waypoints", "must be >= 1"),
            (self.feature_crops >= 1, "feature_crops", "must be >= 1"),
        ]
        for ok, name, hint in checks:
            if not ok:
                raise TrainingInputError(f"invalid value {getattr(self, name)!r}", field=name, hint=hint)

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> IQLConfig:
        known = {f.name: f for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {}
        for k, v in data.items():
            if k in known:
                kwargs[k] = tuple(v) if isinstance(v, list) else v
        if kwargs.get("collision_cost", 0.0) is None:  # runs recorded when None meant 1 / (1 - gamma)
            kwargs["collision_cost"] = 1.0 / (1.0 - float(kwargs.get("gamma", cls.gamma)))
        return cls(**kwargs)

    def replace(self, **changes: Any) -> IQLConfig:
        return dataclasses.replace(self, **changes)


def paper_preset() -> IQLConfig:
    """The paper / released code: Impala 16/32/32 x 2 blocks on 48x64, batch 256, Polyak 0.005.

    Collision cost C = 100, above the cost of its farthest goal (50 steps ahead: 39.5 at k = 1).
    """
    return IQLConfig(preset="paper")


def cpu_preset() -> IQLConfig:
    """Sized for a 2-core CPU: three rewards plus the distance head in minutes, not hours.

    Impala 8/16/16 x 1 block, heads 128x128, batch 64, Polyak 0.02 and goals 10..25 steps ahead. Two
    phases: 3000 steps end to end (the encoder learns), then 3000 of the heads and actors on cached crop
    features, several times cheaper each; total_steps x polyak = 120 ≥ 25 (values propagate over the
    whole goal horizon). ``python tests/benchmarks/bench_values.py OUT --steps N --phase2-steps M``
    measures the value ranking and both phases' steps/s of a split. One torch thread: with two, torch
    spins on a loaded 2-core machine.

    Collision cost C = 30: it must exceed the cost of the farthest goal trained on (25 steps ahead:
    ``(1 - γ^25) / (1 - γ)`` = 22.2 at k = 1). ``python tests/benchmarks/bench_values.py OUT
    --collision-cost 30 50 100`` measures the value ranking per C.
    """
    return IQLConfig(
        encoder_channels=(8, 16, 16),
        encoder_blocks=1,
        hidden_dims=(128, 128),
        batch_size=64,
        polyak=0.02,
        goal_max_steps=25,
        collision_cost=30.0,
        steps=3000,
        phase2_steps=3000,
        threads=1,
        log_every=100,
        checkpoint_every=1000,
        preset="cpu",
    )


def preset(name: str) -> IQLConfig:
    from planner.iql.errors import TrainingInputError

    if name == "paper":
        return paper_preset()
    if name == "cpu":
        return cpu_preset()
    raise TrainingInputError(f"unknown preset {name!r}", field="preset", hint=f"one of {', '.join(PRESETS)}")
