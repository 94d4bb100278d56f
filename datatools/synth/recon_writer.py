"""Write one simulated drive as a RECON-layout HDF5 file (same keys, dtypes and root attributes).

What the simulator fills and what it leaves (conventions of the real files kept):

- ``images/rgb_left``: one JPEG per step as fixed-length ``|S<maxlen>`` bytes;
  ``images/rgb_right``: empty bytes per step (the simulator renders one camera);
  ``images/thermal`` (T, 32, 32): NaN; ``android/illuminance``: NaN.
- ``gps/latlong`` (T, 2) [lat, lon] degrees with noise, NaN during dropouts; ``gps/is_fixed``;
  ``gps/altitude``; ``gps/velocity`` (T, 3) ENU m/s with noise.
- ``jackal/position`` (T, 3) and ``jackal/yaw``: odometry (drifting, in its own frame);
  ``jackal/linear_velocity``/``angular_velocity``: measured; ``commands/*``: commanded.
- ``imu/compass_bearing``: the real files' convention, a bearing in radians *clockwise from north*,
  wrapped to (-pi, pi]: ``bearing = pi/2 - heading`` where heading is ENU (radians counter-clockwise
  from east), with noise and a per-drive bias. (``datatools.recon`` maps it back with
  ``heading = pi/2 - bearing``.) ``imu/angular_velocity`` (z = yaw rate), ``imu/linear_acceleration``
  (gravity on z), ``imu/magnetometer`` (unit field vector from the heading); ``jackal/imu/*`` likewise.
- ``lidar`` (T, 360): range in metres of ray ``i`` at ``i`` degrees counter-clockwise from forward,
  ``inf`` beyond 20 m.
- ``collision/physical``: the robot touched an obstacle; ``collision/close``: within 0.25 m of one (or
  touching); ``collision/outside_geofence``: left the map; ``flipped``, ``stuck``: False;
  ``collision/any``: their OR.
- Root attributes: ``aligning_times`` (T + 2: rollout start, the T step times, rollout end),
  ``start_times``/``end_times`` (1,), ``inorder_rosbag_fnames`` (1,) ``|S``, ``rollout_number`` int64.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np


def _bytes_array(items: list[bytes]) -> np.ndarray:
    width = max(1, max((len(b) for b in items), default=1))
    return np.array(items, dtype=f"|S{width}")


def write_recon_hdf5(
    path: Path,
    *,
    jpegs: list[bytes],
    times: np.ndarray,
    sensors: dict[str, np.ndarray],
    commands_linear: np.ndarray,
    commands_angular: np.ndarray,
    collision_physical: np.ndarray,
    collision_close: np.ndarray,
    outside: np.ndarray,
    lidar: np.ndarray,
    bag_name: str,
    rollout_number: int,
    end_time: float,
) -> None:
    t_len = len(jpegs)
    f64 = np.float64
    compass = sensors["compass"].astype(f64)  # ENU heading
    bearing = (np.pi / 2 - compass + np.pi) % (2 * np.pi) - np.pi
    yaw_rate = sensors["odom_angular"].astype(f64)
    zeros3 = np.zeros((t_len, 3))
    gyro = zeros3.copy()
    gyro[:, 2] = yaw_rate
    accel = zeros3.copy()
    accel[:, 2] = 9.81
    # Heading -> magnetometer: the horizontal field points north; in the body frame (x forward,
    # y left) north is at angle (pi/2 - heading).
    mag = np.stack([0.4 * np.cos(np.pi / 2 - compass), 0.4 * np.sin(np.pi / 2 - compass), -0.6 * np.ones(t_len)], 1)
    rng = np.random.default_rng(int(times[0] * 1000) % (1 << 31))
    with h5py.File(path, "w") as f:
        f.create_dataset("android/illuminance", data=np.full(t_len, np.nan, f64))
        physical = collision_physical.astype(bool)
        close = collision_close.astype(bool) | physical
        geofence = outside.astype(bool)
        for name, arr in (
            ("physical", physical),
            ("close", close),
            ("flipped", np.zeros(t_len, bool)),
            ("stuck", np.zeros(t_len, bool)),
            ("outside_geofence", geofence),
            ("any", physical | close | geofence),
        ):
            f.create_dataset(f"collision/{name}", data=arr)
        f.create_dataset("commands/angular_velocity", data=commands_angular.astype(f64))
        f.create_dataset("commands/linear_velocity", data=commands_linear.astype(f64))
        f.create_dataset("gps/altitude", data=sensors["altitude"].astype(f64))
        f.create_dataset("gps/is_fixed", data=sensors["gps_fixed"].astype(bool))
        f.create_dataset("gps/latlong", data=sensors["latlong"].astype(f64))
        f.create_dataset("gps/velocity", data=sensors["gps_velocity"].astype(f64))
        f.create_dataset("images/rgb_left", data=_bytes_array(jpegs))
        f.create_dataset("images/rgb_right", data=np.array([b""] * t_len, dtype="|S1"))
        f.create_dataset(
            "images/thermal", data=np.full((t_len, 32, 32), np.nan, f64), compression="gzip", compression_opts=1
        )
        f.create_dataset("imu/angular_velocity", data=gyro + rng.normal(0, 0.01, (t_len, 3)))
        f.create_dataset("imu/compass_bearing", data=bearing)
        f.create_dataset("imu/linear_acceleration", data=accel + rng.normal(0, 0.05, (t_len, 3)))
        f.create_dataset("imu/magnetometer", data=mag + rng.normal(0, 0.01, (t_len, 3)))
        f.create_dataset("jackal/angular_velocity", data=yaw_rate)
        f.create_dataset("jackal/imu/angular_velocity", data=gyro + rng.normal(0, 0.01, (t_len, 3)))
        f.create_dataset("jackal/imu/linear_acceleration", data=accel + rng.normal(0, 0.05, (t_len, 3)))
        f.create_dataset("jackal/linear_velocity", data=sensors["odom_linear"].astype(f64))
        f.create_dataset("jackal/position", data=sensors["odom_position"].astype(f64))
        f.create_dataset("jackal/yaw", data=sensors["odom_yaw"].astype(f64))
        f.create_dataset("lidar", data=lidar.astype(f64), compression="gzip", compression_opts=1)
        start = float(times[0]) - 0.05
        f.attrs["aligning_times"] = np.concatenate([[start], times.astype(f64), [end_time]])
        f.attrs["start_times"] = np.array([start], f64)
        f.attrs["end_times"] = np.array([end_time], f64)
        f.attrs["inorder_rosbag_fnames"] = np.array([bag_name.encode()], dtype=f"|S{len(bag_name.encode())}")
        f.attrs["rollout_number"] = np.int64(rollout_number)
