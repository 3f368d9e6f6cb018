"""Arm layout and start configurations: where the bases go and how the arms start.

The paper fixes the arms (n elements of ``delta``), the object and the ellipse,
but not the bases, and its Table 3 start angles put the a = 0.3 m ellipse out
of reach (``controllers.trajectory``). This module makes the choices that the
``paper`` scenario needs in code, so they can be re-derived and checked:

* :func:`static_ik` -- the smoothest arm posture that puts the tip on a point:
  ``min P(q) = 1/2 sum_i (q_{i+1} - q_i)^2`` subject to ``tip(q) = w``
  (CasADi ``nlpsol`` with IPOPT), started from a circular arc that bends the
  chosen way (:func:`arc_guess`). ``P`` is the same bending measure the IK's
  null-space posture term descends (``TrajectoryConfig.posture_gain``).
* :func:`periodic_start` -- the desired joint angles ``q_d(0)`` on the path
  at ``t = 0`` that lie on the periodic orbit of the IK: integrating the IK
  over one cycle from them returns to them (fixed-point iteration; the
  posture term makes the orbit attracting).
* :func:`offset_start` -- a consistent closed-chain start *off* the path: the
  object at rest at the path's ``t = 0`` pose shifted by an offset, the arms
  solved for that pose with the same bending as ``q_d(0)``. The plant starts
  there while ``q_d`` starts on the path, so the controllers have a reaching
  phase to do.
* :func:`posture_report` and :func:`search_bases` -- the geometric checks along a
  joint path (relative angles, clearance of an arm from itself and from the
  other arm, Jacobian conditioning, reach) and the grid search over base
  layouts that picks the ``paper`` scenario's bases.

Geometry conventions as in :mod:`controllers.trajectory`: absolute angles,
``tip = base + delta sum_i (cos q_i, sin q_i)``, arm-major arrays.
"""

from __future__ import annotations

import ctypes
import functools
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from controllers.trajectory import (
    TrajectoryConfig,
    TrajectoryError,
    default_bases,
    desired_joint_trajectory,
    desired_tip_motion,
    jacobian_singular_values,
)

__all__ = [
    "LayoutCandidate",
    "LayoutError",
    "PostureReport",
    "arc_guess",
    "arm_distance",
    "chain_points",
    "describe",
    "evaluate_layout",
    "min_clearances",
    "offset_start",
    "path_start_posture",
    "periodic_start",
    "posture_report",
    "relative_angles",
    "search_bases",
    "segment_distances",
    "self_clearance",
    "static_ik",
]


class LayoutError(TrajectoryError):
    """A start configuration or layout cannot be found (a ``ValueError``)."""


# ---------------------------------------------------------------------------
# Postures
# ---------------------------------------------------------------------------
def arc_guess(base: Sequence[float], tip: Sequence[float], n: int, delta: float, bend: int) -> np.ndarray:
    """Absolute angles of ``n`` elements with equal turning from ``base`` exactly to ``tip``.

    ``bend = +1`` turns counter-clockwise along the arm (angles increase from the
    base to the tip), ``-1`` clockwise. The elements are equal chords of a circle:
    with the turning ``phi`` between neighbours the base-to-tip distance is
    ``delta sin(n phi / 2) / sin(phi / 2)``, solved for ``phi`` in ``(0, 2 pi / n)``,
    and the chain is symmetric about the chord, so the tip lands on ``tip``.
    """
    if bend not in (-1, 1):
        raise LayoutError(f"bend: expected -1 or +1, got {bend!r}")
    chord = np.asarray(tip, dtype=float) - np.asarray(base, dtype=float)
    d, length = float(np.hypot(*chord)), n * delta
    if not 0.0 < d < length or n < 2:
        raise LayoutError(f"tip: expected a distance from the base in (0, {length:g}) m with n >= 2 elements, "
                          f"got {d:.4g} m and n = {n}")
    lo, hi = 0.0, 2 * math.pi / n
    for _ in range(200):
        mid = (lo + hi) / 2
        if delta * math.sin(n * mid / 2) / math.sin(mid / 2) > d:
            lo = mid
        else:
            hi = mid
    phi = (lo + hi) / 2
    alpha = math.atan2(chord[1], chord[0])
    return alpha + bend * phi * (np.arange(n) - (n - 1) / 2)


