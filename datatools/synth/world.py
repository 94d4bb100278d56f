"""The synthetic world: a seeded suburban / office-park map as rasters.

Coordinates. World metres ``(x, y)`` are east and north of the world's south-west corner. The rasters
are indexed ``[row, col]`` with ``row = floor(y / m_per_cell)`` and ``col = floor(x / m_per_cell)``, so
row 0 is the southern edge (a picture of a raster is upside down unless flipped). Cell ``(row, col)``
has its centre at ``((col + 0.5) * m, (row + 0.5) * m)``. GPS: the world's south-west corner sits at
``gps_origin`` (lat, lon in degrees); lat/lon follow from east/north on a local tangent plane
(equirectangular about the origin, good to millimetres over a few hundred metres).

Rasters:

- ``terrain`` uint8: :data:`GRASS`, :data:`PAVEMENT` (roads, paths, plazas) or :data:`PARKING`;
- ``solid_height`` float32 metres: buildings and tree trunks, from the ground up (0 = free);
- ``canopy_bottom``/``canopy_top`` float32 metres: tree crowns, which the robot drives under but which
  hide the sky and cast shade (0 = none);
- ``sunny`` bool: ground lit by the sun, made by sweeping every occluder towards the sun;
- ``markings`` bool: painted lines on parking lots (texture only);
- ``solid_bgr``/``canopy_bgr`` uint8: the colours the camera draws obstacles with.

One sun (azimuth, elevation) per world; every episode, traversal and oracle query in it shares it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from datatools.synth.errors import SynthInputError, SynthWorldError

GRASS = 0
PAVEMENT = 1
PARKING = 2
SOLID_CODE = 1  # obstacle_codes: the cell holds a solid obstacle (solid_mask)
CROWN_CODE = 2  # obstacle_codes: a tree crown is over the cell (crown_mask)
TERRAIN_NAMES: tuple[str, ...] = ("grass", "pavement", "parking")

EARTH_RADIUS_M = 6_378_137.0
DEFAULT_GPS_ORIGIN = (37.9150, -122.3350)  # Richmond Field Station, where RECON was recorded
WORLD_FORMAT_VERSION = 1


@dataclass(frozen=True)
class WorldConfig:
    """Layout parameters of :meth:`World.generate` (densities are per hectare of map).

    The defaults give an office park: curvy roads every ~110 m, light-concrete parking lots and
    buildings along them, paved plazas around the buildings, footpaths across lawns, and tree groves
    on the lawns dense enough that a robot driving at random bumps into them.
    """

    size_m: float = 400.0  # side of the square world
    m_per_cell: float = 0.25  # raster resolution
    road_spacing_m: tuple[float, float] = (80.0, 120.0)  # distance between neighbouring roads (range)
    road_width_m: tuple[float, float] = (7.0, 9.0)  # road width (range)
    parking_per_ha: float = 3.0  # parking lots per hectare
    buildings_per_ha: float = 2.0  # buildings per hectare
    paths_per_ha: float = 1.6  # footpaths across the lawns per hectare
    path_width_m: tuple[float, float] = (2.0, 3.0)  # footpath width (range)
    groves_per_ha: float = 1.6  # tree groves per hectare
    trees_per_grove: tuple[int, int] = (6, 22)  # trees in a grove (range)
    trunk_radius_m: tuple[float, float] = (0.32, 0.55)  # tree trunk radius: the obstacle (range)
    tree_height_m: tuple[float, float] = (4.0, 10.0)  # tree height, for the shade it casts (range)
    crown_radius_m: tuple[float, float] = (1.6, 3.4)  # crown radius: its shade and its look (range)
    building_height_m: tuple[float, float] = (4.0, 14.0)  # building height, for the shade it casts (range)
    street_tree_prob: float = 0.5  # chance a road gets a row of street trees
    street_tree_both_sides_prob: float = 0.0  # chance such a road has them on both sides (an avenue)
    street_tree_spacing_m: tuple[float, float] = (9.0, 16.0)  # distance between street trees along a road (range)
    shrubs_per_ha: float = 70.0  # shrubs (small obstacles) per hectare
    hedges_per_ha: float = 6.0  # hedges per hectare
    sun_elevation_deg: tuple[float, float] = (30.0, 60.0)  # per world, from this range (lower: longer shade)


@dataclass(eq=False)
class World:
    """A generated (or loaded) world; see the module docstring for the conventions."""

    world_id: str
    seed: int
    m_per_cell: float
    terrain: np.ndarray
    solid_height: np.ndarray
    canopy_bottom: np.ndarray
    canopy_top: np.ndarray
    sunny: np.ndarray
    markings: np.ndarray
    solid_bgr: np.ndarray
    canopy_bgr: np.ndarray
    sun_azimuth: float
    sun_elevation: float
    gps_origin: tuple[float, float] = DEFAULT_GPS_ORIGIN
    _cache: dict = field(default_factory=dict, repr=False)

    def __repr__(self) -> str:
        return (
            f"World({self.world_id!r}, seed={self.seed}, {self.size_m:.0f} m at {self.m_per_cell} m/cell, "
            f"sun az={self.sun_azimuth:.2f} el={self.sun_elevation:.2f})"
        )

    # ---- construction -------------------------------------------------------------------------

    @classmethod
    def generate(
        cls,
        seed: int,
        size_m: float | None = None,
        *,
        config: WorldConfig | None = None,
        world_id: str | None = None,
        gps_origin: tuple[float, float] = DEFAULT_GPS_ORIGIN,
    ) -> World:
        """Generate the world of ``seed``; the same seed and config always give the same world."""
        cfg = config or WorldConfig()
        if size_m is not None:
            cfg = WorldConfig(**{**cfg.__dict__, "size_m": float(size_m)})
        if cfg.m_per_cell > 0.25 or cfg.m_per_cell <= 0:
            raise SynthInputError(f"m_per_cell {cfg.m_per_cell} must be in (0, 0.25]", field="m_per_cell")
        if cfg.size_m < 40:
            raise SynthInputError(f"world size {cfg.size_m} m is too small", field="size_m", hint="use >= 40")
        layout = _generate_layout(seed, cfg)
        world = cls(
            world_id=world_id or f"world-{seed}",
            seed=int(seed),
            m_per_cell=cfg.m_per_cell,
            gps_origin=(float(gps_origin[0]), float(gps_origin[1])),
            sunny=np.ones_like(layout["terrain"], dtype=bool),
            **layout,
        )
        world.sunny = compute_sun_mask(world)
        return world

    def save(self, path: Path) -> None:
        """Write the world to ``path`` (an ``.npz``); :meth:`load` re-creates it exactly."""
        import io

        from datatools.atomic import atomic_write_bytes

        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            format_version=np.int64(WORLD_FORMAT_VERSION),
            world_id=np.str_(self.world_id),
            seed=np.int64(self.seed),
            m_per_cell=np.float64(self.m_per_cell),
            sun_azimuth=np.float64(self.sun_azimuth),
            sun_elevation=np.float64(self.sun_elevation),
            gps_origin=np.asarray(self.gps_origin, dtype=np.float64),
            terrain=self.terrain,
            solid_height=self.solid_height,
            canopy_bottom=self.canopy_bottom,
            canopy_top=self.canopy_top,
            sunny=self.sunny,
            markings=self.markings,
            solid_bgr=self.solid_bgr,
            canopy_bgr=self.canopy_bgr,
        )
        atomic_write_bytes(Path(path), buf.getvalue())

    @classmethod
    def load(cls, path: Path) -> World:
        path = Path(path)
        if not path.is_file():
            raise SynthWorldError("world file not found", path=path, hint="run `revind synth` first")
        try:
            with np.load(path, allow_pickle=False) as z:
                if int(z["format_version"]) != WORLD_FORMAT_VERSION:
                    raise SynthWorldError(
                        f"world format {int(z['format_version'])} is not {WORLD_FORMAT_VERSION}", path=path
                    )
                return cls(
                    world_id=str(z["world_id"]),
                    seed=int(z["seed"]),
                    m_per_cell=float(z["m_per_cell"]),
                    sun_azimuth=float(z["sun_azimuth"]),
                    sun_elevation=float(z["sun_elevation"]),
                    gps_origin=(float(z["gps_origin"][0]), float(z["gps_origin"][1])),
                    **{
                        k: z[k]
                        for k in (
                            "terrain",
                            "solid_height",
                            "canopy_bottom",
                            "canopy_top",
                            "sunny",
                            "markings",
                            "solid_bgr",
                            "canopy_bgr",
                        )
                    },
                )
        except (KeyError, ValueError, OSError) as exc:
            raise SynthWorldError(f"not a synth world file ({exc})", path=path) from exc

    # ---- geometry ------------------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        return self.terrain.shape

    @property
    def size_m(self) -> float:
        return self.terrain.shape[1] * self.m_per_cell

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """``(..., 2)`` world metres -> ``(..., 2)`` integer ``(row, col)`` (may lie outside the raster)."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack(
            [np.floor(xy[..., 1] / self.m_per_cell), np.floor(xy[..., 0] / self.m_per_cell)], axis=-1
        ).astype(np.int64)

    def cell_to_world(self, rc: np.ndarray) -> np.ndarray:
        """``(..., 2)`` ``(row, col)`` -> ``(..., 2)`` world metres of the cell centres."""
        rc = np.asarray(rc, dtype=np.float64)
        return np.stack([(rc[..., 1] + 0.5) * self.m_per_cell, (rc[..., 0] + 0.5) * self.m_per_cell], axis=-1)

    def in_bounds(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        s = self.size_m
        return (xy[..., 0] >= 0) & (xy[..., 0] < s) & (xy[..., 1] >= 0) & (xy[..., 1] < s)

    def world_to_latlon(self, xy: np.ndarray) -> np.ndarray:
        """``(..., 2)`` world metres -> ``(..., 2)`` [lat, lon] degrees (noise-free)."""
        xy = np.asarray(xy, dtype=np.float64)
        lat0, lon0 = self.gps_origin
        lat = lat0 + np.degrees(xy[..., 1] / EARTH_RADIUS_M)
        lon = lon0 + np.degrees(xy[..., 0] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return np.stack([lat, lon], axis=-1)

    def latlon_to_world(self, latlon: np.ndarray) -> np.ndarray:
        latlon = np.asarray(latlon, dtype=np.float64)
        lat0, lon0 = self.gps_origin
        y = np.radians(latlon[..., 0] - lat0) * EARTH_RADIUS_M
        x = np.radians(latlon[..., 1] - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        return np.stack([x, y], axis=-1)

    def _lookup(self, raster: np.ndarray, xy: np.ndarray, outside: float) -> np.ndarray:
        rc = self.world_to_cell(xy)
        h, w = raster.shape[:2]
        ok = (rc[..., 0] >= 0) & (rc[..., 0] < h) & (rc[..., 1] >= 0) & (rc[..., 1] < w)
        r = np.clip(rc[..., 0], 0, h - 1)
        c = np.clip(rc[..., 1], 0, w - 1)
        return np.where(ok, raster[r, c], outside)

    def terrain_at(self, xy: np.ndarray) -> np.ndarray:
        """Terrain class at world points; 255 outside the map."""
        return self._lookup(self.terrain, xy, 255).astype(np.uint8)

    def sunny_at(self, xy: np.ndarray) -> np.ndarray:
        return self._lookup(self.sunny, xy, False).astype(bool)

    def solid_at(self, xy: np.ndarray) -> np.ndarray:
        """Obstacle height at world points (outside the map counts as a 3 m wall)."""
        return self._lookup(self.solid_height, xy, 3.0).astype(np.float32)

    def blocked(self, radius_m: float) -> np.ndarray:
        """Cells whose centre lies within ``radius_m`` of an obstacle cell's centre (cached).

        This is the collision test of the robot (a disc of ``radius_m``) and the free space of the
        oracle: the same mask for both.
        """
        key = ("blocked", round(float(radius_m), 6))
        if key not in self._cache:
            solid = self.solid_height > 0
            dist_cells = ndimage.distance_transform_edt(~solid)
            self._cache[key] = dist_cells * self.m_per_cell <= radius_m
        return self._cache[key]

    def solid_mask(self) -> np.ndarray:
        """Cells holding an obstacle (cached)."""
        if "solid_mask" not in self._cache:
            self._cache["solid_mask"] = self.solid_height > 0
        return self._cache["solid_mask"]

    def crown_mask(self) -> np.ndarray:
        """Cells under a tree crown (cached)."""
        if "crown_mask" not in self._cache:
            self._cache["crown_mask"] = self.canopy_top > 0
        return self._cache["crown_mask"]

    def obstacle_codes(self) -> np.ndarray:
        """Per cell, ``SOLID_CODE`` where :meth:`solid_mask` and ``CROWN_CODE`` where :meth:`crown_mask` (or'ed;
        uint8, cached): the camera's rays read both rasters with one lookup."""
        if "obstacle_codes" not in self._cache:
            codes = self.solid_mask().astype(np.uint8) * SOLID_CODE
            codes |= self.crown_mask().astype(np.uint8) * CROWN_CODE
            self._cache["obstacle_codes"] = codes
        return self._cache["obstacle_codes"]

    def obstacle_distance(self) -> np.ndarray:
        """Metres from each cell centre to the nearest obstacle cell centre (cached)."""
        if "obstacle_distance" not in self._cache:
            solid = self.solid_height > 0
            self._cache["obstacle_distance"] = (
                ndimage.distance_transform_edt(~solid).astype(np.float32) * self.m_per_cell
            )
        return self._cache["obstacle_distance"]

    def texture(self):  # -> texture.WorldTexture (import cycle avoided)
        """The ground colour texture of this world (built on first use, cached)."""
        if "texture" not in self._cache:
            from datatools.synth.texture import build_texture

            self._cache["texture"] = build_texture(self)
        return self._cache["texture"]

    @property
    def sun_direction(self) -> np.ndarray:
        """Unit vector (east, north) pointing from the ground towards the sun."""
        return np.array([math.cos(self.sun_azimuth), math.sin(self.sun_azimuth)])


# ---- layout ------------------------------------------------------------------------------------


def _px(xy: np.ndarray, m: float) -> np.ndarray:
    """World metres -> cv2 drawing coordinates (col, row) as int32."""
    return np.round(np.asarray(xy) / m - 0.5).astype(np.int32)


def _rot_rect(center: np.ndarray, length: float, depth: float, angle: float) -> np.ndarray:
    """Corners (4, 2) in metres of a rectangle ``length`` along ``angle`` and ``depth`` across it."""
    u = np.array([math.cos(angle), math.sin(angle)])
    v = np.array([-u[1], u[0]])
    hl, hd = length / 2, depth / 2
    return np.array([center + s * hl * u + t * hd * v for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


@dataclass
class _Rasters:
    """The layout's rasters while they are drawn (every step draws into them in place)."""

    n: int
    m: float
    terrain: np.ndarray = field(init=False)
    solid: np.ndarray = field(init=False)
    canopy_bottom: np.ndarray = field(init=False)
    canopy_top: np.ndarray = field(init=False)
    solid_bgr: np.ndarray = field(init=False)
    canopy_bgr: np.ndarray = field(init=False)
    markings: np.ndarray = field(init=False)
    building: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = self.n
        self.terrain = np.full((n, n), GRASS, np.uint8)
        self.solid = np.zeros((n, n), np.float32)
        self.canopy_bottom = np.zeros((n, n), np.float32)
        self.canopy_top = np.zeros((n, n), np.float32)
        self.solid_bgr = np.zeros((n, n, 3), np.uint8)
        self.canopy_bgr = np.zeros((n, n, 3), np.uint8)
        self.markings = np.zeros((n, n), np.uint8)
        self.building = np.zeros((n, n), np.uint8)

    @property
    def size(self) -> float:
        return self.n * self.m


Road = tuple[np.ndarray, float]
"""A road's centre line (K, 2) in world metres and its width."""

BUILDING_PALETTE = np.array(
    [[205, 215, 222], [180, 190, 200], [95, 110, 160], [150, 150, 150], [200, 200, 190], [120, 130, 140]],
    np.uint8,
)  # BGR: cream, off-white, brick, grey, white-blue glass, dark grey
TRUNK_BGR = [40, 60, 85]


def _generate_layout(seed: int, cfg: WorldConfig) -> dict:
    """Every raster of a world, drawn in a fixed order from one seeded generator (same seed, same bytes)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
    r = _Rasters(int(round(cfg.size_m / cfg.m_per_cell)), cfg.m_per_cell)
    area_ha = r.size * r.size / 1e4
    roads = _draw_roads(r, rng, cfg)
    _draw_parking_lots(r, rng, roads, int(round(cfg.parking_per_ha * area_ha)))
    _place_buildings(r, rng, roads, cfg, int(round(cfg.buildings_per_ha * area_ha)))
    _draw_footpaths(r, rng, cfg, int(round(cfg.paths_per_ha * area_ha)))
    trees = _tree_candidates(r, rng, roads, cfg, int(round(cfg.groves_per_ha * area_ha)))
    placed_xy = _plant_trees(r, rng, cfg, trees)
    grass_now = (r.terrain == GRASS) & (r.solid <= 0)
    _place_shrubs(r, rng, placed_xy, grass_now, int(round(cfg.shrubs_per_ha * area_ha)))
    _place_hedges(r, rng, grass_now, int(round(cfg.hedges_per_ha * area_ha)))
    # Where crowns overlap a building the building wins (its roof is above).
    roof = r.building.astype(bool)
    r.canopy_top[roof] = 0
    r.canopy_bottom[roof] = 0

    sun_az = float(rng.uniform(-math.pi, math.pi))
    sun_el = math.radians(float(rng.uniform(*cfg.sun_elevation_deg)))
    return {
        "terrain": r.terrain,
        "solid_height": r.solid,
        "canopy_bottom": r.canopy_bottom,
        "canopy_top": r.canopy_top,
        "markings": r.markings.astype(bool),
        "solid_bgr": r.solid_bgr,
        "canopy_bgr": r.canopy_bgr,
        "sun_azimuth": sun_az,
        "sun_elevation": sun_el,
    }


def _draw_roads(r: _Rasters, rng: np.random.Generator, cfg: WorldConfig) -> list[Road]:
    """Curvy roads: a perturbed grid, each road a sine-wobbled polyline across the whole map."""
    m, size = r.m, r.size
    roads: list[Road] = []
    for axis in (0, 1):
        pos = rng.uniform(0.25, 0.75) * rng.uniform(*cfg.road_spacing_m)
        while pos < size:
            t = np.arange(-20.0, size + 20.0, 5.0)
            amp, lam, ph = rng.uniform(4, 18), rng.uniform(150, 320), rng.uniform(0, 2 * math.pi)
            off = pos + amp * np.sin(2 * math.pi * t / lam + ph)
            pts = np.stack([off, t], axis=1) if axis == 0 else np.stack([t, off], axis=1)
            width = rng.uniform(*cfg.road_width_m)
            roads.append((pts, width))
            cv2.polylines(r.terrain, [_px(pts, m)], False, PAVEMENT, thickness=max(1, int(width / m)))
            pos += rng.uniform(*cfg.road_spacing_m)
    return roads


def _road_sample(roads: list[Road], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """A random point on a road centre line, its unit direction, and the road's width."""
    pts, width = roads[rng.integers(len(roads))]
    i = int(rng.integers(1, len(pts) - 1))
    d = pts[i + 1] - pts[i - 1]
    return pts[i], d / np.linalg.norm(d), width


def _draw_parking_lots(r: _Rasters, rng: np.random.Generator, roads: list[Road], count: int) -> None:
    """Parking lots of light concrete beside roads, with painted stall lines."""
    m = r.m
    for _ in range(count):
        p, d, w = _road_sample(roads, rng)
        side = rng.choice([-1.0, 1.0])
        normal = side * np.array([-d[1], d[0]])
        length, depth = rng.uniform(25, 60), rng.uniform(18, 40)
        centre = p + normal * (w / 2 + depth / 2 - 0.5)
        corners = _rot_rect(centre, length, depth, math.atan2(d[1], d[0]))
        cv2.fillPoly(r.terrain, [_px(corners, m)], PARKING)
        for s in np.arange(-length / 2 + 2.0, length / 2 - 1.0, 2.7):
            a = centre + s * d + normal * (-depth / 2 + 1.0)
            b = centre + s * d + normal * (-depth / 2 + 5.5)
            cv2.line(r.markings, tuple(_px(a, m)), tuple(_px(b, m)), 1, thickness=max(1, int(0.12 / m)))


def _place_buildings(r: _Rasters, rng: np.random.Generator, roads: list[Road], cfg: WorldConfig, target: int) -> None:
    """Buildings set back from the roads, clear of pavement and of each other; plazas around them."""
    m, n = r.m, r.n
    paved = r.terrain != GRASS
    placed = 0
    for _ in range(target * 8):
        if placed >= target:
            break
        p, d, w = _road_sample(roads, rng)
        side = rng.choice([-1.0, 1.0])
        normal = side * np.array([-d[1], d[0]])
        length, depth = rng.uniform(14, 45), rng.uniform(12, 30)
        centre = p + normal * (w / 2 + rng.uniform(6, 16) + depth / 2) + d * rng.uniform(-10, 10)
        corners = _rot_rect(centre, length, depth, math.atan2(d[1], d[0]) + rng.normal(0, 0.05))
        cand = np.zeros((n, n), np.uint8)
        pad = _rot_rect(centre, length + 8, depth + 8, math.atan2(d[1], d[0]))
        cv2.fillPoly(cand, [_px(pad, m)], 1)
        if (cand.astype(bool) & (paved | r.building.astype(bool))).any():
            continue
        cand[:] = 0
        cv2.fillPoly(cand, [_px(corners, m)], 1)
        mask = cand.astype(bool)
        r.building |= cand
        r.solid[mask] = rng.uniform(*cfg.building_height_m)
        r.solid_bgr[mask] = BUILDING_PALETTE[rng.integers(len(BUILDING_PALETTE))]
        apron = _rot_rect(centre, length + rng.uniform(8, 18), depth + rng.uniform(8, 18), math.atan2(d[1], d[0]))
        ap = np.zeros((n, n), np.uint8)
        cv2.fillPoly(ap, [_px(apron, m)], 1)
        r.terrain[ap.astype(bool) & (r.terrain == GRASS)] = PAVEMENT
        placed += 1


def _draw_footpaths(r: _Rasters, rng: np.random.Generator, cfg: WorldConfig, count: int) -> None:
    """Footpaths across the lawns (curved), not through buildings."""
    m, size = r.m, r.size
    pathmask = np.zeros((r.n, r.n), np.uint8)
    for _ in range(count):
        a = rng.uniform(0, size, 2)
        b = a + rng.uniform(50, 160) * np.array([math.cos(th := rng.uniform(0, 2 * math.pi)), math.sin(th)])
        ctrl = (a + b) / 2 + rng.normal(0, 25, 2)
        t = np.linspace(0, 1, 40)[:, None]
        curve = (1 - t) ** 2 * a + 2 * (1 - t) * t * ctrl + t**2 * b
        cv2.polylines(pathmask, [_px(curve, m)], False, 1, thickness=max(1, int(rng.uniform(*cfg.path_width_m) / m)))
    r.terrain[(pathmask > 0) & (r.building == 0) & (r.terrain == GRASS)] = PAVEMENT


def _tree_candidates(
    r: _Rasters, rng: np.random.Generator, roads: list[Road], cfg: WorldConfig, groves: int
) -> list[tuple[np.ndarray, float]]:
    """Where trees may stand, each with the clearance from pavement it needs: groves on the lawns plus
    rows along roads (on one side or both)."""
    size = r.size
    trees: list[tuple[np.ndarray, float]] = []
    for _ in range(groves):
        c = rng.uniform(0, size, 2)
        spread = rng.uniform(4, 14)
        for _ in range(int(rng.integers(*cfg.trees_per_grove))):
            trees.append((c + rng.normal(0, spread, 2), 1.5))
    for pts, width in roads:
        if rng.random() < 1.0 - cfg.street_tree_prob:
            continue
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        arc = np.concatenate([[0], np.cumsum(seg)])
        start, first = rng.uniform(0, 10), rng.choice([-1.0, 1.0])
        both = cfg.street_tree_both_sides_prob > 0 and rng.random() < cfg.street_tree_both_sides_prob
        for side in (first, -first) if both else (first,):
            s = start if side == first else rng.uniform(0, 10)
            while s < arc[-1]:
                i = min(int(np.searchsorted(arc, s)), len(pts) - 2)
                d = (pts[i + 1] - pts[i]) / max(seg[i], 1e-9)
                trees.append((pts[i] + side * np.array([-d[1], d[0]]) * (width / 2 + 2.5), 1.0))
                s += rng.uniform(*cfg.street_tree_spacing_m)
    return trees


def _plant_trees(
    r: _Rasters, rng: np.random.Generator, cfg: WorldConfig, trees: list[tuple[np.ndarray, float]]
) -> list[np.ndarray]:
    """Plant the candidates that are on the map, clear enough of pavement and >= 2.2 m from the last
    planted; returns where they stand. A trunk (>= 0.64 m wide) is a solid obstacle up to the crown's
    bottom; the crown is canopy (shade, occludes the view)."""
    m, n = r.m, r.n
    clear = ndimage.distance_transform_edt(r.terrain == GRASS) * m  # metres to the nearest non-grass cell
    placed_xy: list[np.ndarray] = []
    for xy, min_clear in trees:
        rc = (int(xy[1] / m), int(xy[0] / m))
        if not (0 <= rc[0] < n and 0 <= rc[1] < n) or clear[rc] < min_clear:
            continue
        if placed_xy and np.min(np.linalg.norm(np.asarray(placed_xy) - xy, axis=1)) < 2.2:
            continue
        placed_xy.append(xy)
        trunk_r = rng.uniform(*cfg.trunk_radius_m)
        top = rng.uniform(*cfg.tree_height_m)
        crown_r = rng.uniform(*cfg.crown_radius_m)
        bottom = rng.uniform(1.8, min(2.6, top - 1.5))
        ctr = tuple(_px(xy, m))
        cv2.circle(r.canopy_top, ctr, int(round(crown_r / m)), float(top), thickness=-1)
        cv2.circle(r.canopy_bottom, ctr, int(round(crown_r / m)), float(bottom), thickness=-1)
        green = np.array([rng.uniform(35, 70), rng.uniform(95, 140), rng.uniform(45, 80)])  # BGR
        cv2.circle(r.canopy_bgr, ctr, int(round(crown_r / m)), green.tolist(), thickness=-1)
        # Trunk: a filled disc whose radius in cells keeps it >= 0.6 m wide on the raster.
        tr = max(1, int(round(trunk_r / m - 0.5)))
        if tr == 1:  # a radius-1 raster disc is a plus sign; a 3x3 square keeps it 0.75 m wide
            corners = ((ctr[0] - 1, ctr[1] - 1), (ctr[0] + 1, ctr[1] + 1))
            cv2.rectangle(r.solid, *corners, float(bottom), thickness=-1)
            cv2.rectangle(r.solid_bgr, *corners, TRUNK_BGR, thickness=-1)
        else:
            cv2.circle(r.solid, ctr, tr, float(bottom), thickness=-1)
            cv2.circle(r.solid_bgr, ctr, tr, TRUNK_BGR, thickness=-1)
    return placed_xy


def _place_shrubs(
    r: _Rasters, rng: np.random.Generator, placed_xy: list[np.ndarray], grass_now: np.ndarray, count: int
) -> None:
    """Shrubs, low solid obstacles that a robot driving at random bumps into or has to go round: most in
    and around the groves, the rest anywhere on free lawn."""
    m, n, size = r.m, r.n, r.size
    for _ in range(count):
        if placed_xy and rng.random() < 0.6:
            base = placed_xy[int(rng.integers(len(placed_xy)))]
            xy = base + rng.normal(0, 5.0, 2)
        else:
            xy = rng.uniform(0, size, 2)
        rc = (int(xy[1] / m), int(xy[0] / m))
        if not (0 <= rc[0] < n and 0 <= rc[1] < n) or not grass_now[rc]:
            continue
        r_cells = max(2, int(round(rng.uniform(0.45, 1.4) / m)))
        ctr = tuple(_px(xy, m))
        cv2.circle(r.solid, ctr, r_cells, float(rng.uniform(0.8, 1.8)), thickness=-1)
        tone = [rng.uniform(30, 55), rng.uniform(80, 120), rng.uniform(35, 60)]
        cv2.circle(r.solid_bgr, ctr, r_cells, tone, thickness=-1)


def _place_hedges(r: _Rasters, rng: np.random.Generator, grass_now: np.ndarray, count: int) -> None:
    """Hedges across lawns: short thick lines, kept only where they lie wholly on free lawn."""
    m, n, size = r.m, r.n, r.size
    for _ in range(count):
        a = rng.uniform(0, size, 2)
        th = rng.uniform(0, 2 * math.pi)
        b = a + rng.uniform(4, 16) * np.array([math.cos(th), math.sin(th)])
        cand = np.zeros((n, n), np.uint8)
        cv2.line(cand, tuple(_px(a, m)), tuple(_px(b, m)), 1, thickness=max(3, int(rng.uniform(0.8, 1.3) / m)))
        mask = cand.astype(bool)
        if not grass_now[mask].all():
            continue
        r.solid[mask] = rng.uniform(1.0, 1.8)
        r.solid_bgr[mask] = [rng.uniform(30, 50), rng.uniform(85, 115), rng.uniform(40, 60)]


def compute_sun_mask(world: World) -> np.ndarray:
    """Ground lit by the sun: a cell is shaded when, walking towards the sun, some occluder spans the
    height of the sun ray there (solid from the ground up, canopy between its bottom and top)."""
    m = world.m_per_cell
    n_rows, n_cols = world.shape
    tan_el = math.tan(world.sun_elevation)
    max_h = float(max(world.solid_height.max(), world.canopy_top.max(), 0.0))
    if max_h <= 0:
        return np.ones(world.shape, bool)
    max_k = int(math.ceil(max_h / tan_el / m)) + 1
    dx, dy = world.sun_direction
    shade = np.zeros(world.shape, bool)
    solid, cb, ct = world.solid_height, world.canopy_bottom, world.canopy_top
    for k in range(1, max_k + 1):
        # The occluder sits k*m metres towards the sun; the sun ray is at height z there.
        oc = int(round(k * dx))
        orow = int(round(k * dy))
        z = k * m * tan_el
        if abs(oc) >= n_cols or abs(orow) >= n_rows:
            break
        occ = (solid >= z) | ((cb <= z) & (ct >= z) & (ct > 0))
        # shade[r, c] |= occ[r + orow, c + oc]
        rs = slice(max(0, -orow), n_rows - max(0, orow))
        rd = slice(max(0, orow), n_rows - max(0, -orow))
        cs = slice(max(0, -oc), n_cols - max(0, oc))
        cd = slice(max(0, oc), n_cols - max(0, -oc))
        shade[rs, cs] |= occ[rd, cd]
    shade |= solid > 0  # roofs and trunks are not ground
    return ~shade
