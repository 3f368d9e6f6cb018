"""The force distribution's NLP built with CasADi, and its solvers: nlpsol, the closed form, the compiled step.

The problem of :mod:`controllers.force_distribution` (eq. (3)-(7)) as one
symbolic NLP per configuration, and the back ends the block calls: ``nlpsol``
from Python (``'sqp'``, ``'ipopt'``) and the generated C of ``'compiled'``
(the closed-form solve for two contacts and the quadratic index, then
sqpmethod + qrqp, with the certificate of :mod:`controllers.force_certificate`).
"""

from __future__ import annotations

import ctypes
import functools
import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from controllers.compiled import compile_function
from controllers.force_certificate import _Constants, _kkt_violation, _torque_free, _violation
from controllers.force_config import N_PARAMS, ConfigError, ForceDistributionConfig, Status

#: Regularisation of the zero Hessian of the linear index, see _sqp_options.
_LP_CONVEXIFY_MARGIN = 1e-12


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
    ``s_next`` as in :mod:`controllers.force_distribution`: the state keeps an optimum only (when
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
