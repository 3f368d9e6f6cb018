"""Metrics of a run, computed from the recorded table (so they can be recomputed)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controllers.load_estimation import MASS_SIGNAL, LoadEstimator

#: The recorded load-mass estimate (present when [load_estimation] is enabled).
MASS_ESTIMATE = f"{LoadEstimator.name}.{MASS_SIGNAL}"


@dataclass(frozen=True)
class MetricSpec:
    """What the metrics look at.

    Parameters
    ----------
    period_s : float
        Duration of one cycle of the desired motion (2 pi / omega).
    n_arms : int
        Arms whose forces are checked.
    arm, element : int
        The element whose error (e, de) is followed (the paper's e_5^1: arm 1, element 5).
    scale_e, scale_de : float
        The fuzzy scale factors G_e, G_de: the reach ball is taken in normalized units.
    reach_radius : float
        Radius of the ball around the origin of the normalized (e, de) plane.
    v1, v2 : float
        The followed element's Table 2 gains: ``gain_switch_time_s`` is the first
        time its scheduled gain crosses ``(v1 + v2) / 2``.
    n_segments : int
        Elements per arm.
    delta : float
        Element length (m).
    bases : tuple of (float, float)
        Base of every arm (m), for the clearance metrics.
    """

    period_s: float
    n_arms: int
    arm: int = 1
    element: int = 5
    scale_e: float = 10.0
    scale_de: float = 10.0
    reach_radius: float = 0.01
    v1: float = 0.5
    v2: float = 10.0
    n_segments: int = 7
    delta: float = 0.06
    bases: tuple[tuple[float, float], ...] = field(default=())


def _col(names: Sequence[str], data: np.ndarray, name: str) -> np.ndarray:
    return data[:, 1 + list(names).index(name)]


def tracking_error(names: Sequence[str], data: np.ndarray) -> np.ndarray:
    """Distance between the object centre and its desired position (m) per row."""
    dx = _col(names, data, "plant.object.x") - _col(names, data, "trajectory.object.x_d")
    dz = _col(names, data, "plant.object.z") - _col(names, data, "trajectory.object.z_d")
    return np.hypot(dx, dz)


def cycle_rms(t: np.ndarray, err: np.ndarray, period: float, cycle: int) -> float | None:
    """RMS of ``err`` over cycle ``cycle`` (0-based); None if the run did not cover it."""
    lo, hi = cycle * period, (cycle + 1) * period
    sel = (t >= lo - 1e-12) & (t < hi - 1e-12)
    if t[-1] < hi - 1e-6 or not np.any(sel):
        return None
    return float(np.sqrt(np.mean(err[sel] ** 2)))


def reach_time(t: np.ndarray, e: np.ndarray, de: np.ndarray, spec: MetricSpec) -> float | None:
    """First time after which the normalized (e, de) stays inside the reach ball."""
    r = np.hypot(spec.scale_e * e, spec.scale_de * de)
    outside = np.flatnonzero(r > spec.reach_radius)
    if outside.size == 0:
        return float(t[0])
    last = outside[-1]
    if last == len(t) - 1:
        return None
    return float(t[last + 1])


def gain_switch_time(t: np.ndarray, k: np.ndarray, v1: float, v2: float) -> float | None:
    """First time the scheduled gain ``k`` reaches ``(v1 + v2) / 2`` (None: never, or ``v1 = v2``)."""
    if v1 == v2:
        return None
    mid = (v1 + v2) / 2
    hit = np.flatnonzero((k - mid) * math.copysign(1.0, v2 - v1) >= 0)
    return float(t[hit[0]]) if hit.size else None


def cycle_repeat(t: np.ndarray, q: np.ndarray, period: float) -> float | None:
    """Largest ``|q(c T) - q((c - 1) T)|`` over the run's whole cycles ``c`` (rad); None under one cycle.

    ``q`` is ``(rows, signals)``; the values at ``c T`` are interpolated linearly
    between the recorded steps (error ``h^2 max|q''| / 8``, 1e-7 rad at 1 ms).
    """
    cycles = int(math.floor((t[-1] - t[0]) / period + 1e-9))
    if cycles < 1:
        return None
    ends = t[0] + np.arange(cycles + 1) * period
    at = np.array([np.interp(ends, t, q[:, i]) for i in range(q.shape[1])])  # (signals, cycles + 1)
    return float(np.max(np.abs(np.diff(at, axis=1))))


def cycle_max(t: np.ndarray, err: np.ndarray, period: float, cycle: int) -> float | None:
    """Largest ``err`` over cycle ``cycle`` (0-based); None if the run did not cover it."""
    lo, hi = cycle * period, (cycle + 1) * period
    sel = (t >= lo - 1e-12) & (t < hi - 1e-12)
    if t[-1] < hi - 1e-6 or not np.any(sel):
        return None
    return float(err[sel].max())


def posture_metrics(names: Sequence[str], data: np.ndarray, spec: MetricSpec) -> dict[str, float | None]:
    """Relative angles and clearances of the plant's arms over the run (:mod:`controllers.layout`)."""
    from controllers.layout import min_clearances, relative_angles

    n = spec.n_segments
    q = np.stack([np.column_stack([_col(names, data, f"plant.arm{j}.q[{i}]") for i in range(1, n + 1)])
                  for j in range(1, spec.n_arms + 1)], axis=1)  # (rows, arms, n)
    # Over the postures that exist: a diverged run ends on a non-finite row, which is no posture.
    q = q[np.isfinite(q).all(axis=(1, 2))]
    out: dict[str, float | None] = {
        "max_relative_angle_rad": (float(np.abs(relative_angles(q)).max()) if n > 1 else 0.0) if len(q) else None,
        "min_self_clearance_m": None, "min_arm_distance_m": None,
    }
    if len(spec.bases) == spec.n_arms and len(q):
        clearance, apart = min_clearances(q, np.asarray(spec.bases, dtype=float), spec.delta)
        out["min_self_clearance_m"] = clearance if n > 2 else None
        out["min_arm_distance_m"] = apart if spec.n_arms > 1 else None
    return out


def summarize(names: Sequence[str], data: np.ndarray, spec: MetricSpec) -> dict[str, float | None]:
    """The run metrics of ``summary.json`` (lengths in m, forces in N, times in s, angles in rad)."""
    t = data[:, 0]
    err = tracking_error(names, data)
    forces = [_col(names, data, f"plant.arm{j}.{c}") for j in range(1, spec.n_arms + 1) for c in ("F.x", "F.z")]
    desired = [_col(names, data, f"force.arm{j}.F_d.{c}") for j in range(1, spec.n_arms + 1) for c in ("x", "z")]
    # A user's controller need not publish e, de and k: the metrics that read them are then None.
    followed = [f"controller.arm{spec.arm}.{f}[{spec.element}]" for f in ("e", "de", "k")]
    e, de, k = (_col(names, data, n) if n in names else None for n in followed)
    q_d = np.column_stack([_col(names, data, f"trajectory.arm{j}.q_d[{i}]")
                           for j in range(1, spec.n_arms + 1) for i in range(1, spec.n_segments + 1)])
    c1, c2 = cycle_rms(t, err, spec.period_s, 0), cycle_rms(t, err, spec.period_s, 1)
    return {
        "rms_error_cycle1_m": c1,
        "rms_error_cycle2_m": c2,
        "cycle2_over_cycle1": (c2 / c1) if c1 and c2 is not None else None,
        "initial_error_m": float(err[0]),
        "max_error_m": float(err.max()),
        "max_error_cycle1_m": cycle_max(t, err, spec.period_s, 0),
        "max_error_cycle2_m": cycle_max(t, err, spec.period_s, 1),
        "final_error_m": float(err[-1]),
        "max_abs_force_N": float(np.max(np.abs(forces))),
        "max_abs_desired_force_N": float(np.max(np.abs(desired))),
        "max_constraint_drift_m": float(_col(names, data, "plant.constraint.residual").max()),
        "reach_time_s": reach_time(t, e, de, spec) if e is not None and de is not None else None,
        "gain_switch_time_s": gain_switch_time(t, k, spec.v1, spec.v2) if k is not None else None,
        "ik_cycle_repeat_rad": cycle_repeat(t, q_d, spec.period_s),
        **posture_metrics(names, data, spec),
        "simulated_time_s": float(t[-1] - t[0]),
        # the load estimator's last value; None when the run has no estimator
        "mass_estimate_final_kg": float(data[-1, 1 + names.index(MASS_ESTIMATE)]) if MASS_ESTIMATE in names else None,
    }
