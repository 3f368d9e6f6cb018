"""Upper level of the two-level control: the optimal contact-force distribution.

A rigid planar object (mass ``m``, inertia ``J`` about its centre, gravity
``g`` along ``-z``) is held by ``k`` hard point contacts with friction. Given
the desired object motion, the upper-level coordinator computes the contact
forces ``F^j = (F_x^j, F_z^j)`` (inertial frame, force of contact ``j`` *on*
the object) that realise it, following eq. (3)-(7) of Ivanescu et al., "A
Robust Control System for Tentacle Robots in Cooperative Tasks":

* equalities (3)-(4), Newton-Euler for the object with pose ``r = (x, z, phi)``::

      sum_j F^j               = m (xdd, zdd) + (0, m g)
      sum_j (R(phi) c_j) x F^j = J phidd        (a x b = a_x b_z - a_z b_x)

* inequalities (6): the friction cone of every contact, with the inertial
  inward normal ``N_j = R(phi) n_j`` and tangent ``T_j = (-N_jz, N_jx)``::

      F^j . N_j >= 0,   |F^j . T_j| <= mu F^j . N_j

  and the force limits ``|F_x^j| <= f_max``, ``|F_z^j| <= f_max``;

* the index: quadratic ``sum_j wx_j F_x^j**2 + wz_j F_z^j**2`` (the numerical
  section's ``min sum F_x^2``, ``min sum F_z^2``; unit weights by default) or
  the linear index (7) ``sum_j C^j . F^j``.

``c_j`` and ``n_j`` are given in the object frame. ``F . N >= 0`` is implied
by the two cone inequalities (their sum is ``2 mu F . N >= 0``), so the solvers
only see the two cone rows; the independent verification checks all three.

The problem is built once per configuration with CasADi's NLP interface
(``nlpsol`` with the parameter vector ``p = (phi, xdd, zdd, phidd, m, J)``:
what changes from call to call, including the mass of a mass sweep). The
geometry, ``mu``, ``f_max``, ``g`` and the index weights are construction-time
constants. Each solve starts from the previous optimum. Three methods share one
interface:

``'sqp'``
    ``nlpsol('sqpmethod')`` with the ``qrqp`` active-set QP solver, called from
    Python; exact.
``'ipopt'``
    ``nlpsol('ipopt')``, the general interior-point NLP path (tolerance
    1e-10, no bound relaxation, so its forces pass the 1e-9 feasibility check).
``'compiled'``
    the same sqpmethod/qrqp solver wrapped as a CasADi Function of the
    parameters, together with the feasibility and KKT checks, generated to C
    and called through :mod:`controllers.compiled` (the fast path). For two
    distinct contacts and the quadratic index (the paper's grasp) a closed-form
    solve comes first (:func:`closed_form_solve_function`: one free force
    direction, the optimum a clipped scalar); the iterative solve runs only
    where the certificate does not accept the closed form's point (infeasible
    demands, ties), so the infeasible demands are classified by the same
    iterative solve as before.

Status
------
Every solve returns the forces and a :class:`Status`. The forces are checked
independently of the solver: the equalities and all inequalities must hold to
``feas_tol`` (absolute, N and N m) and the KKT conditions with the solver's
multipliers to ``opt_tol`` (relative); the problem is convex, so a feasible KKT
point is a certified optimum. ``'sqp'`` and ``'ipopt'`` must in addition report
success. The generated C code of sqpmethod does not report its success flag, so
the compiled path relies on the certificate alone.

* ``OPTIMAL`` (0): forces feasible and certified optimal.
* ``INFEASIBLE`` (1): the returned forces violate a constraint, i.e. no force
  meeting the demand within the friction cones and force limits was found
  (qrqp and IPOPT return such points on infeasible demands). The returned
  forces are the solver's last iterate: they do not meet the demand.
* ``FAILED`` (2): anything else (non-finite values, a feasible point that is
  not certified optimal, a solver exception). Non-finite forces are replaced by
  zeros.

After a non-optimal solve the warm start is reset; a non-optimal warm-started
solve is retried once from ``x0 = 0``.

Solver notes (casadi 3.8.2, measured here)
------------------------------------------
* Warm start: ``'sqp'`` keeps the primal ``x0`` only. Passing the previous
  multipliers as well makes qrqp start from the previous active set, and from
  there it stalls (and returns an infeasible point) on about 5 % of unrelated
  demands on the paper grasp, and on degenerate optima such as four contacts at
  rest. ``'compiled'`` passes them all the same (consecutive demands of a
  trajectory are related: the solve takes 3.9 instead of 5.8 us on the paper
  trajectory, with the same forces to 3e-14 N): a stalled solve fails the
  certificate and is retried from zero, like any non-optimal warm solve.
* The linear index has a zero Hessian: qrqp then returns non-optimal vertices
  on about half of the demands. The Hessian is regularised by ``1e-12 I``
  (sqpmethod's ``convexify_strategy='regularize'``), which reaches the LP vertex
  with multipliers accurate enough for the KKT check.
* The generated C of sqpmethod returns 0 even when the solve fails
  (``error_on_fail`` has no effect there), hence the certificate in C.
* If all contacts coincide (e.g. ``k = 1``) the torque row is fixed by the
  force rows; the solver sees it as a free row and the verification enforces it.

Paper defaults: a rod of length 0.2 m and mass 1 kg (``J = m L^2 / 12``) held at
its ends by two arms, force limit 50 N, ``g = 9.81``. The paper gives no
friction coefficient; ``mu = 0.5`` is this project's choice.
"""

from __future__ import annotations

import ctypes
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any, NoReturn

import casadi as ca
import numpy as np

from controllers.block import Block, NativeStep, SignalError, check_vector
from controllers.compiled import compile_function
from controllers.load_estimation import MASS_SIGNAL
from fmu_plant.paper import FORCE_LIMIT_N, GRAVITY_M_S2, OBJECT_LENGTH_M, OBJECT_MASS_KG

__all__ = [
    "ConfigError",
    "DEFAULT_MU",
    "ForceDistribution",
    "ForceDistributionConfig",
    "INPUTS",
    "METHODS",
    "OBJECTIVES",
    "Status",
    "constraint_violation",
    "force_output_names",
]

#: Friction coefficient of the paper scenario. The paper does not give one; our choice.
DEFAULT_MU = 0.5
METHODS = ("sqp", "ipopt", "compiled")
OBJECTIVES = ("quadratic", "linear")
MAX_CONTACTS = 4
#: Block inputs: the desired object motion.
INPUTS = ("object.phi_d", "object.ddx_d", "object.ddz_d", "object.ddphi_d")
_INPUT_UNITS = ("rad", "m/s2", "m/s2", "rad/s2")
#: The optional mass input (kg): the output of the load estimator.
MASS_INPUT = MASS_SIGNAL
#: Number of entries of the solver parameter vector ``(phi, xdd, zdd, phidd, m, J)``.
N_PARAMS = 6
#: Regularisation of the zero Hessian of the linear index, see _sqp_options.
_LP_CONVEXIFY_MARGIN = 1e-12