_IK_SOLVERS: dict[int, ca.Function] = {}
#: One static IK solve at a time in a process (threads of a local sweep): a solver's ``stats()`` are those of
#: its last call, whichever thread made it, and IPOPT's default linear solver (MUMPS) keeps global state.
_IK_LOCK = threading.Lock()


def _static_ik_solver(n: int) -> ca.Function:
    if n not in _IK_SOLVERS:
        q = ca.SX.sym("q", n)
        par = ca.SX.sym("par", 5)  # base (2), tip (2), delta
        tip = par[0:2] + par[4] * ca.vertcat(ca.sum1(ca.cos(q)), ca.sum1(ca.sin(q)))
        bending = 0.5 * ca.sumsqr(q[1:] - q[:-1])
        nlp = {"x": q, "p": par, "f": bending, "g": tip - par[2:4]}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-14,
                "ipopt.constr_viol_tol": 1e-14}
        _IK_SOLVERS[n] = ca.nlpsol(f"static_ik_{n}", "ipopt", nlp, opts)
    return _IK_SOLVERS[n]


def static_ik(base: Sequence[float], tip: Sequence[float], delta: float, q_guess: np.ndarray) -> np.ndarray:
    """The least-bending angles with the tip at ``tip``, the local optimum nearest ``q_guess``.

    Raises
    ------
    LayoutError
        If IPOPT does not converge or the tip misses ``tip`` by more than 1e-10 m.
    """
    q_guess = np.asarray(q_guess, dtype=float).ravel()
    par = np.concatenate([np.asarray(base, float), np.asarray(tip, float), [delta]])
    with _IK_LOCK:
        solver = _static_ik_solver(q_guess.size)
        sol = solver(x0=q_guess, p=par, lbg=0, ubg=0)
        stats = solver.stats()
    q = np.asarray(sol["x"]).ravel()
    miss = float(np.max(np.abs(np.asarray(sol["g"]).ravel())))
    if not stats["success"] or miss > 1e-10:
        raise LayoutError(f"static IK: no posture puts the tip at {list(tip)} m from base {list(base)} m "
                          f"(solver: {stats['return_status']}, tip miss {miss:.3g} m)")
    return q


def _bends(bends: Sequence[int], n_arms: int) -> tuple[int, ...]:
    bends = tuple(bends)
    if len(bends) != n_arms or any(b not in (-1, 1) for b in bends):
        raise LayoutError(f"bend: expected {n_arms} values of -1 or +1 (one per arm), got {list(bends)}")
    return bends


def path_start_posture(config: TrajectoryConfig, bends: Sequence[int]) -> np.ndarray:
    """Least-bending angles of every arm with the tips on the path at ``t = 0``, shape ``(n_arms, n)``."""
    bends = _bends(bends, config.n_arms)
    w0, _, _ = desired_tip_motion(config, 0.0)
    bases = default_bases(config)
    n, delta = config.n_segments, config.delta
    return np.array([static_ik(bases[j], w0[j], delta, arc_guess(bases[j], w0[j], n, delta, bends[j]))
                     for j in range(config.n_arms)])


def periodic_start(config: TrajectoryConfig, bends: Sequence[int], dt: float = 1e-3,
                   tol: float = 1e-10, max_cycles: int = 8) -> np.ndarray:
    """``q_d(0)`` on the IK's periodic orbit, shape ``(n_arms, n_segments)``.

    Starts from :func:`path_start_posture` and replaces ``q`` by the IK's angles
    one cycle later until they change by less than ``tol`` (rad), at most
    ``max_cycles`` cycles. Needs ``omega > 0`` and ``posture_gain > 0``
    (without the posture term the minimum-norm IK has no attracting orbit).

    Raises
    ------
    LayoutError
        If the iteration has not settled to ``tol`` after ``max_cycles`` cycles.
    """
    if not (config.omega > 0 and config.posture_gain > 0):
        raise LayoutError(f"periodic start: expected omega > 0 and posture_gain > 0, "
                          f"got omega = {config.omega:g}, posture_gain = {config.posture_gain:g}")
    q = path_start_posture(config, bends)
    period = config.period
    times = np.append(np.arange(0.0, period - dt / 2, dt), period)
    change = math.inf
    for _ in range(max_cycles):
        q_next = desired_joint_trajectory(replace(config, q0=q), times, max_step=dt).q[-1]
        change = float(np.max(np.abs(q_next - q)))
        q = q_next
        if change < tol:
            return q
    raise LayoutError(f"periodic start: the IK's angles still change by {change:.3g} rad per cycle after "
                      f"{max_cycles} cycles; expected < {tol:g} rad (raise trajectory.posture_gain)")


