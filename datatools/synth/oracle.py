"""The oracle: optimal routes and their reward on the true raster (the physical limit of planning).

Reward. ``terrain_reward`` is a linear per-step reward over indicator features of a cell, written as a
dict: ``"base"`` (added everywhere) plus any of ``"grass"``, ``"pavement"``, ``"parking"`` (the terrain
class), ``"sunny"``, ``"shade"`` (the sun mask). The per-step reward of a cell is ``base`` plus the
values of the features that hold there. The paper's rewards are ``PAPER_REWARDS[name].terrain``
(:mod:`datatools.paper_rewards`): ``{"base": -1.0}`` is the distance reward, ``{"base": -1.0, "grass":
0.75}`` the grass reward ``-1 + 0.75*grass``. It must be strictly negative everywhere (``k(s) > 0``).

Graph. Free cells are those farther than the robot radius from every obstacle cell
(:meth:`World.blocked`), 8-connected (diagonal moves allowed). Moving between neighbours a and b costs
``length_m * (c(a) + c(b)) / 2`` where ``c = -reward / NOMINAL_STEP_M`` is the per-metre cost, i.e. the
per-step reward spread over the nominal step length. A route's cost is then the negated sum of the
per-step rewards a robot would collect driving it at the nominal step length. Shortest paths:
``scipy.sparse.csgraph.dijkstra`` (single source).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra

from datatools.synth.errors import SynthInputError
from datatools.synth.world import GRASS, PARKING, PAVEMENT, World

NOMINAL_STEP_M = 0.28  # 1.0 m/s at 3.6 Hz
DEFAULT_RADIUS_M = 0.3
FEATURES = ("base", "grass", "pavement", "parking", "sunny", "shade")
_NEIGHBOURS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0)))


def reward_raster(world: World, terrain_reward: Mapping[str, float]) -> np.ndarray:
    """Per-step reward of every cell (float64), checked strictly negative."""
    unknown = set(terrain_reward) - set(FEATURES)
    if unknown:
        raise SynthInputError(
            f"unknown reward feature(s) {sorted(unknown)}", field="terrain_reward", hint=f"use {FEATURES}"
        )
    r = np.full(world.shape, float(terrain_reward.get("base", 0.0)))
    for name, mask in (
        ("grass", world.terrain == GRASS),
        ("pavement", world.terrain == PAVEMENT),
        ("parking", world.terrain == PARKING),
        ("sunny", world.sunny),
        ("shade", ~world.sunny),
    ):
        if name in terrain_reward:
            r[mask] += float(terrain_reward[name])
    if np.any(r >= 0):
        raise SynthInputError(
            f"reward {dict(terrain_reward)} is >= 0 somewhere", field="terrain_reward", hint="k(s) > 0 is required"
        )
    return r


def grid_graph(cost_per_m: np.ndarray, free: np.ndarray, cell_m: float) -> csr_matrix:
    """Symmetric 8-connected graph of the free cells with edge weight ``len * (c_a + c_b) / 2``."""
    n_rows, n_cols = free.shape
    idx = np.arange(n_rows * n_cols, dtype=np.int64).reshape(n_rows, n_cols)
    rows, cols, data = [], [], []
    for dr, dc, length in _NEIGHBOURS:
        r0, r1 = 0, n_rows - dr
        c0, c1 = max(0, -dc), n_cols - max(0, dc)
        a = (slice(r0, r1), slice(c0, c1))
        b = (slice(r0 + dr, r1 + dr), slice(c0 + dc, c1 + dc))
        ok = free[a] & free[b]
        ia, ib = idx[a][ok], idx[b][ok]
        w = cell_m * length * 0.5 * (cost_per_m[a][ok] + cost_per_m[b][ok])
        rows += [ia, ib]
        cols += [ib, ia]
        data += [w, w]
    n = n_rows * n_cols
    g = coo_matrix(
        (np.concatenate(data), (np.concatenate(rows).astype(np.int32), np.concatenate(cols).astype(np.int32))),
        shape=(n, n),
    )
    return g.tocsr()


def _key(terrain_reward: Mapping[str, float], radius_m: float) -> tuple:
    return ("oracle_graph", tuple(sorted((k, float(v)) for k, v in terrain_reward.items())), float(radius_m))


def oracle_graph(world: World, terrain_reward: Mapping[str, float], radius_m: float = DEFAULT_RADIUS_M):
    """(graph, per-metre cost raster, free mask); the last two rewards' graphs are cached on the world."""
    key = _key(terrain_reward, radius_m)
    cache = world._cache
    if key not in cache:
        cost = -reward_raster(world, terrain_reward) / NOMINAL_STEP_M
        free = ~world.blocked(radius_m)
        graph_keys = [k for k in cache if isinstance(k, tuple) and k and k[0] == "oracle_graph"]
        for old in graph_keys[:-1]:
            del cache[old]
        cache[key] = (grid_graph(cost, free, world.m_per_cell), cost, free)
    return cache[key]


