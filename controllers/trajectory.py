"""Desired object motion and redundant inverse kinematics of the arms.

This block produces the reference signals of the lower-level controllers:
the desired pose of the object, the desired tip of every arm and the desired
joint trajectory ``q_d``, ``q_d'``, ``q_d''`` obtained by integrating the
redundant inverse kinematics (IK) from the Table 3 angles.

Desired motion
--------------
The object centre follows the ellipse of the paper's numerical section::

    x_d(t) = x0 + a sin(omega (t - t0)),    z_d(t) = z0 + b cos(omega (t - t0))

with a constant orientation ``phi_d`` (0 = horizontal). Arm ``j`` holds the
object point ``c_j`` (object frame; by default the ends ``(-L/2, 0)`` for TM1
and ``(+L/2, 0)`` for TM2), so its desired tip is
``w_j(t) = (x_d, z_d) + R(phi_d) c_j``, with exact first and second time
derivatives (``phi_d`` is constant, so ``w_j' = (x_d', z_d')``).

Inverse kinematics
------------------
With absolute angles the tip is ``f(q) = base + delta * sum_i (cos q_i, sin q_i)``
and the Jacobian ``J`` (2 x n) has columns ``delta * (-sin q_i, cos q_i)``.
The paper writes ``q_d' = (J^T J)^-1 J^T w'``, but ``J^T J`` (n x n, rank 2)
is singular for a redundant arm (reading notes, slip 1). This module uses the
right pseudo-inverse (minimum-norm joint rates), optionally damped::

    q_d' = J^T (J J^T + lambda^2 I)^-1 (w' + K_p (w - f(q_d)))

``lambda`` (``damping``) defaults to 0, the plain pseudo-inverse. ``K_p``
(``kp``, default 10 1/s) closes the IK loop: with the plain pseudo-inverse the
tip error ``e = w - f(q_d)`` obeys ``e' = -K_p e``, so an initial mismatch
(bases given by the user), integration error and the bias of damped least
squares decay instead of accumulating; ``K_p = 0`` is the paper's open-loop
integration. ``K_p = 10`` is small against the 1 ms RK4 step
(``K_p h = 0.01``; ``K_p h < 1`` is enforced) and a decade above ``omega``.
Measured on the paper scenario over two cycles: at 1 ms the forward kinematics
of ``q_d`` stays on the path to 7e-14 m with ``K_p = 10`` and 3e-15 m with
``K_p = 0`` (RK4 at 1 ms is that accurate; at 50 ms: 5e-7 m and 8e-10 m), so
there ``K_p`` is a safeguard. It matters elsewhere: a 1 mm base offset decays
to 5e-8 m after 1 s with ``K_p = 10`` and stays 1 mm with ``K_p = 0``;
with ``lambda = 0.01`` m the tip error is 0.11 mm with ``K_p = 10`` against
2.6 mm open loop.

The minimum-norm IK is not cyclic: after each cycle of the ellipse the joints
do not return to ``q0`` (on the paper scenario TM1's angles drift by up to
0.47 rad over two cycles and 4 rad over ten, and TM2's smallest Jacobian
singular value falls from 0.039 m to 0.029 m by the 10th cycle; with
``a = 0.04`` to 0.013 m). The optional null-space term
``null_gain`` ``k_n`` (default 0, off) adds ``(I - J^+ J) k_n (q0 - q_d)``,
which makes the joint path periodic: with ``k_n = 0.2`` 1/s the ten-cycle
drift is 0.12 rad and the conditioning stays at its first-cycle value.

The feed-forward term ``M q_d''`` of the controller needs ``q_d''``; it is the
exact time derivative of the right-hand side ``g(t, q)`` along the IK ODE,
``q_d'' = dg/dq g + dg/dt``, built symbolically (CasADi SX, forward mode).

Everything is one CasADi function ``ik_step(t, q, p) -> (y, q_next,
sigma_min, check)``: the block outputs at ``t``, an RK4 step of all arms from
``t`` to ``t + dt`` (``substeps`` RK4 sub-steps), the smallest singular value
of each arm's Jacobian and a finiteness guard. The expressions are SX (one SX
Function for ``substeps = 1``; for more sub-steps an MX composition calls the
SX sub-step, so the C is not unrolled). It is generated to C and called
through ctypes (:mod:`controllers.compiled`, about 3 us per block step); the
interpreted Function stays available (about 40 us per call).

Geometry of the paper scenario (a documented deviation)
-------------------------------------------------------
With the Table 3 angles, ``delta = 0.06`` m and ``n = 7`` (arm length
0.42 m), the Table 3 tips sit at (0.2106, 0.1814) m (TM1, 0.2779 m from its
base) and (-0.3239, 0.2373) m (TM2, 0.4016 m from its base, 96 % stretched)
from their bases. Holding the 0.2 m object horizontally by its ends (TM1
left, TM2 right) fixes the base separation at (0.7345, -0.0559) m. The
object centre can then only move where both ends are within 0.42 m of their
bases: the intersection of two discs of radius 0.42 m whose centres are
0.537 m apart, a lens 0.303 m wide along the line of the bases (0.305 m
horizontal extent). The paper's ellipse ``a = 0.3`` m, ``b = 0.1`` m spans 0.6 m
horizontally, so it is out of reach of the two arms for *any* base placement
(moving the bases together only translates the lens; with the paper default
bases TM1 would need 0.517 m and TM2 0.640 m).
Keeping ``x0 = 0.2``, ``z0 = 0.1``, ``b = 0.1``, ``omega = 0.8`` and placing the
bases so that the Table 3 tips are on the object ends at ``t = 0`` (object
centre ``(x0, z0 + b)``), TM2's largest distance from its base over a cycle is
0.4021 / 0.4038 / 0.4065 / 0.4104 m for ``a`` = 0.01 / 0.02 / 0.03 / 0.04 m.
:meth:`TrajectoryConfig.paper_default` uses ``a = 0.03`` m (TM2 within
0.4065 m of 0.42 m, 97 %); the other numbers are the paper's. All are
parameters.

Conditioning along the IK path (two cycles, 1 ms, ``K_p = 10``, no
null-space term; ``sigma_min`` of :func:`desired_joint_trajectory`). The
largest possible ``sigma_min`` of an n-element arm is ``delta sqrt(n / 2)`` =
0.112 m; ``sigma_max`` stays below 0.156 m:

=======  ==================  ==================  ============  =============
a (m)    min sigma TM1 (m)   min sigma TM2 (m)   max |q_d'|    max |q_d''|
=======  ==================  ==================  ============  =============
0.02     0.069               0.043               0.55 rad/s    0.76 rad/s2
0.03     0.070               0.039 (cond 3.9)    0.57 rad/s    0.77 rad/s2
0.04     0.072               0.033 (cond 4.7)    0.60 rad/s    0.82 rad/s2
=======  ==================  ==================  ============  =============

so ``a = 0.03`` m gives a well-conditioned path with bounded joint rates.

Signals (arm-major, 1-based, ``controllers.block`` convention)
--------------------------------------------------------------
No inputs. Outputs, in this order: ``object.x_d``, ``object.z_d``,
``object.phi_d``, ``object.dx_d``, ``object.dz_d``, ``object.dphi_d``,
``object.ddx_d``, ``object.ddz_d``, ``object.ddphi_d``; ``arm{j}.tip_d.x``,
``arm{j}.tip_d.z`` for each arm; then ``arm{j}.q_d[i]``, ``arm{j}.dq_d[i]`` and
``arm{j}.ddq_d[i]`` (each field for all arms before the next field).
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any, NoReturn

import casadi as ca
import numpy as np

from controllers.block import Block, NativeStep, SignalError, arm_signals
from controllers.compiled import CompiledFunction, compile_function
from fmu_plant import paper

__all__ = [
    "OBJECT_SIGNALS",
    "IKFunctions",
    "JointTrajectory",
    "ReachError",
    "TrajectoryBlock",
    "TrajectoryConfig",
    "TrajectoryConfigError",
    "TrajectoryError",
    "arm_jacobian",
    "bending_gradient",
    "check_reach",
    "default_bases",
    "desired_joint_trajectory",
    "desired_object_motion",
    "desired_tip_motion",
    "forward_kinematics",
    "ik_functions",
    "jacobian_singular_values",
    "output_names",
    "output_units",
    "parameter_vector",
]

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

#: The paper's ellipse with the project's amplitude ``a`` (see the module docstring).
PAPER_SCENARIO_A_M = 0.03

# Layout of the parameter vector ``p`` of the CasADi functions.
_SCALARS = (
    "x0", "z0", "a", "b", "omega", "t0", "phi", "delta", "kp", "damping", "null_gain", "posture_gain", "dt"
)
_N_SCALARS = len(_SCALARS)
_IDX = {name: i for i, name in enumerate(_SCALARS)}

_REACH_SAMPLES = 8192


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
        out of reach (module docstring); the default is 0.03.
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


# ---------------------------------------------------------------------------
# CasADi functions
# ---------------------------------------------------------------------------
def output_names(n_arms: int, n_segments: int) -> tuple[str, ...]:
    """Block output names in order (see the module docstring)."""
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


# ---------------------------------------------------------------------------
# Validation shared by the block and the trajectory function
# ---------------------------------------------------------------------------
_BACKENDS = ("compiled", "casadi")


def _check_backend(backend: str) -> str:
    if backend not in _BACKENDS:
        raise TrajectoryError(f"backend: expected one of {_BACKENDS}, got {backend!r}")
    return backend


def _check_step(config: TrajectoryConfig, dt: float, name: str = "dt") -> float:
    dt = _check_float(name, dt, 0.0, strict=True)
    h = dt / config.substeps
    # The posture term's rate is up to 4 k_s (largest eigenvalue of the path Laplacian).
    for gain, scale in (("kp", 1), ("null_gain", 1), ("posture_gain", 4)):
        rate = scale * getattr(config, gain)
        if rate * h >= 1.0:
            factor = f"{scale} * " if scale != 1 else ""
            raise TrajectoryConfigError(
                f"{gain}: expected {factor}{gain} * {name} / substeps < 1 for an accurate RK4 step, "
                f"got {factor}{getattr(config, gain):g} * {dt:g} / {config.substeps} = {rate * h:g}"
            )
    return dt


def _sigma_floor(config: TrajectoryConfig) -> float:
    """The singularity guard: ``min_singular_value`` for the plain pseudo-inverse only."""
    return config.min_singular_value if config.damping == 0.0 else 0.0


def _raise_singular(config: TrajectoryConfig, t: float, check: np.ndarray,
                    sigma: np.ndarray) -> None:
    sig = ", ".join(f"{v:.3g}" for v in np.asarray(sigma).ravel())
    if not math.isfinite(check[0]):
        raise TrajectoryError(
            f"IK produced non-finite angles at t = {t:g} s (smallest Jacobian singular "
            f"values per arm {sig} m); use damping > 0"
        )
    j = int(np.argmin(sigma)) + 1
    raise TrajectoryError(
        f"arm {j}: Jacobian nearly singular at t = {t:g} s: expected a smallest singular "
        f"value >= min_singular_value = {config.min_singular_value:g} m, got {sig} m per arm; "
        "use damping > 0 or change the path"
    )


def _check_config(config: object) -> TrajectoryConfig:
    if not isinstance(config, TrajectoryConfig):
        raise TypeError(f"config: expected a TrajectoryConfig, got {type(config).__name__}")
    check_reach(config)
    return config


# ---------------------------------------------------------------------------
# Block
# ---------------------------------------------------------------------------
#: :meth:`TrajectoryBlock.step` in C, beside the compiled ``ik_step`` (``NAME``): the native step.
_NATIVE_C = """
typedef struct {
    const NAME_context *c;
    double *t_in, *q_in;
    const double *q_next, *check;
    long long n_q, k;
    double floor, t_start, dt, t_tol;
    long long status;  /* of the failed call (code 2) */
} NAME_trajectory;