def offset_start(config: TrajectoryConfig, q_path: np.ndarray, offset: Sequence[float]) -> np.ndarray:
    """Arm angles holding the object at rest at its ``t = 0`` pose shifted by ``offset`` (m).

    The object keeps the desired orientation; each arm takes the least-bending
    posture nearest ``q_path`` (the same bending branch). Shape ``(n_arms, n)``.
    """
    off = np.asarray(offset, dtype=float)
    if off.shape != (2,) or not np.all(np.isfinite(off)):
        raise LayoutError(f"offset: expected a finite (dx, dz) pair in m, got {list(np.ravel(offset))}")
    w0, _, _ = desired_tip_motion(config, 0.0)
    bases = default_bases(config)
    q_path = np.asarray(q_path, dtype=float)
    return np.array([static_ik(bases[j], w0[j] + off, config.delta, q_path[j]) for j in range(config.n_arms)])


# ---------------------------------------------------------------------------
# Geometric checks
# ---------------------------------------------------------------------------
def relative_angles(q: np.ndarray) -> np.ndarray:
    """``q_{i+1} - q_i`` wrapped to (-pi, pi], shape ``(..., n - 1)``."""
    d = np.diff(np.asarray(q, dtype=float), axis=-1)
    return np.pi - np.mod(np.pi - d, 2 * np.pi)


def chain_points(q: np.ndarray, base: np.ndarray, delta: float) -> np.ndarray:
    """Joint positions ``(..., n + 1, 2)``: the base, then the end of every element."""
    q = np.asarray(q, dtype=float)
    steps = delta * np.stack([np.cos(q), np.sin(q)], -1)
    zero = np.zeros(q.shape[:-1] + (1, 2))
    return np.asarray(base, dtype=float)[..., None, :] + np.cumsum(np.concatenate([zero, steps], -2), axis=-2)


def _point_segment_sq(px: np.ndarray, pz: np.ndarray, ax: np.ndarray, az: np.ndarray, dx: np.ndarray,
                      dz: np.ndarray, dd: np.ndarray) -> np.ndarray:
    """Squared distance from points ``p`` to segments ``a + s d``, ``s`` in [0, 1] (``dd = |d|^2``), by components."""
    wx, wz = px - ax, pz - az
    s = np.clip((wx * dx + wz * dz) / np.maximum(dd, 1e-300), 0.0, 1.0)
    wx -= s * dx
    wz -= s * dz
    return wx * wx + wz * wz


