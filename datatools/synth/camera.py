"""The egocentric forward camera: a pinhole at the robot's camera height, a few degrees pitched up.

Rendering is vectorised per image size. A :class:`Camera` precomputes, for every pixel below the
horizon, the ground point it sees in the robot frame (forward, left) and its distance; per frame the
table is rotated and translated to the pose and the world texture is sampled with one ``cv2.remap``
(plus one remap of the tiled sub-cell detail pattern). Obstacles are 2.5-D: per image column one ray
is marched over the obstacle rasters, and the nearest solid obstacle (buildings, trunks: from the
ground up) and the nearest tree crown in front of it are drawn as vertical spans, which hide what is
behind them. Above the horizon: sky. Distance haze blends far ground and obstacles into the horizon.

The same ground table gives the camera-footprint truth (:meth:`Camera.footprint`): the terrain and
sun fractions of the ground patch seen by the image's bottom-middle ninth (rows >= 2h/3, columns
w/3..2w/3), which lies about 0.8-2.8 m ahead of the robot with the default geometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from datatools.synth.errors import SynthInputError
from datatools.synth.texture import DETAIL_AMPLITUDE, DETAIL_M_PER_TEXEL, DETAIL_TEXELS
from datatools.synth.world import CROWN_CODE, GRASS, PARKING, PAVEMENT, SOLID_CODE, World

SKY_ZENITH_BGR = np.array([225.0, 165.0, 105.0], np.float32)
SKY_HORIZON_BGR = np.array([238.0, 222.0, 205.0], np.float32)
HAZE_BGR = np.array([205.0, 200.0, 192.0], np.float32)
BOUNDARY_BGR = np.array([70.0, 95.0, 80.0], np.float32)  # the hedge round the map
BOUNDARY_HEIGHT_M = 3.0
AUTO_EXPOSURE_TARGET = 125.0


def _mod_texels(a: np.ndarray) -> np.ndarray:
    """``np.mod(a, DETAIL_TEXELS)`` of a float32 array, bit for bit, twenty times faster.

    With a power-of-two period, ``a / T`` and ``floor(a / T) * T`` are exact, so ``a - floor(a / T) * T`` is
    the exact remainder rounded once, as ``np.mod`` gives it (its ``fmod`` is exact, its ``+ T`` rounds once).
    """
    n = np.floor(a * np.float32(1.0 / DETAIL_TEXELS))
    n *= np.float32(DETAIL_TEXELS)
    return np.subtract(a, n, dtype=np.float32)


assert DETAIL_TEXELS & (DETAIL_TEXELS - 1) == 0, "_mod_texels needs a power-of-two period"


@dataclass(frozen=True)
class CameraConfig:
    """Geometry and rendering limits of the forward camera.

    ``pitch_deg`` is positive upwards; with 0.55 m height, 90 degrees horizontal field of view and
    3 degrees up, the horizon sits ~53% down the image and the bottom row sees the ground 0.8 m ahead
    (a 0.25 m cell spans ~100 px there at 640x480).
    """

    hfov_deg: float = 90.0  # horizontal field of view
    height_m: float = 0.55  # camera height above the ground
    pitch_deg: float = 3.0  # camera pitch, positive upwards
    max_range_m: float = 60.0  # rays end here (beyond: sky or haze)
    haze_start_m: float = 22.0  # distance where haze starts to fade the image
    near_step_m: float = 0.1  # ray-march step near the camera
    step_growth: float = 0.015  # ray-march step = max(near_step_m, step_growth * distance)
    min_range_m: float = 0.3  # nearest ground distance rendered


@dataclass(frozen=True)
class Exposure:
    """Per-episode camera jitter: brightness gain, white balance, sensor noise and JPEG quality."""

    gain: float = 1.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    noise_sigma: float = 0.0
    jpeg_quality: int = 90
    noise_seed: int = 0
    auto_exposure: float = 0.0  # strength: frame gain = (target / mean level) ** auto_exposure

    @classmethod
    def random(cls, rng: np.random.Generator) -> Exposure:
        return cls(
            gain=float(rng.uniform(0.78, 1.12)),
            white_balance=tuple(float(x) for x in rng.normal(1.0, 0.03, 3)),  # type: ignore[arg-type]
            noise_sigma=float(rng.uniform(2.0, 5.0)),
            jpeg_quality=int(rng.integers(80, 96)),
            noise_seed=int(rng.integers(1 << 30)),
            auto_exposure=float(rng.uniform(0.4, 0.9)),
        )


def parse_image_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)``."""
    try:
        w_text, h_text = text.lower().split("x")
        w, h = int(w_text), int(h_text)
    except ValueError as exc:
        raise SynthInputError(f"image size {text!r} is not WxH", field="--image-size", hint="e.g. 640x480") from exc
    if not (16 <= w <= 4096 and 12 <= h <= 4096):
        raise SynthInputError(f"image size {w}x{h} out of range", field="--image-size", hint="16..4096 wide")
    return w, h