class Status(IntEnum):
    """Outcome of one force-distribution solve (the value is the block's status code)."""

    OPTIMAL = 0
    INFEASIBLE = 1
    FAILED = 2

    @property
    def label(self) -> str:
        """``'optimal'``, ``'infeasible'`` or ``'failed'``."""
        return self.name.lower()


class ConfigError(ValueError):
    """A :class:`ForceDistributionConfig` field has a wrong type, shape or value."""


def force_output_names(n_contacts: int) -> tuple[str, ...]:
    """Block outputs ``arm1.F_d.x, arm1.F_d.z, ..., arm<k>.F_d.z, force.status``."""
    names = [f"arm{j}.F_d.{axis}" for j in range(1, n_contacts + 1) for axis in ("x", "z")]
    return (*names, "force.status")


# -- configuration ----------------------------------------------------------------


def _fail(name: str, expected: str, got: object) -> ConfigError:
    return ConfigError(f"ForceDistributionConfig.{name}: expected {expected}, got {got!r}")


def _number(name: str, value: object, *, low: float | None = None, strict: bool = True) -> float:
    """A finite float, optionally ``> low`` (strict) or ``>= low``."""
    bound = "" if low is None else f" {'>' if strict else '>='} {low:g}"
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise _fail(name, f"a finite number{bound}", value)
    out = float(value)
    if not math.isfinite(out):
        raise _fail(name, f"a finite number{bound}", value)
    if low is not None and (out <= low if strict else out < low):
        raise _fail(name, f"a finite number{bound}", value)
    return out


