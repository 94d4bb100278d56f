"""The oracle against an independent A* on the same raster (obstacles inflated by the robot radius)."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from datatools.paper_rewards import PAPER_REWARDS
from datatools.synth import oracle
from datatools.synth.errors import SynthInputError
from datatools.synth.world import GRASS, World

RADIUS = 0.3


@pytest.fixture(scope="module")
def world() -> World:
    return World.generate(31, 60.0)


def inflate_brute_force(solid: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells whose centre is within radius of an obstacle cell centre, by stamping a disc on each."""
    out = solid.copy()
    k = int(math.ceil(radius_cells))
    for dr in range(-k, k + 1):
        for dc in range(-k, k + 1):
            if dr * dr + dc * dc <= radius_cells**2 + 1e-9:
                shifted = np.zeros_like(solid)
                src = solid[max(0, -dr) : solid.shape[0] - max(0, dr), max(0, -dc) : solid.shape[1] - max(0, dc)]
                shifted[max(0, dr) : max(0, dr) + src.shape[0], max(0, dc) : max(0, dc) + src.shape[1]] = src
                out |= shifted
    return out


def astar(cost_per_m: np.ndarray, free: np.ndarray, cell_m: float, start: tuple, goal: tuple) -> float:
    """Textbook A* on the 8-connected grid (octile heuristic scaled by the cheapest per-metre cost)."""
    cmin = float(cost_per_m[free].min())
    rows, cols = free.shape

    def h(rc: tuple) -> float:
        dr, dc = abs(rc[0] - goal[0]), abs(rc[1] - goal[1])
        return cell_m * cmin * (max(dr, dc) + (math.sqrt(2) - 1) * min(dr, dc))

    best = {start: 0.0}
    heap = [(h(start), 0.0, start)]
    while heap:
        _f, g, rc = heapq.heappop(heap)
        if rc == goal:
            return g
        if g > best.get(rc, math.inf):
            continue
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == dc == 0:
                    continue
                nb = (rc[0] + dr, rc[1] + dc)
                if not (0 <= nb[0] < rows and 0 <= nb[1] < cols) or not free[nb]:
                    continue
                step = cell_m * math.hypot(dr, dc) * 0.5 * (cost_per_m[rc] + cost_per_m[nb])
                if g + step < best.get(nb, math.inf):
                    best[nb] = g + step
                    heapq.heappush(heap, (g + step + h(nb), g + step, nb))
    return math.inf


@pytest.mark.parametrize("reward", [reward.terrain for reward in PAPER_REWARDS.values()])
def test_oracle_cost_equals_independent_astar(world: World, reward: dict) -> None:
    free = ~inflate_brute_force(world.solid_height > 0, RADIUS / world.m_per_cell)
    assert np.array_equal(free, ~world.blocked(RADIUS))
    per_step = np.full(world.shape, reward["base"])
    if "grass" in reward:
        per_step[world.terrain == GRASS] += reward["grass"]
    if "sunny" in reward:
        per_step[world.sunny] += reward["sunny"]
    cost_per_m = -per_step / oracle.NOMINAL_STEP_M
    rng = np.random.default_rng(0)
    cells = np.argwhere(free)
    for _ in range(3):
        a, b = (tuple(int(v) for v in cells[rng.integers(len(cells))]) for _ in range(2))
        want = astar(cost_per_m, free, world.m_per_cell, a, b)
        path, cost, grass, sunny, length = oracle.optimal_path(
            world, world.cell_to_world(np.array(a)), world.cell_to_world(np.array(b)), reward, RADIUS
        )
        assert cost == pytest.approx(want, rel=1e-9)
        ctg = oracle.cost_to_go(world, world.cell_to_world(np.array(b)), reward, RADIUS)
        assert ctg[a] == pytest.approx(want, rel=1e-9)
        assert np.allclose(path[0], world.cell_to_world(np.array(a))) and np.allclose(
            path[-1], world.cell_to_world(np.array(b))
        )
        assert length >= np.linalg.norm(path[-1] - path[0]) - 1e-9
        # the route's own statistics, resampled along the polyline, agree with the oracle's
        length2, grass2, sunny2 = oracle.path_stats(world, path)
        assert length2 == pytest.approx(length, rel=1e-9)
        assert grass2 == pytest.approx(grass, abs=0.05) and sunny2 == pytest.approx(sunny, abs=0.05)


def test_grass_reward_prefers_grass_and_pays_for_it_in_length(world: World) -> None:
    free = np.argwhere(~world.blocked(RADIUS))
    rng = np.random.default_rng(3)
    a = world.cell_to_world(free[rng.integers(len(free))])
    goals = world.cell_to_world(free[rng.integers(len(free), size=6)])
    dist = oracle.optimal_paths(world, a, goals, PAPER_REWARDS["distance"].terrain)
    grass = oracle.optimal_paths(world, a, goals, PAPER_REWARDS["grass"].terrain)
    for d, g in zip(dist, grass, strict=True):
        assert g[2] >= d[2] - 1e-9  # grass fraction
        assert g[4] >= d[4] - 1e-9  # length


def test_reward_must_be_negative_and_known(world: World) -> None:
    with pytest.raises(SynthInputError):
        oracle.reward_raster(world, {"base": -1.0, "grass": 1.0})
    with pytest.raises(SynthInputError):
        oracle.reward_raster(world, {"base": -1.0, "lava": 0.5})
    with pytest.raises(SynthInputError):
        oracle.cost_to_go(world, np.array([-50.0, -50.0]), PAPER_REWARDS["distance"].terrain)


def test_distance_and_grass_routes_differ_on_heldout_worlds() -> None:
    """>= 70% of 150-500 m pairs: the distance- and grass-optimal routes differ in grass by >= 0.3."""
    world = World.generate(500, 260.0)
    rng = np.random.default_rng(4)
    free = np.argwhere(~world.blocked(RADIUS))
    diffs = []
    for _ in range(3):
        s = world.cell_to_world(free[rng.integers(len(free))])
        cand = world.cell_to_world(free[rng.integers(len(free), size=400)])
        far = cand[(np.linalg.norm(cand - s, axis=1) > 110) & (np.linalg.norm(cand - s, axis=1) < 420)][:8]
        for d, g in zip(
            oracle.optimal_paths(world, s, far, PAPER_REWARDS["distance"].terrain),
            oracle.optimal_paths(world, s, far, PAPER_REWARDS["grass"].terrain),
            strict=True,
        ):
            if d is not None and g is not None and 150 <= d[4] <= 500:
                diffs.append(g[2] - d[2])
    assert len(diffs) >= 10
    assert np.mean(np.asarray(diffs) >= 0.3) >= 0.7, diffs


def test_a_limited_search_agrees_with_the_full_one_up_to_its_limit(world: World) -> None:
    goal = np.array([world.size_m / 2, world.size_m / 2])
    free = ~world.blocked(oracle.DEFAULT_RADIUS_M)
    goal = np.asarray(world.cell_to_world(np.unravel_index(oracle.nearest_free_cell(world, goal, free), free.shape)))
    full = oracle.cost_to_go(world, goal, PAPER_REWARDS["grass"].terrain)
    near = oracle.cost_to_go(world, goal, PAPER_REWARDS["grass"].terrain, limit=10.0)
    inside = full <= 10.0
    assert inside.sum() > 100 and np.isfinite(full).sum() > 5 * inside.sum()
    np.testing.assert_array_equal(near[inside], full[inside])
    assert np.isinf(near[~inside]).all()
