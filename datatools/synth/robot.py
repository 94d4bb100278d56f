"""Robot kinematics and sensors: a unicycle at ~3.6 Hz with collisions, GPS, odometry, compass.

Headings: the true yaw is ENU (radians counter-clockwise from east); the compass reading returned by
:func:`sensor_readings` is that plus noise (the HDF5 writer turns it into the real files' bearing,
clockwise from north). ``jackal/yaw`` and ``jackal/position`` are odometry: integrated
from noisy wheel speeds in a frame that starts at a random offset and rotation, and that drifts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import overload

import numpy as np
from scipy.signal import lfilter

from datatools.synth.world import World


@dataclass(frozen=True)
class RobotConfig:
    """Jackal-like unicycle. Steps alternate 0.25 / 0.30 s like RECON's (mean 3.6 Hz)."""

    radius_m: float = 0.3  # robot footprint radius (collisions)
    max_linear: float = 1.25  # top speed, m/s
    max_angular: float = 1.6  # top turn rate, rad/s
    step_dt: tuple[float, ...] = (0.25, 0.30)  # durations of consecutive control steps, cycled, seconds
    substeps: int = 3  # integration substeps per control step (collision checks)
    close_margin_m: float = 0.25  # collision/close: within this of an obstacle (beyond the radius)


@dataclass(frozen=True)
class SensorConfig:
    """Noise of the recorded sensors (metres, radians, seconds)."""

    gps_sigma_m: float = 0.8  # white noise per fix
    gps_bias_init_m: float = 1.5  # the slowly varying bias: its standard deviation per axis, at any time
    gps_bias_tau_steps: float = 120.0
    """Correlation time of the bias (first-order Gauss-Markov, ~35 s). A random walk instead grows without
    bound: ~4 m per axis by the end of a 600-step traversal, which no receiver does."""
    gps_dropout_prob: float = 0.15  # chance per trajectory of one dropout burst
    gps_dropout_steps: tuple[int, int] = (3, 20)  # length of a dropout burst, steps (range)
    odom_scale_sigma: float = 0.03  # odometry speed scale error per trajectory (relative)
    odom_yaw_rate_bias_sigma: float = 0.01  # rad/s
    odom_speed_noise: float = 0.03  # m/s
    odom_yaw_rate_noise: float = 0.02  # rad/s
    compass_sigma: float = 0.06  # compass white noise per reading, rad
    compass_bias_sigma: float = 0.05  # compass bias per trajectory, rad
    altitude_m: float = 10.0  # GPS altitude recorded


def gps_bias_step(bias: np.ndarray, rng: np.random.Generator, config: SensorConfig) -> np.ndarray:
    """One step of the bias process: b <- a*b + sqrt(1 - a^2)*sigma*N(0, 1), stationary std sigma."""
    a = math.exp(-1.0 / max(config.gps_bias_tau_steps, 1e-9))
    return a * bias + math.sqrt(1.0 - a * a) * config.gps_bias_init_m * rng.normal(0, 1, 2)


def gps_bias(rng: np.random.Generator, t_len: int, config: SensorConfig) -> np.ndarray:
    """``(t_len, 2)`` bias of one trajectory's fixes, starting from the stationary distribution."""
    a = math.exp(-1.0 / max(config.gps_bias_tau_steps, 1e-9))
    shocks = rng.normal(0, 1, (t_len, 2)) * (math.sqrt(1.0 - a * a) * config.gps_bias_init_m)
    shocks[0] = rng.normal(0, config.gps_bias_init_m, 2)
    return lfilter([1.0], [1.0, -a], shocks, axis=0)


@dataclass
class StepResult:
    pose: np.ndarray  # (3,) x, y, yaw after the step
    collided: bool  # hit an obstacle (stopped at the contact point)
    outside: bool  # left the map


@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...
@overload
def wrap_angle(a: float) -> float: ...
def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def is_blocked(world: World, xy: np.ndarray, radius_m: float) -> bool:
    rc = world.world_to_cell(np.asarray(xy))
    n_rows, n_cols = world.shape
    if not (0 <= rc[0] < n_rows and 0 <= rc[1] < n_cols):
        return True
    return bool(world.blocked(radius_m)[rc[0], rc[1]])


def unicycle_step(
    world: World, pose: np.ndarray, linear: float, angular: float, dt: float, config: RobotConfig
) -> StepResult:
    """Integrate one step; on contact the robot stops at the last free sub-step position."""
    v = float(np.clip(linear, -config.max_linear, config.max_linear))
    w = float(np.clip(angular, -config.max_angular, config.max_angular))
    x, y, yaw = (float(p) for p in pose)
    h = dt / config.substeps
    for _ in range(config.substeps):
        nyaw = yaw + w * h
        mid = yaw + 0.5 * w * h
        nx, ny = x + v * h * math.cos(mid), y + v * h * math.sin(mid)
        if not bool(world.in_bounds(np.array([nx, ny]))):
            return StepResult(np.array([x, y, float(wrap_angle(nyaw))]), False, True)
        if is_blocked(world, np.array([nx, ny]), config.radius_m):
            return StepResult(np.array([x, y, float(wrap_angle(nyaw))]), True, False)
        x, y, yaw = nx, ny, nyaw
    return StepResult(np.array([x, y, float(wrap_angle(yaw))]), False, False)


