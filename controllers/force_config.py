"""The force distribution's configuration: the grasp, the limits, the index and the solver, validated.

:class:`ForceDistributionConfig` and what the problem (:mod:`controllers.force_solvers`),
its independent checks (:mod:`controllers.force_certificate`) and the block
(:mod:`controllers.force_distribution`) share: the block's signal names, the
solve's :class:`Status` and the paper's defaults.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any

import numpy as np

from controllers.load_estimation import MASS_SIGNAL
from fmu_plant.paper import FORCE_LIMIT_N, GRAVITY_M_S2, OBJECT_LENGTH_M, OBJECT_MASS_KG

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
        Solver path (see the docstring of :mod:`controllers.force_distribution`).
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