def segment_distances(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Distances between the segments ``[a0, a1]`` and ``[b0, b1]`` (broadcast over ``...``, 2-D points).

    0 where they intersect (a proper crossing, by the signs of the four
    orientation tests); otherwise the least of the four point-to-segment distances.
    """
    return _segment_distances_xz(a0[..., 0], a0[..., 1], a1[..., 0], a1[..., 1],
                                 b0[..., 0], b0[..., 1], b1[..., 0], b1[..., 1])


def _segment_distances_xz(a0x: np.ndarray, a0z: np.ndarray, a1x: np.ndarray, a1z: np.ndarray, b0x: np.ndarray,
                          b0z: np.ndarray, b1x: np.ndarray, b1z: np.ndarray) -> np.ndarray:
    """:func:`segment_distances` by components."""
    ux, uz = a1x - a0x, a1z - a0z
    vx, vz = b1x - b0x, b1z - b0z
    wx, wz = b0x - a0x, b0z - a0z
    # Orientation tests: b0, b1 against the line of a; a0, a1 against the line of b.
    d1 = ux * wz - uz * wx
    d2 = ux * (wz + vz) - uz * (wx + vx)
    d3 = vx * wz - vz * wx  # cross(v, b0 - a0) = -cross(v, a0 - b0)
    d4 = d3 + (ux * vz - uz * vx)  # cross(v, b0 - a1) = -cross(v, a1 - b0)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    uu, vv = ux * ux + uz * uz, vx * vx + vz * vz
    a1x, a1z, b1x, b1z = a0x + ux, a0z + uz, b0x + vx, b0z + vz
    best = _point_segment_sq(a0x, a0z, b0x, b0z, vx, vz, vv)
    np.minimum(best, _point_segment_sq(a1x, a1z, b0x, b0z, vx, vz, vv), out=best)
    np.minimum(best, _point_segment_sq(b0x, b0z, a0x, a0z, ux, uz, uu), out=best)
    np.minimum(best, _point_segment_sq(b1x, b1z, a0x, a0z, ux, uz, uu), out=best)
    return np.where(crossing, 0.0, np.sqrt(best))


#: Every this many rows of a path, all pairs are computed for the first bound of :func:`_min_pair_distance`.
_BOUND_STRIDE = 64
#: Slack (m) of the pruning test: far above the rounding of the midpoint bound (~1e-16 m), so no pair
#: that could hold the minimum is left out.
_BOUND_SLACK = 1e-9
#: Rows of a path taken at a time by :func:`_min_pair_distance` (its temporaries stay in cache).
_BLOCK = 1024


def _joints_xz(q: np.ndarray, base: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`chain_points` of a path ``(T, n)`` as contiguous ``x, z`` arrays of shape ``(n + 1, T)``.

    The same arithmetic as :func:`chain_points` (the same bits): the angles' cosines and
    sines of ``q`` as given, summed from the base one element after the other.
    """
    q = np.asarray(q, dtype=float)
    base = np.asarray(base, dtype=float)
    out = []
    for trig, b in ((np.cos, base[0]), (np.sin, base[1])):
        joints = np.empty((q.shape[-1] + 1, q.shape[0]))
        joints[0] = b
        np.add(b, np.cumsum((delta * trig(q)).T, axis=0), out=joints[1:])
        out.append(joints)
    return out[0], out[1]


def _min_pair_distance(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], i: np.ndarray,
                       k: np.ndarray, delta: float) -> float:
    """:func:`segment_distances` of the elements ``i`` of chain ``a`` and ``k`` of ``b``, minimized over rows and pairs.

    ``a, b`` are joint positions ``x, z`` of shape ``(n + 1, T)`` (:func:`_joints_xz`),
    every element ``delta`` long. The result is the minimum of
    :func:`segment_distances` over those pairs in all ``T`` rows, by the same
    arithmetic, without computing all of them (branch and bound): the pairs of
    every ``_BOUND_STRIDE``-th row give an upper bound ``ub`` of the minimum; two
    elements whose midpoints are ``m_a, m_b`` are at least ``|m_a - m_b| - delta``
    apart (each point of an element lies within ``delta / 2`` of its midpoint), so
    only the pairs with ``|m_a - m_b| < ub + delta`` can be nearer than ``ub``, and
    only those are computed (``ub`` tightens as nearer pairs are found).
    """
    (ax, az), (bx, bz) = a, b
    sub = slice(None, None, _BOUND_STRIDE)
    best = float(_segment_distances_xz(ax[i, sub], az[i, sub], ax[i + 1, sub], az[i + 1, sub],
                                       bx[k, sub], bz[k, sub], bx[k + 1, sub], bz[k + 1, sub]).min())
    # Twice the midpoints of the elements, (n, T).
    mx_a, mz_a = ax[:-1] + ax[1:], az[:-1] + az[1:]
    mx_b, mz_b = (mx_a, mz_a) if b is a else (bx[:-1] + bx[1:], bz[:-1] + bz[1:])
    n_rows = ax.shape[1]
    fa, fb = (ax.ravel(), az.ravel()), (bx.ravel(), bz.ravel())
    for lo in range(0, n_rows, _BLOCK):
        hi = min(lo + _BLOCK, n_rows)
        dx, dz = mx_a[i, lo:hi], mz_a[i, lo:hi]  # (pairs, rows of the block): squared distances of midpoints
        dx -= mx_b[k, lo:hi]
        dz -= mz_b[k, lo:hi]
        dx *= dx
        dz *= dz
        dx += dz
        reach = 2.0 * (best + abs(delta) + _BOUND_SLACK)
        pair, rows = np.nonzero(dx < reach * reach)
        if rows.size == 0:
            continue
        rows += lo
        at_a, at_b = i[pair] * n_rows + rows, k[pair] * n_rows + rows  # flat indices of the first joints
        next_a, next_b = at_a + n_rows, at_b + n_rows  # and of the second joints
        near = _segment_distances_xz(fa[0].take(at_a), fa[1].take(at_a), fa[0].take(next_a), fa[1].take(next_a),
                                     fb[0].take(at_b), fb[1].take(at_b), fb[0].take(next_b), fb[1].take(next_b))
        best = min(best, float(near.min()))
    return best


