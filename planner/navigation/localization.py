"""Where the robot is: a GPS/dead-reckoning position estimate, its place on the route, the next subgoal.

:class:`Localizer` blends GPS fixes with dead reckoning; :class:`RouteLocalizer` places the robot on the
route by the learned distance (the distance head's step estimate) with the window, gate, hysteresis and
lost rules of :class:`~planner.navigation.navigator.NavConfig`; :func:`choose_subgoal` picks the farthest
route node inside the policy's goal window.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from planner.geometry import relative_goal

if TYPE_CHECKING:
    from planner.navigation.navigator import NavConfig, Observation


class Localizer:
    """Position estimate in the graph's east/north: GPS fixes blended with dead reckoning.

    Between fixes (and through dropouts, NaN lat/lon) the estimate moves with the commanded velocity along
    the compass heading; each fix pulls it back by ``gain`` (a complementary filter: GPS white noise is
    averaged out over a few steps, its slow bias is not).
    """

    def __init__(self, to_en: Any, gain: float = 0.5) -> None:
        self.to_en = to_en
        self.gain = gain
        self.east: float | None = None
        self.north: float | None = None
        self._time: float | None = None
        self._heading: float | None = None

    def update(self, obs: Observation, linear: float, default_dt: float) -> tuple[float, float] | None:
        dt = default_dt if obs.time is None or self._time is None else max(0.0, obs.time - self._time)
        self._time = obs.time
        if self.east is not None and self.north is not None:
            # the step turned from the last heading to this one: move along the heading half-way between
            prev = obs.heading if self._heading is None else self._heading
            mid = prev + 0.5 * math.atan2(math.sin(obs.heading - prev), math.cos(obs.heading - prev))
            self.east += linear * dt * math.cos(mid)
            self.north += linear * dt * math.sin(mid)
        self._heading = obs.heading
        if math.isfinite(obs.lat) and math.isfinite(obs.lon):
            e, n = (float(v) for v in self.to_en(obs.lat, obs.lon))
            if self.east is None or self.north is None:
                self.east, self.north = e, n
            else:
                self.east += self.gain * (e - self.east)
                self.north += self.gain * (n - self.north)
        return None if self.east is None or self.north is None else (self.east, self.north)


class StepModel(Protocol):
    def steps(self, features: np.ndarray, goals: np.ndarray) -> np.ndarray: ...


class RouteLocalizer:
    """The robot's place on a route (an index into its node list), from the learned distance.

    ``update`` takes the current image's features, the position estimate and the compass heading; the
    learned distance to a node is the distance head's step estimate for the goal vector from the estimate
    to that node. See the module docstring for the window, gate, hysteresis and lost rules.
    """

    def __init__(self, model: StepModel, east: np.ndarray, north: np.ndarray, config: NavConfig) -> None:
        self.model = model
        self.east, self.north = east, north
        self.config = config
        self.index = 0
        self.lost = False
        self.relocalizations = 0
        self.distances = np.zeros(0)
        """The learned distances to the window's nodes at the last update (for the subgoal choice)."""
        self.window = np.zeros(0, dtype=np.int64)

    def pose(self, k: int) -> np.ndarray:
        return np.array([self.east[k], self.north[k]], dtype=np.float64)

    def point_towards(self, position: tuple[float, float], k: int, reach_m: float) -> np.ndarray:
        """The point ``reach_m`` ahead of the robot's projection on the hop k-1 -> k (at most node k)."""
        a, b = self.pose(k - 1), self.pose(k)
        seg = b - a
        length = max(float(np.hypot(*seg)), 1e-9)
        t = float(np.clip((np.asarray(position) - a) @ seg / (length * length), 0.0, 1.0))
        return a + min(1.0, t + reach_m / length) * seg

    def passed(self, position: tuple[float, float], k: int) -> bool:
        """The robot is beyond node ``k`` along the route (its projection on the hop k -> k+1 is past k)
        and within ``pass_radius_m`` of it."""
        if k + 1 >= len(self.east):
            return False
        here = np.array([self.east[k], self.north[k]])
        rel = np.asarray(position, dtype=np.float64) - here
        if float(np.hypot(*rel)) > self.config.pass_radius_m:
            return False
        ahead = np.array([self.east[k + 1], self.north[k + 1]]) - here
        return float(rel @ ahead) > 0.0

    def corridor_clear(self, position: tuple[float, float], k: int, width_m: float) -> bool:
        """Every route node from the current index up to ``k`` lies within ``width_m`` of the segment
        from ``position`` to node ``k``."""
        between = np.arange(self.index, k)
        if between.size == 0:
            return True
        p = np.asarray(position, dtype=np.float64)
        q = np.array([self.east[k], self.north[k]])
        pts = np.column_stack([self.east[between], self.north[between]])
        seg = q - p
        t = np.clip(((pts - p) @ seg) / max(float(seg @ seg), 1e-9), 0.0, 1.0)
        off = np.hypot(*(pts - (p + t[:, None] * seg)).T)
        return bool(np.all(off <= width_m))

    def hop_m(self, index: int) -> float:
        """Length of the route's hop into node ``index``."""
        j = max(index - 1, 0)
        return float(np.hypot(self.east[index] - self.east[j], self.north[index] - self.north[j]))

    def distance(self, features: np.ndarray, position: tuple[float, float], heading: float, idx: np.ndarray) -> Any:
        goals = relative_goal(position[0], position[1], heading, self.east[idx], self.north[idx])
        return np.asarray(self.model.steps(np.repeat(features, len(idx), axis=0), goals), dtype=np.float64)

    def update(self, features: np.ndarray, position: tuple[float, float], heading: float) -> int:
        cfg = self.config
        n = len(self.east)
        lo, hi = max(0, self.index - cfg.window_back), min(n, self.index + cfg.window_ahead + 1)
        idx = np.arange(lo, hi)
        d = self.distance(features, position, heading, idx)
        gps = np.hypot(self.east[idx] - position[0], self.north[idx] - position[1])
        d = np.where(gps <= cfg.gate_m, d, np.inf)
        self.lost = not bool(np.any(d <= cfg.lost_steps))
        if self.lost:
            self._relocalize(features, position, heading)
            idx = np.arange(max(0, self.index - cfg.window_back), min(n, self.index + cfg.window_ahead + 1))
            d = self.distance(features, position, heading, idx)
        else:
            best = int(idx[np.argmin(d)])
            current = d[idx == self.index]
            here = float(current[0]) if current.size else math.inf
            if best > self.index and d[idx == best][0] < here - cfg.hysteresis_steps:
                self.index = best
            while self.index < n - 1 and (
                float(d[idx == self.index][0]) < cfg.reached_steps or self.passed(position, self.index)
            ):
                self.index += 1  # this node is reached or passed: the next one is where the robot is heading
                if self.index not in idx:
                    break
        self.window, self.distances = idx, d
        return self.index

    def _relocalize(self, features: np.ndarray, position: tuple[float, float], heading: float) -> None:
        near = np.flatnonzero(np.hypot(self.east - position[0], self.north - position[1]) <= self.config.gate_m)
        self.relocalizations += 1
        if near.size == 0:
            return
        d = self.distance(features, position, heading, near)
        self.index = int(near[np.argmin(d)])


def choose_subgoal(
    route: RouteLocalizer, position: tuple[float, float], max_steps: float, config: NavConfig
) -> tuple[int, np.ndarray]:
    """The subgoal (route index, east/north): the farthest route node ahead, in the window, whose step
    estimate is at most ``max_steps`` (the policy's goal window) and whose straight line from the robot
    passes the route nodes before it within ``config.corridor_m``. When even the next node is beyond the
    goal window (a long hop), a point on the hop towards it at the window's reach (``0.8 x max_steps`` at
    ``nominal_step_m``)."""
    ok = (route.window >= route.index) & (route.distances <= max_steps)
    for k in sorted(route.window[ok].tolist(), reverse=True):
        if route.corridor_clear(position, k, config.corridor_m):
            return int(k), route.pose(int(k))
    k = route.index
    target = route.pose(k)
    reach = 0.8 * max_steps * config.nominal_step_m
    if k == 0 or float(np.hypot(*(target - np.asarray(position)))) <= reach:
        return k, target
    return k, route.point_towards(position, k, reach)


def route_relocalizations(route: RouteLocalizer | None) -> int:
    return 0 if route is None else route.relocalizations
