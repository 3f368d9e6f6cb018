"""Independent checks of a force distribution, in plain Python: feasibility and the KKT conditions.

They judge every solver's point (:mod:`controllers.force_solvers`) without
trusting the solver: the equalities (3)-(4) and every inequality (6) of
:mod:`controllers.force_distribution` to ``feas_tol``, and stationarity with
the solver's multipliers to ``opt_tol``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.force_config import ForceDistributionConfig

# -- independent checks (plain Python) ------------------------------------------------


def _torque_free(config: ForceDistributionConfig) -> bool:
    """True if all contacts coincide (e.g. ``k = 1``).

    The torque row is then ``r x sum_j F^j``, fixed by the force rows, so the
    equality system is rank deficient (overdetermined for ``k = 1``). The solver
    gets that row as a free constraint; the verification still enforces it.
    """
    positions = config.positions
    return bool(np.all(positions == positions[0]))


@dataclass(frozen=True)
class _Constants:
    """Configuration numbers as Python floats, for the scalar checks."""

    k: int
    positions: tuple[tuple[float, float], ...]
    normals: tuple[tuple[float, float], ...]
    weights: tuple[float, ...]
    linear: bool
    mu: float
    f_max: float
    g: float
    torque_free: bool

    @classmethod
    def of(cls, config: ForceDistributionConfig) -> _Constants:
        return cls(
            config.n_contacts,
            tuple((float(a), float(b)) for a, b in config.positions),
            tuple((float(a), float(b)) for a, b in config.normals),
            tuple(float(w) for w in config.weights.ravel()),
            config.objective == "linear",
            config.mu,
            config.f_max,
            config.g,
            _torque_free(config),
        )


def _frames(c: _Constants, phi: float) -> list[tuple[float, float, float, float, float, float]]:
    """Per contact: inertial offset (rx, rz), normal (nx, nz), tangent (tx, tz)."""
    cos, sin = math.cos(phi), math.sin(phi)
    out = []
    for (px, pz), (qx, qz) in zip(c.positions, c.normals, strict=True):
        nx, nz = cos * qx - sin * qz, sin * qx + cos * qz
        out.append((cos * px - sin * pz, sin * px + cos * pz, nx, nz, -nz, nx))
    return out


def _violation(c: _Constants, x: list[float], params: tuple[float, ...] | list[float]) -> float:
    """Largest violation of the equalities and inequalities (NaN if ``x`` is not finite)."""
    phi, xdd, zdd, phidd, mass, inertia = params
    if not all(math.isfinite(v) for v in x):
        return math.nan
    sum_x = sum_z = torque = 0.0
    worst = 0.0
    for j, (rx, rz, nx, nz, tx, tz) in enumerate(_frames(c, phi)):
        fx, fz = x[2 * j], x[2 * j + 1]
        sum_x += fx
        sum_z += fz
        torque += rx * fz - rz * fx
        fn = fx * nx + fz * nz
        ft = fx * tx + fz * tz
        worst = max(worst, -fn, abs(ft) - c.mu * fn, abs(fx) - c.f_max, abs(fz) - c.f_max)
    return max(
        worst,
        abs(sum_x - mass * xdd),
        abs(sum_z - mass * (zdd + c.g)),
        abs(torque - inertia * phidd),
    )


def _kkt_violation(
    c: _Constants, x: list[float], lam_x: list[float], lam_g: list[float], phi: float
) -> float:
    """Scaled KKT residual of ``x`` with CasADi-convention multipliers.

    ``lam_g`` is ordered as the solver's constraints: 3 equalities, then per
    contact ``mu F.N - F.T >= 0`` and ``mu F.N + F.T >= 0`` (lower bounds, so
    their multipliers must be <= 0); ``lam_x > 0`` at ``+f_max``, ``< 0`` at ``-f_max``.
    """
    w = c.weights
    grad = list(w) if c.linear else [2.0 * w[i] * x[i] for i in range(len(x))]
    scale = 1.0 + max(abs(v) for v in grad)
    stat = sign = comp = 0.0
    l_x, l_z = lam_g[0], lam_g[1]
    l_t = 0.0 if c.torque_free else lam_g[2]  # a free row has no multiplier
    f_max = c.f_max
    for j, (rx, rz, nx, nz, tx, tz) in enumerate(_frames(c, phi)):
        ax, az = c.mu * nx - tx, c.mu * nz - tz
        bx, bz = c.mu * nx + tx, c.mu * nz + tz
        la, lb = lam_g[3 + 2 * j], lam_g[4 + 2 * j]
        ix, iz = 2 * j, 2 * j + 1
        fx, fz = x[ix], x[iz]
        res_x = grad[ix] + l_x - rz * l_t + la * ax + lb * bx + lam_x[ix]
        res_z = grad[iz] + l_z + rx * l_t + la * az + lb * bz + lam_x[iz]
        stat = max(stat, abs(res_x), abs(res_z))
        sign = max(sign, la, lb)
        comp = max(
            comp,
            abs(la) * max(ax * fx + az * fz, 0.0),
            abs(lb) * max(bx * fx + bz * fz, 0.0),
        )
        for i in (ix, iz):
            comp = max(comp, max(lam_x[i], 0.0) * (f_max - x[i]),
                       max(-lam_x[i], 0.0) * (x[i] + f_max))
    return max(stat / scale, sign / scale, comp / (scale * (1.0 + f_max)))


def constraint_violation(
    config: ForceDistributionConfig,
    forces: np.ndarray,
    phi: float,
    acc: np.ndarray | tuple[float, float, float],
    mass: float,
    inertia: float,
) -> float:
    """Largest violation of eq. (3)-(4) and (6) by ``forces`` (N or N m; 0 if feasible).

    Parameters
    ----------
    config : ForceDistributionConfig
        Geometry, friction coefficient and force limit.
    forces : ndarray, shape (k, 2)
        Contact forces on the object, inertial frame (N).
    phi : float
        Object angle (rad).
    acc : array_like, shape (3,)
        ``(xdd, zdd, phidd)`` of the object (m/s^2, m/s^2, rad/s^2).
    mass, inertia : float
        Object mass (kg) and inertia about its centre (kg m^2).

    Returns
    -------
    float
        ``max`` over the equality residuals (absolute), the cone and
        ``F . N >= 0`` violations and the force-limit violations, and 0. NaN if
        ``forces`` is not finite.
    """
    x = np.asarray(forces, dtype=float).reshape(config.n_contacts * 2).tolist()
    xdd, zdd, phidd = (float(a) for a in acc)
    params = (float(phi), xdd, zdd, phidd, float(mass), float(inertia))
    return _violation(_Constants.of(config), x, params)
