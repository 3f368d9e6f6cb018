"""Metrics of a run, computed from the recorded table (so they can be recomputed)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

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
    """

    period_s: float
    n_arms: int
    arm: int = 1
    element: int = 5
    scale_e: float = 10.0
    scale_de: float = 10.0
    reach_radius: float = 0.01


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


def summarize(names: Sequence[str], data: np.ndarray, spec: MetricSpec) -> dict[str, float | None]:
    """The run metrics of ``summary.json`` (lengths in m, forces in N, times in s)."""
    t = data[:, 0]
    err = tracking_error(names, data)
    forces = [_col(names, data, f"plant.arm{j}.{c}") for j in range(1, spec.n_arms + 1) for c in ("F.x", "F.z")]
    desired = [_col(names, data, f"force.arm{j}.F_d.{c}") for j in range(1, spec.n_arms + 1) for c in ("x", "z")]
    e = _col(names, data, f"controller.arm{spec.arm}.e[{spec.element}]")
    de = _col(names, data, f"controller.arm{spec.arm}.de[{spec.element}]")
    c1, c2 = cycle_rms(t, err, spec.period_s, 0), cycle_rms(t, err, spec.period_s, 1)
    return {
        "rms_error_cycle1_m": c1,
        "rms_error_cycle2_m": c2,
        "cycle2_over_cycle1": (c2 / c1) if c1 and c2 is not None else None,
        "max_error_m": float(err.max()),
        "final_error_m": float(err[-1]),
        "max_abs_force_N": float(np.max(np.abs(forces))),
        "max_abs_desired_force_N": float(np.max(np.abs(desired))),
        "max_constraint_drift_m": float(_col(names, data, "plant.constraint.residual").max()),
        "reach_time_s": reach_time(t, e, de, spec),
        "simulated_time_s": float(t[-1] - t[0]),
        # the load estimator's last value; None when the run has no estimator
        "mass_estimate_final_kg": float(data[-1, 1 + names.index(MASS_ESTIMATE)]) if MASS_ESTIMATE in names else None,
    }