CASADI_SYMBOL_EXPORT int NAME_trajectory_step(NAME_trajectory *s, double t) {
    if (fabs(t - (s->t_start + (double)s->k * s->dt)) > s->t_tol) return 1;
    s->t_in[0] = t;
    if ((s->status = NAME_call(s->c)) != 0) return 2;
    if (!(isfinite(s->check[0]) && s->check[1] >= s->floor)) return 3;
    for (long long i = 0; i < s->n_q; ++i) s->q_in[i] = s->q_next[i];
    s->k += 1;
    return 0;
}
"""

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


class _NativeState(ctypes.Structure):
    """``NAME_trajectory`` of :data:`_NATIVE_C`."""

    _fields_ = [("c", ctypes.c_void_p), ("t_in", _DOUBLE_P), ("q_in", _DOUBLE_P), ("q_next", _DOUBLE_P),
                ("check", _DOUBLE_P), ("n_q", ctypes.c_longlong), ("k", ctypes.c_longlong),
                ("floor", ctypes.c_double), ("t_start", ctypes.c_double), ("dt", ctypes.c_double),
                ("t_tol", ctypes.c_double), ("status", ctypes.c_longlong)]


class TrajectoryBlock(Block):
    """Reference generator: desired object motion, tips and joint trajectory.

    Parameters
    ----------
    config : TrajectoryConfig
        Validated configuration; the reach of every arm is checked here.
    dt : float
        Communication step (s); ``step(t, u)`` advances ``q_d`` to ``t + dt``.
    backend : {"compiled", "casadi"}
        ``"compiled"`` (generated C via ctypes, a few us per step) or
        ``"casadi"`` (the interpreted CasADi Function, about 25 us per call).
    t_start : float
        Time of the initial angles ``config.q0`` (s).

    Notes
    -----
    No inputs; the outputs are listed in the module docstring. ``step`` must be
    called at ``t_start + k dt`` for ``k = 0, 1, ...`` (the state ``q_d`` lives
    at that time); any other ``t`` raises :class:`~controllers.block.SignalError`.
    The returned array is a reused buffer.
    """

    name = "trajectory"
    inputs: tuple[str, ...] = ()

    def __init__(
        self,
        config: TrajectoryConfig,
        dt: float = 1e-3,
        backend: str = "compiled",
        t_start: float = 0.0,
    ) -> None:
        self.config = _check_config(config)
        self.dt = _check_step(self.config, dt)
        self.backend = _check_backend(backend)
        self.t_start = _check_float("t_start", t_start)
        k, n = self.config.n_arms, self.config.n_segments
        self.outputs = output_names(k, n)
        self.units = output_units(k, n)
        self.functions = ik_functions(k, n, self.config.substeps)
        self._p = parameter_vector(self.config, self.dt)
        self._q0 = self.config.q0_array.ravel()
        self._n_q = k * n
        self._fast: CompiledFunction | None = None
        if self.backend == "compiled":
            self._fast = compile_function(self.functions.ik_step, _NATIVE_C)
            # 1-D views of the (column) buffers: writes go to the C inputs.
            self._t_in, self._q_in, p_in = (b.reshape(-1) for b in self._fast.input_buffers)
            p_in[:] = self._p
            self._y, self._q_next, self._sigma, self._check = (
                b.reshape(-1) for b in self._fast.output_buffers
            )
        else:
            self._t_in = np.zeros(1)
            self._q_in = np.zeros(self._n_q)
            self._y = np.zeros(len(self.outputs))
            self._q_next = np.zeros(self._n_q)
            self._sigma = np.zeros(k)
            self._check = np.zeros(2)
        self._floor = _sigma_floor(self.config)
        self._t_tol = 1e-6 * self.dt
        self.reset()

    @property
    def q_d(self) -> np.ndarray:
        """Current desired angles at :attr:`time`, shape ``(n_arms, n_segments)`` (copy)."""
        return self._q_in.reshape(self.config.n_arms, self.config.n_segments).copy()

    @property
    def time(self) -> float:
        """Time at which the state ``q_d`` lives (the next expected ``t``)."""
        return self.t_start + self._k * self.dt

    @property
    def compiled_function(self) -> CompiledFunction | None:
        """The compiled ``ik_step`` behind the block (``None`` for ``backend="casadi"``)."""
        return self._fast

    @property
    def sigma_min(self) -> np.ndarray:
        """Smallest Jacobian singular value of each arm at the last step's ``t`` (m)."""
        return self._sigma.copy()

    def reset(self) -> None:
        """Return to the initial angles ``config.q0`` at ``t_start``."""
        self._q_in[:] = self._q0
        self._k = 0

    def step(self, t: float, u: np.ndarray | None = None) -> np.ndarray:
        """Outputs at ``t``; then advance ``q_d`` from ``t`` to ``t + dt``."""
        if abs(t - (self.t_start + self._k * self.dt)) > self._t_tol:
            self._raise_time(t)
        if u is not None and len(u) != 0:
            raise SignalError(f"{self.name}: expected no inputs, got {len(u)} values")
        if self._fast is not None:
            self._t_in[0] = t
            self._fast.call()
        else:
            y, q_next, sigma, check = self.functions.ik_step(t, self._q_in, self._p)
            self._y[:] = np.asarray(y).ravel()
            self._q_next[:] = np.asarray(q_next).ravel()
            self._sigma[:] = np.asarray(sigma).ravel()
            self._check[:] = np.asarray(check).ravel()
        check = self._check
        if not (math.isfinite(check[0]) and check[1] >= self._floor):
            _raise_singular(self.config, t, check, self._sigma)
        self._q_in[:] = self._q_next
        self._k += 1
        return self._y

    def _raise_time(self, t: float) -> NoReturn:
        expected = self.t_start + self._k * self.dt
        raise SignalError(
            f"{self.name}: expected t = {expected!r} (t_start + {self._k} dt), got {t!r}; "
            "call reset() to start again"
        )

    def native_step(self) -> NativeStep | None:
        """:meth:`step` in C (the compiled backend; the CasADi one has none)."""
        fast = self._fast
        if fast is None:
            return None
        state = _NativeState(fast.context_address, *(b.ctypes.data_as(_DOUBLE_P) for b in
                                                     (self._t_in, self._q_in, self._q_next, self._check)),
                             self._n_q, self._k, self._floor, self.t_start, self.dt, self._t_tol)

        def sync() -> None:
            self._k = state.k

        def explain(t: float, code: int) -> NoReturn:
            sync()
            if code == 1:
                self._raise_time(t)
            if code == 3:
                _raise_singular(self.config, t, self._check, self._sigma)
            fast.raise_status(state.status if code == 2 else code)

        return NativeStep(fast.symbol("trajectory_step"), ctypes.addressof(state), np.zeros(0), self._y,
                          explain, sync, keep=(fast, state))


