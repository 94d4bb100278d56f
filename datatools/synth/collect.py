"""Data collection like RECON: randomized exploration episodes and scripted "teleop" traversals.

Exploration (:func:`explore`): random speeds and a mean-reverting random turn rate, from a start
pose that is usually near obstacles; in about half of the episodes the driver also swerves away from
obstacles it sees closer than ~2 m ahead (so episodes weave around trees and buildings), otherwise it
drives blind. An episode ends on a collision, on leaving the map, or after 50-80 steps.

Traversals (:func:`traverse`): a route between two places planned on a 1 m grid with a per-traversal
terrain preference (roads, mixed, or lawns and open lots), followed by pure pursuit. These are the
prior drives from which a topological graph of a held-out world is built. The two places are random
points, or (``TraversalConfig.places`` > 0) a few fixed places of the world driven between in turn,
every ordered pair once per preference: the repeated trips between the same spots by different ways
that give a graph real alternatives to choose from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse.csgraph import dijkstra

from datatools.synth.errors import SynthInputError
from datatools.synth.oracle import grid_graph
from datatools.synth.robot import RobotConfig, is_blocked, ray_ranges, unicycle_step, wrap_angle
from datatools.synth.world import GRASS, PARKING, PAVEMENT, World


@dataclass(frozen=True)
class ExplorationConfig:
    steps: tuple[int, int] = (50, 80)  # steps per exploration episode (range)
    speed: tuple[float, float] = (0.6, 1.2)  # m/s, resampled now and then
    speed_resample_prob: float = 0.1  # chance per step of a new speed
    turn_decay: float = 0.8  # angular velocity random process: w <- decay * w + N(0, turn_sigma)
    turn_sigma: float = 0.2  # noise of that process, rad/s
    sharp_turn_prob: float = 0.02  # chance per step of a sharp turn
    avoid_prob: float = 0.8  # chance an episode's driver steers round obstacles (else drives blind)
    lapse_prob: float = 0.5  # chance such a driver stops steering round obstacles part-way
    avoid_range_m: float = 2.2  # an avoiding driver reacts to obstacles within this
    intent_drift: float = 0.02  # rad per step of the avoiding driver's intended heading
    face_obstacle_prob: float = 0.85  # start facing the nearest obstacle
    start_near_obstacle_prob: float = 0.85  # chance an episode starts near an obstacle
    start_obstacle_dist_m: tuple[float, float] = (1.0, 6.0)  # how near, from the obstacle's edge (range)


@dataclass(frozen=True)
class RoutePreference:
    """How a traversal's driver picks a route: per-metre costs by terrain (plus any in shade)."""

    name: str
    grass: float
    pavement: float
    parking: float
    prob: float = 1.0  # chance of this preference for a traversal between random points
    shade: float = 0.0  # extra per-metre cost where the ground is in shade


@dataclass(frozen=True)
class TraversalConfig:
    distance_m: tuple[float, float] = (60.0, 320.0)  # straight-line distance between its ends
    speed: float = 1.05  # driving speed of a traversal, m/s
    lookahead_m: float = 1.4  # pure-pursuit lookahead on the planned path
    clearance_m: float = 0.45  # extra margin beyond the robot radius when planning
    grid_m: float = 1.0  # cell size of the traversal planner's grid
    preferences: tuple[RoutePreference, ...] = (
        RoutePreference("roads", 3.0, 1.0, 1.1, prob=0.45),
        RoutePreference("mixed", 1.2, 1.0, 1.0, prob=0.30),
        RoutePreference("lawns", 1.0, 1.4, 1.05, prob=0.25),
    )
    places: int = 0
    """0: each traversal joins two random points (its preference drawn with the probabilities above).
    N > 0: N fixed places per world, all pairwise ``distance_m`` apart; traversal k drives ordered pair
    ``k // len(preferences)`` (cycling) under preference ``k % len(preferences)``."""
    place_clearance_m: float = 2.0  # places keep this far from obstacles (room to start and stop)