def ray_ranges(
    world: World,
    pose: np.ndarray,
    rel_angles: np.ndarray,
    max_range: float,
    step: float = 0.1,
    inflate_m: float = 0.0,
) -> np.ndarray:
    """Distance along each ray (relative angle, radians CCW from forward) to the first obstacle cell
    (or, with ``inflate_m``, the first cell within that distance of one); ``inf`` when nothing within
    ``max_range``. The map edge counts as an obstacle."""
    d = np.arange(step, max_range + 1e-9, step, dtype=np.float32)
    ang = float(pose[2]) + np.asarray(rel_angles, np.float64)
    m = world.m_per_cell
    n_rows, n_cols = world.shape
    # cell coordinates directly (this runs for every frame: avoid the generic lookups)
    cx = float(pose[0]) / m + (np.cos(ang).astype(np.float32) / m)[:, None] * d[None, :]
    cy = float(pose[1]) / m + (np.sin(ang).astype(np.float32) / m)[:, None] * d[None, :]
    ci = np.floor(cx).astype(np.int32)
    ri = np.floor(cy).astype(np.int32)
    inside = (ci >= 0) & (ci < n_cols) & (ri >= 0) & (ri < n_rows)
    mask = world.blocked(inflate_m) if inflate_m > 0 else world.solid_mask()
    flat = np.where(inside, ri * n_cols + ci, 0)
    hit = ~inside | mask.ravel()[flat]
    first = np.argmax(hit, axis=1)
    return np.where(hit[np.arange(len(ang)), first], d[first].astype(np.float64), np.inf)


def sensor_readings(
    world: World,
    poses: np.ndarray,
    linear: np.ndarray,
    angular: np.ndarray,
    times: np.ndarray,
    rng: np.random.Generator,
    config: SensorConfig,
) -> dict[str, np.ndarray]:
    """Noisy GPS (lat/lon), odometry pose and velocities, compass, for a trajectory of true poses.

    ``linear``/``angular`` are the true velocities over the step that starts at each frame.
    """
    t_len = len(poses)
    # GPS: white noise plus a slowly wandering bias, and possibly one dropout burst.
    bias = gps_bias(rng, t_len, config)
    gps_xy = poses[:, :2] + bias + rng.normal(0, config.gps_sigma_m, (t_len, 2))
    latlong = world.world_to_latlon(gps_xy)
    fixed = np.ones(t_len, bool)
    if t_len > 4 and rng.random() < config.gps_dropout_prob:
        n = int(rng.integers(*config.gps_dropout_steps))
        s = int(rng.integers(0, max(1, t_len - n)))
        fixed[s : s + n] = False
    latlong[~fixed] = np.nan

    # Odometry: integrate measured wheel speeds (scale error, yaw-rate bias) from a random frame.
    dt = np.diff(times, append=times[-1])
    scale = 1.0 + rng.normal(0, config.odom_scale_sigma)
    yaw_bias = rng.normal(0, config.odom_yaw_rate_bias_sigma)
    v_meas = linear * scale + rng.normal(0, config.odom_speed_noise, t_len)
    w_meas = angular + yaw_bias + rng.normal(0, config.odom_yaw_rate_noise, t_len)
    odom = np.zeros((t_len, 3))
    odom[0] = [rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-math.pi, math.pi)]
    for i in range(1, t_len):
        x, y, yaw = odom[i - 1]
        mid = yaw + 0.5 * w_meas[i - 1] * dt[i - 1]
        odom[i] = [
            x + v_meas[i - 1] * dt[i - 1] * math.cos(mid),
            y + v_meas[i - 1] * dt[i - 1] * math.sin(mid),
            yaw + w_meas[i - 1] * dt[i - 1],
        ]
    odom[:, 2] = wrap_angle(odom[:, 2])

    compass_bias = rng.normal(0, config.compass_bias_sigma)
    compass = wrap_angle(poses[:, 2] + compass_bias + rng.normal(0, config.compass_sigma, t_len))
    heading = poses[:, 2]
    vel_enu = np.stack([linear * np.cos(heading), linear * np.sin(heading), np.zeros(t_len)], axis=1)
    return {
        "latlong": latlong,
        "gps_fixed": fixed,
        "gps_velocity": vel_enu + rng.normal(0, 0.05, (t_len, 3)) * [1, 1, 0],
        "altitude": config.altitude_m + rng.normal(0, 0.3, t_len),
        "odom_position": np.concatenate([odom[:, :2], np.zeros((t_len, 1))], axis=1),
        "odom_yaw": odom[:, 2],
        "odom_linear": v_meas,
        "odom_angular": w_meas,
        "compass": compass,
    }