# ---------------------------------------------------------------------------
# Whole trajectory (analysis, tests)
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """Desired trajectory sampled at ``times`` (see :func:`desired_joint_trajectory`).

    Attributes
    ----------
    times : numpy.ndarray
        ``(T,)`` (s).
    pose, dpose, ddpose : numpy.ndarray
        ``(T, 3)``: desired object pose ``(x, z, phi)`` and derivatives.
    tip, dtip, ddtip : numpy.ndarray
        ``(T, n_arms, 2)``: desired tips and derivatives.
    q, dq, ddq : numpy.ndarray
        ``(T, n_arms, n_segments)``: integrated ``q_d``, ``q_d'``, ``q_d''``.
    tip_fk : numpy.ndarray
        ``(T, n_arms, 2)``: forward kinematics of ``q`` (m).
    sigma_min : numpy.ndarray
        ``(T, n_arms)``: smallest singular value of each arm's Jacobian (m).
    bases : numpy.ndarray
        ``(n_arms, 2)``.
    """

    times: np.ndarray
    pose: np.ndarray
    dpose: np.ndarray
    ddpose: np.ndarray
    tip: np.ndarray
    dtip: np.ndarray
    ddtip: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tip_fk: np.ndarray
    sigma_min: np.ndarray
    bases: np.ndarray

    @property
    def tip_error(self) -> np.ndarray:
        """``|tip_fk - tip|`` per time and arm, ``(T, n_arms)`` (m)."""
        return np.linalg.norm(self.tip_fk - self.tip, axis=-1)