_CLEARANCE_SOURCE = Path(__file__).with_name("c") / "clearance.c"


@functools.cache
def _clearance_library(root: Path) -> ctypes.CDLL | None:
    """``controllers/c/clearance.c`` compiled into the build cache at ``root``; None when it cannot be built."""
    from fmu_plant.cache import BuildError, CacheError, cached_library

    try:
        lib = ctypes.CDLL(str(cached_library("functions", "clearance", [_CLEARANCE_SOURCE],
                                             extra_flags=("-ffp-contract=off",), key_parts=["clearance-v1"])))
    except (BuildError, CacheError, OSError):
        return None
    p, n = ctypes.c_void_p, ctypes.c_int64
    lib.min_pair_distance.restype = ctypes.c_double
    lib.min_pair_distance.argtypes = [p, p, p, p, n, n, p, p, n, p]
    return lib


def _pair_minimum(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], i: np.ndarray,
                  k: np.ndarray, delta: float) -> float:
    """:func:`_min_pair_distance`, in C where it is built: the same double, by another pruning (a lower bound of
    each pair's distance carried from row to row, ``controllers/c/clearance.c``)."""
    from fmu_plant.cache import cache_root

    lib = _clearance_library(cache_root())
    if lib is None:
        return _min_pair_distance(a, b, i, k, delta)
    i, k = np.ascontiguousarray(i, dtype=np.int64), np.ascontiguousarray(k, dtype=np.int64)
    (ax, az), (bx, bz) = (tuple(np.ascontiguousarray(c, dtype=np.float64) for c in chain) for chain in (a, b))
    joints, rows = ax.shape
    work = np.empty(len(i) + 2 * joints)
    return float(lib.min_pair_distance(ax.ctypes.data, az.ctypes.data, bx.ctypes.data, bz.ctypes.data, joints, rows,
                                       i.ctypes.data, k.ctypes.data, len(i), work.ctypes.data))


def min_clearances(q: np.ndarray, bases: np.ndarray, delta: float) -> tuple[float, float]:
    """The least :func:`self_clearance` and :func:`arm_distance` over a path ``q`` of shape ``(T, n_arms, n)`` (m).

    The same values as ``min_j self_clearance(q[:, j], bases[j], delta).min()`` and
    the least ``arm_distance(...).min()`` over the pairs of arms (the same pairs,
    the same arithmetic), found without computing every pair of elements at every
    sample (:func:`_min_pair_distance`): several times faster on a run's path.
    ``inf`` where there is no pair (arms of fewer than 3 elements; one arm).
    """
    q = np.asarray(q, dtype=float)
    bases = np.asarray(bases, dtype=float)
    if q.ndim != 3 or q.shape[0] == 0 or bases.shape != (q.shape[1], 2):
        raise LayoutError(f"min_clearances: expected q of shape (T >= 1, n_arms, n) and bases (n_arms, 2), "
                          f"got {q.shape} and {bases.shape}")
    n_arms, n = q.shape[1], q.shape[2]
    joints = [_joints_xz(q[:, j], bases[j], delta) for j in range(n_arms)]
    i, k = (g.ravel() for g in np.indices((n, n)))
    apart = k >= i + 2
    clearance = math.inf
    if apart.any():
        clearance = min(_pair_minimum(c, c, i[apart], k[apart], delta) for c in joints)
    arms = min((_pair_minimum(joints[a], joints[c], i, k, delta)
                for a in range(n_arms) for c in range(a + 1, n_arms)), default=math.inf)
    return clearance, arms


