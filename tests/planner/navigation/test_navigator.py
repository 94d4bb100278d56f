"""Closed-loop navigation (Alg. 2) in a small kinematic world drawn in the test, and the waypoint tracker."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from datatools.geo import en_to_latlon, latlon_to_en
from planner.graph.build import build_from_dataset
from planner.graph.config import GraphConfig
from planner.graph.search import Planner
from planner.graph.storage import load_graph, write_graph
from planner.navigation.episodes import sample_pairs, summarize
from planner.navigation.localization import Localizer
from planner.navigation.navigator import NavConfig, Navigator, Observation
from planner.navigation.tracker import WaypointTracker
from tests.planner.graph.conftest import GREEN_RGB, GREY_RGB, ORIGIN, ClosedFormRun


class FlatWorld:
    """A plane; grass where north > 4 m; an optional wall (a disc) to drive into; exact GPS."""

    def __init__(
        self,
        start: tuple[float, float, float],
        wall: tuple[float, float, float] | None = None,
        gps_sigma_m: float = 0.0,
        dropout_every: int = 0,
    ) -> None:
        self.pose = np.array(start, dtype=np.float64)
        self.wall = wall
        self.collided = False
        self.gps_sigma_m = gps_sigma_m
        self.dropout_every = dropout_every
        self.steps = 0
        self.rng = np.random.default_rng(0)

    def _grass(self, xy: np.ndarray) -> np.ndarray:
        return np.asarray(xy)[..., 1] > 4.0

    def observe(self) -> Observation:
        noisy = self.pose[:2] + self.rng.normal(0, self.gps_sigma_m, 2) if self.gps_sigma_m else self.pose[:2]
        lat, lon = en_to_latlon(noisy[0], noisy[1], ORIGIN)
        if self.dropout_every and self.steps % self.dropout_every != 0:
            lat, lon = np.nan, np.nan  # a fix only every few steps
        colour = GREEN_RGB if self._grass(self.pose[:2]) else GREY_RGB
        image = np.empty((48, 64, 3), np.uint8)
        image[:] = colour[::-1]
        return Observation(float(lat), float(lon), float(self.pose[2]), image, self.collided)

    def step(self, linear: float, angular: float) -> Observation:
        x, y, yaw = self.pose
        dt = 0.28
        nx, ny = x + linear * dt * math.cos(yaw), y + linear * dt * math.sin(yaw)
        if self.wall is not None and math.hypot(nx - self.wall[0], ny - self.wall[1]) < self.wall[2]:
            self.collided = True
            nx, ny = x, y
        self.pose = np.array([nx, ny, yaw + angular * dt])
        self.steps += 1
        return self.observe()

    def true_xy(self) -> np.ndarray:
        return self.pose[:2].copy()

    def true_distance(self, latlon: tuple[float, float]) -> float:
        e, n = latlon_to_en(latlon[0], latlon[1], ORIGIN)
        return float(np.hypot(e - self.pose[0], n - self.pose[1]))

    def path_truth(self, path_xy: np.ndarray) -> dict[str, float]:
        seg = np.hypot(*np.diff(path_xy, axis=0).T)
        mid = 0.5 * (path_xy[1:] + path_xy[:-1])
        return {"grass": float((seg * self._grass(mid)).sum() / seg.sum()), "sunny": 0.0}


@pytest.fixture(scope="module")
def planner(tmp_path_factory) -> Planner:
    from tests.planner.graph.conftest import two_route_tables, write_dataset

    root: Path = tmp_path_factory.mktemp("nav")
    ds = write_dataset(root / "ds", two_route_tables())
    run = ClosedFormRun()
    result = build_from_dataset(ds, run, None, GraphConfig())
    write_graph(result, root / "g", origin=ds.origin)
    return Planner(load_graph(root / "g"), run)


def _goal() -> tuple[float, float]:
    lat, lon = en_to_latlon(60.0, 0.0, ORIGIN)
    return float(lat), float(lon)


def test_navigator_reaches_the_goal_and_the_reward_changes_the_route(planner: Planner) -> None:
    results = {}
    for reward in ("grass", "distance"):
        env = FlatWorld((0.0, 0.0, 0.0))
        results[reward] = Navigator(planner, planner.model, reward).run(env, _goal())
    for r in results.values():
        assert r.success and r.reason == "goal" and r.collisions == 0
        assert r.final_distance_m <= NavConfig().goal_radius_m
        assert r.replans >= 1 and r.edges_removed == 0
    assert results["grass"].grass_fraction >= results["distance"].grass_fraction + 0.5
    assert results["distance"].path_length_m < results["grass"].path_length_m
    assert results["distance"].path_length_m == pytest.approx(60.0, abs=4.0)


def test_noisy_gps_with_dropouts_still_reaches_the_goal(planner: Planner) -> None:
    env = FlatWorld((0.0, 0.0, 0.0), gps_sigma_m=0.5, dropout_every=4)  # 3 of 4 observations have no fix
    r = Navigator(planner, planner.model, "distance").run(env, _goal())
    assert r.success, r
    assert r.final_distance_m <= NavConfig().goal_radius_m


def test_localizer_dead_reckons_through_dropouts() -> None:
    loc = Localizer(lambda lat, lon: latlon_to_en(lat, lon, ORIGIN), gain=0.5)
    grey = np.zeros((2, 2, 3), np.uint8)
    lat, lon = en_to_latlon(10.0, 0.0, ORIGIN)
    assert loc.update(Observation(np.nan, np.nan, 0.0, grey, time=0.0), 0.0, 0.28) is None  # no fix yet
    fix = Observation(float(lat), float(lon), math.pi / 2, grey, time=0.0)
    assert loc.update(fix, 0.0, 0.28) == pytest.approx((10, 0))
    # 2 s at 1 m/s heading north without a fix
    e, n = loc.update(Observation(np.nan, np.nan, math.pi / 2, grey, time=2.0), 1.0, 0.28)
    assert (e, n) == pytest.approx((10.0, 2.0), abs=1e-6)
    # a fix pulls the estimate half-way
    lat, lon = en_to_latlon(10.0, 4.0, ORIGIN)
    e, n = loc.update(Observation(float(lat), float(lon), math.pi / 2, grey, time=2.0), 0.0, 0.28)
    assert (e, n) == pytest.approx((10.0, 3.0), abs=1e-6)


def test_collision_ends_the_episode_as_a_failure(planner: Planner) -> None:
    env = FlatWorld((0.0, 0.0, 0.0), wall=(10.0, 0.0, 1.5))
    r = Navigator(planner, planner.model, "distance").run(env, _goal())
    assert not r.success and r.reason == "collision" and r.collisions == 1


def test_step_limit(planner: Planner) -> None:
    env = FlatWorld((0.0, 0.0, 0.0))
    r = Navigator(planner, planner.model, "distance", NavConfig(max_steps=10)).run(env, _goal())
    assert not r.success and r.reason == "step limit" and r.steps == 10


def test_tracker_turns_towards_the_waypoints() -> None:
    tracker = WaypointTracker(NavConfig())
    ahead = np.array([[0.3 * k, 0.0] for k in range(1, 6)]).ravel()
    v, w = tracker.command(ahead)
    assert v == pytest.approx(1.0) and w == pytest.approx(0.0)
    left = np.array([[0.3 * k, 0.1 * k * k] for k in range(1, 6)]).ravel()
    v, w = tracker.command(left)
    assert v > 0 and w > 0
    v, w = tracker.command(left * np.array([1, -1] * 5))
    assert w < 0
    behind = np.array([[-0.3 * k, 0.05] for k in range(1, 6)]).ravel()
    v, w = tracker.command(behind)
    assert v == 0.0 and w == pytest.approx(NavConfig().max_angular)
    assert tracker.command(np.zeros(10)) == (0.0, 0.0)
    # a sharp turn is slowed down, not clipped into a different arc
    v, w = tracker.command(np.array([[0.3, 0.3]] * 5).ravel())
    assert abs(w) <= NavConfig().max_angular + 1e-9 and v < 1.0


def test_pairs_spread_over_distance_bins_and_summary(planner: Planner) -> None:
    pairs = sample_pairs(planner, 6, np.random.default_rng(0), bins=((0.0, 20.0), (20.0, 80.0)))
    g = planner.graph
    d = [math.hypot(g.east[a] - g.east[b], g.north[a] - g.north[b]) for a, b in pairs]
    assert sum(x < 20 for x in d) == 3 and sum(20 <= x < 80 for x in d) == 3
    rows = [
        {"reward": "grass", "straight_line_m": 30.0, "success": True, "grass_fraction": 0.5, "sun_fraction": 0.0},
        {"reward": "grass", "straight_line_m": 100.0, "success": False, "grass_fraction": 0.1, "sun_fraction": 0.0},
    ]
    s = summarize(rows)["grass"]
    assert s["success_rate"] == 0.5
    assert s["bins"]["0-50 m"]["success_rate"] == 1.0 and s["bins"]["50-150 m"]["success_rate"] == 0.0
    assert s["bins"]["150-500 m"]["episodes"] == 0


def test_goal_positions_round_trip() -> None:
    e, n = latlon_to_en(*_goal(), ORIGIN)
    assert float(e) == pytest.approx(60.0, abs=1e-6) and float(n) == pytest.approx(0.0, abs=1e-6)


def test_dead_reckoning_follows_the_heading_half_way_through_a_turn() -> None:
    loc = Localizer(lambda lat, lon: latlon_to_en(lat, lon, ORIGIN), gain=0.5)
    grey = np.zeros((2, 2, 3), np.uint8)
    lat, lon = en_to_latlon(0.0, 0.0, ORIGIN)
    loc.update(Observation(float(lat), float(lon), 0.0, grey, time=0.0), 0.0, 0.28)
    # 1 s at 1 m/s while turning from east to north: the step is taken along north-east
    e, n = loc.update(Observation(np.nan, np.nan, math.pi / 2, grey, time=1.0), 1.0, 0.28)
    assert (e, n) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5)), abs=1e-6)