@dataclass
class Footprint:
    """Terrain fractions of the ground seen by the bottom-middle ninth (occluded samples count as none)."""

    grass: float
    sunny: float
    pavement: float
    parking: float
    visible: float


class Camera:
    """A forward camera for one image size; see the module docstring."""

    def __init__(self, image_size: tuple[int, int] = (640, 480), config: CameraConfig | None = None) -> None:
        self.config = cfg = config or CameraConfig()
        self.width, self.height = int(image_size[0]), int(image_size[1])
        w, h = self.width, self.height
        self.f = (w / 2) / math.tan(math.radians(cfg.hfov_deg) / 2)
        self.cx, self.cy = w / 2, h / 2
        p = math.radians(cfg.pitch_deg)
        self._sin_p, self._cos_p = math.sin(p), math.cos(p)
        self.horizon_row = self.cy + self.f * math.tan(p)

        u = (np.arange(w, dtype=np.float64) + 0.5 - self.cx) / self.f
        v = (np.arange(h, dtype=np.float64) + 0.5 - self.cy) / self.f
        fwd, left, dist, valid = self._ground_points(u[None, :], v[:, None])
        m_fwd = np.where(valid, fwd, 0.0)
        m_left = np.where(valid, left, 0.0)
        self._g_fwd = m_fwd.astype(np.float32)
        self._g_left = m_left.astype(np.float32)
        self.ground_valid = valid
        self.ground_distance = np.where(valid, dist, np.inf)

        haze = np.clip((self.ground_distance - cfg.haze_start_m) / (cfg.max_range_m - cfg.haze_start_m), 0, 1)
        haze = np.where(valid, 0.85 * haze, 1.0).astype(np.float32)
        haze[valid & (self.ground_distance >= cfg.max_range_m)] = 1.0
        rows = np.arange(h, dtype=np.float32)[:, None]
        up = np.clip((self.horizon_row - rows) / max(self.horizon_row, 1.0), 0, 1)[..., None]
        sky = SKY_HORIZON_BGR * (1 - up) + SKY_ZENITH_BGR * up
        bg = np.where(valid[..., None], HAZE_BGR, sky)
        self._bg_w = (bg * haze[..., None]).astype(np.float32)
        # Detail fades out where a texel is far below a pixel (distance beyond ~6 m at 640 px).
        px_per_m = self.f / np.maximum(self.ground_distance, 1e-3)
        detail_amp = DETAIL_AMPLITUDE * np.clip((px_per_m - 8.0) / 40.0, 0, 1)
        self._k_const = (1.0 - haze).astype(np.float32)
        self._k_detail = ((1.0 - haze) * detail_amp).astype(np.float32)
        self._rows = np.arange(h, dtype=np.float32)[:, None]
        rng = np.random.default_rng(12345)
        self._obstacle_grain = (1.0 + 0.08 * rng.standard_normal((h, w))).astype(np.float32)
        self._noise_bank = rng.standard_normal((h + 64, w + 64)).astype(np.float32)

        # Per column: the horizontal direction of its ray (at the horizon) in the robot frame.
        col_dir = np.stack([np.full(w, 1.0 / self._cos_p), -u], axis=1)
        self._col_dir = col_dir / np.linalg.norm(col_dir, axis=1, keepdims=True)
        self._col_u = u
        self._march = self._march_distances(cfg)

        # Footprint sample grid (16x16 pixel positions inside the bottom-middle ninth).
        fu = (w / 3 + (np.arange(16) + 0.5) * (w / 3) / 16 - self.cx) / self.f
        fv = (2 * h / 3 + (np.arange(16) + 0.5) * (h / 3) / 16 - self.cy) / self.f
        ffwd, fleft, fdist, fvalid = self._ground_points(fu[None, :], fv[:, None])
        self._fp_fwd, self._fp_left, self._fp_dist = ffwd.ravel(), fleft.ravel(), fdist.ravel()
        self._fp_valid = fvalid.ravel()
        self._fp_march = self._march[self._march <= float(self._fp_dist.max()) + 0.5]
        fdir = np.stack([np.full(16, 1.0 / self._cos_p), -fu], axis=1)
        self._fp_col_dir = fdir / np.linalg.norm(fdir, axis=1, keepdims=True)

    # ---- geometry ------------------------------------------------------------------------------

    def _ground_points(self, u: np.ndarray, v: np.ndarray):
        """Normalised image coords (right, down) -> ground (fwd, left), horizontal distance, valid."""
        sp, cp = self._sin_p, self._cos_p
        fwd_dir = cp + v * sp
        up_dir = sp - v * cp
        left_dir = -u + 0 * v
        valid = up_dir < -1e-6
        t = np.where(valid, self.config.height_m / np.where(valid, -up_dir, 1.0), 0.0)
        fwd = fwd_dir * t
        left = left_dir * t
        fwd, left, valid = np.broadcast_arrays(fwd, left, valid)
        dist = np.hypot(fwd, left)
        return fwd.copy(), left.copy(), dist, valid & (dist <= self.config.max_range_m * 4)

    @staticmethod
    def _march_distances(cfg: CameraConfig) -> np.ndarray:
        d = [cfg.min_range_m]
        while d[-1] < cfg.max_range_m:
            d.append(d[-1] + max(cfg.near_step_m, cfg.step_growth * d[-1]))
        return np.asarray(d, np.float64)

    def project_rows(self, dist: np.ndarray, z: np.ndarray, fwd_frac: np.ndarray) -> np.ndarray:
        """Image row of a point at horizontal distance ``dist`` along a column ray, height ``z``.

        ``fwd_frac`` is the forward component of the column's unit horizontal ray.
        """
        fwd = dist * fwd_frac
        rel = z - self.config.height_m
        zc = fwd * self._cos_p + rel * self._sin_p
        down = fwd * self._sin_p - rel * self._cos_p
        return self.cy + self.f * down / np.maximum(zc, 1e-3) - 0.5

    def march(self, world: World, pose: np.ndarray, col_dirs: np.ndarray, distances: np.ndarray):
        """Nearest solid obstacle and nearest crown before it along horizontal rays.

        Returns (solid distance, solid height, solid colour, crown distance, crown bottom, crown top,
        crown colour); distance ``inf`` where nothing is hit within range.
        """
        x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = math.cos(yaw), math.sin(yaw)
        m = world.m_per_cell
        wdx = ((col_dirs[:, 0] * c - col_dirs[:, 1] * s) / m).astype(np.float32)
        wdy = ((col_dirs[:, 0] * s + col_dirs[:, 1] * c) / m).astype(np.float32)
        n_rows, n_cols = world.shape
        d32 = distances.astype(np.float32)
        cx = np.float32(x / m) + wdx[:, None] * d32[None, :]  # cell coordinates of the samples
        cy = np.float32(y / m) + wdy[:, None] * d32[None, :]
        inside = (cx >= 0) & (cx < n_cols) & (cy >= 0) & (cy < n_rows)
        flat = np.where(inside, cy.astype(np.int32) * n_cols + cx.astype(np.int32), 0)
        codes = world.obstacle_codes().ravel()[flat]  # one gather for both rasters
        hit = ~inside | (codes & SOLID_CODE).astype(bool)
        k_s = np.argmax(hit, axis=1)
        cols = np.arange(len(col_dirs))
        has_s = hit[cols, k_s]
        d_s = np.where(has_s, distances[k_s], np.inf)
        in_s = inside[cols, k_s]
        idx_s = flat[cols, k_s]
        h_s = np.where(in_s, world.solid_height.ravel()[idx_s], BOUNDARY_HEIGHT_M)
        col_s = np.where(in_s[:, None], world.solid_bgr.reshape(-1, 3)[idx_s].astype(np.float32), BOUNDARY_BGR)
        crown = inside & (codes & CROWN_CODE).astype(bool)
        crown &= np.arange(len(distances))[None, :] < np.where(has_s, k_s, len(distances))[:, None]
        k_c = np.argmax(crown, axis=1)
        has_c = crown[cols, k_c]
        d_c = np.where(has_c, distances[k_c], np.inf)
        idx_c = flat[cols, k_c]
        cb = world.canopy_bottom.ravel()[idx_c]
        ct = world.canopy_top.ravel()[idx_c]
        col_c = world.canopy_bgr.reshape(-1, 3)[idx_c].astype(np.float32)
        return d_s, h_s, col_s, d_c, cb, ct, col_c

    # ---- rendering -----------------------------------------------------------------------------

    def render(self, world: World, pose: np.ndarray, exposure: Exposure | None = None) -> np.ndarray:
        """BGR uint8 image (height, width, 3) seen from ``pose`` = (x, y, yaw) in world metres/radians."""
        ex = exposure or Exposure()
        tex = world.texture()
        m = world.m_per_cell
        x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = math.cos(yaw), math.sin(yaw)
        # Ground: rotate/translate the pixel->ground table, then one remap of the world texture.
        wx = x + self._g_fwd * c - self._g_left * s
        wy = y + self._g_fwd * s + self._g_left * c
        map_x = wx * (1.0 / m) - 0.5
        map_y = wy * (1.0 / m) - 0.5
        map_x[~self.ground_valid] = -10.0
        ground = cv2.remap(tex.bgr, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        scale = 1.0 / DETAIL_M_PER_TEXEL
        dmx = _mod_texels(wx * scale)
        dmy = _mod_texels(wy * scale)
        detail = cv2.remap(tex.detail, dmx, dmy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        k = self._k_const + self._k_detail * detail
        img = ground.astype(np.float32)
        img *= k[..., None]
        img += self._bg_w

        self._draw_obstacles(world, pose, img)

        # Auto-exposure: a bright view (sky, white walls, sunlit concrete) darkens the frame and a
        # shaded one brightens it, as a real camera does; this is what makes brightness labels wrong
        # now and then (a sunlit patch under a bright sky can fall below V = 100, deep shade above it).
        mean_level = float(img[:: max(1, self.height // 24), :: max(1, self.width // 32)].mean())
        auto = float(np.clip((AUTO_EXPOSURE_TARGET / max(mean_level, 1.0)) ** ex.auto_exposure, 0.7, 1.45))
        gains = np.asarray(ex.white_balance, np.float32) * np.float32(ex.gain * auto)
        img *= gains
        if ex.noise_sigma > 0:
            r = np.random.default_rng(ex.noise_seed + int(1000 * (x + 7 * y)) % 100000)
            oy, ox = int(r.integers(64)), int(r.integers(64))
            img += ex.noise_sigma * self._noise_bank[oy : oy + self.height, ox : ox + self.width, None]
        np.clip(img, 0, 255, out=img)
        return img.astype(np.uint8)

    def _draw_obstacles(self, world: World, pose: np.ndarray, img: np.ndarray) -> None:
        cfg = self.config
        d_s, h_s, col_s, d_c, cb, ct, col_c = self.march(world, pose, self._col_dir, self._march)
        fwd_frac = self._col_dir[:, 0]
        yaw = float(pose[2])
        # Faces turned to the sun are brighter: a cheap stand-in for per-face lighting.
        ray_az = yaw + np.arctan2(self._col_dir[:, 1], self._col_dir[:, 0])
        facing = np.cos(ray_az + math.pi - world.sun_azimuth)
        light = (0.72 + 0.28 * np.clip(facing, 0, 1))[:, None]
        for dist, z0, z1, colour, lit in (
            (d_s, np.zeros_like(h_s), h_s, col_s, light),
            (d_c, cb, ct, col_c, 1.0),
        ):
            has = np.isfinite(dist)
            if not has.any():
                continue
            dd = np.where(has, dist, 1.0)
            top = self.project_rows(dd, z1, fwd_frac)
            bot = self.project_rows(dd, z0, fwd_frac)
            top = np.where(has, top, np.inf).astype(np.float32)
            bot = np.where(has, bot, -np.inf).astype(np.float32)
            haze = np.clip((dd - cfg.haze_start_m) / (cfg.max_range_m - cfg.haze_start_m), 0, 1)[:, None] * 0.85
            colour = colour * lit * (1 - haze) + HAZE_BGR * haze
            # Only the band of rows and columns the spans touch.
            hit_cols = np.flatnonzero(has)
            c0, c1 = int(hit_cols[0]), int(hit_cols[-1]) + 1
            r0 = max(0, int(math.floor(float(top[has].min()) - 0.5)))
            r1 = min(self.height, int(math.ceil(float(bot[has].max()) + 0.5)) + 1)
            if r0 >= r1:
                continue
            rows = self._rows[r0:r1]
            mask = (rows >= top[None, c0:c1] - 0.5) & (rows <= bot[None, c0:c1] + 0.5)
            obst = colour[None, c0:c1, :] * self._obstacle_grain[r0:r1, c0:c1, None]
            np.copyto(img[r0:r1, c0:c1], obst, where=mask[..., None])

    def render_jpeg(self, world: World, pose: np.ndarray, exposure: Exposure | None = None) -> bytes:
        ex = exposure or Exposure()
        img = self.render(world, pose, ex)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(ex.jpeg_quality)])
        if not ok:  # pragma: no cover - OpenCV failure
            raise RuntimeError("JPEG encoding failed")
        return buf.tobytes()

    # ---- truth ---------------------------------------------------------------------------------

    def footprint(self, world: World, pose: np.ndarray) -> Footprint:
        """True fractions of the ground patch the bottom-middle ninth of the image sees at ``pose``."""
        x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = math.cos(yaw), math.sin(yaw)
        wx = x + self._fp_fwd * c - self._fp_left * s
        wy = y + self._fp_fwd * s + self._fp_left * c
        xy = np.stack([wx, wy], axis=-1)
        d_s = self.march(world, pose, self._fp_col_dir, self._fp_march)[0]
        col_block = np.tile(d_s, 16)  # sample grid is row-major 16x16; column index = i % 16
        visible = self._fp_valid & (self._fp_dist < col_block) & world.in_bounds(xy)
        terr = world.terrain_at(xy)
        sun = world.sunny_at(xy)
        n = visible.size
        return Footprint(
            grass=float(np.sum(visible & (terr == GRASS)) / n),
            sunny=float(np.sum(visible & sun) / n),
            pavement=float(np.sum(visible & (terr == PAVEMENT)) / n),
            parking=float(np.sum(visible & (terr == PARKING)) / n),
            visible=float(np.sum(visible) / n),
        )
