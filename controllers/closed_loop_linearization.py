"""The closed loop linearized along the desired trajectory: plant model (1) or (10) and the controller's law.

Item 4 of :mod:`controllers.stability`: the CasADi plant of
:mod:`fmu_plant.model` closed by :func:`controllers.dsmc.casadi_law`,
linearized at points of the desired trajectory (:class:`ClosedLoopLinearizer`),
and the least gain that destabilizes it (:func:`critical_gain`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import control as ct
import numpy as np
import scipy.linalg

from controllers.dsmc import DsmcGains, casadi_law
from controllers.switching_line import StabilityError, _finite


# ---------------------------------------------------------------------------
# 4. Closed-loop linearization of plant + controller
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ClosedLoopPoint:
    """Linearization of the closed loop at one point ``x_d(t)``.

    Attributes
    ----------
    time : float
        ``t`` (s).
    system : control.StateSpace
        ``dx' = A dx + B d``: states as :meth:`fmu_plant.model.PlantModel.state_names`
        with ``_`` for ``.`` (python-control forbids dots: ``arm1_q[1]``, ``object_phi``),
        inputs ``arm<j>_d[<i>]`` (disturbance torques added to ``T``, N m),
        outputs ``arm<j>_e[<i>]``, ``arm<j>_de[<i>]``, ``arm<j>_s[<i>]``.
    reduced : control.StateSpace
        The same restricted to the tangent space of the constraint manifold
        (states ``xi[1..n]``, an orthonormal basis ``N`` of ``ker Z``).
    eigenvalues : numpy.ndarray
        All eigenvalues of ``A``.
    motion_eigenvalues : numpy.ndarray
        Eigenvalues of ``N^T A N`` (the motion modes).
    constraint_eigenvalues : numpy.ndarray
        Eigenvalues of ``Z A Z^+`` (frozen-time constraint-error modes).
    baumgarte_residual : float
        ``max |Z A + Z' - F_alpha Z| / max |F_alpha Z|``: the constraint
        errors obey ``z' = F_alpha z`` exactly (rounding level expected).
    invariance_residual : float
        ``|(I - N N^T) A N| / |A N|`` (Frobenius): how far the frozen ``A``
        is from leaving the tangent space invariant (0 at rest; grows with the
        speed along the trajectory).
    tangent_basis : numpy.ndarray
        ``N``, ``(n_x, n_x - dim z)``.
    solution_residual : float
        ``max |f(x, T(x)) - x_d'|`` (SI units of the rates) when the rate of the
        reference was given, else ``nan``: 0 (rounding) when ``x_d(t)`` is a
        solution of the closed loop. Off a solution the frozen ``A`` carries a
        spurious ``Z'`` (``Z A + Z' = F_alpha Z`` with ``Z'`` along ``f``, not
        along the motion), so ``eigenvalues`` are unreliable there while
        ``motion_eigenvalues`` (which do not involve ``Z'``) vary continuously
        with the point.
    """

    time: float
    system: ct.StateSpace = field(repr=False)
    reduced: ct.StateSpace = field(repr=False)
    eigenvalues: np.ndarray
    motion_eigenvalues: np.ndarray
    constraint_eigenvalues: np.ndarray
    baumgarte_residual: float
    invariance_residual: float
    tangent_basis: np.ndarray = field(repr=False)
    solution_residual: float = math.nan

    @property
    def max_real_motion(self) -> float:
        """Largest real part of the motion eigenvalues (1/s)."""
        return float(np.max(self.motion_eigenvalues.real))

    def dominant_states(self, count: int = 3) -> list[tuple[str, float]]:
        """States with the largest share in the least stable motion mode.

        The mode's eigenvector ``N w`` (full state), restricted to the
        position states (angles in rad, object position in m), normalized to a
        largest entry of 1.

        Returns
        -------
        list of (str, float)
            ``count`` pairs ``(state name, |component|)``, largest first.
        """
        values, vectors = np.linalg.eig(self.reduced.A)
        full = self.tangent_basis @ vectors[:, int(np.argmax(values.real))]
        n_pos = full.size // 2
        mag = np.abs(full[:n_pos])
        mag = mag / max(float(mag.max()), 1e-300)
        order = np.argsort(mag)[::-1][:count]
        return [(self.system.state_labels[i], float(mag[i])) for i in order]


@dataclass(frozen=True)
class ClosedLoopSweep:
    """Linearizations along the desired trajectory for one controller case."""

    label: str
    k_eff: np.ndarray
    points: list[ClosedLoopPoint]

    @property
    def times(self) -> np.ndarray:
        """Times of the points (s)."""
        return np.array([pt.time for pt in self.points])

    @property
    def max_real_motion(self) -> np.ndarray:
        """Largest real part of the motion eigenvalues at each point (1/s)."""
        return np.array([pt.max_real_motion for pt in self.points])

    @property
    def max_real_full(self) -> np.ndarray:
        """Largest real part of all eigenvalues of ``A`` at each point (1/s)."""
        return np.array([float(np.max(pt.eigenvalues.real)) for pt in self.points])

    @property
    def stable(self) -> bool:
        """Every frozen motion eigenvalue in the open left half-plane at every point."""
        return bool(np.all(self.max_real_motion < 0))

    @property
    def solution_residual(self) -> float:
        """Largest :attr:`ClosedLoopPoint.solution_residual` over the points (``nan`` if unknown)."""
        values = np.array([pt.solution_residual for pt in self.points])
        return float(np.max(values)) if np.all(np.isfinite(values)) else math.nan


class ClosedLoopLinearizer:
    """Plant (CasADi, :class:`fmu_plant.model.PlantModel`) closed by the law of Theorem 1.

    The closed loop is ``x' = f(x, T(x, r) + d, p)`` with ``f`` the model's
    ``rhs`` (the function the FMU is generated from), ``T`` the conventional
    law of :func:`controllers.dsmc.casadi_law` (``-k s + H(e, q_d, F^M)``) with
    a per-element gain ``k`` and ``r = (q_d, dq_d, ddq_d, F_d)`` the reference.
    ``A = f_x + f_u T_x`` and ``B = f_u`` are exact CasADi Jacobians.

    *The DSMC law.* Its fuzzy term is not differentiable at ``s = 0`` (see
    :func:`fuzzy_sector`); near the reference it acts as an extra gain on
    ``s`` between two bounds, so the DSMC is linearized as this law with the
    gains of :func:`dsmc_equivalent_gains` (both ends reported).

    *Constraint modes.* The state ``(q, r_obj, dq, dr_obj)`` is redundant: the
    tips are bound to the object, ``G(y) = 0``. The constraint errors
    ``z = (G, Phi v)`` obey ``z' = F_alpha z`` exactly (Baumgarte,
    ``F_alpha = [[0, I], [-alpha^2 I, -2 alpha I]]``, eigenvalues ``-alpha``
    double), whatever the controller, and their linearization along any
    solution obeys ``d/dt(Z dx) = F_alpha (Z dx)`` with ``Z = dz/dx``
    (checked: :attr:`ClosedLoopPoint.baumgarte_residual`, the identity
    ``Z A + Z' = F_alpha Z`` with ``Z'`` the derivative of ``Z`` along ``f``).
    So the ``dim z`` constraint modes are numerical stabilization, not
    motion. With ``dx = N xi + Z^+ zeta`` for an orthonormal basis ``N(t)`` of
    ``ker Z`` carried along without rotation (``N^T N' = 0``), the
    linearization along a solution is exactly block-triangular:
    ``zeta' = F_alpha zeta`` and ``xi' = N^T A N xi + (coupling) zeta``. The
    motion modes are therefore the eigenvalues of ``N^T A N`` (frozen in time;
    they do not depend on the choice of ``N``); equivalently the eigenvalues of
    ``A + Z^+ Z'`` other than those of ``F_alpha``. The frozen ``A`` itself
    carries ``Z'``, so ``eig(A)`` differs from this split by ``O(|Z'|)``
    (:attr:`ClosedLoopPoint.invariance_residual` measures it). Off a solution
    (a true load other than the nominal one, or the distributed plant) the
    same matrices are evaluated at ``x_d(t)`` as they are.

    Parameters
    ----------
    model : fmu_plant.model.PlantModel
        The plant model.
    plant_parameters : array_like
        The model's parameter vector (order of ``model.params``).
    gains : DsmcGains
        Controller gains (``m, c, delta, G_e, G_de`` are used; ``k`` is given per call).
    arm : controllers.model_based.ArmModel, optional
        With it, the law is the model-based one of
        :func:`controllers.model_based.casadi_model_based_law` (feed-forward from this
        copy of model (1)) instead of the paper's.
    """

    def __init__(self, model: Any, plant_parameters: object, gains: DsmcGains, arm: Any = None) -> None:
        self.arm = arm
        if not isinstance(gains, DsmcGains):
            raise TypeError(f"gains: expected DsmcGains, got {type(gains).__name__}")
        spec = model.spec
        if (spec.n_arms, spec.n_segments) != (gains.n_arms, gains.n_segments):
            raise StabilityError(f"gains: expected {spec.n_arms} x {spec.n_segments} arms, "
                                 f"got {gains.n_arms} x {gains.n_segments}")
        p = np.asarray(plant_parameters, dtype=float).ravel()
        if p.shape != (len(model.params),) or not np.all(np.isfinite(p)):
            raise StabilityError(f"plant_parameters: expected {len(model.params)} finite values, got shape {p.shape}")
        self.model, self.gains, self.p = model, gains, p
        self.n_arms, self.n_segments = spec.n_arms, spec.n_segments
        self.n_q, self.n_pos, self.n_x = spec.n_q, spec.n_pos, spec.n_x
        self.alpha = float(p[model.param_index["solver.alpha"]])
        self.n_ref = 3 * self.n_q + 2 * self.n_arms
        # python-control forbids '.' in signal names: "arm1.q[1]" -> "arm1_q[1]"
        self.state_names = [name.replace(".", "_") for name in model.state_names()]
        k, n = self.n_arms, self.n_segments
        self.input_names = [f"arm{j}_d[{i}]" for j in range(1, k + 1) for i in range(1, n + 1)]
        self.output_names = [f"arm{j}_{f}[{i}]" for f in ("e", "de", "s")
                             for j in range(1, k + 1) for i in range(1, n + 1)]
        sigma = gains.sigma.ravel()
        nq = self.n_q
        c_out = np.zeros((3 * nq, self.n_x))
        c_out[:nq, :nq] = np.eye(nq)
        c_out[nq:2 * nq, self.n_pos:self.n_pos + nq] = np.eye(nq)
        c_out[2 * nq:, :nq] = np.diag(sigma)
        c_out[2 * nq:, self.n_pos:self.n_pos + nq] = np.eye(nq)
        self._c = c_out
        n_z = 4 * k
        self._f_alpha = np.block([[np.zeros((n_z // 2, n_z // 2)), np.eye(n_z // 2)],
                                  [-self.alpha**2 * np.eye(n_z // 2), -2 * self.alpha * np.eye(n_z // 2)]])
        self._build()

    def _constraint(self, x: ca.SX, p: ca.SX) -> ca.SX:
        """``G(y)``: tip of arm j minus the object point it holds (the model's constraint)."""
        idx, n = self.model.param_index, self.n_segments
        y = x[: self.n_pos]
        ox, oz, ophi = y[self.n_q], y[self.n_q + 1], y[self.n_q + 2]
        length = p[idx["object.length"]]
        rows = []
        for j in range(1, self.n_arms + 1):
            q = y[(j - 1) * n: j * n]
            base = ca.vertcat(p[idx[f"arm{j}.base.x"]], p[idx[f"arm{j}.base.z"]])
            tip = base + p[idx[f"arm{j}.delta"]] * ca.vertcat(ca.sum1(ca.cos(q)), ca.sum1(ca.sin(q)))
            cx = p[idx[f"arm{j}.contact.s"]] * length / 2
            rows.append(tip - ca.vertcat(ox + ca.cos(ophi) * cx, oz + ca.sin(ophi) * cx))
        return ca.vertcat(*rows)

    def _build(self) -> None:
        nq, npos = self.n_q, self.n_pos
        x = ca.SX.sym("x", self.n_x)
        ref = ca.SX.sym("r", self.n_ref)
        par = ca.SX.sym("par", self.gains.parameter_vector().size)
        p = ca.SX.sym("p", self.p.size)
        d = ca.SX.sym("d", nq)
        if self.arm is None:
            law = casadi_law(self.n_arms, self.n_segments, with_fuzzy=False)
        else:
            from controllers.model_based import casadi_model_based_law

            law = casadi_model_based_law(self.n_arms, self.n_segments, with_fuzzy=False)
            par = ca.SX.sym("par", law.size1_in(1))
        u_ctrl = ca.vertcat(x[:nq], x[npos:npos + nq], ref)
        torque = law(u_ctrl, par)[:nq]
        xdot = self.model.rhs(x, torque + d, p)
        g = self._constraint(x, p)
        z = ca.vertcat(g, ca.jacobian(g, x[:npos]) @ x[npos:])
        zx = ca.jacobian(z, x)
        zdot = ca.reshape(ca.jtimes(ca.vec(zx), x, xdot), zx.shape[0], zx.shape[1])
        self._jac = ca.Function("closed_loop_jac", [x, ref, par, p, d],
                                [ca.jacobian(xdot, x), ca.jacobian(xdot, d), xdot, zx, zdot, g],
                                ["x", "r", "par", "p", "d"], ["A", "B", "xdot", "Z", "Zdot", "G"])
        xdot0 = self.model.rhs(x, torque, p)
        self._a_only = ca.Function("closed_loop_A", [x, ref, par, p], [ca.jacobian(xdot0, x), zx], {"cse": True})
        self._d0 = np.zeros(nq)

    def _par(self, k_eff: object) -> np.ndarray:
        k = np.broadcast_to(np.asarray(k_eff, dtype=float), (self.n_arms, self.n_segments))
        if not np.all(np.isfinite(k)) or np.any(k <= 0):
            raise StabilityError(f"k_eff: expected finite gains > 0, got {np.asarray(k_eff).tolist()}")
        vec = self.gains.replace(k_conv=k.copy()).parameter_vector()
        return vec if self.arm is None else np.concatenate([vec, self.arm.parameter_vector()])

    def _check(self, x: object, ref: object) -> tuple[np.ndarray, np.ndarray]:
        x_a = np.asarray(x, dtype=float).ravel()
        r_a = np.asarray(ref, dtype=float).ravel()
        if x_a.shape != (self.n_x,) or r_a.shape != (self.n_ref,):
            raise StabilityError(f"expected x of shape ({self.n_x},) and ref of shape ({self.n_ref},), "
                                 f"got {x_a.shape} and {r_a.shape}")
        return x_a, r_a

    def constraint_residual(self, x: object) -> float:
        """``max |G(y)|`` at the state ``x`` (m)."""
        x_a = np.asarray(x, dtype=float).ravel()
        return float(np.max(np.abs(np.asarray(self._jac(x_a, np.zeros(self.n_ref), self._par(1.0), self.p,
                                                        self._d0)[5]))))

    def jacobians(self, x: object, ref: object, k_eff: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, x')`` of the closed loop at state ``x``, reference ``ref`` and gains ``k_eff``."""
        x_a, r_a = self._check(x, ref)
        a, b, xdot, *_ = self._jac(x_a, r_a, self._par(k_eff), self.p, self._d0)
        return np.array(a), np.array(b), np.array(xdot).ravel()

    def _split(self, a: np.ndarray, zx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        basis = scipy.linalg.null_space(zx)
        reduced = basis.T @ a @ basis
        quotient = zx @ a @ np.linalg.pinv(zx)
        return basis, reduced, quotient

    def point(self, t: float, x: object, ref: object, k_eff: object, name: str = "closed_loop",
              rate: object = None) -> ClosedLoopPoint:
        """Linearize at one point.

        Parameters
        ----------
        t : float
            Time of the point (s), for the record.
        x : array_like
            Plant state (``n_x``).
        ref : array_like
            ``(q_d, dq_d, ddq_d, F_d)`` (``3 n_q + 2 n_arms``).
        k_eff : array_like
            Gain on ``s`` per element (scalar or ``(n_arms, n_segments)``), > 0.
        name : str
            Name of the python-control systems.
        rate : array_like, optional
            ``x_d'`` at the point (``n_x``), for :attr:`ClosedLoopPoint.solution_residual`.

        Returns
        -------
        ClosedLoopPoint
        """
        x_a, r_a = self._check(x, ref)
        a, b, xdot, zx, zdot, _g = (np.array(v) for v in self._jac(x_a, r_a, self._par(k_eff), self.p, self._d0))
        residual = math.nan
        if rate is not None:
            rate_a = np.asarray(rate, dtype=float).ravel()
            if rate_a.shape != (self.n_x,):
                raise StabilityError(f"rate: expected shape ({self.n_x},), got {rate_a.shape}")
            residual = float(np.max(np.abs(xdot.ravel() - rate_a)))
        basis, reduced, quotient = self._split(a, zx)
        lhs = zx @ a + zdot - self._f_alpha @ zx
        baumgarte = float(np.max(np.abs(lhs)) / max(np.max(np.abs(self._f_alpha @ zx)), 1e-300))
        an = a @ basis
        invariance = float(np.linalg.norm(an - basis @ reduced) / max(np.linalg.norm(an), 1e-300))
        system = ct.ss(a, b, self._c, np.zeros((self._c.shape[0], b.shape[1])), states=self.state_names,
                       inputs=self.input_names, outputs=self.output_names, name=f"{name}_t{round(t * 1000)}ms")
        xi = [f"xi[{i}]" for i in range(1, basis.shape[1] + 1)]
        red = ct.ss(reduced, basis.T @ b, self._c @ basis, np.zeros((self._c.shape[0], b.shape[1])), states=xi,
                    inputs=self.input_names, outputs=self.output_names, name=f"{name}_tangent_t{round(t * 1000)}ms")
        return ClosedLoopPoint(
            time=float(t), system=system, reduced=red, eigenvalues=np.linalg.eigvals(a),
            motion_eigenvalues=ct.poles(red), constraint_eigenvalues=np.linalg.eigvals(quotient),
            baumgarte_residual=baumgarte, invariance_residual=invariance, tangent_basis=basis,
            solution_residual=residual,
        )

    def sweep(self, times: object, states: object, refs: object, k_eff: object, label: str,
              rates: object = None) -> ClosedLoopSweep:
        """:meth:`point` at every ``(times[i], states[i], refs[i])`` (and ``rates[i]`` if given)."""
        t_a = np.asarray(times, dtype=float).ravel()
        x_a = np.asarray(states, dtype=float).reshape(t_a.size, -1)
        r_a = np.asarray(refs, dtype=float).reshape(t_a.size, -1)
        d_a = [None] * t_a.size if rates is None else list(np.asarray(rates, dtype=float).reshape(t_a.size, -1))
        k_arr = np.broadcast_to(np.asarray(k_eff, dtype=float), (self.n_arms, self.n_segments)).copy()
        points = [self.point(t, x, r, k_arr, name=label, rate=d)
                  for t, x, r, d in zip(t_a, x_a, r_a, d_a, strict=True)]
        return ClosedLoopSweep(label=label, k_eff=k_arr, points=points)

    def max_real_motion(self, states: object, refs: object, k_eff: object) -> float:
        """Largest real part of the motion eigenvalues over the given points (fast path)."""
        par = self._par(k_eff)
        worst = -math.inf
        x_all = np.atleast_2d(np.asarray(states, dtype=float))
        r_all = np.atleast_2d(np.asarray(refs, dtype=float))
        for x_a, r_a in zip(x_all, r_all, strict=True):
            a, zx = (np.array(v) for v in self._a_only(x_a, r_a, par, self.p))
            basis = scipy.linalg.null_space(zx)
            worst = max(worst, float(np.max(np.linalg.eigvals(basis.T @ a @ basis).real)))
        return worst


def reference_states(trajectory: Any, forces: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plant states ``x_d(t)`` and references ``r(t)`` along a desired trajectory.

    Parameters
    ----------
    trajectory : controllers.trajectory.JointTrajectory
        Desired joint and object motion (``q``, ``dq``, ``ddq``, ``pose``, ``dpose``).
    forces : array_like
        Desired contact forces ``F_d`` at the same times, shape ``(T, n_arms, 2)`` (N).

    Returns
    -------
    states : numpy.ndarray
        ``(T, n_x)``: ``(q_d, pose_d, dq_d, dpose_d)`` (the model's state order).
    refs : numpy.ndarray
        ``(T, 3 n_q + 2 n_arms)``: ``(q_d, dq_d, ddq_d, F_d)``, the controller's inputs
        besides the measured ``q, dq``.
    rates : numpy.ndarray
        ``(T, n_x)``: ``x_d' = (dq_d, dpose_d, ddq_d, ddpose_d)``.
    """
    n_t = trajectory.times.size
    f = np.asarray(forces, dtype=float)
    if f.shape != (n_t, trajectory.q.shape[1], 2):
        raise StabilityError(f"forces: expected shape {(n_t, trajectory.q.shape[1], 2)}, got {f.shape}")
    q, dq, ddq = (a.reshape(n_t, -1) for a in (trajectory.q, trajectory.dq, trajectory.ddq))
    states = np.hstack([q, trajectory.pose, dq, trajectory.dpose])
    refs = np.hstack([q, dq, ddq, f.reshape(n_t, -1)])
    rates = np.hstack([dq, trajectory.dpose, ddq, trajectory.ddpose])
    return states, refs, rates


def critical_gain(linearizer: ClosedLoopLinearizer, states: object, refs: object, low: float, high: float,
                  rtol: float = 1e-3) -> float | None:
    """Least uniform gain ``k`` that makes every frozen motion eigenvalue stable (bisection).

    Parameters
    ----------
    linearizer : ClosedLoopLinearizer
    states, refs : array_like
        Points of :func:`reference_states`.
    low, high : float
        Bracket (N m s/rad), ``0 < low < high``.
    rtol : float
        Relative width of the final bracket.

    Returns
    -------
    float or None
        ``low`` if already stable there; ``None`` if unstable at ``high``;
        else the upper end of the final bracket. Assumes one crossing in
        the bracket (the report shows the eigenvalues to judge it).
    """
    lo, hi = _finite("low", low, positive=True), _finite("high", high, positive=True)
    if lo >= hi:
        raise StabilityError(f"expected low < high, got {lo} and {hi}")
    if linearizer.max_real_motion(states, refs, lo) < 0:
        return lo
    if linearizer.max_real_motion(states, refs, hi) >= 0:
        return None
    while hi - lo > rtol * hi:
        mid = math.sqrt(lo * hi)
        if linearizer.max_real_motion(states, refs, mid) < 0:
            hi = mid
        else:
            lo = mid
    return hi