@dataclass
class Drive:
    """One recorded drive: per frame the true pose, the command applied after it, and flags."""

    kind: str  # "exploration" | "traversal"
    poses: list[np.ndarray] = field(default_factory=list)
    linear: list[float] = field(default_factory=list)
    angular: list[float] = field(default_factory=list)
    dts: list[float] = field(default_factory=list)
    collision: list[bool] = field(default_factory=list)
    outside: list[bool] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    def add(self, pose: np.ndarray, collided: bool = False, outside: bool = False) -> None:
        self.poses.append(np.asarray(pose, np.float64))
        self.collision.append(collided)
        self.outside.append(outside)

    def __len__(self) -> int:
        return len(self.poses)

    def advance(
        self, world: World, pose: np.ndarray, v: float, w: float, rng: np.random.Generator, robot: RobotConfig
    ) -> tuple[np.ndarray, bool]:
        """Apply (v, w) for a random step length and record it; returns the new pose and whether the drive ends."""
        dt = float(rng.choice(robot.step_dt))
        res = unicycle_step(world, pose, v, w, dt, robot)
        self.linear.append(v)
        self.angular.append(w)
        self.dts.append(dt)
        self.add(res.pose, res.collided, res.outside)
        return res.pose, bool(res.collided or res.outside)

    def finish(self, rng: np.random.Generator, robot: RobotConfig) -> Drive:
        """Close the drive: the last frame has no command after it (zero), with a step length drawn as usual."""
        self.linear.append(0.0)
        self.angular.append(0.0)
        self.dts.append(float(rng.choice(robot.step_dt)))
        return self


def sample_start(world: World, rng: np.random.Generator, cfg: ExplorationConfig, radius: float) -> np.ndarray:
    dist = world.obstacle_distance()
    free = ~world.blocked(radius + 0.2)
    near = free & (dist >= cfg.start_obstacle_dist_m[0]) & (dist <= cfg.start_obstacle_dist_m[1])
    pool = near if (rng.random() < cfg.start_near_obstacle_prob and near.any()) else free
    # Rejection-sample cells of the pool (fast even on a 1600x1600 raster).
    n_rows, n_cols = pool.shape
    for _ in range(10000):
        r, c = int(rng.integers(n_rows)), int(rng.integers(n_cols))
        if pool[r, c]:
            xy = world.cell_to_world(np.array([r, c])) + rng.uniform(-0.1, 0.1, 2)
            return np.array([xy[0], xy[1], rng.uniform(-math.pi, math.pi)])
    raise RuntimeError("no free start cell found")  # pragma: no cover - maps always have free space


def _heading_to_nearest_obstacle(
    world: World, pose: np.ndarray, rng: np.random.Generator, min_m: float = 1.5, max_m: float = 7.0
) -> float | None:
    """Heading from ``pose`` to a random one of the nearest obstacle cells between min_m and max_m."""
    m = world.m_per_cell
    r, c = (int(v) for v in world.world_to_cell(pose[:2]))
    k = int(max_m / m)
    r0, c0 = max(0, r - k), max(0, c - k)
    win = world.solid_height[r0 : r + k + 1, c0 : c + k + 1] > 0
    rr, cc = np.nonzero(win)
    if len(rr) == 0:
        return None
    xy = world.cell_to_world(np.stack([rr + r0, cc + c0], axis=1))
    d = np.linalg.norm(xy - pose[:2], axis=1)
    ok = (d >= min_m) & (d <= max_m)
    if not ok.any():
        return None
    near = np.flatnonzero(ok & (d <= d[ok].min() + 1.0))
    tx, ty = xy[near[rng.integers(len(near))]]
    return float(math.atan2(ty - pose[1], tx - pose[0]) + rng.normal(0, 0.05))