def nearest_free_cell(world: World, xy: np.ndarray, free: np.ndarray, max_snap_m: float = 2.0) -> int:
    """Flat index of the free cell nearest ``xy`` (within ``max_snap_m``), else :class:`SynthInputError`."""
    rc = world.world_to_cell(np.asarray(xy, np.float64))
    n_rows, n_cols = free.shape
    k = int(math.ceil(max_snap_m / world.m_per_cell))
    r0, r1 = max(0, rc[0] - k), min(n_rows, rc[0] + k + 1)
    c0, c1 = max(0, rc[1] - k), min(n_cols, rc[1] + k + 1)
    if r0 < r1 and c0 < c1:
        win = free[r0:r1, c0:c1]
        if win.any():
            rr, cc = np.nonzero(win)
            d = (rr + r0 - rc[0]) ** 2 + (cc + c0 - rc[1]) ** 2
            i = int(np.argmin(d))
            return int((rr[i] + r0) * n_cols + cc[i] + c0)
    raise SynthInputError(
        f"point ({xy[0]:.1f}, {xy[1]:.1f}) m is not within {max_snap_m} m of free space",
        field="xy",
        hint="pick a point on the ground, away from obstacles and inside the map",
    )


def cost_to_go(
    world: World,
    goal_xy: np.ndarray,
    terrain_reward: Mapping[str, float],
    radius_m: float = DEFAULT_RADIUS_M,
    limit: float = np.inf,
) -> np.ndarray:
    """Optimal cost (negated reward sum) from every cell to ``goal_xy``; ``inf`` where blocked/unreachable.

    ``limit``: stop the search at this cost (cells beyond it are ``inf``): a few milliseconds instead of
    the whole map when only nearby starts matter.
    """
    graph, _cost, free = oracle_graph(world, terrain_reward, radius_m)
    goal = nearest_free_cell(world, goal_xy, free)
    dist = dijkstra(graph, directed=True, indices=goal, limit=limit)
    return dist.reshape(world.shape)


def path_stats(world: World, path_xy: np.ndarray) -> tuple[float, float, float]:
    """Length (m) and length-weighted grass and sunny fractions of a polyline in world metres.

    The polyline is resampled every 0.05 m and each sample takes the cell it falls in, so this works
    for any route (a planner's polyline as well as an oracle path).
    """
    p = np.asarray(path_xy, np.float64)
    if len(p) < 2:
        return 0.0, float("nan"), float("nan")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    length = float(seg.sum())
    if length <= 0:
        return 0.0, float("nan"), float("nan")
    samples, weights = [], []
    for a, b, s in zip(p[:-1], p[1:], seg, strict=True):
        k = max(1, int(math.ceil(s / 0.05)))
        t = (np.arange(k) + 0.5) / k
        samples.append(a + (b - a) * t[:, None])
        weights.append(np.full(k, s / k))
    xy = np.concatenate(samples)
    wts = np.concatenate(weights)
    grass = float(np.sum(wts * (world.terrain_at(xy) == GRASS)) / length)
    sunny = float(np.sum(wts * world.sunny_at(xy)) / length)
    return length, grass, sunny


def optimal_paths(
    world: World,
    start_xy: np.ndarray,
    goals_xy: np.ndarray,
    terrain_reward: Mapping[str, float],
    radius_m: float = DEFAULT_RADIUS_M,
) -> list[tuple[np.ndarray, float, float, float, float] | None]:
    """:func:`optimal_path` from one start to many goals with one Dijkstra; ``None`` if unreachable."""
    graph, _cost, free = oracle_graph(world, terrain_reward, radius_m)
    start = nearest_free_cell(world, start_xy, free)
    dist, pred = dijkstra(graph, directed=True, indices=start, return_predecessors=True)
    n_cols = world.shape[1]
    out: list[tuple[np.ndarray, float, float, float, float] | None] = []
    for goal_xy in np.atleast_2d(goals_xy):
        goal = nearest_free_cell(world, goal_xy, free)
        if not np.isfinite(dist[goal]):
            out.append(None)
            continue
        chain = [goal]
        while chain[-1] != start:
            chain.append(int(pred[chain[-1]]))
        cells = np.array(chain[::-1])
        path = world.cell_to_world(np.stack([cells // n_cols, cells % n_cols], axis=1))
        length, grass, sunny = _cell_path_stats(world, cells)
        out.append((path, float(dist[goal]), grass, sunny, length))
    return out


def optimal_path(
    world: World,
    start_xy: np.ndarray,
    goal_xy: np.ndarray,
    terrain_reward: Mapping[str, float],
    radius_m: float = DEFAULT_RADIUS_M,
) -> tuple[np.ndarray, float, float, float, float]:
    """Optimal route: ``(path_xy (N, 2) cell centres, cost, grass_fraction, sunny_fraction, length_m)``.

    ``cost`` is the negated total reward (see the module docstring); fractions are length-weighted
    over the path's edges (each edge takes the mean of its two cells).
    """
    result = optimal_paths(world, start_xy, np.asarray(goal_xy)[None, :], terrain_reward, radius_m)[0]
    if result is None:
        raise SynthInputError("goal is not reachable from start", field="goal_xy", hint="pick connected points")
    return result


def _cell_path_stats(world: World, cells: np.ndarray) -> tuple[float, float, float]:
    n_cols = world.shape[1]
    r, c = cells // n_cols, cells % n_cols
    if len(cells) < 2:
        return 0.0, float(world.terrain[r[0], c[0]] == GRASS), float(world.sunny[r[0], c[0]])
    step = np.hypot(np.diff(r), np.diff(c)) * world.m_per_cell
    g = (world.terrain[r, c] == GRASS).astype(np.float64)
    s = world.sunny[r, c].astype(np.float64)
    length = float(step.sum())
    grass = float(np.sum(step * 0.5 * (g[:-1] + g[1:])) / length)
    sunny = float(np.sum(step * 0.5 * (s[:-1] + s[1:])) / length)
    return length, grass, sunny
