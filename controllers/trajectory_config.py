"""The trajectory's configuration: the ellipse of the object, the grasp, the arms and the IK's gains, validated.

:class:`TrajectoryConfig` of :mod:`controllers.trajectory` (the block, and the
equations in its docstring), with the errors its modules raise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from fmu_plant import paper

#: Object signals, in output order.
OBJECT_SIGNALS: tuple[str, ...] = (
    "object.x_d",
    "object.z_d",
    "object.phi_d",
    "object.dx_d",
    "object.dz_d",
    "object.dphi_d",
    "object.ddx_d",
    "object.ddz_d",
    "object.ddphi_d",
)
_OBJECT_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s", "m/s2", "m/s2", "rad/s2")

#: The paper's ellipse with the project's amplitude ``a`` (see the docstring of :mod:`controllers.trajectory`).
PAPER_SCENARIO_A_M = 0.03


class TrajectoryError(ValueError):
    """Base class of the errors raised by this module."""


class TrajectoryConfigError(TrajectoryError):
    """A configuration field has the wrong type, shape or value."""


class ReachError(TrajectoryError):
    """The desired tip path of an arm leaves the arm's reach."""


# ---------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------
def _fail(name: str, expected: str, got: object) -> TrajectoryConfigError:
    return TrajectoryConfigError(f"{name}: expected {expected}, got {got!r}")


def _check_int(name: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise _fail(name, f"an integer in {lo}..{hi}", value)
    if not lo <= int(value) <= hi:
        raise _fail(name, f"an integer in {lo}..{hi}", value)
    return int(value)


def _check_float(name: str, value: object, minimum: float | None = None,
                 strict: bool = False) -> float:
    bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum:g}"
    expected = f"a finite number{bound}"
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise _fail(name, expected, value)
    out = float(value)
    if not math.isfinite(out):
        raise _fail(name, expected, value)
    if minimum is not None and (out <= minimum if strict else out < minimum):
        raise _fail(name, expected, value)
    return out


