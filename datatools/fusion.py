"""Offline fusion of one trajectory's odometry with its GPS fixes (and a compass): world heading and position.

Odometry (x, y, yaw) is precise from step to step but lives in an arbitrary frame that rotates slowly
against the world (yaw-rate bias, wheel slip) and has a scale error; GPS is global but carries white noise
and a slowly wandering bias. One rigid transform cannot join the two over a long drive, so the fusion
estimates, per frame ``i``:

- ``theta_i``, the rotation from the odometry frame to ENU, a random walk in time
  (``heading_i = yaw_i + theta_i``);
- ``p_i``, the position in metres east/north of the trajectory's first fix;
- ``b_i``, the GPS bias, a first-order Gauss-Markov process;
- one odometry scale ``s`` and, when a compass is used, one compass bias.

The estimate minimises (a smoothing least-squares problem, solved by Gauss-Newton on sparse normal
equations; GPS residuals are Huber-weighted against outliers)::

    sum |p_{i+1} - p_i - s R(theta_i) (o_{i+1} - o_i)|^2 / sigma_odo_i^2     odometry increments
  + sum |g_i - p_i - b_i|^2 / sigma_gps^2                                    GPS fixes
  + sum (theta_{i+1} - theta_i)^2 / (sigma_rot^2 dt_i)                       slowly varying rotation
  + sum |b_{i+1} - a_i b_i|^2 / (sigma_bias^2 (1 - a_i^2)) + |b_0|^2 / sigma_bias^2
  + sum wrap(yaw_i + theta_i + c - compass_i)^2 / sigma_compass^2           compass, where it agrees
  + (s - 1)^2 / sigma_scale^2 + c^2 / sigma_compass_bias^2

started from sliding rigid fits of the odometry to the GPS track. The GPS alone says the heading only
where the robot moves far enough for its fixes to show a direction (``min_spread_m``); the heading is NaN
where neither that nor an agreeing compass holds, and beyond ``max_extrapolate_s`` from the last fix.
Measured against ground truth by ``python tests/benchmarks/bench_fusion.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from datatools.geo import wrap_angle

SOURCE_FUSED = "fused"
SOURCE_COMPASS = "compass"
SOURCE_NONE = "none"


@dataclass(frozen=True)
class FusionConfig:
    """Noise model and acceptance rules of :func:`fuse_trajectory` (metres, radians, seconds)."""

    gps_sigma_m: float = 1.0
    """White noise of one fix, per axis."""
    gps_bias_sigma_m: float = 1.5
    """Stationary standard deviation of the slowly varying GPS bias, per axis."""
    gps_bias_tau_s: float = 30.0
    """Correlation time of the GPS bias."""
    gps_huber_k: float = 2.5
    """GPS residuals beyond this many sigmas are down-weighted (Huber), so a jump of the fix is not followed."""
    odom_sigma_m: float = 0.02
    """Noise of one odometry increment, per axis, plus ``odom_rel_sigma`` per metre travelled."""
    odom_rel_sigma: float = 0.05
    odom_scale_sigma: float = 0.1
    """Prior on the odometry scale factor around 1."""
    rotation_sigma: float = 0.02
    """How fast the odometry-to-world rotation may wander, radians per square-root second."""
    compass_sigma: float = 0.1
    compass_bias_sigma: float = 0.2
    compass_max_rms: float = np.radians(20.0)
    """The compass is used only when it agrees with the GPS-derived heading (or, with no GPS heading, with
    the fused heading) to within this RMS."""
    min_fixes: int = 3
    """Fewer valid GPS fixes than this: the GPS says nothing."""
    min_spread_m: float = 5.0
    """The fixes of a trajectory (or of a window) must span this much for the GPS to give a heading."""
    window_m: float = 30.0
    """Odometry path length of the sliding rigid fits that start the solver."""
    window_step_m: float = 5.0
    max_extrapolate_s: float = 30.0
    """Heading and position are kept this long before the first and after the last observation."""
    max_iterations: int = 20


@dataclass(frozen=True)
class FusionResult:
    """World frame of one trajectory.

    ``east``/``north`` are metres in the frame of the fixes given to :func:`fuse_trajectory`.
    """

    heading: NDArray[np.float64]
    east: NDArray[np.float64]
    north: NDArray[np.float64]
    source: NDArray[np.str_]
    """Per frame: 'fused' (GPS, with the compass where it agreed), 'compass' or 'none'."""
    summary: dict[str, Any] = field(default_factory=dict)
    """Coverage, the reason where the heading is missing, fit residuals, scale; JSON-ready."""


def _rot(theta: NDArray, v: NDArray) -> NDArray:
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=1)


def _drot(theta: NDArray, v: NDArray) -> NDArray:
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([-s * v[:, 0] - c * v[:, 1], c * v[:, 0] - s * v[:, 1]], axis=1)


def rigid_fit_2d(src: NDArray, dst: NDArray) -> tuple[float, NDArray, float]:
    """Least-squares rotation ``theta`` and translation ``t`` with ``R(theta) @ src + t ~ dst``.

    Returns ``(theta, t, rms_residual)``. ``src`` and ``dst`` are (N, 2).
    """
    src_mean = src.mean(axis=0)
    dst_mean = dst.mean(axis=0)
    a = src - src_mean
    b = dst - dst_mean
    cross = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    dot = float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    theta = float(np.arctan2(cross, dot))
    translation = dst_mean - _rot(np.array([theta]), src_mean[None, :])[0]
    residual = float(np.sqrt(np.mean(np.sum((_rot(np.full(len(a), theta), a) - b) ** 2, axis=1))))
    return theta, translation, residual


def spread(points: NDArray) -> float:
    """Largest extent (metres) of a set of (N, 2) points along east or north."""
    return float(np.max(np.ptp(points, axis=0))) if len(points) else 0.0


def sliding_rotation(odo: NDArray, gps: NDArray, valid: NDArray, config: FusionConfig) -> NDArray | None:
    """Per-frame odometry-to-ENU rotation from rigid fits over windows of ``window_m`` of path (unwrapped).

    None when no window (nor the whole trajectory) has enough fixes spread far enough.
    """
    path = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(odo, axis=0).T))])
    centres = np.arange(0.0, path[-1] + config.window_step_m, config.window_step_m)
    at, angles = [], []
    for c in centres:
        sel = valid & (np.abs(path - c) <= config.window_m / 2)
        if sel.sum() < config.min_fixes or spread(gps[sel]) < config.min_spread_m:
            continue
        theta, _, _ = rigid_fit_2d(odo[sel], gps[sel])
        at.append(c)
        angles.append(theta)
    if not angles:
        if valid.sum() < config.min_fixes or spread(gps[valid]) < config.min_spread_m:
            return None
        theta, _, _ = rigid_fit_2d(odo[valid], gps[valid])
        return np.full(len(odo), theta)
    return np.interp(path, np.array(at), np.unwrap(np.array(angles)))


def _integrate(odo: NDArray, theta: NDArray, scale: float) -> NDArray:
    steps = scale * _rot(theta[:-1], np.diff(odo, axis=0))
    return np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])


class _System:
    """Rows of the sparse least-squares problem: J (COO triplets) and the whitened residuals."""

    def __init__(self) -> None:
        self.rows: list[NDArray] = []
        self.cols: list[NDArray] = []
        self.vals: list[NDArray] = []
        self.res: list[NDArray] = []
        self.count = 0

    def add(self, residual: NDArray, terms: list[tuple[ArrayLike, ArrayLike]]) -> None:
        """``residual`` (k,), and per term the variable index and the partial derivative, (k,) or scalars."""
        k = len(residual)
        r = np.arange(self.count, self.count + k)
        for col, val in terms:
            self.rows.append(r)
            self.cols.append(np.broadcast_to(col, (k,)))
            self.vals.append(np.broadcast_to(val, (k,)))
        self.res.append(residual)
        self.count += k

    def solve(self, num_vars: int, damping: float, num_global: int = 2) -> NDArray:
        """The Gauss-Newton step. The normal matrix is banded except for the last ``num_global`` variables,
        which are eliminated by their Schur complement around one banded Cholesky solve."""
        j = sp.csr_matrix(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=(self.count, num_vars),
        )
        r = np.concatenate(self.res)
        normal = (j.T @ j).tocsr()
        normal = normal + sp.diags(damping * np.maximum(normal.diagonal(), 1e-9))
        rhs = -(j.T @ r)
        k = num_vars - num_global
        band = normal[:k, :k].tocoo()
        upper = band.row <= band.col
        rows, cols, vals = band.row[upper], band.col[upper], band.data[upper]
        width = int(np.max(cols - rows)) if len(vals) else 0
        ab = np.zeros((width + 1, k))
        np.add.at(ab, (width + rows - cols, cols), vals)
        coupling = normal[:k, k:].toarray()
        solved = solve_banded_spd(ab, np.column_stack([rhs[:k], coupling]))
        a_inv_f, a_inv_b = solved[:, 0], solved[:, 1:]
        schur = normal[k:, k:].toarray() - coupling.T @ a_inv_b
        y = np.linalg.solve(schur, rhs[k:] - coupling.T @ a_inv_f)
        return np.concatenate([a_inv_f - a_inv_b @ y, y])


def solve_banded_spd(ab: NDArray, b: NDArray) -> NDArray:
    """``A x = b`` for a symmetric positive definite banded ``A`` in LAPACK upper band storage."""
    from scipy.linalg import solveh_banded

    return solveh_banded(ab, b, check_finite=False)


def _solve(
    t: NDArray,
    odo: NDArray,
    yaw: NDArray,
    gps: NDArray,
    valid: NDArray,
    compass: NDArray | None,
    theta0: NDArray,
    config: FusionConfig,
) -> tuple[NDArray, NDArray, NDArray, float, float]:
    """Gauss-Newton on the problem of the module docstring: (theta, p, b, scale, compass bias)."""
    n = len(t)
    dt = np.maximum(np.diff(t), 1e-3)
    d_odo = np.diff(odo, axis=0)
    sigma_odo = config.odom_sigma_m + config.odom_rel_sigma * np.hypot(d_odo[:, 0], d_odo[:, 1])
    a = np.exp(-dt / config.gps_bias_tau_s)
    sigma_b = config.gps_bias_sigma_m * np.sqrt(np.maximum(1.0 - a * a, 1e-12))
    sigma_rot = config.rotation_sigma * np.sqrt(dt)
    use_compass = compass is not None
    ok_c = np.isfinite(compass) if compass is not None else np.zeros(n, bool)
    ic = np.flatnonzero(ok_c)
    iv = np.flatnonzero(valid)
    # variable layout: per frame [theta, e, n, be, bn] (banded normal equations), then scale, compass bias
    ith, ie, inn, ibe, ibn = (5 * np.arange(n) + k for k in range(5))
    i_scale, i_cb = 5 * n, 5 * n + 1
    num_vars = 5 * n + 2

    theta = theta0.copy()
    scale, cbias = 1.0, 0.0
    p = _integrate(odo, theta, scale)
    if len(iv):
        p += np.mean(gps[iv] - p[iv], axis=0)
    b = np.zeros((n, 2))
    gps_w = np.ones(len(iv))
    lo, hi = np.arange(n - 1), np.arange(1, n)
    for _ in range(config.max_iterations):
        sys = _System()
        step = scale * _rot(theta[:-1], d_odo)
        dstep = scale * _drot(theta[:-1], d_odo)
        for axis, (col_p, col_b) in enumerate(((ie, ibe), (inn, ibn))):
            w = 1.0 / sigma_odo
            r = (p[hi, axis] - p[lo, axis] - step[:, axis]) * w
            sys.add(
                r,
                [
                    (col_p[hi], w),
                    (col_p[lo], -w),
                    (ith[lo], -dstep[:, axis] * w),
                    (i_scale, -step[:, axis] / scale * w),
                ],
            )
            if len(iv):
                w = np.sqrt(gps_w) / config.gps_sigma_m
                r = (p[iv, axis] + b[iv, axis] - gps[iv, axis]) * w
                sys.add(r, [(col_p[iv], w), (col_b[iv], w)])
            w = 1.0 / sigma_b
            sys.add((b[hi, axis] - a * b[lo, axis]) * w, [(col_b[hi], w), (col_b[lo], -a * w)])
            w0 = 1.0 / config.gps_bias_sigma_m
            sys.add(np.array([b[0, axis] * w0]), [(col_b[:1], w0)])
        w = 1.0 / sigma_rot
        sys.add((theta[hi] - theta[lo]) * w, [(ith[hi], w), (ith[lo], -w)])
        sys.add(
            np.array([(scale - 1.0) / config.odom_scale_sigma]), [(np.array([i_scale]), 1.0 / config.odom_scale_sigma)]
        )
        sys.add(np.array([cbias / config.compass_bias_sigma]), [(np.array([i_cb]), 1.0 / config.compass_bias_sigma)])
        if use_compass and len(ic):
            w_compass = 1.0 / config.compass_sigma
            r = wrap_angle(yaw[ic] + theta[ic] + cbias - compass[ic]) * w_compass  # type: ignore[index]
            sys.add(r, [(ith[ic], w_compass), (i_cb, w_compass)])
        delta = sys.solve(num_vars, 1e-9)
        d = delta[: 5 * n].reshape(n, 5)
        theta = theta + d[:, 0]
        p = p + d[:, 1:3]
        b = b + d[:, 3:5]
        scale += float(delta[i_scale])
        cbias += float(delta[i_cb])
        if len(iv):
            # Huber weights of the GPS fixes, from the 2-D residual in sigmas
            z = np.hypot(*(p[iv] + b[iv] - gps[iv]).T) / config.gps_sigma_m
            gps_w = np.where(z <= config.gps_huber_k, 1.0, config.gps_huber_k / np.maximum(z, 1e-12))
        if np.max(np.abs(d[:, 0])) < 1e-6 and np.max(np.abs(d[:, 1:])) < 1e-4:
            break
    return theta, p, b, scale, cbias


def _near(t: NDArray, mask: NDArray, window_s: float) -> NDArray:
    """Frames within ``window_s`` of a frame where ``mask`` holds."""
    if not mask.any():
        return np.zeros(len(t), bool)
    ts = t[mask]
    idx = np.clip(np.searchsorted(ts, t), 1, len(ts)) - 1
    before = np.abs(t - ts[idx])
    after = np.abs(ts[np.minimum(idx + 1, len(ts) - 1)] - t)
    return np.minimum(before, after) <= window_s


def _circular_rms(angles: NDArray) -> float:
    return float(np.sqrt(np.mean(wrap_angle(angles) ** 2))) if len(angles) else float("inf")


def fuse_trajectory(
    t: NDArray,
    east: NDArray,
    north: NDArray,
    x: NDArray,
    y: NDArray,
    yaw: NDArray,
    compass_enu: NDArray | None = None,
    config: FusionConfig = FusionConfig(),
) -> FusionResult:
    """Fused world heading and east/north of one trajectory (see the module docstring).

    ``east``/``north`` are the raw fixes in metres about any fixed origin (NaN where no fix); the result is
    in the same frame. ``compass_enu`` is an ENU heading (radians CCW from east), NaN where absent.
    """
    n = len(t)
    t = np.asarray(t, np.float64)
    gps = np.stack([east, north], axis=1).astype(np.float64)
    valid: NDArray[np.bool_] = np.asarray(np.isfinite(gps).all(axis=1))
    odo_ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw)
    summary = _initial_summary(n, gps, valid)
    if not odo_ok.any():
        return _raw(gps, summary, "no odometry")
    x, y, yaw = _hold_last_pose(x, y, yaw, odo_ok)
    odo = np.stack([x, y], axis=1).astype(np.float64)
    yaw = np.asarray(yaw, np.float64)
    if valid.sum() >= config.min_fixes:
        _, _, rigid = rigid_fit_2d(odo[valid], gps[valid])
        summary["rigid_residual_m"] = round(rigid, 3)

    theta0 = sliding_rotation(odo, gps, valid, config) if valid.sum() >= config.min_fixes else None
    compass = _agreeing_compass(compass_enu, yaw, odo_ok, theta0, config)
    if theta0 is None:
        if compass is None:
            return _raw(gps, summary, _why_no_heading(gps, valid, config))
        ok = np.isfinite(compass)
        theta0 = np.interp(t, t[ok], np.unwrap(compass[ok] - yaw[ok]))

    theta, p, b, scale, cbias = _solve(t, odo, yaw, gps, valid, compass, theta0, config)
    heading = wrap_angle(yaw + theta)
    source = SOURCE_FUSED if sliding_ok(gps, valid, config) else SOURCE_COMPASS
    observed = valid if source == SOURCE_FUSED else np.isfinite(compass)  # type: ignore[arg-type]
    if source == SOURCE_COMPASS:
        ok = np.isfinite(compass)  # type: ignore[arg-type]
        rms = _circular_rms(heading[ok] + cbias - compass[ok])  # type: ignore[index]
        if rms > config.compass_max_rms:
            return _raw(
                gps, summary, f"compass disagrees with the odometry (RMS {np.degrees(rms):.0f} deg), GPS cannot say"
            )
    keep = _near(t, observed, config.max_extrapolate_s) & odo_ok
    heading = np.where(keep, heading, np.nan)
    pos_keep = _near(t, valid, config.max_extrapolate_s) & odo_ok if valid.any() else np.zeros(n, bool)
    e = np.where(pos_keep, p[:, 0], gps[:, 0])
    nn = np.where(pos_keep, p[:, 1], gps[:, 1])
    if valid.any():
        summary["fused_residual_m"] = round(float(np.sqrt(np.mean(np.sum((p[valid] - gps[valid]) ** 2, 1)))), 3)
    summary["source"] = source
    summary["odom_scale"] = round(scale, 4)
    summary["compass_used"] = compass is not None
    coverage = float(np.isfinite(heading).mean()) if n else 0.0
    summary["heading_coverage"] = round(coverage, 4)
    if coverage < 1.0:
        what = "fix" if source == SOURCE_FUSED else "compass reading"
        far = f"frames more than {config.max_extrapolate_s:g} s from a {what}"
        summary["reason"] = "frames without odometry" if not odo_ok.all() else far
    return FusionResult(heading, e, nn, np.where(np.isfinite(heading), source, SOURCE_NONE), summary)


def _initial_summary(n: int, gps: NDArray, valid: NDArray) -> dict[str, Any]:
    """The trajectory's world-frame summary before fusion: what the fixes are, nothing derived yet."""
    return {
        "frames": n,
        "source": SOURCE_NONE,
        "gps_fixes": int(valid.sum()),
        "spread_m": round(spread(gps[valid]), 3),
        "rigid_residual_m": None,
        "fused_residual_m": None,
        "odom_scale": None,
        "compass_used": False,
        "heading_coverage": 0.0,
        "reason": None,
    }