def explore(
    world: World, rng: np.random.Generator, cfg: ExplorationConfig, robot: RobotConfig, start: np.ndarray | None = None
) -> Drive:
    """One exploration episode; see the module docstring."""
    drive = Drive("exploration")
    pose = sample_start(world, rng, cfg, robot.radius_m) if start is None else np.asarray(start, np.float64)
    n_steps = int(rng.integers(cfg.steps[0], cfg.steps[1] + 1))
    avoid = bool(rng.random() < cfg.avoid_prob)
    if start is None and rng.random() < cfg.face_obstacle_prob:
        h = _heading_to_nearest_obstacle(world, pose, rng)
        if h is not None:
            pose[2] = float(wrap_angle(h))
    # Some careful drivers lapse part-way (stop steering round things), as a distracted operator would.
    lapse_step = int(rng.integers(15, n_steps)) if avoid and rng.random() < cfg.lapse_prob else n_steps + 1
    drive.info = {"avoid": avoid, "lapse_step": lapse_step if lapse_step <= n_steps else None}
    speed = float(rng.uniform(*cfg.speed))
    intent = float(pose[2])
    w = 0.0
    side = 0.0
    cand = np.radians(np.arange(-105.0, 106.0, 15.0))
    drive.add(pose)
    for step in range(n_steps - 1):
        lapsed = step >= lapse_step
        if step == lapse_step:
            nxt = _heading_to_nearest_obstacle(world, pose, rng, 1.5, 7.0)
            if nxt is not None and abs(float(wrap_angle(nxt - pose[2]))) < 1.2:
                intent = nxt
        if rng.random() < cfg.speed_resample_prob:
            speed = float(rng.uniform(*cfg.speed))
        v = speed
        if avoid and lapsed:
            # still heading for the intended direction, no longer steering round what is in the way
            intent += rng.normal(0, cfg.intent_drift)
            w = 2.0 * float(wrap_angle(intent - pose[2])) + rng.normal(0, 0.1)
        elif avoid:
            # Head for a slowly drifting intended direction; when it is blocked, take the clear
            # heading nearest to it, keeping to one side, which drives the robot round obstacles.
            intent += rng.normal(0, cfg.intent_drift)
            rel = cand + float(wrap_angle(intent - pose[2]))
            clear = ray_ranges(world, pose, rel, cfg.avoid_range_m, step=0.15, inflate_m=robot.radius_m + 0.2)
            ok = ~np.isfinite(clear)
            if ok.any():
                bias = np.abs(cand) - 0.01 * side * np.sign(cand)
                i = int(np.argmin(np.where(ok, bias, np.inf)))
                if i != len(cand) // 2 and side == 0.0:
                    side = float(np.sign(cand[i]))
                if i == len(cand) // 2:
                    if side != 0.0:
                        # Round one obstacle: aim at the next one ahead, if any.
                        nxt = _heading_to_nearest_obstacle(world, pose, rng, 2.5, 7.0)
                        if nxt is not None and abs(float(wrap_angle(nxt - pose[2]))) < 1.0:
                            intent = nxt
                    side = 0.0
                err = float(wrap_angle(rel[i]))
                w = 2.0 * err + rng.normal(0, 0.1)
                if abs(err) > 0.6:
                    v = min(speed, 0.5)
            else:
                w = robot.max_angular
                v = 0.2
        else:
            w = cfg.turn_decay * w + rng.normal(0, cfg.turn_sigma)
            if rng.random() < cfg.sharp_turn_prob:
                w = float(rng.choice([-1.0, 1.0]) * rng.uniform(1.0, robot.max_angular))
        w = float(np.clip(w, -robot.max_angular, robot.max_angular))
        pose, ended = drive.advance(world, pose, v, w, rng, robot)
        if ended:
            break
    return drive.finish(rng, robot)