def _check_array(name: str, value: object, shape: tuple[int, ...]) -> tuple[tuple[float, ...], ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise _fail(name, f"numbers of shape {shape}", value) from exc
    if arr.shape != shape:
        raise TrajectoryConfigError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise TrajectoryConfigError(f"{name}: expected finite values, got {arr.tolist()}")
    return tuple(tuple(float(v) for v in row) for row in arr)


def _default_q0(n_arms: int, n_segments: int) -> np.ndarray:
    """Table 3 for 2 x 7 arms; otherwise Table 3 resampled along each arm."""
    if n_arms == 2 and n_segments == paper.N_SEGMENTS:
        return paper.TABLE3_RAD.copy()
    q0 = np.zeros((n_arms, n_segments))
    for j in range(n_arms):
        src = paper.TABLE3_RAD[j % 2]
        q0[j] = np.interp(np.linspace(0, 1, n_segments), np.linspace(0, 1, src.size), src)
    return q0


def _default_contacts(n_arms: int, length: float) -> np.ndarray:
    """Object ends for two arms; in general evenly spaced along the object axis."""
    if n_arms == 1:
        return np.zeros((1, 2))
    return np.column_stack([np.linspace(-length / 2, length / 2, n_arms), np.zeros(n_arms)])


@dataclass(frozen=True)
class TrajectoryConfig:
    """Desired motion, arm geometry and IK settings (validated on construction).

    The defaults are the project's paper scenario (:meth:`paper_default`).
    Array fields are stored as tuples of tuples (the config is hashable); use
    :attr:`q0_array`, :attr:`contacts_array` and :func:`default_bases`.

    Parameters
    ----------
    x0, z0 : float
        Centre of the ellipse (m).
    a, b : float
        Horizontal and vertical semi-axes (m, >= 0). The paper's ``a = 0.3`` is
        out of reach (docstring of :mod:`controllers.trajectory`); the default is 0.03.
    omega : float
        Angular rate (rad/s, >= 0).
    t0 : float
        Phase as a time shift (s): the motion is evaluated at ``t - t0``.
    phi : float
        Constant desired orientation of the object (rad, 0 = horizontal).
    object_length : float
        Object length ``L`` (m, > 0); used for the default contacts.
    contacts : array_like or None
        Object-frame point held by each arm, shape ``(n_arms, 2)`` (m).
        ``None``: the ends ``(-L/2, 0)``, ``(+L/2, 0)`` for two arms, evenly
        spaced along the object axis otherwise (the centre for one arm).
    n_arms : int
        1 to 4.
    n_segments : int
        Elements per arm, 1 to 50.
    delta : float
        Element length (m, > 0).
    q0 : array_like or None
        Initial absolute angles, shape ``(n_arms, n_segments)`` (rad). ``None``:
        Table 3 for 2 x 7 arms, Table 3 resampled along each arm otherwise.
    bases : array_like or None
        Base positions, shape ``(n_arms, 2)`` (m). ``None``: the paper default,
        the bases that put the ``q0`` tips on the contact points at ``t = 0``
        (see :func:`default_bases`).
    kp : float
        Closed-loop IK gain ``K_p`` (1/s, >= 0); 0 is the paper's open loop.
    damping : float
        Damped-least-squares ``lambda`` (m, >= 0); 0 is the plain pseudo-inverse.
    null_gain : float
        Gain ``k_n`` (1/s, >= 0) of an optional null-space term pulling ``q_d``
        towards ``q0``; 0 (default) is the pure minimum-norm IK.
    posture_gain : float
        Gain ``k_s`` (1/s, >= 0) of the null-space posture term
        ``-k_s grad P(q)``, ``P = 1/2 sum_i (q_{i+1} - q_i)^2`` (the chain's
        bending): it keeps the arm smooth and the joint path cyclic; 0 (default) off.
    min_singular_value : float
        Singularity guard (m, >= 0): with the plain pseudo-inverse
        (``damping = 0``) the block and :func:`desired_joint_trajectory`
        raise :class:`TrajectoryError` when an arm's smallest Jacobian singular
        value drops below it (joint rates grow like 1/sigma). 0 disables it.
    substeps : int
        RK4 sub-steps per block step, 1 to 100.
    """

    x0: float = paper.ELLIPSE_PAPER["x0_m"]
    z0: float = paper.ELLIPSE_PAPER["z0_m"]
    a: float = PAPER_SCENARIO_A_M
    b: float = paper.ELLIPSE_PAPER["b_m"]
    omega: float = paper.ELLIPSE_PAPER["omega_rad_s"]
    t0: float = 0.0
    phi: float = 0.0
    object_length: float = paper.OBJECT_LENGTH_M
    contacts: Any = None
    n_arms: int = 2
    n_segments: int = paper.N_SEGMENTS
    delta: float = paper.SEGMENT_LENGTH_M
    q0: Any = None
    bases: Any = None
    kp: float = 10.0
    damping: float = 0.0
    null_gain: float = 0.0
    posture_gain: float = 0.0
    min_singular_value: float = 1e-4
    substeps: int = 1

    def __post_init__(self) -> None:
        put = object.__setattr__
        n_arms = _check_int("n_arms", self.n_arms, 1, 4)
        n_seg = _check_int("n_segments", self.n_segments, 1, 50)
        put(self, "n_arms", n_arms)
        put(self, "n_segments", n_seg)
        put(self, "substeps", _check_int("substeps", self.substeps, 1, 100))
        for name in ("x0", "z0", "t0", "phi"):
            put(self, name, _check_float(name, getattr(self, name)))
        for name in ("a", "b", "omega", "kp", "damping", "null_gain", "posture_gain", "min_singular_value"):
            put(self, name, _check_float(name, getattr(self, name), 0.0))
        for name in ("object_length", "delta"):
            put(self, name, _check_float(name, getattr(self, name), 0.0, strict=True))
        contacts = self.contacts
        if contacts is None:
            contacts = _default_contacts(n_arms, self.object_length)
        put(self, "contacts", _check_array("contacts", contacts, (n_arms, 2)))
        q0 = self.q0
        if q0 is None:
            q0 = _default_q0(n_arms, n_seg)
        put(self, "q0", _check_array("q0", q0, (n_arms, n_seg)))
        if self.bases is not None:
            put(self, "bases", _check_array("bases", self.bases, (n_arms, 2)))

    # -- constructors ----------------------------------------------------
    @classmethod
    def paper_default(cls, **overrides: Any) -> TrajectoryConfig:
        """The project's paper scenario: the paper's numbers with ``a = 0.03`` m.

        The paper's ``a = 0.3`` m is out of reach for any base placement (module
        docstring); ``a = 0.03`` m keeps TM2 within 0.4065 m of its 0.42 m
        length. ``overrides`` replace single fields, e.g. ``a=0.02``.
        """
        return cls.from_dict(dict(overrides))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrajectoryConfig:
        """Build from a mapping of field names; unknown keys are rejected by name."""
        if not isinstance(d, Mapping):
            raise TypeError(f"from_dict: expected a mapping, got {type(d).__name__}")
        known = {f.name for f in fields(cls) if f.init}
        unknown = sorted(str(k) for k in d if k not in known)
        if unknown:
            raise TrajectoryConfigError(
                f"unknown configuration keys {unknown}: expected a subset of {sorted(known)}"
            )
        return cls(**dict(d))

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain Python values (arrays as nested lists)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if not f.init:
                continue
            v = getattr(self, f.name)
            out[f.name] = [list(row) for row in v] if isinstance(v, tuple) else v
        return out

    # -- derived ---------------------------------------------------------
    @property
    def q0_array(self) -> np.ndarray:
        """Initial angles as an ``(n_arms, n_segments)`` array (a copy)."""
        return np.array(self.q0, dtype=float)

    @property
    def contacts_array(self) -> np.ndarray:
        """Contact points as an ``(n_arms, 2)`` array (a copy)."""
        return np.array(self.contacts, dtype=float)

    @property
    def arm_length(self) -> float:
        """``n_segments * delta`` (m)."""
        return self.n_segments * self.delta

    @property
    def period(self) -> float:
        """One cycle ``2 pi / omega`` (s); ``inf`` when ``omega = 0``."""
        return 2 * math.pi / self.omega if self.omega > 0 else math.inf
