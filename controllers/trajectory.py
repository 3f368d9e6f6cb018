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

Modules: this one holds the block and the whole-trajectory solve,
:mod:`controllers.trajectory_config` the configuration,
:mod:`controllers.kinematics` the plain numpy kinematics, :mod:`controllers.ik`
the IK's CasADi functions; the names of all four are importable from here.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NoReturn

import numpy as np

from controllers.block import Block, NativeStep, SignalError
from controllers.compiled import CompiledFunction, compile_function
from controllers.ik import (
    _IDX,
    IKFunctions,
    bending_gradient,
    ik_functions,
    output_names,
    output_units,
    parameter_vector,
)
from controllers.kinematics import (
    arm_jacobian,
    check_reach,
    default_bases,
    desired_object_motion,
    desired_tip_motion,
    forward_kinematics,
    jacobian_singular_values,
)
from controllers.trajectory_config import (
    OBJECT_SIGNALS,
    ReachError,
    TrajectoryConfig,
    TrajectoryConfigError,
    TrajectoryError,
    _check_float,
)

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