def self_clearance(q: np.ndarray, base: np.ndarray, delta: float) -> np.ndarray:
    """Smallest distance between non-adjacent elements of one arm, per sample ``(...)`` (m).

    ``inf`` for arms of fewer than 3 elements (no non-adjacent pair).
    """
    pts = chain_points(q, base, delta)
    n = pts.shape[-2] - 1
    pairs = [(i, k) for i in range(n) for k in range(i + 2, n)]
    if not pairs:
        return np.full(pts.shape[:-2], np.inf)
    i, k = np.array(pairs).T
    d = segment_distances(pts[..., i, :], pts[..., i + 1, :], pts[..., k, :], pts[..., k + 1, :])
    return d.min(-1)


def arm_distance(q_a: np.ndarray, base_a: np.ndarray, q_b: np.ndarray, base_b: np.ndarray,
                 delta: float) -> np.ndarray:
    """Smallest distance between any element of arm a and any of arm b, per sample (m); 0 when they cross."""
    pa, pb = chain_points(q_a, base_a, delta), chain_points(q_b, base_b, delta)
    n_a, n_b = pa.shape[-2] - 1, pb.shape[-2] - 1
    i, k = (g.ravel() for g in np.meshgrid(np.arange(n_a), np.arange(n_b), indexing="ij"))
    d = segment_distances(pa[..., i, :], pa[..., i + 1, :], pb[..., k, :], pb[..., k + 1, :])
    return d.min(-1)


@dataclass(frozen=True)
class PostureReport:
    """Geometric figures of a joint path ``q(t)`` of all arms (see :func:`posture_report`).

    Attributes
    ----------
    max_relative_angle_rad : float
        Largest ``|q_{i+1} - q_i|`` (wrapped) over the path, arms and elements.
    min_self_clearance_m : float
        Smallest distance between non-adjacent elements of one arm.
    min_arm_distance_m : float
        Smallest distance between two different arms (0: they cross); ``inf`` for one arm.
    min_singular_value_m : float
        Smallest singular value of a tip Jacobian.
    max_reach : float
        Largest tip-to-base distance as a fraction of the arm length.
    """

    max_relative_angle_rad: float
    min_self_clearance_m: float
    min_arm_distance_m: float
    min_singular_value_m: float
    max_reach: float

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.__dict__.items()}


def posture_report(q: np.ndarray, bases: np.ndarray, delta: float) -> PostureReport:
    """Check a joint path ``q`` of shape ``(T, n_arms, n)`` against the bases ``(n_arms, 2)``."""
    q = np.asarray(q, dtype=float)
    bases = np.asarray(bases, dtype=float)
    n = q.shape[2]
    clearance, arms = min_clearances(q, bases, delta)
    tips = chain_points(q, bases[None], delta)[..., -1, :]
    reach = np.linalg.norm(tips - bases[None], axis=-1).max() / (n * delta)
    return PostureReport(
        max_relative_angle_rad=float(np.abs(relative_angles(q)).max()) if n > 1 else 0.0,
        min_self_clearance_m=clearance,
        min_arm_distance_m=arms,
        min_singular_value_m=float(jacobian_singular_values(q, delta)[..., -1].min()),
        max_reach=float(reach),
    )


# ---------------------------------------------------------------------------
# Layout search
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class LayoutCandidate:
    """One evaluated layout of :func:`search_bases`."""

    bases: tuple[tuple[float, float], ...]
    bends: tuple[int, ...]
    report: PostureReport | None  # None: infeasible (out of reach, singular, no orbit)
    reason: str = ""

    def feasible(self, max_relative_angle: float) -> bool:
        r = self.report
        return (r is not None and r.max_relative_angle_rad <= max_relative_angle
                and r.min_self_clearance_m > 0.0 and r.min_arm_distance_m > 0.0)


def evaluate_layout(config: TrajectoryConfig, bends: Sequence[int], dt: float = 1e-3) -> LayoutCandidate:
    """The posture report of the periodic IK path of ``config`` (its bases) over one cycle."""
    bases = tuple(tuple(map(float, b)) for b in default_bases(config))
    try:
        q0 = periodic_start(config, bends, dt)
        period = config.period
        times = np.append(np.arange(0.0, period - dt / 2, dt), period)
        path = desired_joint_trajectory(replace(config, q0=q0), times, max_step=dt)
    except TrajectoryError as exc:
        return LayoutCandidate(bases, tuple(bends), None, str(exc))
    return LayoutCandidate(bases, tuple(bends), posture_report(path.q, path.bases, config.delta))