def _pairs(name: str, value: object, k: int) -> tuple[tuple[float, float], ...]:
    """A finite ``(k, 2)`` array given as nested sequences, returned as tuples."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise _fail(name, f"numbers of shape ({k}, 2)", value) from None
    if arr.shape != (k, 2):
        raise _fail(name, f"shape ({k}, 2)", f"shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise _fail(name, "finite values", arr.tolist())
    return tuple((float(a), float(b)) for a, b in arr)


@dataclass(frozen=True)
class ForceDistributionConfig:
    """Frozen, validated configuration of the force-distribution problem.

    Parameters
    ----------
    n_contacts : int
        Number of point contacts ``k`` (1 to 4).
    contact_positions : tuple of (float, float) or None
        Contact points ``c_j`` in the object frame relative to its centre (m),
        shape ``(k, 2)``. ``None`` (only for ``k = 2``): the ends of the rod,
        ``(-L/2, 0)`` and ``(+L/2, 0)``.
    contact_normals : tuple of (float, float) or None
        Inward unit normals ``n_j`` in the object frame, shape ``(k, 2)``.
        ``None`` (only for ``k = 2``): ``(+1, 0)`` and ``(-1, 0)``.
    object_length : float
        Rod length ``L`` (m) used for the default contacts and the default inertia.
    mass : float
        Nominal object mass (kg); each solve may override it.
    inertia : float or None
        Object inertia about its centre (kg m^2). ``None``: ``J = m L^2 / 12``
        with the mass of the solve (a uniform rod). A given value is used for
        every mass unless a solve passes its own.
    mu : float
        Friction coefficient (> 0). The paper gives none; 0.5 is our choice.
    f_max : float
        Bound on ``|F_x^j|`` and ``|F_z^j|`` (N), 50 in the paper.
    g : float
        Gravity (m/s^2, >= 0), along ``-z``.
    objective : {'quadratic', 'linear'}
        Quadratic index ``sum w F^2`` or linear index (7) ``sum C^j . F^j``.
    quadratic_weights : tuple of (float, float) or None
        Positive diagonal weights ``(wx_j, wz_j)``, shape ``(k, 2)``; ``None``:
        all ones. Only with ``objective='quadratic'``.
    linear_weights : tuple of (float, float) or None
        The ``C^j`` of eq. (7), shape ``(k, 2)``; required with
        ``objective='linear'`` and rejected otherwise.
    method : {'sqp', 'ipopt', 'compiled'}
        Solver path (see the module docstring).
    feas_tol : float
        Absolute tolerance of the independent feasibility check (N, N m).
    opt_tol : float
        Relative tolerance of the KKT (optimality) check.
    warm_start : bool
        Start each solve from the previous optimum.
    """

    n_contacts: int = 2
    contact_positions: tuple[tuple[float, float], ...] | None = None
    contact_normals: tuple[tuple[float, float], ...] | None = None
    object_length: float = OBJECT_LENGTH_M
    mass: float = OBJECT_MASS_KG
    inertia: float | None = None
    mu: float = DEFAULT_MU
    f_max: float = FORCE_LIMIT_N
    g: float = GRAVITY_M_S2
    objective: str = "quadratic"
    quadratic_weights: tuple[tuple[float, float], ...] | None = None
    linear_weights: tuple[tuple[float, float], ...] | None = None
    method: str = "compiled"
    feas_tol: float = 1e-9
    opt_tol: float = 1e-8
    warm_start: bool = True

    def __post_init__(self) -> None:
        k = self.n_contacts
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= MAX_CONTACTS:
            raise _fail("n_contacts", f"an integer in 1..{MAX_CONTACTS}", k)
        k = int(k)
        set_ = object.__setattr__
        set_(self, "n_contacts", k)
        for name in ("object_length", "mass", "mu", "f_max", "feas_tol", "opt_tol"):
            set_(self, name, _number(name, getattr(self, name), low=0.0))
        set_(self, "g", _number("g", self.g, low=0.0, strict=False))
        if self.inertia is not None:
            set_(self, "inertia", _number("inertia", self.inertia, low=0.0))
        for name in ("contact_positions", "contact_normals"):
            value = getattr(self, name)
            if value is None and k != 2:
                raise _fail(name, f"{k} explicit (x, z) pairs when n_contacts={k}", None)
            if value is not None:
                set_(self, name, _pairs(name, value, k))
        if self.contact_normals is not None:
            norms = np.linalg.norm(np.asarray(self.contact_normals), axis=1)
            if np.any(np.abs(norms - 1.0) > 1e-9):
                raise _fail("contact_normals", "unit vectors", self.contact_normals)
        if self.objective not in OBJECTIVES:
            raise _fail("objective", f"one of {OBJECTIVES}", self.objective)
        if self.quadratic_weights is not None:
            if self.objective != "quadratic":
                raise _fail("quadratic_weights", "None when objective='linear'",
                            self.quadratic_weights)
            weights = _pairs("quadratic_weights", self.quadratic_weights, k)
            if min(min(w) for w in weights) <= 0.0:
                raise _fail("quadratic_weights", "positive values", weights)
            set_(self, "quadratic_weights", weights)
        if self.objective == "linear":
            if self.linear_weights is None:
                raise _fail("linear_weights", f"shape ({k}, 2) when objective='linear'", None)
            set_(self, "linear_weights", _pairs("linear_weights", self.linear_weights, k))
        elif self.linear_weights is not None:
            raise _fail("linear_weights", "None when objective='quadratic'", self.linear_weights)
        if self.method not in METHODS:
            raise _fail("method", f"one of {METHODS}", self.method)
        if not isinstance(self.warm_start, bool):
            raise _fail("warm_start", "a bool", self.warm_start)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ForceDistributionConfig:
        """Build from a mapping (e.g. a scenario file table), rejecting unknown keys.

        Raises
        ------
        TypeError
            If ``data`` is not a mapping.
        ConfigError
            If a key is unknown or a value is invalid.
        """
        if not isinstance(data, Mapping):
            raise TypeError(f"ForceDistributionConfig: expected a mapping, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(key) for key in data if key not in known)
        if unknown:
            raise ConfigError(
                f"ForceDistributionConfig: expected keys among {sorted(known)}, "
                f"got unknown {unknown}"
            )
        return cls(**dict(data))

    # -- derived arrays -------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """Contact points ``c_j`` in the object frame, shape ``(k, 2)`` (m)."""
        if self.contact_positions is None:
            half = self.object_length / 2
            return np.array([[-half, 0.0], [half, 0.0]])
        return np.array(self.contact_positions, dtype=float)

    @property
    def normals(self) -> np.ndarray:
        """Inward unit normals ``n_j`` in the object frame, shape ``(k, 2)``."""
        if self.contact_normals is None:
            return np.array([[1.0, 0.0], [-1.0, 0.0]])
        return np.array(self.contact_normals, dtype=float)

    @property
    def weights(self) -> np.ndarray:
        """Objective weights, shape ``(k, 2)``: quadratic (default ones) or linear ``C``."""
        if self.objective == "linear":
            return np.array(self.linear_weights, dtype=float)
        if self.quadratic_weights is None:
            return np.ones((self.n_contacts, 2))
        return np.array(self.quadratic_weights, dtype=float)

    def inertia_for(self, mass: float) -> float:
        """Inertia used with ``mass``: :attr:`inertia`, else ``mass L^2 / 12``."""
        if self.inertia is not None:
            return self.inertia
        return mass * self.object_length**2 / 12.0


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


# -- the CasADi problem -----------------------------------------------------------


@dataclass(frozen=True)
class _Problem:
    """Symbolic NLP of one configuration (SX), shared by every method."""

    nlp: dict[str, ca.SX]
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    check: ca.Function  # (x, lam_x, lam_g, p) -> (feas_viol, kkt_viol)

    @property
    def n_x(self) -> int:
        return int(self.lbx.size)

    @property
    def n_g(self) -> int:
        return int(self.lbg.size)


def _build_problem(config: ForceDistributionConfig) -> _Problem:
    k = config.n_contacts
    x = ca.SX.sym("F", 2 * k)  # (F_x^1, F_z^1, ..., F_x^k, F_z^k)
    p = ca.SX.sym("p", N_PARAMS)
    phi, xdd, zdd, phidd, mass, inertia = (p[i] for i in range(N_PARAMS))
    cos, sin = ca.cos(phi), ca.sin(phi)
    positions, normals = config.positions, config.normals
    fx, fz = x[0::2], x[1::2]
    torque = 0
    cones, normal_forces = [], []
    for j in range(k):
        rx = cos * positions[j, 0] - sin * positions[j, 1]
        rz = sin * positions[j, 0] + cos * positions[j, 1]
        nx = cos * normals[j, 0] - sin * normals[j, 1]
        nz = sin * normals[j, 0] + cos * normals[j, 1]
        torque += rx * fz[j] - rz * fx[j]
        fn = nx * fx[j] + nz * fz[j]
        ft = -nz * fx[j] + nx * fz[j]
        cones += [config.mu * fn - ft, config.mu * fn + ft]
        normal_forces.append(fn)
    eqs = ca.vertcat(
        ca.sum1(fx) - mass * xdd, ca.sum1(fz) - mass * (zdd + config.g), torque - inertia * phidd
    )
    cone = ca.vertcat(*cones)
    g = ca.vertcat(eqs, cone)
    weights = ca.DM(config.weights.ravel())
    if config.objective == "linear":
        f = ca.dot(weights, x)
    else:
        f = ca.dot(weights, x * x)
    n_g = 3 + 2 * k
    lbg = np.zeros(n_g)
    ubg = np.concatenate([np.zeros(3), np.full(2 * k, np.inf)])
    torque_free = _torque_free(config)
    if torque_free:
        lbg[2], ubg[2] = -np.inf, np.inf
    lbx = np.full(2 * k, -config.f_max)
    ubx = np.full(2 * k, config.f_max)

    # Certificate evaluated on the solver's output, in C for the compiled path
    # (the same formulas as _violation and _kkt_violation; the tests compare them).
    lam_x = ca.SX.sym("lam_x", 2 * k)
    lam_g = ca.SX.sym("lam_g", n_g)
    f_max = config.f_max
    feas = ca.mmax(
        ca.vertcat(
            ca.fabs(eqs),
            -cone,
            -ca.vertcat(*normal_forces),
            ca.fabs(x) - f_max,
            0,
        )
    )
    grad = ca.gradient(f, x)
    scale = 1 + ca.mmax(ca.fabs(grad))
    lam_used = ca.vertcat(lam_g[:2], 0, lam_g[3:]) if torque_free else lam_g
    stat = ca.mmax(ca.fabs(grad + ca.mtimes(ca.jacobian(g, x).T, lam_used) + lam_x)) / scale
    lam_cone = lam_g[3:]
    sign = ca.mmax(ca.vertcat(ca.fmax(lam_cone, 0), 0)) / scale
    comp = ca.mmax(
        ca.vertcat(
            ca.fabs(lam_cone) * ca.fmax(cone, 0),
            ca.fmax(lam_x, 0) * (f_max - x),
            ca.fmax(-lam_x, 0) * (x + f_max),
        )
    ) / (scale * (1 + f_max))
    kkt = ca.fmax(stat, ca.fmax(sign, comp))
    check = ca.Function("force_check", [x, lam_x, lam_g, p], [feas, kkt])
    return _Problem({"x": x, "p": p, "f": f, "g": g}, lbx, ubx, lbg, ubg, check)


def _sqp_options(config: ForceDistributionConfig) -> dict[str, Any]:
    opts: dict[str, Any] = {
        "qpsol": "qrqp",
        "print_time": False,
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
        "error_on_fail": False,
        "qpsol_options": {
            "print_iter": False,
            "print_header": False,
            "print_info": False,
            "error_on_fail": False,
        },
    }
    if config.objective == "linear":
        # The Hessian is zero. qrqp with H = 0 returns non-optimal vertices on about
        # half of the demands (measured); with H = margin * I the step is limited by
        # the constraints and lands on the LP vertex, with multipliers off by about
        # margin * |step|. CasADi's default margin 1e-7 leaves du_inf above
        # sqpmethod's tol_du (1e-6) on some demands, and 1e-9 multipliers that miss
        # the 1e-8 KKT check; 1e-12 passed every check on 1,000 random and 2,000
        # trajectory demands.
        opts["convexify_strategy"] = "regularize"
        opts["convexify_margin"] = _LP_CONVEXIFY_MARGIN
    return opts


#: The compiled solve's sqpmethod without what it does not need: the parameter sensitivities ``lam_p`` (an extra
#: derivative evaluation at the end; the block uses x, lam_x, lam_g only) and the line search (the problem is a QP:
#: the full step of the first iteration is the optimum, and the line search accepted it with t = 1 on every
#: step of the paper run, measured; its candidate evaluation costs a function call per iteration).
_COMPILED_SQP_OPTIONS: dict[str, Any] = {"calc_lam_p": False, "max_iter_ls": 0}

_IPOPT_OPTIONS: dict[str, Any] = {
    "print_time": False,
    "error_on_fail": False,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-10,
    "ipopt.bound_relax_factor": 0.0,
    "ipopt.hessian_constant": "yes",
    "ipopt.jac_c_constant": "yes",
    "ipopt.jac_d_constant": "yes",
}


# -- solver back ends ----------------------------------------------------------------


class _NlpsolBackend:
    """``nlpsol`` called from Python (methods 'sqp' and 'ipopt').

    The solver is called positionally with preallocated ``DM`` arguments (keyword
    calls with numpy arrays cost several times more). The warm start is the last
    optimal ``x`` only: passing its multipliers too makes qrqp start from the old
    active set, and from there it stalls on about 5 % of unrelated demands
    (measured on the paper grasp); the multiplier guesses stay zero.
    """

    def __init__(self, config: ForceDistributionConfig, problem: _Problem, method: str) -> None:
        self.config = config
        self.problem = problem
        self.constants = _Constants.of(config)
        if method == "sqp":
            self.solver = ca.nlpsol("force_sqp", "sqpmethod", problem.nlp, _sqp_options(config))
        else:
            self.solver = ca.nlpsol("force_ipopt", "ipopt", problem.nlp, _IPOPT_OPTIONS)
        # nlpsol inputs: x0, p, lbx, ubx, lbg, ubg, lam_x0 (zero), lam_g0 (zero)
        self._args = [ca.DM.zeros(problem.n_x), ca.DM.zeros(N_PARAMS)] + [
            ca.DM(v) for v in (problem.lbx, problem.ubx, problem.lbg, problem.ubg)
        ] + [ca.DM.zeros(problem.n_x), ca.DM.zeros(problem.n_g)]
        self.reset()

    def reset(self) -> None:
        self._warm = False
        self._args[0] = ca.DM.zeros(self.problem.n_x)

    def solve(self, params: np.ndarray | tuple[float, ...]) -> tuple[np.ndarray, Status]:
        params = tuple(float(v) for v in params)
        self._args[1] = ca.DM(params)
        was_warm = self._warm
        x, status = self._attempt(params)
        if status is not Status.OPTIMAL and was_warm:
            self.reset()  # safety net: retry from x0 = 0
            x, status = self._attempt(params)
        return x, status

    def _attempt(self, params: tuple[float, ...]) -> tuple[np.ndarray, Status]:
        """One solve from the current warm start; updates or clears the warm start."""
        args = self._args
        try:
            res = self.solver.call(args)  # x, f, g, lam_x, lam_g, lam_p
        except RuntimeError:
            self.reset()
            return np.zeros(self.problem.n_x), Status.FAILED
        success = bool(self.solver.stats().get("success", False))
        x, lam_x, lam_g = res[0].nonzeros(), res[3].nonzeros(), res[4].nonzeros()
        c, tol = self.constants, self.config
        feas = _violation(c, x, params)
        if not all(math.isfinite(v) for v in (*lam_x, *lam_g)) or math.isnan(feas):
            status = Status.FAILED
        elif feas > tol.feas_tol:
            status = Status.INFEASIBLE
        elif success and _kkt_violation(c, x, lam_x, lam_g, params[0]) <= tol.opt_tol:
            status = Status.OPTIMAL
        else:
            status = Status.FAILED
        if status is Status.OPTIMAL and tol.warm_start:
            args[0] = res[0]  # primal only: see the class docstring
            self._warm = True
        else:
            self.reset()
        if math.isnan(feas):
            return np.zeros(self.problem.n_x), status
        return np.array(x), status


def compiled_solve_function(config: ForceDistributionConfig, problem: _Problem | None = None,
                            solver: ca.Function | None = None) -> ca.Function:
    """One certified solve: ``z = [p, x0, lam_x0, lam_g0] -> w = [x, lam_x, lam_g, feas, kkt, total]``.

    ``p`` is the solver parameter vector ``(phi, xdd, zdd, phidd, m, J)``,
    ``x0, lam_x0, lam_g0`` the start; ``feas`` and ``kkt`` are the certificate of
    ``_Problem.check`` and ``total`` the sum of the absolute values of the rest
    (finite iff all of it is finite).
    """
    pb = _build_problem(config) if problem is None else problem
    if solver is None:
        solver = ca.nlpsol("force_sqp", "sqpmethod", pb.nlp, {**_sqp_options(config), **_COMPILED_SQP_OPTIONS})
    nx, ng = pb.n_x, pb.n_g
    z = ca.MX.sym("z", N_PARAMS + 2 * nx + ng)
    p, x0 = z[:N_PARAMS], z[N_PARAMS:N_PARAMS + nx]
    lam_x0, lam_g0 = z[N_PARAMS + nx:N_PARAMS + 2 * nx], z[N_PARAMS + 2 * nx:]
    sol = solver(x0=x0, p=p, lbx=pb.lbx, ubx=pb.ubx, lbg=pb.lbg, ubg=pb.ubg, lam_x0=lam_x0, lam_g0=lam_g0)
    feas, kkt = pb.check(sol["x"], sol["lam_x"], sol["lam_g"], p)
    body = ca.vertcat(sol["x"], sol["lam_x"], sol["lam_g"], feas, kkt)
    total = ca.sum1(ca.fabs(body))
    name = f"force_solve_k{config.n_contacts}_{config.objective}"
    return ca.Function(name, [z], [ca.vertcat(body, total)], ["z"], ["w"])


def closed_form_applies(config: ForceDistributionConfig) -> bool:
    """Whether :func:`closed_form_solve_function` solves ``config``: two distinct contacts, the quadratic index."""
    return config.n_contacts == 2 and config.objective == "quadratic" and not _torque_free(config)


def closed_form_solve_function(config: ForceDistributionConfig, problem: _Problem | None = None) -> ca.Function:
    """The solve of :func:`compiled_solve_function` for two contacts and the quadratic index, in closed form.

    The three equalities leave one free direction ``N`` of the four forces
    (the squeeze between the contacts): ``F = F_p + N z`` with ``F_p`` the
    weighted least-norm solution of the equalities, which is also the optimum
    without inequalities (``N^T W F_p = 0``, so the index is ``f(F_p) + z^2
    N^T W N``). Each inequality ``a . F >= b`` bounds ``z`` from one side; the
    optimum is ``z = 0`` clipped to the interval of the bounds, the multiplier of
    the bound it meets from ``N``'s component of the stationarity and those of
    the equalities from the rest, in CasADi's convention (``grad f + J^T lam_g +
    lam_x = 0``). The same certificate as the iterative solve follows, so a
    point it does not certify (an empty interval: an infeasible demand; a tie;
    a constraint that ``z`` does not move) is known as such, and
    :func:`compiled_step_function` then solves with sqpmethod + qrqp as before.
    The start ``x0, lam_x0, lam_g0`` in ``z`` is not read.
    """
    if not closed_form_applies(config):
        raise ConfigError(f"closed_form_solve_function: expected two distinct contacts and the quadratic index, "
                          f"got n_contacts={config.n_contacts}, objective={config.objective!r}")
    pb = _build_problem(config) if problem is None else problem
    nx, ng = pb.n_x, pb.n_g
    z = ca.SX.sym("z", N_PARAMS + 2 * nx + ng)
    p = z[:N_PARAMS]
    phi, xdd, zdd, phidd, mass, inertia = (p[i] for i in range(N_PARAMS))
    cos, sin = ca.cos(phi), ca.sin(phi)
    positions, normals, mu, f_max = config.positions, config.normals, config.mu, config.f_max
    w = ca.DM(config.weights.ravel())
    rows = [[1, 0, 1, 0], [0, 1, 0, 1], []]
    cones = []  # the gradients of the four cone rows, in the order of g (after the three equalities)
    for j in range(2):
        rx = cos * positions[j, 0] - sin * positions[j, 1]
        rz = sin * positions[j, 0] + cos * positions[j, 1]
        nx_, nz_ = cos * normals[j, 0] - sin * normals[j, 1], sin * normals[j, 0] + cos * normals[j, 1]
        rows[2] += [-rz, rx]
        for sign in (-1, 1):  # mu F.N - F.T, mu F.N + F.T (the order of _build_problem); T = (-nz, nx)
            grad = [0, 0, 0, 0]
            grad[2 * j], grad[2 * j + 1] = mu * nx_ + sign * -nz_, mu * nz_ + sign * nx_
            cones.append(ca.vertcat(*grad))
    e_mat = ca.vertcat(*[ca.horzcat(*row) for row in rows])
    b = ca.vertcat(mass * xdd, mass * (zdd + config.g), inertia * phidd)
    e_w = e_mat / ca.repmat(w.T, 3, 1)  # E W^-1
    f_p = e_w.T @ ca.solve(e_w @ e_mat.T, b)
    null = ca.vertcat(*[(-1) ** i * ca.det(e_mat[:, [c for c in range(4) if c != i]]) for i in range(4)])
    # Every inequality as (gradient a, lower bound, where its multiplier goes): a . F >= bound.
    ineqs = [(a, 0.0, ("g", 3 + i)) for i, a in enumerate(cones)]
    for i in range(nx):
        unit = ca.DM.zeros(nx)
        unit[i] = 1
        ineqs += [(-unit, -f_max, ("x", i)), (unit, -f_max, ("x", i))]
    lo, hi = -ca.inf, ca.inf
    limits = []
    for a, bound, _target in ineqs:
        a_n = ca.dot(a, null)
        limit = (bound - ca.dot(a, f_p)) / ca.if_else(a_n == 0, 1, a_n)
        limits.append((a_n, limit))
        lo = ca.if_else(a_n > 0, ca.fmax(lo, limit), lo)
        hi = ca.if_else(a_n < 0, ca.fmin(hi, limit), hi)
    z_opt = ca.fmin(ca.fmax(0, lo), hi)
    x = f_p + null * z_opt
    grad_f = 2 * w * x
    lam_x, lam_g = [ca.SX(0)] * nx, [ca.SX(0)] * ng
    taken = ca.SX(0)  # one multiplier for the bound z meets (the first of a tie)
    constraint_force = ca.SX.zeros(nx)
    n_grad = ca.dot(null, grad_f)
    for (a, _bound, (kind, i)), (a_n, limit) in zip(ineqs, limits, strict=True):
        meets = ca.logic_and(ca.logic_not(taken), ca.logic_or(ca.logic_and(a_n > 0, z_opt > 0),
                                                                ca.logic_and(a_n < 0, z_opt < 0)))
        meets = ca.logic_and(meets, z_opt == limit)
        mult = ca.if_else(meets, -n_grad / ca.if_else(a_n == 0, 1, a_n), 0)
        taken = ca.logic_or(taken, meets)
        constraint_force += mult * a
        if kind == "g":
            lam_g[i] = mult
        else:
            lam_x[i] += mult * a[i]
    lam_eq = -ca.solve(e_mat @ e_mat.T, e_mat @ (grad_f + constraint_force))
    lam_g[:3] = [lam_eq[0], lam_eq[1], lam_eq[2]]
    lam_x, lam_g = ca.vertcat(*lam_x), ca.vertcat(*lam_g)
    feas, kkt = pb.check(x, lam_x, lam_g, p)
    body = ca.vertcat(x, lam_x, lam_g, feas, kkt)
    name = f"force_closed_form_k{config.n_contacts}_{config.objective}"
    return ca.Function(name, [z], [ca.vertcat(body, ca.sum1(ca.fabs(body)))], ["z"], ["w"], {"cse": True})


@functools.lru_cache(maxsize=8)
def _step_function_of(config: ForceDistributionConfig) -> ca.Function:
    """:func:`compiled_step_function` of ``config`` (and its problem), built once per process and configuration.

    Building its expressions takes longer than loading the compiled library (35 of the 90 ms of a
    scenario's assembly, measured): a second block of the same configuration (the conventional
    baseline, a sweep's other worker thread) takes the same Function, which nothing modifies.
    """
    return compiled_step_function(config, _build_problem(config))


def warm_state_size(problem: _Problem) -> int:
    """Length of the warm-start state of :func:`compiled_step_function`: ``x, lam_x, lam_g, is_warm``."""
    return 2 * problem.n_x + problem.n_g + 1


def _classify(w: Any, i_feas: int, feas_tol: Any, opt_tol: Any) -> Any:
    """The :class:`Status` code of one solve from its certificate: 0 optimal, 1 infeasible, 2 failed."""
    feas, kkt, total = w[i_feas], w[i_feas + 1], w[i_feas + 2]
    return ca.if_else(total < ca.inf, ca.if_else(feas > feas_tol, 1, ca.if_else(kkt <= opt_tol, 0, 2)), 2)


def compiled_step_function(config: ForceDistributionConfig, problem: _Problem | None = None,
                           retry: bool = False) -> ca.Function:
    """One solve of the ``'compiled'`` force distribution: ``(p, s, tol) -> (y, s_next)``, all of it in C.

    ``p`` is the demand ``(phi, xdd, zdd, phidd, m, J)``, ``s`` the warm start
    (the last optimum's ``x``, ``lam_x``, ``lam_g``, and ``is_warm``; zeros: a cold
    start), ``tol = (feas_tol, opt_tol)``. ``y = [forces, status]`` and
    ``s_next`` as in the module docstring: the state keeps an optimum only (when
    ``config.warm_start``), non-finite forces of a failed solve are zeros.

    Where :func:`closed_form_applies`, the closed-form solve comes first and the
    iterative one runs (in a generated conditional) only when the certificate
    rejects the closed form's point: on the paper trajectory the step then takes
    0.7 instead of 3.3 us (measured), with the forces of the iterative solve to
    1.5e-13 N.

    A warm solve that is not optimal is retried once from zero: by the caller
    (the Python block: only then, so the common step costs one solve), or, with
    ``retry=True``, inside the function (the block FMU, ``fmu_plant/block_force.py``:
    the generated conditional costs about 2.6 us per call even when not taken,
    measured).

    The warm start carries the multipliers: qrqp then starts from the previous
    active set, which on the paper's trajectory saves a third of the solve
    (5.8 -> 3.9 us, measured); where that stalls (unrelated demands, degenerate
    optima: see the notes above) the certificate fails and the cold retry solves it.
    """
    pb = _build_problem(config) if problem is None else problem
    solve = compiled_solve_function(config, pb)
    nx, ng = pb.n_x, pb.n_g
    n_s = warm_state_size(pb)
    i_feas = 2 * nx + ng
    p = ca.MX.sym("p", N_PARAMS)
    s = ca.MX.sym("s", n_s)
    tol = ca.MX.sym("tol", 2)
    # A non-finite demand fails (the solver's C may drop a NaN, e.g. in fmax, and certify a wrong point).
    demand_finite = ca.sum1(ca.fabs(p)) < ca.inf
    start = ca.vertcat(p, s[:n_s - 1])
    if closed_form_applies(config):
        closed = closed_form_solve_function(config, pb)(start)
        certified = ca.logic_and(demand_finite, _classify(closed, i_feas, tol[0], tol[1]) == 0)
        w = ca.if_else(certified, closed, solve(start), True)
    else:
        w = solve(start)
    if retry:
        st1 = ca.if_else(demand_finite, _classify(w, i_feas, tol[0], tol[1]), 2)
        again = ca.logic_and(ca.logic_and(st1 != 0, s[n_s - 1] != 0), demand_finite)
        w = ca.if_else(again, solve(ca.vertcat(p, ca.DM.zeros(n_s - 1))), w, True)
    st = ca.if_else(demand_finite, _classify(w, i_feas, tol[0], tol[1]), 2)
    sol = w[:nx]
    finite = ca.sum1(ca.fabs(sol)) < ca.inf
    forces = ca.if_else(ca.logic_and(st == 2, ca.logic_not(finite)), ca.DM.zeros(nx), sol)
    if config.warm_start:
        s_next = ca.if_else(st == 0, ca.vertcat(w[:i_feas], 1), ca.DM.zeros(n_s))
    else:
        s_next = ca.DM.zeros(n_s)
    name = f"force_step_k{config.n_contacts}_{config.objective}" + ("_retry" if retry else "")
    return ca.Function(name, [p, s, tol], [ca.vertcat(forces, st), s_next], ["p", "s", "tol"], ["y", "s_next"])


_FROM_STEP = object()  # ForceDistribution._last: the status is the fast path's output


#: :meth:`_CompiledBackend.step` and :meth:`ForceDistribution.step` in C, beside the compiled solve
#: (``NAME``): the block's native steps, at the nominal mass (``force_step``: the inputs are the demand)
#: and with the mass as an input (``force_mass_step``: the demand is made of the inputs as in Python).
#: Codes: 1 a non-finite demand (of a failed solve), 2 the call failed, 3 a bad mass, 4 not a Status.
_NATIVE_C = """
typedef struct {
    const NAME_context *c;
    double *s;
    const double *s_next, *y;
    double *demand;
    long long n_s, n_y, n_demand;
    const double *inputs;  /* force_mass_step: phi_f, the three accelerations, the mass */
    double length2, inertia;  /* the object's length squared, its inertia if configured (else NaN) */
    long long status;  /* of the failed call (code 2) */
} NAME_force;

CASADI_SYMBOL_EXPORT int NAME_force_step(NAME_force *b, double t) {
    (void)t;
    double warm = b->s[b->n_s - 1];
    if ((b->status = NAME_call(b->c)) != 0) return 2;
    for (long long i = 0; i < b->n_s; ++i) b->s[i] = b->s_next[i];
    if (b->y[b->n_y - 1] != 0.0 && warm != 0.0) { /* a warm solve that failed: once more from zero */
        if ((b->status = NAME_call(b->c)) != 0) return 2;
        for (long long i = 0; i < b->n_s; ++i) b->s[i] = b->s_next[i];
    }
    if (b->y[b->n_y - 1] != 0.0)
        for (long long i = 0; i < b->n_demand; ++i)
            if (!isfinite(b->demand[i])) return 1;
    return 0;
}

CASADI_SYMBOL_EXPORT int NAME_force_mass_step(NAME_force *b, double t) {
    const double *u = b->inputs;
    for (long long i = 0; i < 4; ++i)
        if (!isfinite(u[i])) return 1;
    double mass = u[4];
    if (!(isfinite(mass) && mass > 0.0)) return 3;
    for (long long i = 0; i < 4; ++i) b->demand[i] = u[i];
    b->demand[4] = mass;
    b->demand[5] = isnan(b->inertia) ? mass * b->length2 / 12.0 : b->inertia;
    int rc = NAME_force_step(b, t);
    if (rc != 0) return rc;
    double code = b->y[b->n_y - 1];
    return code == 0.0 || code == 1.0 || code == 2.0 ? 0 : 4;
}
"""

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


class _NativeState(ctypes.Structure):
    """``NAME_force`` of :data:`_NATIVE_C`."""

    _fields_ = [("c", ctypes.c_void_p), ("s", _DOUBLE_P), ("s_next", _DOUBLE_P), ("y", _DOUBLE_P),
                ("demand", _DOUBLE_P), ("n_s", ctypes.c_longlong), ("n_y", ctypes.c_longlong),
                ("n_demand", ctypes.c_longlong), ("inputs", _DOUBLE_P), ("length2", ctypes.c_double),
                ("inertia", ctypes.c_double), ("status", ctypes.c_longlong)]


class _CompiledBackend:
    """:func:`compiled_step_function` generated to C and called via ctypes: one call per solve (two on a retry).

    The demand, the warm state and the tolerances are the compiled function's
    own input buffers (the block's inputs are gathered straight into the
    demand), the forces and the status its output buffer.
    """

    def __init__(self, config: ForceDistributionConfig, problem: _Problem) -> None:
        self.config = config
        self.problem = problem
        self.n_x = problem.n_x
        self.interpreted = _step_function_of(config)
        self.fast = compile_function(self.interpreted, _NATIVE_C)
        # 1-D views of the (n, 1) Fortran-ordered ctypes buffers
        self.demand, s, tol = (b.reshape(-1) for b in self.fast.input_buffers)
        self.y, s_next = (b.reshape(-1) for b in self.fast.output_buffers)
        views = [(self.demand, 0), (s, 1), (tol, 2)]
        if not all(np.shares_memory(v, self.fast.input_buffers[i]) for v, i in views) or not np.shares_memory(
                self.y, self.fast.output_buffers[0]):
            raise RuntimeError("force_distribution: expected contiguous compiled buffers")
        self._s, self._s_next = s, s_next
        tol[:] = (config.feas_tol, config.opt_tol)
        self._call = self.fast.call
        self.reset()

    def reset(self) -> None:
        self._s[:] = 0.0

    def step(self) -> float:
        """Solve for the demand in :attr:`demand`; the forces and status are in :attr:`y`. Returns the status code.

        A warm solve that is not optimal is retried once from zero (its ``s_next`` is the cold start).
        """
        s = self._s
        was_warm = s[-1]
        self._call()
        s[:] = self._s_next
        code = self.y[-1]
        if code != 0.0 and was_warm:
            self._call()
            s[:] = self._s_next
            code = self.y[-1]
        return code

    def native_state(self, inputs: np.ndarray | None = None) -> _NativeState:
        """The state of the native steps (:data:`_NATIVE_C`); ``inputs``: the block's, for ``force_mass_step``."""
        config = self.config
        inertia = math.nan if config.inertia is None else float(config.inertia)
        return _NativeState(self.fast.context_address,
                            *(b.ctypes.data_as(_DOUBLE_P) for b in (self._s, self._s_next, self.y, self.demand)),
                            len(self._s), len(self.y), 4, None if inputs is None else inputs.ctypes.data_as(_DOUBLE_P),
                            config.object_length**2, inertia)

    def solve(self, params: np.ndarray | tuple[float, ...]) -> tuple[np.ndarray, Status]:
        """Solve for ``params``; the forces are a view of the output buffer (valid until the next solve)."""
        self.demand[:] = params
        code = self.step()
        return self.y[:-1], Status(int(code))


# -- the block -------------------------------------------------------------------------


class ForceDistribution(Block):
    """Upper-level coordinator: desired object motion -> optimal contact forces.

    A memoryless :class:`~controllers.block.Block` named ``'force'``.

    Inputs: ``object.phi_d`` (rad), ``object.ddx_d``, ``object.ddz_d``
    (m/s^2), ``object.ddphi_d`` (rad/s^2). Outputs: ``arm{j}.F_d.x``,
    ``arm{j}.F_d.z`` (N) for ``j = 1..k``, then ``force.status`` (0 optimal,
    1 infeasible, 2 failed; see :class:`Status`).

    Parameters
    ----------
    config : ForceDistributionConfig, optional
        Problem and solver settings; the paper defaults if omitted.
    mass_input : bool, optional
        Add a fifth input ``object.mass_estimate`` (kg): each step then solves
        for that mass (and, unless ``config.inertia`` is set, ``J = m L^2 / 12``)
        instead of :attr:`mass`, e.g. from a
        :class:`~controllers.load_estimation.LoadEstimator`.

    Notes
    -----
    The solver is built once here (for ``'compiled'``: generated to C and
    compiled into the build cache, about 1 s the first time). The mass used by
    :meth:`step` is :attr:`mass` (the nominal mass initially); assign it to
    follow a mass estimate. The solver keeps the last optimum as a warm start:
    :meth:`reset` clears it.
    """

    name = "force"
    dt = None

    def __init__(self, config: ForceDistributionConfig | None = None, *, mass_input: bool = False) -> None:
        if config is None:
            config = ForceDistributionConfig()
        if not isinstance(config, ForceDistributionConfig):
            raise TypeError(
                f"ForceDistribution: expected a ForceDistributionConfig, got {type(config).__name__}"
            )
        self.config = config
        k = config.n_contacts
        self.n_contacts = k
        if not isinstance(mass_input, bool):
            raise TypeError(f"ForceDistribution: mass_input expected a bool, got {mass_input!r}")
        self.mass_input = mass_input
        self.inputs = (*INPUTS, MASS_INPUT) if mass_input else INPUTS
        self.outputs = force_output_names(k)
        self.units = dict(zip(INPUTS, _INPUT_UNITS, strict=True))
        if mass_input:
            self.units[MASS_INPUT] = "kg"
        self.units.update({name: "N" for name in self.outputs[:-1]})
        self.units["force.status"] = "1"
        self.problem = _build_problem(config)
        if config.method == "compiled":
            self._backend: _NlpsolBackend | _CompiledBackend = _CompiledBackend(
                config, self.problem
            )
        else:
            self._backend = _NlpsolBackend(config, self.problem, config.method)
        self._mass = config.mass
        self._inertia = config.inertia_for(config.mass)
        self._y = np.zeros(2 * k + 1)
        self._in_shape = (len(self.inputs),)
        self._last: Status | object | None = None
        # The compiled path at the configured mass: the master gathers the four inputs into the demand.
        self._fast_inputs = None
        self._mass_inputs = np.zeros(len(self.inputs)) if mass_input else None  # gathered here by the master
        if isinstance(self._backend, _CompiledBackend) and not mass_input:
            self._fast_inputs = self._backend.demand[:4]
            self._backend.demand[4:] = (self._mass, self._inertia)

    # -- mass -------------------------------------------------------------------
    @property
    def mass(self) -> float:
        """Object mass (kg) used by :meth:`step` and by :meth:`solve` without ``mass``."""
        return self._mass

    @mass.setter
    def mass(self, value: float) -> None:
        self._mass = self._check_mass(value)
        self._inertia = self.config.inertia_for(self._mass)
        self._restore_demand()

    @staticmethod
    def _check_mass(value: object) -> float:
        try:
            mass = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise SignalError(f"force: mass expected a finite number > 0, got {value!r}") from None
        if not (math.isfinite(mass) and mass > 0.0):
            raise SignalError(f"force: mass expected a finite number > 0, got {value!r}")
        return mass

    # -- plain-Python API ---------------------------------------------------------
    def solve(
        self,
        phi: float,
        acc: np.ndarray | tuple[float, float, float],
        mass: float | None = None,
        inertia: float | None = None,
    ) -> tuple[np.ndarray, Status]:
        """Optimal contact forces for one desired object motion.

        Parameters
        ----------
        phi : float
            Object angle (rad).
        acc : array_like, shape (3,)
            Desired ``(xdd, zdd, phidd)`` (m/s^2, m/s^2, rad/s^2).
        mass : float, optional
            Object mass (kg); :attr:`mass` if omitted.
        inertia : float, optional
            Object inertia (kg m^2); if omitted, ``config.inertia`` or, when
            that is ``None``, ``mass L^2 / 12``.

        Returns
        -------
        forces : ndarray, shape (k, 2)
            Row ``j`` is ``(F_x^j, F_z^j)`` (N, inertial frame, on the object).
            Only meaningful when ``status`` is ``Status.OPTIMAL``.
        status : Status
        """
        phi_f, xdd, zdd, phidd = self._demand(phi, acc)
        if mass is None:
            m, j_default = self._mass, self._inertia
        else:
            m = self._check_mass(mass)
            j_default = self.config.inertia_for(m)
        inertia_f = j_default if inertia is None else self._check_inertia(inertia)
        x, status = self._backend.solve((phi_f, xdd, zdd, phidd, m, inertia_f))
        self._restore_demand()
        self._last = status
        return x.reshape(self.n_contacts, 2).copy(), status

    def _restore_demand(self) -> None:
        """After a :meth:`solve` for another mass: the fast path's demand at :attr:`mass` again."""
        if self._fast_inputs is not None:
            self._backend.demand[4:] = (self._mass, self._inertia)

    @staticmethod
    def _demand(phi: object, acc: object) -> tuple[float, float, float, float]:
        """Validated ``(phi, xdd, zdd, phidd)`` (a fast path for plain numbers)."""
        try:
            if np.shape(acc) == (3,):
                phi_f = float(phi)  # type: ignore[arg-type]
                xdd, zdd, phidd = (float(a) for a in acc)  # type: ignore[union-attr]
                if (math.isfinite(phi_f) and math.isfinite(xdd) and math.isfinite(zdd)
                        and math.isfinite(phidd)):
                    return phi_f, xdd, zdd, phidd
        except (TypeError, ValueError):
            pass
        # slow path: a named error from check_vector (or a value that passes it)
        phi_f = float(check_vector("phi", phi, ()))
        xdd, zdd, phidd = check_vector("acc", acc, 3).tolist()
        return phi_f, xdd, zdd, phidd

    @staticmethod
    def _check_inertia(value: object) -> float:
        try:
            inertia = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise SignalError(
                f"force: inertia expected a finite number > 0, got {value!r}"
            ) from None
        if not (math.isfinite(inertia) and inertia > 0.0):
            raise SignalError(f"force: inertia expected a finite number > 0, got {value!r}")
        return inertia

    # -- block interface ----------------------------------------------------------
    @property
    def input_buffer(self) -> np.ndarray | None:
        """Where the master gathers the inputs: the compiled solver's own demand (no copy per step)."""
        return self._fast_inputs if self._fast_inputs is not None else self._mass_inputs

    def step(self, t: float, u: np.ndarray) -> np.ndarray:
        """Outputs ``[F_x^1, F_z^1, ..., F_z^k, status]`` for inputs ``u`` (reused buffer)."""
        if not isinstance(u, np.ndarray) or u.shape != self._in_shape:
            u = np.asarray(u, dtype=float)
            if u.shape != self._in_shape:
                raise SignalError(f"force: expected inputs of shape {self._in_shape}, got {u.shape}")
        backend = self._backend
        if self._fast_inputs is not None:  # compiled, the nominal mass: u is (a copy into) the demand
            if u is not self._fast_inputs:
                self._fast_inputs[:] = u
            if backend.step() != 0.0:
                self._check_finite(u)  # a non-finite demand is the caller's error, not a failed solve
            self._last = _FROM_STEP
            return backend.y
        values = u.tolist()
        self._check_finite(u)
        if self.mass_input:  # this step only: :attr:`mass` keeps the configured value
            mass = self._check_mass(values[4])
            inertia = self.config.inertia_for(mass)
        else:
            mass, inertia = self._mass, self._inertia
        x, status = backend.solve((*values[:4], mass, inertia))
        self._last = status
        y = self._y
        y[:-1] = x
        y[-1] = status  # an IntEnum: its code
        return y

    def native_step(self) -> NativeStep | None:
        """The compiled solve as a native step (the interpreted backends have none)."""
        backend = self._backend
        if not isinstance(backend, _CompiledBackend):
            return None
        nominal = self._fast_inputs is not None
        inputs = self._fast_inputs if nominal else self._mass_inputs
        state = backend.native_state(None if nominal else inputs)

        def sync() -> None:
            self._last = _FROM_STEP

        def explain(t: float, code: int) -> NoReturn:
            sync()
            if code == 1:
                self._check_finite(inputs)
            if code == 3:
                self._check_mass(inputs.tolist()[4])  # a Python float, as the Python step passes it
            if code == 4:
                Status(int(backend.y[-1]))  # raises, as the Python step does
            backend.fast.raise_status(state.status if code == 2 else code)

        function = backend.fast.symbol("force_step" if nominal else "force_mass_step")
        return NativeStep(function, ctypes.addressof(state), inputs, backend.y, explain, sync,
                          keep=(backend.fast, state))

    @staticmethod
    def _check_finite(u: np.ndarray) -> None:
        if not all(math.isfinite(v) for v in u.tolist()[:4]):
            raise SignalError(f"force: expected finite inputs, got {u}")

    @property
    def last_status(self) -> Status | None:
        """Status of the last :meth:`step` or :meth:`solve` (None after :meth:`reset`)."""
        if self._last is _FROM_STEP:  # the fast path leaves the status in the output buffer only
            return Status(int(self._backend.y[-1]))
        return self._last

    def reset(self) -> None:
        """Clear the warm start (the block has no other state)."""
        self._backend.reset()
        self._last = None
