"""The trajectory's inverse kinematics as CasADi functions of one parameter vector, generated to C.

The IK of :mod:`controllers.trajectory` (its docstring gives the equations):
the desired joint angles, rates and accelerations of every arm from the object's
ellipse, built once per shape and step count (:func:`ik_functions`), and the
parameter vector they take (:func:`parameter_vector`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from controllers.block import arm_signals
from controllers.kinematics import default_bases
from controllers.trajectory_config import _OBJECT_UNITS, OBJECT_SIGNALS, TrajectoryConfig, _check_int

# Layout of the parameter vector ``p`` of the CasADi functions.
_SCALARS = (
    "x0", "z0", "a", "b", "omega", "t0", "phi", "delta", "kp", "damping", "null_gain", "posture_gain", "dt"
)
_N_SCALARS = len(_SCALARS)
_IDX = {name: i for i, name in enumerate(_SCALARS)}


# ---------------------------------------------------------------------------
# CasADi functions
# ---------------------------------------------------------------------------
def output_names(n_arms: int, n_segments: int) -> tuple[str, ...]:
    """Block output names in order (see the docstring of :mod:`controllers.trajectory`)."""
    tips = tuple(
        f"arm{j}.tip_d.{c}" for j in range(1, n_arms + 1) for c in ("x", "z")
    )
    return (
        OBJECT_SIGNALS
        + tips
        + arm_signals("q_d", n_arms, n_segments)
        + arm_signals("dq_d", n_arms, n_segments)
        + arm_signals("ddq_d", n_arms, n_segments)
    )


def output_units(n_arms: int, n_segments: int) -> dict[str, str]:
    """Unit of every block output."""
    nq = n_arms * n_segments
    units = _OBJECT_UNITS + ("m",) * (2 * n_arms) + ("rad",) * nq + ("rad/s",) * nq
    units += ("rad/s2",) * nq
    return dict(zip(output_names(n_arms, n_segments), units, strict=True))


def parameter_vector(config: TrajectoryConfig, dt: float) -> np.ndarray:
    """The ``p`` input of the CasADi functions for ``config`` and step ``dt``.

    Layout: ``x0, z0, a, b, omega, t0, phi, delta, kp, damping, null_gain,
    posture_gain, dt``, then the contacts and the bases (``(x, z)`` per arm, arm-major), then
    the null-space rest angles ``q0`` (arm-major).
    """
    scalars = [getattr(config, n) for n in _SCALARS[:-1]] + [float(dt)]
    return np.concatenate(
        [
            np.array(scalars),
            config.contacts_array.ravel(),
            default_bases(config).ravel(),
            config.q0_array.ravel(),
        ]
    )


@dataclass(frozen=True)
class IKFunctions:
    """The CasADi SX Functions of one structure ``(n_arms, n_segments, substeps)``.

    All take ``t`` (1), ``q`` (``n_arms * n_segments``, arm-major) and ``p``
    (:func:`parameter_vector`).

    Attributes
    ----------
    rhs : casadi.Function
        ``(t, q, p) -> q'`` the IK right-hand side ``g(t, q)``.
    rates : casadi.Function
        ``(t, q, p) -> (q', q'')`` with ``q'' = dg/dq g + dg/dt``.
    outputs : casadi.Function
        ``(t, q, p) -> (y, sigma_min)``: block outputs and each arm's smallest
        Jacobian singular value (m).
    ik_step : casadi.Function
        ``(t, q, p) -> (y, q_next, sigma_min, check)``: outputs at ``t``,
        ``substeps`` RK4 steps to ``t + dt`` (``dt`` from ``p``), and
        ``check = (sum(q_next), min(sigma_min))`` (a cheap guard).
    """

    n_arms: int
    n_segments: int
    substeps: int
    rhs: ca.Function
    rates: ca.Function
    outputs: ca.Function
    ik_step: ca.Function


_IK_CACHE: dict[tuple[int, int, int], IKFunctions] = {}


def ik_functions(n_arms: int, n_segments: int, substeps: int = 1) -> IKFunctions:
    """Build (once per structure, cached) the symbolic IK functions."""
    key = (
        _check_int("n_arms", n_arms, 1, 4),
        _check_int("n_segments", n_segments, 1, 50),
        _check_int("substeps", substeps, 1, 100),
    )
    if key not in _IK_CACHE:
        _IK_CACHE[key] = _build_ik_functions(*key)
    return _IK_CACHE[key]


def bending_gradient(q: Any) -> Any:
    """Gradient of the bending ``P(q) = 1/2 sum_i (q_{i+1} - q_i)^2`` of one arm (numpy or CasADi).

    ``dP/dq_i = (q_i - q_{i-1}) - (q_{i+1} - q_i)``, the missing neighbour's term
    dropped at the ends (the path-graph Laplacian of ``q``).
    """
    n = q.shape[0]
    if n == 1:
        return 0 * q
    d = q[1:] - q[:-1]
    if isinstance(q, np.ndarray):
        return np.concatenate([-d[:1], d[:-1] - d[1:], d[-1:]])
    return ca.vertcat(-d[0], d[:-1] - d[1:], d[-1]) if n > 2 else ca.vertcat(-d[0], d[0])


def _build_ik_functions(n_arms: int, n_seg: int, substeps: int) -> IKFunctions:
    k, n = n_arms, n_seg
    t = ca.SX.sym("t")
    q = ca.SX.sym("q", k * n)
    p = ca.SX.sym("p", _N_SCALARS + 4 * k + k * n)
    x0, z0, a, b, om, t0, phi, delta, kp, lam, kn, ks, dt = (p[i] for i in range(_N_SCALARS))
    contacts = ca.reshape(p[_N_SCALARS:_N_SCALARS + 2 * k], 2, k)
    bases = ca.reshape(p[_N_SCALARS + 2 * k:_N_SCALARS + 4 * k], 2, k)
    q_rest = p[_N_SCALARS + 4 * k:]

    s = om * (t - t0)
    sn, cs = ca.sin(s), ca.cos(s)
    centre = ca.vertcat(x0 + a * sn, z0 + b * cs)
    dcentre = ca.vertcat(a * om * cs, -b * om * sn)
    ddcentre = ca.vertcat(-a * om * om * sn, -b * om * om * cs)
    rot = ca.vertcat(ca.horzcat(ca.cos(phi), -ca.sin(phi)), ca.horzcat(ca.sin(phi), ca.cos(phi)))
    tips = [centre + rot @ contacts[:, j] for j in range(k)]

    qdots, sigmas = [], []
    for j in range(k):
        qj = q[j * n:(j + 1) * n]
        sq, cq = ca.sin(qj), ca.cos(qj)
        fk = bases[:, j] + delta * ca.vertcat(ca.sum1(cq), ca.sum1(sq))
        v = dcentre + kp * (tips[j] - fk)
        # J J^T = delta^2 [[sum s^2, -sum s c], [-sum s c, sum c^2]]
        a11 = delta**2 * ca.sumsqr(sq)
        a22 = delta**2 * ca.sumsqr(cq)
        a12 = -delta**2 * ca.dot(sq, cq)
        half_tr = (a11 + a22) / 2
        det0 = a11 * a22 - a12 * a12
        lam_max = half_tr + ca.sqrt(ca.fmax(half_tr**2 - det0, 0))
        sigmas.append(ca.sqrt(ca.fmax(det0, 0) / lam_max))
        # Null-space term e0 = k_n (q_rest - q) - k_s grad P: q' = e0 + J^+ (v - J e0).
        e0 = kn * (q_rest[j * n:(j + 1) * n] - qj) - ks * bending_gradient(qj)
        r1 = v[0] + delta * ca.dot(sq, e0)
        r2 = v[1] - delta * ca.dot(cq, e0)
        d11, d22 = a11 + lam**2, a22 + lam**2
        det = d11 * d22 - a12 * a12
        y1 = (d22 * r1 - a12 * r2) / det
        y2 = (-a12 * r1 + d11 * r2) / det
        # q' = e0 + J^T y, J columns delta * (-sin q_i, cos q_i)
        qdots.append(e0 + delta * (-sq * y1 + cq * y2))
    qdot = ca.vertcat(*qdots)
    sigma = ca.vertcat(*sigmas)
    # q'' = dg/dq g + dg/dt (forward-mode directional derivative).
    qddot = ca.jtimes(qdot, ca.vertcat(q, t), ca.vertcat(qdot, 1))

    rhs = ca.Function("ik_rhs", [t, q, p], [ca.densify(qdot)], ["t", "q", "p"], ["dq"])
    rates = ca.Function(
        "ik_rates", [t, q, p], [ca.densify(qdot), ca.densify(qddot)],
        ["t", "q", "p"], ["dq", "ddq"],
    )
    zero = ca.SX(1, 1)  # structural zero, densified below
    y = ca.vertcat(
        centre, phi, dcentre, zero, ddcentre, zero, *tips, q, qdot, qddot
    )
    outputs = ca.Function(
        "ik_outputs", [t, q, p], [ca.densify(y), ca.densify(sigma)],
        ["t", "q", "p"], ["y", "sigma_min"],
    )

    # One RK4 sub-step of all arms, SX: (t, q, p, h) -> q(t + h).
    h = ca.SX.sym("h")
    k1 = rhs(t, q, p)
    k2 = rhs(t + h / 2, q + h / 2 * k1, p)
    k3 = rhs(t + h / 2, q + h / 2 * k2, p)
    k4 = rhs(t + h, q + h * k3, p)
    q_rk4 = q + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    rk4 = ca.Function("ik_rk4", [t, q, p, h], [ca.densify(q_rk4)], ["t", "q", "p", "h"], ["q_next"])
    # ``check`` = (sum(q_next), min sigma): a two-read guard (non-finite angles, singularity).
    names_in, names_out = ["t", "q", "p"], ["y", "q_next", "sigma_min", "check"]
    if substeps == 1:
        q_next = ca.substitute(q_rk4, h, dt)
        ik_step = ca.Function(
            "ik_step", [t, q, p],
            [ca.densify(y), q_next, ca.densify(sigma),
             ca.densify(ca.vertcat(ca.sum1(q_next), ca.mmin(sigma)))],
            names_in, names_out, {"cse": True},
        )
    else:
        # MX composition: the generated C calls the SX sub-step ``substeps`` times
        # instead of unrolling it (compile time stays ~1 s).
        tm, qm, pm = ca.MX.sym("t"), ca.MX.sym("q", k * n), ca.MX.sym("p", p.numel())
        hm = pm[_IDX["dt"]] / substeps
        ym, sigm = outputs(tm, qm, pm)
        qn = qm
        for i in range(substeps):
            qn = rk4(tm + i * hm, qn, pm, hm)
        ik_step = ca.Function(
            "ik_step", [tm, qm, pm], [ym, qn, sigm, ca.vertcat(ca.sum1(qn), ca.mmin(sigm))],
            names_in, names_out,
        )
    return IKFunctions(n_arms, n_seg, substeps, rhs, rates, outputs, ik_step)
