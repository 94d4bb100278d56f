"""Robot-frame geometry shared by training (odometry x, y, yaw) and the graph (east, north, heading).

Conventions: the robot frame has +x straight ahead and +y to the left; angles are radians,
counter-clockwise positive. A goal is encoded as ``[sin φ, cos φ, ρ]`` where ρ is its distance and φ its
bearing in the robot frame (φ = 0 straight ahead, positive to the left).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

_MIN_LOG_ARG = 1e-12
"""Floor of ``1 + (1-γ)V`` in :func:`steps_from_value`, so the step estimate stays finite."""


def to_robot_frame(x: ArrayLike, y: ArrayLike, yaw: ArrayLike, px: ArrayLike, py: ArrayLike) -> NDArray[np.float64]:
    """Points ``(px, py)`` expressed in the frame of a robot at ``(x, y, yaw)``; shape ``(..., 2)``."""
    x, y, yaw, px, py = (np.asarray(a, dtype=np.float64) for a in (x, y, yaw, px, py))
    dx, dy = px - x, py - y
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)


def relative_goal(x: ArrayLike, y: ArrayLike, yaw: ArrayLike, gx: ArrayLike, gy: ArrayLike) -> NDArray[np.float32]:
    """Goal ``(gx, gy)`` seen from a robot at ``(x, y, yaw)`` as ``[sin φ, cos φ, ρ]``, shape ``(..., 3)``.

    A goal on the robot itself (ρ = 0) is encoded as straight ahead: ``[0, 1, 0]``.
    """
    local = to_robot_frame(x, y, yaw, gx, gy)
    rho = np.hypot(local[..., 0], local[..., 1])
    phi = np.arctan2(local[..., 1], local[..., 0])
    return np.stack([np.sin(phi), np.cos(phi), rho], axis=-1).astype(np.float32)


def steps_from_value(v: ArrayLike, gamma: float) -> NDArray[np.float64]:
    """Step count ``d = ln(1 + (1-γ)V) / ln γ`` of a value under reward −1 per step (inverse of below).

    ``V = -(1-γ^d)/(1-γ)`` lies in ``(-1/(1-γ), 0]``; values outside are clipped so ``d`` is finite and ≥ 0.
    """
    arg = 1.0 + (1.0 - gamma) * np.asarray(v, dtype=np.float64)
    return np.log(np.clip(arg, _MIN_LOG_ARG, 1.0)) / np.log(gamma)


def value_from_steps(d: ArrayLike, gamma: float) -> NDArray[np.float64]:
    """Discounted return ``-(1-γ^d)/(1-γ)`` of ``d`` steps at reward −1 each."""
    return -(1.0 - np.power(gamma, np.asarray(d, dtype=np.float64))) / (1.0 - gamma)
