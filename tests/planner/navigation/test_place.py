"""Place matching against node images, and the navigator's stop on an image match."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from datatools.geo import en_to_latlon, latlon_to_en
from planner.graph.search import Planner
from planner.navigation.navigator import EpisodeResult, NavConfig, Navigator, Observation
from planner.navigation.place import NodeImages, image_signature, match_distance
from tests.planner.graph.conftest import ORIGIN
from tests.planner.navigation.test_navigator import FlatWorld, _goal, planner  # noqa: F401  (fixture)

SEEN_M = 1.0
"""A node's landmark is in view within this of the place the node was recorded."""


def texture(key: tuple[int, int]) -> np.ndarray:
    """A smooth random BGR scene, the same for the same key."""
    rng = np.random.default_rng(abs(hash(key)) % (2**32))
    small = rng.integers(0, 255, (6, 8), dtype=np.uint8)
    gray = cv2.resize(small, (64, 48), interpolation=cv2.INTER_CUBIC)
    return np.repeat(gray[:, :, None], 3, axis=2)


class TexturedWorld(FlatWorld):
    """FlatWorld whose camera sees landmark ``j``'s scene within ``SEEN_M`` of ``places[j]`` and a scene
    never seen twice elsewhere, and whose GPS fixes carry a constant bias (east, north) in metres."""

    def __init__(self, start: tuple[float, float, float], bias: tuple[float, float], places: np.ndarray) -> None:
        super().__init__(start)
        self.bias = np.asarray(bias, dtype=np.float64)
        self.places = np.asarray(places, dtype=np.float64)

    def observe(self) -> Observation:
        fix = self.pose[:2] + self.bias
        lat, lon = en_to_latlon(fix[0], fix[1], ORIGIN)
        gap = np.hypot(*(self.places - self.pose[:2]).T)
        j = int(np.argmin(gap))
        scene = texture((j, 0)) if gap[j] < SEEN_M else texture((-1, self.steps))
        return Observation(float(lat), float(lon), float(self.pose[2]), scene, self.collided)


def goal_nodes(planner: Planner) -> np.ndarray:  # noqa: F811
    """The nodes recorded at the goal (each direction's recording has one)."""
    g = planner.graph
    e, n = (float(v) for v in latlon_to_en(*_goal(), ORIGIN))
    return np.flatnonzero(np.hypot(g.east - e, g.north - n) < 0.5)


def images_for(planner: Planner, scene: dict[int, np.ndarray]) -> NodeImages:  # noqa: F811
    """Node images: ``scene[node]`` where given, else a texture no place in the world shows."""
    g = planner.graph

    def read(rows: np.ndarray) -> list[bytes]:
        out = []
        for r in rows:
            img = scene.get(int(r), texture((-2, int(r))))
            out.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
        return out

    return NodeImages(read, np.arange(g.num_nodes))


def test_match_distance_is_small_for_the_same_view_and_large_for_another() -> None:
    a = image_signature(texture((3, 4)))
    shifted = np.roll(texture((3, 4)), 6, axis=1)  # a small heading change moves the scene sideways
    assert match_distance(a, a) == pytest.approx(0.0, abs=1e-6)
    assert match_distance(a, image_signature(shifted)) < 0.05
    assert match_distance(a, image_signature(texture((9, 1)))) > 0.3
    jpeg = cv2.imencode(".jpg", texture((3, 4)))[1].tobytes()
    assert match_distance(a, image_signature(jpeg)) < 0.02


def test_image_matches_correct_a_gps_bias_and_a_far_image_changes_nothing(planner: Planner) -> None:  # noqa: F811
    g = planner.graph
    poses = np.column_stack([g.east, g.north])  # the test graph's node poses are exact
    places = np.unique(np.round(poses, 3), axis=0)  # nodes of both directions share a place
    seen = {k: texture((int(np.argmin(np.hypot(*(places - poses[k]).T))), 0)) for k in range(g.num_nodes)}
    config = NavConfig(place_match=0.1, map_gain=0.3)
    bias = (-3.5, 0.5)  # the fixes lag behind and drift north: a GPS-only robot drives past the goal

    def drive(images: NodeImages | None, cfg: NavConfig) -> EpisodeResult:
        env = TexturedWorld((0.0, 0.0, 0.0), bias, places)
        return Navigator(planner, planner.model, "distance", cfg, node_images=images).run(env, _goal())

    gps_only = drive(None, NavConfig(place_match=0.0))
    assert gps_only.reason == "stopped short" and gps_only.final_distance_m > NavConfig().goal_radius_m
    matched = drive(images_for(planner, seen), config)
    assert matched.success and matched.reason == "goal" and matched.place_matches >= 5
    assert np.hypot(*(np.asarray(matched.map_offset_m) + np.asarray(bias))) < SEEN_M  # the offset undoes the bias
    far = drive(images_for(planner, {}), config)  # node images of nowhere the robot goes
    assert far.place_matches == 0 and far.map_offset_m == [0.0, 0.0]
    assert far.reason == gps_only.reason and far.final_distance_m == pytest.approx(gps_only.final_distance_m)


def test_node_images_are_read_once() -> None:
    reads: list[list[int]] = []

    def read(rows: np.ndarray) -> list[bytes]:
        reads.append([int(r) for r in rows])
        return [cv2.imencode(".jpg", texture((int(r), 0)))[1].tobytes() for r in rows]

    images = NodeImages(read, np.array([7, 8, 9]))
    d = images.distances(texture((8, 0)), [0, 1, 2])
    assert int(np.argmin(d)) == 1 and d[1] < 0.02 and min(d[0], d[2]) > 0.3
    images.distances(texture((8, 0)), [1, 2])
    assert reads == [[7, 8, 9]]  # each node's image is decoded once


class SameViewWorld(TexturedWorld):
    """Every place looks the same: every node's image matches everywhere."""

    def observe(self) -> Observation:
        obs = super().observe()
        obs.image = texture((0, 0))
        return obs


def test_the_map_offset_never_exceeds_the_gate_when_every_image_matches(planner: Planner) -> None:  # noqa: F811
    g = planner.graph
    config = NavConfig(place_match=0.1, map_gain=0.3, max_steps=150)
    env = SameViewWorld((0.0, 0.0, 0.0), (0.0, 0.0), np.zeros((1, 2)))
    images = images_for(planner, {k: texture((0, 0)) for k in range(g.num_nodes)})
    r = Navigator(planner, planner.model, "distance", config, node_images=images).run(env, _goal())
    assert r.place_matches > 50
    assert float(np.hypot(*r.map_offset_m)) <= config.place_gate_m + 1e-9