def _raw(gps: NDArray, summary: dict[str, Any], reason: str) -> FusionResult:
    """No heading: the raw fixes stand as the position, and ``reason`` says why."""
    n = len(gps)
    summary["reason"] = reason
    return FusionResult(np.full(n, np.nan), gps[:, 0].copy(), gps[:, 1].copy(), np.full(n, SOURCE_NONE), summary)


def _hold_last_pose(x: NDArray, y: NDArray, yaw: NDArray, odo_ok: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Frames without a pose keep the last pose (no motion; the first pose before any); they get no heading."""
    if odo_ok.all():
        return x, y, yaw
    n = len(odo_ok)
    filled = np.maximum.accumulate(np.where(odo_ok, np.arange(n), -1))
    first = int(np.argmax(odo_ok))
    filled = np.where(filled < 0, first, filled)
    return x[filled], y[filled], yaw[filled]


def _agreeing_compass(
    compass_enu: NDArray | None, yaw: NDArray, odo_ok: NDArray, theta0: NDArray | None, config: FusionConfig
) -> NDArray | None:
    """The compass readings where there is a pose, or None: none at all, or (with a GPS rotation
    ``theta0``) their offset from it scatters more than ``config.compass_max_rms`` about its mean."""
    if compass_enu is None:
        return None
    c = np.asarray(compass_enu, np.float64)
    compass = np.where(np.isfinite(c) & odo_ok, c, np.nan)
    if not np.isfinite(compass).any():
        return None
    if theta0 is not None:
        ok = np.isfinite(compass)
        offset = wrap_angle(compass[ok] - yaw[ok] - theta0[ok])
        bias = float(np.angle(np.mean(np.exp(1j * offset))))
        if _circular_rms(offset - bias) > config.compass_max_rms:
            return None
    return compass


def _why_no_heading(gps: NDArray, valid: NDArray, config: FusionConfig) -> str:
    """Why fixes alone cannot give a heading (and there is no compass to stand in)."""
    if valid.sum() == 0:
        return "no GPS fix"
    if valid.sum() < config.min_fixes:
        return f"{int(valid.sum())} GPS fixes (fewer than {config.min_fixes})"
    return f"GPS spread {spread(gps[valid]):.1f} m (under {config.min_spread_m:g} m)"


def sliding_ok(gps: NDArray, valid: NDArray, config: FusionConfig) -> bool:
    """Whether the fixes alone can give the heading: enough of them, spread far enough."""
    return bool(valid.sum() >= config.min_fixes and spread(gps[valid]) >= config.min_spread_m)
