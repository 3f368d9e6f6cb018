"""Symbolic model of k planar tentacle arms holding one rigid object (CasADi).

Coordinates
-----------
Each arm ``j`` is a chain of ``n`` elements of length ``delta`` with absolute
angles ``q_j`` (measured from the x axis in the vertical XOZ plane), so its tip
is ``base_j + delta * sum_i (cos q_i, sin q_i)``. The object is a rigid rod of
mass ``m``, length ``L`` and inertia ``m L**2 / 12`` with pose
``r = (x, z, phi)``. Arm ``j`` holds the object point ``(s_j L / 2, 0)`` of the
object frame (``s_j = -1`` is the left end, ``+1`` the right end).

Arm models
----------
``lightweight``
    The paper's approximate model (10): ``M q'' + C q' + D(q) F = T`` with
    constant diagonal ``M = diag(m_i)`` (kg m^2), ``C = diag(c_i)`` and
    ``D(q) = J(q)^T``. No gravity on the arm (the arm is light).
``distributed``
    The distributed-mass model (1) discretized into ``n`` uniform rigid rods of
    mass ``m_i`` (kg): full configuration-dependent inertia with
    ``cos(q_l - q_k)`` couplings, velocity terms in ``q_k'^2`` and gravity on
    every element, plus the same diagonal damping ``C``.

Closed chain
------------
The tips are bound to the object by bilateral point constraints
``G(q, r) = tip_j(q_j) - p_j(r) = 0`` (hard point contacts). With
``y = (q, r)`` the equations of motion are the index-1 DAE::

    Mfull(y) y'' = f(y, y', T) + Phi(y)^T lam
    Phi y''      = -dPhi/dt y' - 2 alpha Phi y' - alpha**2 G      (Baumgarte)

solved by a Schur complement on the (2k x 2k) matrix ``Phi Mfull^-1 Phi^T``.
The force that arm ``j`` exerts on the object is ``F_j = -lam_j``. Baumgarte
stabilisation (rate ``alpha``, critically damped) keeps the constraint drift
at the level of the integration error. State vector
``x = (q_1..q_k, x, z, phi, q_1'..q_k', x', z', phi')``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

ARM_MODELS = ("lightweight", "distributed")


class ModelSpecError(ValueError):
    """A structural model choice is out of its range."""


@dataclass(frozen=True)
class ModelSpec:
    """The structural choices fixed at build time (everything else is a parameter).

    Parameters
    ----------
    n_arms : int
        Number of arms holding the object, 1 to 4.
    n_segments : int
        Elements per arm, 1 to 50.
    arm_model : str
        ``"lightweight"`` (model (10)) or ``"distributed"`` (model (1)).
    """

    n_arms: int = 2
    n_segments: int = 7
    arm_model: str = "lightweight"

    def __post_init__(self) -> None:
        if not isinstance(self.n_arms, int) or not 1 <= self.n_arms <= 4:
            raise ModelSpecError(f"n_arms: expected an integer in 1..4, got {self.n_arms!r}")
        if not isinstance(self.n_segments, int) or not 1 <= self.n_segments <= 50:
            raise ModelSpecError(
                f"n_segments: expected an integer in 1..50, got {self.n_segments!r}"
            )
        if self.arm_model not in ARM_MODELS:
            raise ModelSpecError(f"arm_model: expected one of {ARM_MODELS}, got {self.arm_model!r}")

    @property
    def n_q(self) -> int:
        return self.n_arms * self.n_segments

    @property
    def n_pos(self) -> int:
        return self.n_q + 3

    @property
    def n_x(self) -> int:
        return 2 * self.n_pos


@dataclass(frozen=True)
class Parameter:
    """One model parameter: name, start value, unit, variability, description."""

    name: str
    start: float
    unit: str
    variability: str  # "fixed" or "tunable"
    description: str
    min: float | None = None
    max: float | None = None


def parameters(spec: ModelSpec) -> list[Parameter]:
    """The ordered parameter list of a model (the order of the ``p`` vector)."""
    from fmu_plant import paper

    n, k = spec.n_segments, spec.n_arms
    q0 = default_initial_angles(spec)
    bases = default_bases(spec)
    light = spec.arm_model == "lightweight"
    params = [
        Parameter("g", paper.GRAVITY_M_S2, "m/s2", "tunable", "gravitational acceleration", 0.0),
        Parameter("object.m", paper.OBJECT_MASS_KG, "kg", "tunable", "object mass", 1e-6),
        Parameter("object.length", paper.OBJECT_LENGTH_M, "m", "fixed",
                  "object length (rod inertia m L^2/12, contact positions)", 1e-6),
        Parameter("object.phi0", 0.0, "rad", "fixed",
                  "initial object orientation guess for the consistent initialization"),
        Parameter("solver.h", 5e-4, "s", "tunable",
                  "largest internal integration step", 1e-9, 1.0),
        Parameter("solver.alpha", 50.0, "1/s", "tunable",
                  "Baumgarte constraint stabilisation rate", 0.0),
        Parameter("solver.method", 0.0, "1", "tunable",
                  "integration method: 0 = explicit RK4, 1 = implicit Radau IIA (stiff)", 0.0, 1.0),
    ]
    for j in range(1, k + 1):
        s = -1.0 + 2.0 * (j - 1) / (k - 1) if k > 1 else 0.0
        params += [
            Parameter(f"arm{j}.base.x", bases[j - 1, 0], "m", "fixed", f"arm {j} base x"),
            Parameter(f"arm{j}.base.z", bases[j - 1, 1], "m", "fixed", f"arm {j} base z"),
            Parameter(f"arm{j}.delta", paper.SEGMENT_LENGTH_M, "m", "fixed",
                      f"arm {j} element length", 1e-6),
            Parameter(f"arm{j}.contact.s", s, "1", "fixed",
                      f"object point held by arm {j}: s*length/2 along the object axis",
                      -1.0, 1.0),
        ]
        for i in range(1, n + 1):
            if light:
                params.append(Parameter(f"arm{j}.m[{i}]", 0.05, "kg.m2", "tunable",
                                        f"arm {j} element {i} inertia (diagonal of M)", 1e-9))
            else:
                # 0.5 kg uniform rods: base-element inertia ~0.011 kg m^2, tip ~6e-4.
                params.append(Parameter(f"arm{j}.m[{i}]", 0.5, "kg", "tunable",
                                        f"arm {j} element {i} mass", 1e-9))
        for i in range(1, n + 1):
            params.append(Parameter(f"arm{j}.c[{i}]", 0.05, "N.m.s/rad", "tunable",
                                    f"arm {j} element {i} damping (diagonal of C)", 0.0))
        for i in range(1, n + 1):
            params.append(Parameter(f"arm{j}.q0[{i}]", q0[j - 1, i - 1], "rad", "fixed",
                                    f"arm {j} element {i} initial absolute angle"))
    return params


def default_initial_angles(spec: ModelSpec) -> np.ndarray:
    """Table 3 for the paper's 2 x 7 arms; otherwise a gentle arc per arm."""
    from fmu_plant import paper

    if spec.n_arms == 2 and spec.n_segments == paper.N_SEGMENTS:
        return paper.TABLE3_RAD.copy()
    q0 = np.zeros((spec.n_arms, spec.n_segments))
    for j in range(spec.n_arms):
        # Resample Table 3 (arms 1, 2 alternately) along the arm.
        src = paper.TABLE3_RAD[j % 2]
        q0[j] = np.interp(np.linspace(0, 1, spec.n_segments), np.linspace(0, 1, src.size), src)
    return q0