class RoutePlanner:
    """Coarse (1 m) grid routes for the scripted traversals; graphs cached per preference."""

    def __init__(self, world: World, cfg: TraversalConfig, robot: RobotConfig) -> None:
        self.world, self.cfg, self.robot = world, cfg, robot
        k = max(1, int(round(cfg.grid_m / world.m_per_cell)))
        self.k = k
        blocked = world.blocked(robot.radius_m + cfg.clearance_m)
        n = (world.shape[0] // k) * k
        self.n_coarse = n // k
        self.blocked: np.ndarray = np.any(blocked[:n, :n].reshape(n // k, k, n // k, k), axis=(1, 3))
        terr = world.terrain[:n, :n].reshape(n // k, k, n // k, k)
        self.fractions = {cls: (terr == cls).mean(axis=(1, 3)) for cls in (GRASS, PAVEMENT, PARKING)}
        self.shade_fraction = (~world.sunny[:n, :n]).reshape(n // k, k, n // k, k).mean(axis=(1, 3))
        self._graphs: dict[str, object] = {}
        self.places: np.ndarray = np.zeros(0, np.int64)  # coarse cell indices of the fixed places
        self.place_pairs: list[tuple[int, int]] = []
        if cfg.places > 0:
            self.places = self._choose_places(np.random.default_rng(np.random.SeedSequence([world.seed, 0x91ACE])))
            self.place_pairs = [(i, j) for i in range(len(self.places)) for j in range(len(self.places)) if i != j]

    def graph(self, pref: RoutePreference):
        if pref.name not in self._graphs:
            f = self.fractions
            cost = pref.grass * f[GRASS] + pref.pavement * f[PAVEMENT] + pref.parking * f[PARKING]
            if pref.shade:
                cost = cost + pref.shade * self.shade_fraction
            self._graphs[pref.name] = grid_graph(cost, ~self.blocked, self.k * self.world.m_per_cell)
        return self._graphs[pref.name]

    def cell_xy(self, idx: np.ndarray) -> np.ndarray:
        n = self.n_coarse
        size = self.k * self.world.m_per_cell
        return np.stack([(idx % n + 0.5) * size, (idx // n + 0.5) * size], axis=-1)

    def random_free(self, rng: np.random.Generator) -> int:
        free = np.flatnonzero(~self.blocked)
        return int(free[rng.integers(len(free))])

    def _choose_places(self, rng: np.random.Generator, tries: int = 400) -> np.ndarray:
        """``cfg.places`` free cells, every two ``distance_m`` apart and joined by routes both ways."""
        cfg = self.cfg
        n = self.n_coarse
        clear = self.world.obstacle_distance()
        k = self.k
        # obstacle distance at each coarse cell's centre
        rows = (np.arange(n) * k + k // 2)[:, None]
        cols = (np.arange(n) * k + k // 2)[None, :]
        roomy = (clear[rows, cols] >= self.robot.radius_m + cfg.place_clearance_m).ravel() & ~self.blocked.ravel()
        cand = np.flatnonzero(roomy)
        if len(cand) < cfg.places:
            raise SynthInputError(
                f"world {self.world.world_id}: too few open cells for {cfg.places} places",
                field="traversal.places",
                hint="ask for fewer places or a larger world",
            )
        reach = self.graph(cfg.preferences[0])
        for _ in range(tries):
            pick = cand[rng.choice(len(cand), cfg.places, replace=False)]
            xy = self.cell_xy(pick)
            d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
            off = ~np.eye(len(pick), dtype=bool)
            if not ((d[off] >= cfg.distance_m[0]) & (d[off] <= cfg.distance_m[1])).all():
                continue
            dist = dijkstra(reach, directed=True, indices=pick)[:, pick]
            if np.isfinite(dist).all():
                return pick
        raise SynthInputError(
            f"world {self.world.world_id}: found no {cfg.places} mutually reachable places "
            f"{cfg.distance_m[0]:.0f}-{cfg.distance_m[1]:.0f} m apart in {tries} tries",
            field="traversal.places",
            hint="ask for fewer places or widen traversal.distance_m",
        )

    def _chain(self, pred: np.ndarray, a: int, b: int) -> np.ndarray:
        chain = [b]
        while chain[-1] != a:
            chain.append(int(pred[chain[-1]]))
        return self.cell_xy(np.array(chain[::-1]))

    def place_route(self, k: int) -> tuple[np.ndarray, str]:
        """Traversal ``k`` of the fixed places: its ordered pair and preference (see ``TraversalConfig.places``)."""
        prefs = self.cfg.preferences
        i, j = self.place_pairs[(k // len(prefs)) % len(self.place_pairs)]
        pref = prefs[k % len(prefs)]
        a, b = int(self.places[i]), int(self.places[j])
        _, pred = dijkstra(self.graph(pref), directed=True, indices=a, return_predecessors=True)
        return self._chain(pred, a, b), pref.name

    def route(self, rng: np.random.Generator) -> tuple[np.ndarray, str] | None:
        cfg = self.cfg
        probs = np.array([p.prob for p in cfg.preferences])
        pref = cfg.preferences[int(rng.choice(len(probs), p=probs / probs.sum()))]
        graph = self.graph(pref)
        for _ in range(20):
            a = self.random_free(rng)
            dist, pred = dijkstra(graph, directed=True, indices=a, return_predecessors=True)
            xy_a = self.cell_xy(np.array(a))
            cand = np.flatnonzero(np.isfinite(dist))
            if len(cand) == 0:
                continue
            d = np.linalg.norm(self.cell_xy(cand) - xy_a, axis=1)
            ok = cand[(d >= cfg.distance_m[0]) & (d <= cfg.distance_m[1])]
            if len(ok) == 0:
                continue
            b = int(ok[rng.integers(len(ok))])
            return self._chain(pred, a, b), pref.name
        return None


def traverse(
    world: World,
    rng: np.random.Generator,
    planner: RoutePlanner,
    robot: RobotConfig,
    max_steps: int = 2500,
    index: int | None = None,
) -> Drive:
    """Drive a planned route with pure pursuit; ends at the goal, on a collision, or at ``max_steps``.

    ``index``: the traversal's number, which picks its places and preference when the planner has
    fixed places (otherwise both come from ``rng``).
    """
    cfg = planner.cfg
    found = planner.place_route(index) if planner.place_pairs and index is not None else planner.route(rng)
    drive = Drive("traversal")
    if found is None:
        return drive
    route, pref = found
    drive.info = {"preference": pref, "route_length_m": float(np.sum(np.linalg.norm(np.diff(route, axis=0), axis=1)))}
    heading = math.atan2(route[min(3, len(route) - 1), 1] - route[0, 1], route[min(3, len(route) - 1), 0] - route[0, 0])
    pose = np.array([route[0, 0], route[0, 1], heading])
    if is_blocked(world, pose[:2], robot.radius_m):
        return drive
    drive.add(pose)
    target_i = 0
    speed = cfg.speed * float(rng.uniform(0.9, 1.1))
    for _ in range(max_steps):
        d = np.linalg.norm(route - pose[:2], axis=1)
        if d[-1] < 1.0:
            break
        # Advance the target along the route to the first point beyond the lookahead.
        near = int(np.argmin(d[target_i : target_i + 40])) + target_i
        target_i = near
        while target_i < len(route) - 1 and d[target_i] < cfg.lookahead_m:
            target_i += 1
        tx, ty = route[target_i]
        alpha = float(wrap_angle(math.atan2(ty - pose[1], tx - pose[0]) - pose[2]))
        v = speed * max(0.3, math.cos(alpha)) if abs(alpha) < 1.2 else 0.15
        w = 2.0 * speed * math.sin(alpha) / cfg.lookahead_m + rng.normal(0, 0.05)
        w = float(np.clip(w, -robot.max_angular, robot.max_angular))
        pose, ended = drive.advance(world, pose, v, w, rng, robot)
        if ended:
            break
    return drive.finish(rng, robot)
