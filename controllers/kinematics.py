"""Plain numpy kinematics of the trajectory: the desired object and tip motion, the arms' chains and Jacobians.

For the analysis and the tests, and to check a configuration before anything is
generated (:func:`check_reach`); the block's own IK is CasADi's
(:mod:`controllers.ik`).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.trajectory_config import ReachError, TrajectoryConfig, _check_int
from fmu_plant import paper

_REACH_SAMPLES = 8192


# ---------------------------------------------------------------------------
# Plain numpy kinematics (analysis, tests)
# ---------------------------------------------------------------------------
def _rotation(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


def desired_object_motion(
    config: TrajectoryConfig, t: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired object pose ``(x, z, phi)`` and its first and second derivatives.

    Parameters
    ----------
    config : TrajectoryConfig
    t : float or array_like
        Times (s).

    Returns
    -------
    pose, dpose, ddpose : numpy.ndarray
        Shape ``t.shape + (3,)``: (m, m, rad), (m/s, m/s, rad/s), (m/s2, m/s2, rad/s2).
    """
    t = np.asarray(t, dtype=float)
    s = config.omega * (t - config.t0)
    a, b, w = config.a, config.b, config.omega
    zero = np.zeros_like(t)
    pose = np.stack([config.x0 + a * np.sin(s), config.z0 + b * np.cos(s), zero + config.phi], -1)
    dpose = np.stack([a * w * np.cos(s), -b * w * np.sin(s), zero], -1)
    ddpose = np.stack([-a * w * w * np.sin(s), -b * w * w * np.cos(s), zero], -1)
    return pose, dpose, ddpose


def desired_tip_motion(
    config: TrajectoryConfig, t: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired tips ``w_j = centre + R(phi) c_j`` and their derivatives.

    Returns
    -------
    w, dw, ddw : numpy.ndarray
        Shape ``t.shape + (n_arms, 2)`` (m, m/s, m/s2).
    """
    pose, dpose, ddpose = desired_object_motion(config, t)
    offsets = config.contacts_array @ _rotation(config.phi).T  # (n_arms, 2)
    w = pose[..., None, :2] + offsets
    dw = np.broadcast_to(dpose[..., None, :2], w.shape).copy()
    ddw = np.broadcast_to(ddpose[..., None, :2], w.shape).copy()
    return w, dw, ddw


def forward_kinematics(q: np.ndarray, base: np.ndarray, delta: float) -> np.ndarray:
    """Tip ``base + delta * sum_i (cos q_i, sin q_i)`` for angles ``q`` (..., n)."""
    q = np.asarray(q, dtype=float)
    return np.asarray(base, dtype=float) + delta * np.stack(
        [np.cos(q).sum(-1), np.sin(q).sum(-1)], -1
    )


def arm_jacobian(q: np.ndarray, delta: float) -> np.ndarray:
    """Tip Jacobian, shape ``(..., 2, n)``: rows ``-delta sin q_i``, ``delta cos q_i``."""
    q = np.asarray(q, dtype=float)
    return delta * np.stack([-np.sin(q), np.cos(q)], -2)


def jacobian_singular_values(q: np.ndarray, delta: float) -> np.ndarray:
    """Singular values ``(sigma_max, sigma_min)`` of the tip Jacobian, shape ``(..., 2)``."""
    return np.linalg.svd(arm_jacobian(q, delta), compute_uv=False)


def default_bases(config: TrajectoryConfig) -> np.ndarray:
    """Base positions, shape ``(n_arms, 2)``: ``config.bases`` or the paper default.

    The paper default puts each ``q0`` tip on its contact point of the object
    at its ``t = 0`` pose, ``base_j = centre(0) + R(phi) c_j - tip_offset(q0_j)``
    (object centre ``(x0, z0 + b)`` when ``t0 = 0``). For the paper's two arms
    holding the ends of a horizontal object this is exactly
    :func:`fmu_plant.paper.paper_bases` with ``object_centre = (x0, z0 + b)``.
    """
    if config.bases is not None:
        return np.array(config.bases, dtype=float)
    w0, _, _ = desired_tip_motion(config, 0.0)
    q0 = config.q0_array
    return np.array(
        [w0[j] - paper.tip_offset(q0[j], config.delta) for j in range(config.n_arms)]
    )


def check_reach(config: TrajectoryConfig, samples: int = _REACH_SAMPLES) -> np.ndarray:
    """Check that every arm can reach its desired tip path over one period.

    Parameters
    ----------
    config : TrajectoryConfig
    samples : int
        Samples of one period (the path is periodic).

    Returns
    -------
    numpy.ndarray
        Largest distance from each arm's base to its desired tip (m), ``(n_arms,)``.

    Raises
    ------
    ReachError
        If an arm's desired tip gets as far as its length ``n_segments * delta``
        (or, for a one-element arm, leaves the circle of radius ``delta``).
    """
    samples = _check_int("samples", samples, 16, 10**7)
    span = config.period if math.isfinite(config.period) else 0.0
    t = np.linspace(0.0, span, samples, endpoint=False)
    w, _, _ = desired_tip_motion(config, t)
    bases = default_bases(config)
    dist = np.linalg.norm(w - bases, axis=-1)  # (samples, n_arms)
    length = config.arm_length
    dmax = dist.max(axis=0)
    for j in range(config.n_arms):
        k = int(np.argmax(dist[:, j]))
        if config.n_segments == 1:
            if np.max(np.abs(dist[:, j] - length)) > 1e-9:
                raise ReachError(
                    f"arm {j + 1}: a one-element arm reaches only the circle of radius "
                    f"{length:.4f} m around its base, got tip distances "
                    f"{dist[:, j].min():.4f}..{dmax[j]:.4f} m"
                )
        elif dmax[j] >= length:
            raise ReachError(
                f"arm {j + 1}: desired tip path out of reach: expected a distance from the "
                f"base below the arm length {length:.4f} m (n_segments * delta), got up to "
                f"{dmax[j]:.4f} m (at t = {t[k]:.3f} s); reduce a or b, or move the bases"
            )
    return dmax
