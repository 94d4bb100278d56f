"""Closed loop: drive a robot in a world with velocity commands or waypoint targets.

>>> env = SimEnv(World.generate(3, 120.0), image_size=(160, 120), seed=0)   # doctest: +SKIP
>>> obs = env.reset(np.array([20.0, 30.0, 0.0]))
>>> obs = env.step(1.0, 0.2)                 # linear m/s, angular rad/s, for one ~0.28 s step
>>> obs = env.step_towards(np.array([25.0, 31.0]))   # one pure-pursuit step to a world point

Each :class:`SimObservation` has the JPEG (as a robot would record it), GPS lat/lon with the same noise
model as the recorded drives (NaN during a dropout), the compass heading (ENU radians CCW from east),
the collision flag, and the true pose for scoring. After a collision the robot stays where it touched;
further steps may drive it away.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from datatools.synth.camera import Camera, CameraConfig, Exposure
from datatools.synth.errors import SynthInputError
from datatools.synth.robot import RobotConfig, SensorConfig, gps_bias_step, is_blocked, unicycle_step, wrap_angle
from datatools.synth.world import World


@dataclass
class SimObservation:
    jpeg: bytes
    lat: float
    lon: float
    heading: float  # compass, ENU radians CCW from east
    collision: bool
    outside: bool
    true_pose: np.ndarray  # (x, y, yaw) world metres / radians
    time: float


class SimEnv:
    """A closed-loop simulator over one world; see the module docstring."""

    def __init__(
        self,
        world: World,
        image_size: tuple[int, int] = (640, 480),
        *,
        seed: int = 0,
        camera: CameraConfig | None = None,
        robot: RobotConfig | None = None,
        sensors: SensorConfig | None = None,
        exposure: Exposure | None = None,
    ) -> None:
        self.world = world
        self.camera = Camera(image_size, camera)
        self.robot = robot or RobotConfig()
        self.sensors = sensors or SensorConfig()
        self.rng = np.random.default_rng(seed)
        self.exposure = exposure or Exposure()
        self.pose = np.zeros(3)
        self.time = 0.0
        self.collision = False
        self.outside = False
        self._gps_bias = np.zeros(2)

    def reset(self, pose: np.ndarray) -> SimObservation:
        pose = np.asarray(pose, np.float64)
        if pose.shape != (3,):
            raise SynthInputError("pose must be (x, y, yaw)", field="pose")
        if not bool(self.world.in_bounds(pose[:2])) or is_blocked(self.world, pose[:2], self.robot.radius_m):
            raise SynthInputError(
                f"pose ({pose[0]:.1f}, {pose[1]:.1f}) is outside the map or in an obstacle",
                field="pose",
                hint="start on free ground",
            )
        self.pose = pose.copy()
        self.time = 0.0
        self.collision = self.outside = False
        self._gps_bias = self.rng.normal(0, self.sensors.gps_bias_init_m, 2)
        return self.observe()

    def step(self, linear: float, angular: float, dt: float | None = None) -> SimObservation:
        """Apply a velocity command for one step (default: a random 0.25 / 0.30 s like RECON)."""
        dt = float(self.rng.choice(self.robot.step_dt)) if dt is None else float(dt)
        res = unicycle_step(self.world, self.pose, linear, angular, dt, self.robot)
        self.pose = res.pose
        self.collision, self.outside = res.collided, res.outside
        self.time += dt
        self._gps_bias = gps_bias_step(self._gps_bias, self.rng, self.sensors)
        return self.observe()

    def step_towards(self, target_xy: np.ndarray, speed: float = 1.0, lookahead_m: float = 1.4) -> SimObservation:
        """One pure-pursuit step towards a world point (slows down and turns on the spot when it is behind)."""
        tx, ty = (float(v) for v in np.asarray(target_xy)[:2])
        dist = math.hypot(tx - self.pose[0], ty - self.pose[1])
        alpha = float(wrap_angle(math.atan2(ty - self.pose[1], tx - self.pose[0]) - self.pose[2]))
        v = min(speed, dist / 0.3) * max(0.0, math.cos(alpha))
        w = 2.0 * max(speed, 0.3) * math.sin(alpha) / max(lookahead_m, 1e-3)
        if abs(alpha) > 1.2:
            v, w = 0.0, math.copysign(self.robot.max_angular, alpha)
        return self.step(v, w)

    def observe(self) -> SimObservation:
        gps_ok = self.rng.random() >= self.sensors.gps_dropout_prob * 0.05
        noisy = self.pose[:2] + self._gps_bias + self.rng.normal(0, self.sensors.gps_sigma_m, 2)
        lat, lon = self.world.world_to_latlon(noisy) if gps_ok else (math.nan, math.nan)
        heading = float(wrap_angle(self.pose[2] + self.rng.normal(0, self.sensors.compass_sigma)))
        return SimObservation(
            jpeg=self.camera.render_jpeg(self.world, self.pose, self.exposure),
            lat=float(lat),
            lon=float(lon),
            heading=heading,
            collision=self.collision,
            outside=self.outside,
            true_pose=self.pose.copy(),
            time=self.time,
        )