def default_bases(spec: ModelSpec) -> np.ndarray:
    """Bases that put the default initial tips on the default contact points.

    The object starts horizontal with its centre at the paper's t = 0 point
    (0.2, 0.2) m (see ``fmu_plant.paper.paper_bases``).
    """
    from fmu_plant import paper

    q0 = default_initial_angles(spec)
    k = spec.n_arms
    delta = paper.SEGMENT_LENGTH_M  # the arm{j}.delta default
    bases = np.zeros((k, 2))
    for j in range(k):
        s = -1.0 + 2.0 * j / (k - 1) if k > 1 else 0.0
        contact = np.array([0.2 + s * paper.OBJECT_LENGTH_M / 2, 0.2])
        bases[j] = contact - paper.tip_offset(q0[j], delta)
    return bases


class PlantModel:
    """CasADi functions of one model; see the module docstring for the equations.

    Attributes hold ``casadi.Function`` objects with inputs ``(x, u, p)``:
    ``rhs`` (x' ), ``outputs`` (y), ``rk4_step`` (x, u, p, h -> x_next),
    ``radau_step`` (same signature), ``initial_state`` (p -> x0, residual),
    ``forward`` (x, u, p, dx, du -> directional derivatives of x' and y).
    """

    def __init__(self, spec: ModelSpec) -> None:
        self.spec = spec
        self.params = parameters(spec)
        self.param_index = {p.name: i for i, p in enumerate(self.params)}
        self.output_names = self._output_names()
        self._build()

    # -- naming ------------------------------------------------------------
    def state_names(self) -> list[str]:
        k, n = self.spec.n_arms, self.spec.n_segments
        pos = [f"arm{j}.q[{i}]" for j in range(1, k + 1) for i in range(1, n + 1)]
        pos += ["object.x", "object.z", "object.phi"]
        vel = [f"arm{j}.dq[{i}]" for j in range(1, k + 1) for i in range(1, n + 1)]
        vel += ["object.dx", "object.dz", "object.dphi"]
        return pos + vel

    def input_names(self) -> list[str]:
        k, n = self.spec.n_arms, self.spec.n_segments
        return [f"arm{j}.T[{i}]" for j in range(1, k + 1) for i in range(1, n + 1)]

    def _output_names(self) -> list[str]:
        names = []
        for j in range(1, self.spec.n_arms + 1):
            names += [f"arm{j}.tip.x", f"arm{j}.tip.z", f"arm{j}.F.x", f"arm{j}.F.z"]
        names += ["energy", "constraint.residual"]
        return names

    def _output_vector(self, tips, lam, energy, G):
        outputs = []
        for j in range(self.spec.n_arms):
            outputs += [tips[2 * j], tips[2 * j + 1], -lam[2 * j], -lam[2 * j + 1]]
        outputs += [energy, ca.mmax(ca.fabs(G))]
        return ca.vertcat(*outputs)

    def p(self, name: str, p: ca.MX | ca.SX) -> ca.MX | ca.SX:
        return p[self.param_index[name]]

    # -- equations ---------------------------------------------------------
    def _build(self) -> None:
        spec = self.spec
        k, n = spec.n_arms, spec.n_segments
        SX = ca.SX
        x = SX.sym("x", spec.n_x)
        u = SX.sym("u", spec.n_q)
        p = SX.sym("p", len(self.params))
        y_pos, y_vel = x[: spec.n_pos], x[spec.n_pos :]
        g = self.p("g", p)
        m0 = self.p("object.m", p)
        length = self.p("object.length", p)
        j0 = m0 * length**2 / 12
        alpha = self.p("solver.alpha", p)
        ox, oz, ophi = y_pos[spec.n_q], y_pos[spec.n_q + 1], y_pos[spec.n_q + 2]

        constraint = []
        forces = []  # generalized forces without constraint terms
        masses = []  # per-arm mass matrices (SX, n x n) or diagonals
        kinetic = 0
        potential = m0 * g * oz
        tips = []
        for j in range(k):
            q = y_pos[j * n : (j + 1) * n]
            dq = y_vel[j * n : (j + 1) * n]
            T = u[j * n : (j + 1) * n]
            delta = self.p(f"arm{j + 1}.delta", p)
            base = ca.vertcat(self.p(f"arm{j + 1}.base.x", p), self.p(f"arm{j + 1}.base.z", p))
            mass = ca.vertcat(*[self.p(f"arm{j + 1}.m[{i}]", p) for i in range(1, n + 1)])
            damp = ca.vertcat(*[self.p(f"arm{j + 1}.c[{i}]", p) for i in range(1, n + 1)])
            tip = base + delta * ca.vertcat(ca.sum1(ca.cos(q)), ca.sum1(ca.sin(q)))
            tips.append(tip)
            s = self.p(f"arm{j + 1}.contact.s", p)
            cx = s * length / 2
            contact = ca.vertcat(ox + ca.cos(ophi) * cx, oz + ca.sin(ophi) * cx)
            constraint.append(tip - contact)
            if spec.arm_model == "lightweight":
                masses.append(mass)  # diagonal
                forces.append(T - damp * dq)
                kinetic += 0.5 * ca.sum1(mass * dq**2)
            else:
                mfull, bias, pot, kin = _distributed_arm(q, dq, base, delta, mass, g)
                masses.append(mfull)
                forces.append(T - damp * dq - bias)
                potential += pot
                kinetic += kin
        kinetic += 0.5 * m0 * (y_vel[spec.n_q] ** 2 + y_vel[spec.n_q + 1] ** 2)
        kinetic += 0.5 * j0 * y_vel[spec.n_q + 2] ** 2
        f_obj = ca.vertcat(0, -m0 * g, 0)
        m_obj = ca.vertcat(m0, m0, j0)

        G = ca.vertcat(*constraint)
        self._constraint_sx, self._y_pos_sx = G, y_pos
        Phi = ca.jacobian(G, y_pos)
        Phi_dot_v = ca.jtimes(Phi @ y_vel, y_pos, y_vel)
        gamma = -Phi_dot_v - 2 * alpha * (Phi @ y_vel) - alpha**2 * G
        f_all = ca.vertcat(*forces, f_obj)
        tip_out = ca.vertcat(*tips)
        energy = kinetic + potential
        # Mfull^-1 [f, Phi^T], block by block: a division for the diagonal
        # lightweight inertia; for the dense distributed-mass inertia a Cholesky
        # factorization written out in SX (fastest code) up to UNROLL_LIMIT elements,
        # CasADi's LDL linear solver in MX beyond (the unrolled code grows as n^3
        # and gcc needs minutes for it).
        cols = ca.horzcat(f_all, Phi.T)
        self.linear_solver = ("division" if spec.arm_model == "lightweight"
                              else "unrolled-cholesky" if n <= UNROLL_LIMIT else "ldl")
        x_sx, p_sx = x, p
        if self.linear_solver == "ldl":
            pieces = ca.Function("tp_pieces", [x, u, p],
                                 [cols, ca.horzcat(*masses), m_obj, Phi, gamma, tip_out, energy, G],
                                 {"cse": True})
            x, u, p = ca.MX.sym("x", x.shape[0]), ca.MX.sym("u", u.shape[0]), ca.MX.sym("p", p.shape[0])
            cols, m_arms, m_obj, Phi, gamma, tip_out, energy, G = pieces(x, u, p)
            y_vel = x[spec.n_pos :]
            solve_arm = [lambda rows, j=j: ca.solve(m_arms[:, j * n : (j + 1) * n], rows, "ldl") for j in range(k)]
        elif self.linear_solver == "unrolled-cholesky":
            solve_arm = [lambda rows, j=j: cholesky_solve(masses[j], rows) for j in range(k)]
        else:
            solve_arm = [lambda rows, j=j: rows / ca.repmat(masses[j], 1, rows.shape[1]) for j in range(k)]
        blocks = [solve_arm[j](cols[j * n : (j + 1) * n, :]) for j in range(k)]
        obj_rows = cols[spec.n_q :, :]
        blocks.append(obj_rows / ca.repmat(m_obj, 1, obj_rows.shape[1]))
        sol = ca.vertcat(*blocks)
        a_free, b_mat = sol[:, 0], sol[:, 1:]
        # The Schur complement Phi Mfull^-1 Phi^T is symmetric positive definite (independent constraints):
        # an LDL^T factorization written out in SX instead of CasADi's SX solve (a QR with square roots):
        # the lightweight 2 x 7 RHS in 796 instead of 959 operations, its RK4 step 15 % faster (measured).
        # QR in MX for the "ldl" model.
        lam = (ca.solve(Phi @ b_mat, gamma - Phi @ a_free, "qr") if self.linear_solver == "ldl"
               else ldl_solve(Phi @ b_mat, gamma - Phi @ a_free))
        xdot = ca.vertcat(y_vel, a_free + b_mat @ lam)
        yvec = self._output_vector(tip_out, lam, energy, G)
        opts = {"cse": True}
        self.rhs = ca.Function("tp_rhs", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"], opts)
        self._rhs_trig = None
        if isinstance(x, ca.SX):
            # The same expressions with the sine and cosine of every angle as a first output, which the callers
            # leave unused: CasADi orders the operations by a depth-first search of the outputs in turn, so the
            # generated C then computes sin q and cos q of each angle one after the other, which the C compiler
            # fuses into one sincos call (scattered through the code, half of the pairs were two calls; sin and
            # cos are half of a plant step's time). The values are those of the plain functions, bit for bit.
            trig = _trig_first(ca.vertcat(y_pos[: spec.n_q], y_pos[spec.n_q + 2]))
            self._rhs_trig = ca.Function("tp_rhs_trig", [x, u, p], [trig, xdot], opts)
            outputs_trig = ca.Function("tp_out_trig", [x, u, p], [trig, yvec], opts)
            X, U, P = (ca.MX.sym(name, v.shape[0]) for name, v in (("x", x), ("u", u), ("p", p)))
            self.outputs = ca.Function("tp_out", [X, U, P], [outputs_trig(X, U, P)[1]], ["x", "u", "p"], ["y"])
        else:
            self.outputs = ca.Function("tp_out", [x, u, p], [yvec], ["x", "u", "p"], ["y"], opts)
        z = ca.vertcat(x, u)
        sym = type(x)
        dx, du = sym.sym("dx", x.shape[0]), sym.sym("du", u.shape[0])
        dz = ca.vertcat(dx, du)
        # Forward directional derivative: the FMI directional derivatives and the
        # implicit method's Newton matrix are built from it (code size ~ rhs).
        self.forward = ca.Function(
            "tp_fwd", [x, u, p, dx, du],
            [ca.jtimes(xdot, z, dz), ca.jtimes(yvec, z, dz)],
            ["x", "u", "p", "dx", "du"], ["dxdot", "dy"], opts)
        self.jacobian_sparsity = ca.jacobian_sparsity(ca.vertcat(xdot, yvec), z)
        self._build_steps(x, u, p)
        self._build_init(self._constraint_sx, self._y_pos_sx, x_sx, p_sx)

    def _build_steps(self, x: ca.SX, u: ca.SX, p: ca.SX) -> None:
        X = ca.MX.sym("x", x.shape[0])
        U = ca.MX.sym("u", u.shape[0])
        P = ca.MX.sym("p", p.shape[0])
        H = ca.MX.sym("h")
        if self._rhs_trig is None:
            f = self.rhs
        else:
            f = lambda *args: self._rhs_trig(*args)[1]  # noqa: E731
        k1 = f(X, U, P)
        k2 = f(X + H / 2 * k1, U, P)
        k3 = f(X + H / 2 * k2, U, P)
        k4 = f(X + H * k3, U, P)
        x_next = X + H / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.rk4_step = ca.Function("tp_rk4", [X, U, P, H], [x_next], ["x", "u", "p", "h"],
                                    ["x_next"])
        # Two-stage Radau IIA (order 3, L-stable) with simplified Newton iterations
        # unrolled by hand, so that the step can be generated to C.
        a = np.array([[5 / 12, -1 / 12], [3 / 4, 1 / 4]])
        nx = x.shape[0]
        sweeps = self.forward.map(nx, "serial")
        Jx, _ = sweeps(X, U, P, ca.DM.eye(nx), ca.DM.zeros(u.shape[0], nx))
        eye = ca.MX.eye(nx)
        newton = ca.vertcat(
            ca.horzcat(eye - H * a[0, 0] * Jx, -H * a[0, 1] * Jx),
            ca.horzcat(-H * a[1, 0] * Jx, eye - H * a[1, 1] * Jx),
        )
        k_stage = ca.vertcat(k1, k1)
        for _ in range(RADAU_NEWTON_ITERATIONS):
            ka, kb = k_stage[:nx], k_stage[nx:]
            res = ca.vertcat(
                ka - f(X + H * (a[0, 0] * ka + a[0, 1] * kb), U, P),
                kb - f(X + H * (a[1, 0] * ka + a[1, 1] * kb), U, P),
            )
            k_stage = k_stage - ca.solve(newton, res, "qr")
        ka, kb = k_stage[:nx], k_stage[nx:]
        x_radau = X + H * (3 / 4 * ka + 1 / 4 * kb)
        self.radau_step = ca.Function("tp_radau", [X, U, P, H], [x_radau], ["x", "u", "p", "h"],
                                      ["x_next"])

    def _build_init(self, G: ca.SX, y_pos: ca.SX, x: ca.SX, p: ca.SX) -> None:
        """Consistent initialization: object pose from the tips, then min-norm Newton."""
        spec = self.spec
        k, n = spec.n_arms, spec.n_segments
        P = ca.MX.sym("p", p.shape[0])
        q0 = ca.vertcat(*[P[self.param_index[f"arm{j}.q0[{i}]"]]
                          for j in range(1, k + 1) for i in range(1, n + 1)])
        phi0 = P[self.param_index["object.phi0"]]
        length = P[self.param_index["object.length"]]
        centre = ca.MX.zeros(2)
        for j in range(1, k + 1):
            qj = q0[(j - 1) * n : j * n]
            delta = P[self.param_index[f"arm{j}.delta"]]
            base = ca.vertcat(P[self.param_index[f"arm{j}.base.x"]],
                              P[self.param_index[f"arm{j}.base.z"]])
            tip = base + delta * ca.vertcat(ca.sum1(ca.cos(qj)), ca.sum1(ca.sin(qj)))
            cx = P[self.param_index[f"arm{j}.contact.s"]] * length / 2
            centre += (tip - cx * ca.vertcat(ca.cos(phi0), ca.sin(phi0))) / k
        if k >= 2:
            # Orientation from the first and last contacts.
            q_first, q_last = q0[:n], q0[(k - 1) * n :]
            t_first = _tip_mx(P, self.param_index, 1, q_first)
            t_last = _tip_mx(P, self.param_index, k, q_last)
            ds = (P[self.param_index[f"arm{k}.contact.s"]]
                  - P[self.param_index["arm1.contact.s"]])
            d = (t_last - t_first) * ca.sign(ds + 1e-300)
            phi_est = ca.atan2(d[1], d[0])
            centre = ca.MX.zeros(2)
            for j in range(1, k + 1):
                tip = _tip_mx(P, self.param_index, j, q0[(j - 1) * n : j * n])
                cx = P[self.param_index[f"arm{j}.contact.s"]] * length / 2
                centre += (tip - cx * ca.vertcat(ca.cos(phi_est), ca.sin(phi_est))) / k
        else:
            phi_est = phi0
        ypos = ca.vertcat(q0, centre, phi_est)
        g_fun = ca.Function("tp_g", [y_pos, p], [G, ca.jacobian(G, y_pos)])
        for _ in range(INIT_NEWTON_ITERATIONS):
            gval, phi_mat = g_fun(ypos, P)
            ypos = ypos - phi_mat.T @ ca.solve(phi_mat @ phi_mat.T, gval, "qr")
        gval, _ = g_fun(ypos, P)
        x0 = ca.vertcat(ypos, ca.MX.zeros(spec.n_pos))
        self.initial_state = ca.Function("tp_init", [P], [x0, ca.mmax(ca.fabs(gval))], ["p"],
                                         ["x0", "residual"])

    def default_parameters(self) -> np.ndarray:
        return np.array([prm.start for prm in self.params])


RADAU_NEWTON_ITERATIONS = 4
UNROLL_LIMIT = 12  # elements per arm up to which the distributed inertia is factorized in unrolled SX
INIT_NEWTON_ITERATIONS = 12


def _trig_first(angles: ca.SX) -> ca.SX:
    """``sin`` and ``cos`` of every angle, interleaved (CSE merges them with the model's own)."""
    return ca.vertcat(*[f(angles[i]) for i in range(angles.shape[0]) for f in (ca.sin, ca.cos)])


def _tip_mx(P: ca.MX, index: dict[str, int], j: int, q: ca.MX) -> ca.MX:
    delta = P[index[f"arm{j}.delta"]]
    base = ca.vertcat(P[index[f"arm{j}.base.x"]], P[index[f"arm{j}.base.z"]])
    return base + delta * ca.vertcat(ca.sum1(ca.cos(q)), ca.sum1(ca.sin(q)))


def _distributed_arm(
    q: ca.SX, dq: ca.SX, base: ca.SX, delta: ca.SX, mass: ca.SX, g: ca.SX
) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """Mass matrix, velocity+gravity bias, potential and kinetic energy of one arm.

    Element ``i`` is a uniform rod of mass ``mass[i]``; its centre is at
    ``base + delta * sum_l a_il u_l`` with ``u_l = (cos q_l, sin q_l)`` and
    ``a_il = 1`` (l < i), ``1/2`` (l = i), ``0`` (l > i). With
    ``Wt = A^T diag(mass) A`` this gives, in O(n^2) terms::

        M_lk  = delta^2 Wt_lk cos(q_l - q_k) + delta_lk mass_l delta^2 / 12
        h_l   = delta^2 sum_k Wt_lk sin(q_l - q_k) q_k'^2 + g delta cos(q_l) (A^T mass)_l
    """
    n = q.shape[0]
    # Wt = A^T diag(mass) A and A^T mass from suffix sums S_j = sum_{i >= j} mass_i,
    # in O(n^2) terms (the triple product would be O(n^3) in the generated code):
    # Wt_lk = S_{max(l,k)+1} + mass_k / 2 for l < k (symmetric), Wt_kk = S_{k+1} + mass_k / 4.
    suffix = [ca.SX(0)] * (n + 1)
    for i in reversed(range(n)):
        suffix[i] = suffix[i + 1] + mass[i]
    wt = ca.SX(n, n)
    for k in range(n):
        wt[k, k] = suffix[k + 1] + mass[k] / 4
        for row in range(k):
            wt[row, k] = wt[k, row] = suffix[k + 1] + mass[k] / 2
    at_mass = ca.vertcat(*[suffix[i + 1] + mass[i] / 2 for i in range(n)])
    prefix = [ca.SX(0)] * n  # A @ sin(q): sum_{l < i} sin q_l + sin q_i / 2
    c, s = ca.cos(q), ca.sin(q)
    cos_diff = c @ c.T + s @ s.T  # cos(q_l - q_k)
    sin_diff = s @ c.T - c @ s.T  # sin(q_l - q_k)
    inertia = delta**2 * (wt * cos_diff) + ca.diag(mass * delta**2 / 12)
    bias = delta**2 * ((wt * sin_diff) @ (dq**2)) + g * delta * c * at_mass
    running = ca.SX(0)
    for i in range(n):
        prefix[i] = running + s[i] / 2
        running = running + s[i]
    zc = base[1] + delta * ca.vertcat(*prefix)
    potential = g * ca.dot(mass, zc)
    kinetic = 0.5 * ca.dot(dq, inertia @ dq)
    return inertia, bias, potential, kinetic


def cholesky_solve(a: ca.SX, b: ca.SX) -> ca.SX:
    """Solve ``a x = b`` for symmetric positive definite ``a``, written out in SX."""
    n = a.shape[0]
    lower = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            acc = a[i, j]
            for m in range(j):
                acc -= lower[i][m] * lower[j][m]
            lower[i][j] = ca.sqrt(acc) if i == j else acc / lower[j][j]
    by_diagonal = lambda i, v: v / lower[i][i]  # noqa: E731
    return _substitute(lower, b, by_diagonal, lambda i, v: v, by_diagonal)


def ldl_solve(a: ca.SX, b: ca.SX) -> ca.SX:
    """Solve ``a x = b`` for symmetric positive definite ``a`` by ``a = L D L^T``, written out in SX.

    No square roots (CasADi's SX ``solve`` is a QR with them); only the lower
    triangle of ``a`` is read.
    """
    n = a.shape[0]
    lower = [[None] * n for _ in range(n)]  # unit lower triangular L, below the diagonal
    diag, inv_d = [None] * n, [None] * n
    for j in range(n):
        ld = [lower[j][m] * diag[m] for m in range(j)]  # L_jm D_m
        d = a[j, j]
        for m in range(j):
            d -= ld[m] * lower[j][m]
        diag[j], inv_d[j] = d, 1 / d
        for i in range(j + 1, n):
            acc = a[i, j]
            for m in range(j):
                acc -= lower[i][m] * ld[m]
            lower[i][j] = acc * inv_d[j]
    unchanged = lambda i, v: v  # noqa: E731
    return _substitute(lower, b, unchanged, lambda i, v: v * inv_d[i], unchanged)


def _substitute(lower: list, b: ca.SX, forward_end: Callable, backward_start: Callable,
                backward_end: Callable) -> ca.SX:
    """``x`` of ``L y = b``, then ``L^T x = y``, column by column (``lower[i][m]``: ``L`` below the diagonal).

    ``forward_end(i, v)`` makes ``y_i`` of the forward sum ``v``, ``backward_start(i, y_i)``
    starts the backward sum of ``x_i`` and ``backward_end(i, v)`` makes ``x_i`` of it: the
    diagonal of a Cholesky factor divides, that of an ``LDL^T`` one is 1 with ``D^-1`` scaling.
    """
    n = len(lower)
    cols = []
    for col in range(b.shape[1]):
        y = [None] * n
        for i in range(n):
            acc = b[i, col]
            for m in range(i):
                acc -= lower[i][m] * y[m]
            y[i] = forward_end(i, acc)
        x = [None] * n
        for i in reversed(range(n)):
            acc = backward_start(i, y[i])
            for m in range(i + 1, n):
                acc -= lower[m][i] * x[m]
            x[i] = backward_end(i, acc)
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)