def desired_joint_trajectory(
    config: TrajectoryConfig,
    times: Sequence[float] | np.ndarray,
    *,
    max_step: float = 1e-3,
    backend: str = "compiled",
) -> JointTrajectory:
    """Integrate the IK from ``config.q0`` at ``times[0]`` and sample it at ``times``.

    Parameters
    ----------
    config : TrajectoryConfig
    times : array_like
        Strictly increasing sample times (s); ``q0`` is the state at ``times[0]``.
    max_step : float
        Largest ``ik_step`` step (s): an interval longer than this is split
        into equal steps (each of ``config.substeps`` RK4 sub-steps). Steps of
        ``times`` at ``max_step`` reproduce :class:`TrajectoryBlock` (to the
        rounding of the step sizes).
    backend : {"compiled", "casadi"}
        Evaluate ``ik_step`` as generated C or as the interpreted Function.

    Returns
    -------
    JointTrajectory

    Raises
    ------
    ReachError
        If a desired tip path leaves its arm's reach.
    TrajectoryError
        On bad ``times``, ``max_step`` or ``backend``, non-finite IK angles or
        a Jacobian singular value below ``config.min_singular_value``.
    """
    config = _check_config(config)
    backend = _check_backend(backend)
    max_step = _check_step(config, max_step, "max_step")
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size == 0 or not np.all(np.isfinite(times)):
        raise TrajectoryError(f"times: expected a non-empty 1-D finite array, got {times!r}")
    if np.any(np.diff(times) <= 0):
        raise TrajectoryError("times: expected strictly increasing values")
    k, n = config.n_arms, config.n_segments
    fns = ik_functions(k, n, config.substeps)
    p = parameter_vector(config, max_step)
    idt = _IDX["dt"]
    if backend == "compiled":
        fast = compile_function(fns.ik_step, _NATIVE_C)  # the block's library: one cache entry for both
        t_in, q_in, p_in = (b.reshape(-1) for b in fast.input_buffers)
        outs = tuple(b.reshape(-1) for b in fast.output_buffers)

        def call(t: float, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, ...]:
            # straight into the C buffers (the caller copies what it keeps before the next call)
            t_in[0] = t
            q_in[:] = q
            p_in[:] = p
            fast.call()
            return outs
    else:

        def call(t: float, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, ...]:
            return tuple(np.asarray(r).ravel() for r in fns.ik_step(t, q, p))

    floor = _sigma_floor(config)
    n_t, n_q = times.size, k * n
    ys = np.empty((n_t, len(output_names(k, n))))
    sig = np.empty((n_t, k))
    q = config.q0_array.ravel()
    for i in range(n_t):
        if i + 1 < n_t:
            span = times[i + 1] - times[i]
            m = max(1, math.ceil(span / max_step - 1e-9))
            h = span / m
        else:
            m, h = 1, 0.0
        p[idt] = h
        t = times[i]
        for s in range(m):
            y, q_next, sigma, check = call(t, q, p)
            if not (math.isfinite(check[0]) and check[1] >= floor):
                _raise_singular(config, t, check, sigma)
            if s == 0:
                ys[i] = y
                sig[i] = sigma
            q = np.array(q_next, dtype=float)
            t = times[i] + (s + 1) * h
    off = len(OBJECT_SIGNALS)
    tips = ys[:, off:off + 2 * k].reshape(n_t, k, 2)
    off += 2 * k
    qs = ys[:, off:off + n_q].reshape(n_t, k, n)
    dqs = ys[:, off + n_q:off + 2 * n_q].reshape(n_t, k, n)
    ddqs = ys[:, off + 2 * n_q:off + 3 * n_q].reshape(n_t, k, n)
    bases = default_bases(config)
    _, dtip, ddtip = desired_tip_motion(config, times)
    return JointTrajectory(
        times=times.copy(),
        pose=ys[:, 0:3].copy(),
        dpose=ys[:, 3:6].copy(),
        ddpose=ys[:, 6:9].copy(),
        tip=tips.copy(),
        dtip=dtip,
        ddtip=ddtip,
        q=qs.copy(),
        dq=dqs.copy(),
        ddq=ddqs.copy(),
        tip_fk=forward_kinematics(qs, bases[None], config.delta),
        sigma_min=sig,
        bases=bases,
    )