#: The relative-angle bound of the search: 10 % inside the pi/3 the paper scenario must keep, for the reaching phase.
SEARCH_MAX_RELATIVE_ANGLE = 0.9 * math.pi / 3


def search_bases(config: TrajectoryConfig, xs: Sequence[float], zs: Sequence[float],
                 separation: float | None = None, max_relative_angle: float = SEARCH_MAX_RELATIVE_ANGLE,
                 dt: float = 1e-3) -> tuple[LayoutCandidate, list[LayoutCandidate]]:
    """Grid search of two-arm base layouts for the path of ``config``.

    Base 1 runs over ``xs`` x ``zs``; base 2 sits ``separation`` to its right
    (default: the object length, so both arms see the same geometry), and every
    combination of bends is tried. A layout is feasible when the periodic IK path
    exists (in reach, not singular), every relative angle stays within
    ``max_relative_angle``, no arm touches itself and the arms never cross. The
    best feasible layout is the best conditioned: the largest smallest Jacobian
    singular value along the path (joint rates and torques scale with its inverse).

    Returns
    -------
    best, candidates : LayoutCandidate, list of LayoutCandidate

    Raises
    ------
    LayoutError
        If no candidate is feasible.
    """
    if config.n_arms != 2:
        raise LayoutError(f"search_bases: expected a two-arm configuration, got {config.n_arms} arms")
    sep = config.object_length if separation is None else float(separation)
    candidates = []
    for x in xs:
        for z in zs:
            x1, z1 = round(float(x), 12), round(float(z), 12)
            cfg = replace(config, bases=((x1, z1), (round(x1 + sep, 12), z1)))
            for bends in ((-1, 1), (1, -1), (1, 1), (-1, -1)):
                candidates.append(evaluate_layout(cfg, bends, dt))
    feasible = [c for c in candidates if c.feasible(max_relative_angle)]
    if not feasible:
        raise LayoutError(f"search_bases: no feasible layout among {len(candidates)} candidates")
    best = max(feasible, key=lambda c: c.report.min_singular_value_m)
    return best, candidates


def describe(candidate: LayoutCandidate) -> dict[str, Any]:
    """A JSON-ready description of a candidate (bases, bends and its report)."""
    out: dict[str, Any] = {"bases_m": [list(b) for b in candidate.bases], "bends": list(candidate.bends)}
    out.update(candidate.report.to_dict() if candidate.report else {"infeasible": candidate.reason})
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m controllers.layout``: the base search behind the ``paper`` scenario, as a table."""
    import argparse
    import json

    from cosim.scenario import load

    parser = argparse.ArgumentParser(prog="python -m controllers.layout", description=main.__doc__)
    parser.add_argument("--scenario", default="paper", help="scenario whose path is searched (default: paper)")
    parser.add_argument("--json", action="store_true", help="print every candidate as JSON")
    args = parser.parse_args(argv)
    from cosim.assembly import block_configs

    cfg = replace(block_configs(load(args.scenario)).trajectory, bases=None, q0=None)
    xs = np.round(np.arange(0.08, 0.1201, 0.01), 3)
    zs = np.round(np.arange(-0.17, -0.0899, 0.01), 3)
    best, candidates = search_bases(cfg, xs, zs)
    if args.json:
        print(json.dumps([describe(c) for c in candidates], indent=1))
    print(f"{'base 1 (m)':>16} {'bends':>8} {'max rel (rad)':>13} {'self (m)':>9} {'arms (m)':>9} "
          f"{'sigma (m)':>9} {'reach':>6}")
    for c in candidates:
        r = c.report
        mark = " <- best" if c is best else (" ok" if c.feasible(SEARCH_MAX_RELATIVE_ANGLE) else "")
        if r is None:
            print(f"{str(list(c.bases[0])):>16} {str(list(c.bends)):>8}  infeasible: {c.reason[:60]}")
        else:
            print(f"{str(list(c.bases[0])):>16} {str(list(c.bends)):>8} {r.max_relative_angle_rad:13.3f} "
                  f"{r.min_self_clearance_m:9.3f} {r.min_arm_distance_m:9.3f} {r.min_singular_value_m:9.4f} "
                  f"{r.max_reach:6.3f}{mark}")
    print(f"best: bases {[list(b) for b in best.bases]} m, bend {list(best.bends)}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
