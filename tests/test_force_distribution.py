"""Tests of the force-distribution upper level (controllers.force_distribution).

The reference solutions come from code written here from the problem statement
only, independent of the module under test:

* quadratic index: exact enumeration of the KKT systems over active sets (the
  problem is strictly convex, so the one KKT point found is the optimum);
* linear index: scipy's HiGHS LP solver;
* feasibility class of a demand: an LP maximising the margin ``t`` by which all
  inequalities can be tightened (``t > 1e-6``: robustly feasible, ``t < -1e-6``:
  robustly infeasible); demands in between are not used.
"""

from __future__ import annotations

import itertools
import math
import threading

import numpy as np
import pytest
from scipy.optimize import linprog, nnls

from controllers.block import Block, SignalError
from controllers.force_certificate import _Constants, _kkt_violation, constraint_violation
from controllers.force_config import (
    DEFAULT_MU,
    INPUTS,
    METHODS,
    ConfigError,
    ForceDistributionConfig,
    Status,
    force_output_names,
)
from controllers.force_distribution import ForceDistribution
from controllers.force_solvers import closed_form_applies, closed_form_solve_function

SEED = 20240917
FEAS_TOL = 1e-9
FORCE_TOL = 1e-6  # N, agreement with the independent solvers
N_RANDOM = 1000
PAPER_LINEAR_C = ((0.7, -0.4), (0.3, 1.1))  # generic weights of the linear index
K3 = {
    "n_contacts": 3,
    "contact_positions": ((-0.1, 0.0), (0.1, 0.0), (0.0, -0.02)),
    "contact_normals": ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0)),
}
K4 = {
    "n_contacts": 4,
    "contact_positions": ((-0.1, 0.01), (0.1, 0.01), (-0.1, -0.01), (0.1, -0.01)),
    "contact_normals": ((1.0, 0.0), (-1.0, 0.0), (1.0, 0.0), (-1.0, 0.0)),
}


# -- independent reference ----------------------------------------------------------


def reference_matrices(cfg: ForceDistributionConfig, phi, acc, mass, inertia):
    """``A_eq x = b_eq`` and ``A_ub x <= b_ub`` (cone rows, then F.N >= 0, then bounds)."""
    k = cfg.n_contacts
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    offsets = np.asarray(cfg.positions) @ rot.T
    normals = np.asarray(cfg.normals) @ rot.T
    tangents = np.column_stack([-normals[:, 1], normals[:, 0]])
    a_eq = np.zeros((3, 2 * k))
    a_eq[0, 0::2] = 1.0
    a_eq[1, 1::2] = 1.0
    a_eq[2, 0::2] = -offsets[:, 1]
    a_eq[2, 1::2] = offsets[:, 0]
    b_eq = np.array([mass * acc[0], mass * (acc[1] + cfg.g), inertia * acc[2]])
    cone, normal = [], []
    for j in range(k):
        for sign in (1.0, -1.0):  # sign * F.T - mu F.N <= 0
            row = np.zeros(2 * k)
            row[2 * j : 2 * j + 2] = sign * tangents[j] - cfg.mu * normals[j]
            cone.append(row)
        row = np.zeros(2 * k)
        row[2 * j : 2 * j + 2] = -normals[j]
        normal.append(row)
    eye = np.eye(2 * k)
    a_ub = np.vstack([cone, normal, eye, -eye])
    b_ub = np.concatenate([np.zeros(3 * k), np.full(4 * k, cfg.f_max)])
    return a_eq, b_eq, a_ub, b_ub, 2 * k  # the first 2k rows are the cone rows


def reference_violation(cfg, forces, phi, acc, mass, inertia) -> float:
    a_eq, b_eq, a_ub, b_ub, _ = reference_matrices(cfg, phi, acc, mass, inertia)
    x = np.asarray(forces, dtype=float).ravel()
    return max(float(np.max(np.abs(a_eq @ x - b_eq))), float(np.max(a_ub @ x - b_ub)), 0.0)


def feasibility_margin(cfg, phi, acc, mass, inertia) -> float:
    """Largest ``t <= 1`` with all inequalities tightened by ``t`` still feasible."""
    a_eq, b_eq, a_ub, b_ub, _ = reference_matrices(cfg, phi, acc, mass, inertia)
    n = a_eq.shape[1]
    c = np.zeros(n + 1)
    c[-1] = -1.0
    res = linprog(
        c,
        A_ub=np.hstack([a_ub, np.ones((a_ub.shape[0], 1))]),
        b_ub=b_ub,
        A_eq=np.hstack([a_eq, np.zeros((3, 1))]),
        b_eq=b_eq,
        bounds=[(None, None)] * n + [(-1e3, 1.0)],
        method="highs",
    )
    return float(res.x[-1]) if res.status == 0 else -math.inf


def reference_qp(cfg, phi, acc, mass, inertia) -> np.ndarray | None:
    """Exact minimiser of ``sum w F^2`` by active-set enumeration (None: infeasible)."""
    a_eq, b_eq, a_ub, b_ub, n_cone = reference_matrices(cfg, phi, acc, mass, inertia)
    n = a_eq.shape[1]
    rows = np.vstack([a_ub[:n_cone], a_ub[3 * n // 2 :]])  # F.N >= 0 is implied: left out
    rhs = np.concatenate([b_ub[:n_cone], b_ub[3 * n // 2 :]])
    h = 2.0 * np.diag(np.asarray(cfg.weights).ravel())
    rank_eq = np.linalg.matrix_rank(a_eq)
    for size in range(n - rank_eq + 1):
        subsets = list(itertools.combinations(range(rows.shape[0]), size))
        dim = n + 3 + size
        mats = np.zeros((len(subsets), dim, dim))
        vecs = np.zeros((len(subsets), dim))
        for i, subset in enumerate(subsets):
            act = rows[list(subset)]
            cons = np.vstack([a_eq, act])
            mats[i, :n, :n] = h
            mats[i, :n, n:] = cons.T
            mats[i, n:, :n] = cons
            vecs[i, n:] = np.concatenate([b_eq, rhs[list(subset)]])
        ok = np.linalg.cond(mats) < 1e10
        if not np.any(ok):
            continue
        sols = np.linalg.solve(mats[ok], vecs[ok][..., None])[..., 0]
        for sol in sols:
            x, lam = sol[:n], sol[n + 3 :]
            if np.all(rows @ x <= rhs + 1e-9) and np.all(lam >= -1e-9):
                return x.reshape(-1, 2)
    return None


def reference_lp(cfg, phi, acc, mass, inertia):
    """HiGHS optimum of the linear index: (forces or None, objective, unique?)."""
    a_eq, b_eq, a_ub, b_ub, _ = reference_matrices(cfg, phi, acc, mass, inertia)
    c = np.asarray(cfg.weights).ravel()
    res = linprog(c, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq,
                  bounds=[(None, None)] * c.size, method="highs")
    if res.status != 0:
        return None, math.nan, False
    # unique iff c is not orthogonal to the (here one-dimensional) null space of A_eq
    null = np.linalg.svd(a_eq)[2][3:]
    unique = null.shape[0] == 1 and abs(float(null[0] @ c)) > 1e-6 * np.linalg.norm(c)
    return res.x.reshape(-1, 2), float(res.fun), unique


def kkt_certificate(cfg, forces, phi, acc, mass, inertia) -> float:
    """Stationarity residual with multipliers fitted by NNLS on the active set."""
    a_eq, b_eq, a_ub, b_ub, _ = reference_matrices(cfg, phi, acc, mass, inertia)
    x = np.asarray(forces).ravel()
    w = np.asarray(cfg.weights).ravel()
    grad = w if cfg.objective == "linear" else 2.0 * w * x
    active = a_ub[b_ub - a_ub @ x <= 1e-7]
    basis = np.hstack([a_eq.T, -a_eq.T, active.T])  # grad + basis @ mult = 0, mult >= 0
    _, resid = nnls(basis, -grad, maxiter=2000)
    return resid / (1.0 + np.max(np.abs(grad)))


# -- random demands ---------------------------------------------------------------


def random_demand(rng: np.random.Generator):
    phi = rng.uniform(-math.pi, math.pi)
    acc = np.array([rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(-1500, 1500)])
    mass = rng.uniform(0.8, 1.4)
    return phi, acc, mass


def classified_demands(cfg, n_feasible, n_infeasible, seed):
    """Robustly feasible and robustly infeasible demands ``(phi, acc, mass, inertia)``."""
    rng = np.random.default_rng(seed)
    feasible, infeasible = [], []
    while len(feasible) < n_feasible or len(infeasible) < n_infeasible:
        phi, acc, mass = random_demand(rng)
        inertia = cfg.inertia_for(mass)
        margin = feasibility_margin(cfg, phi, acc, mass, inertia)
        if margin > 1e-6 and len(feasible) < n_feasible:
            feasible.append((phi, acc, mass, inertia))
        elif margin < -1e-6 and len(infeasible) < n_infeasible:
            infeasible.append((phi, acc, mass, inertia))
    return feasible, infeasible


@pytest.fixture(scope="module")
def paper_quadratic() -> ForceDistributionConfig:
    return ForceDistributionConfig()


@pytest.fixture(scope="module")
def paper_linear() -> ForceDistributionConfig:
    return ForceDistributionConfig(objective="linear", linear_weights=PAPER_LINEAR_C)


@pytest.fixture(scope="module")
def demands(paper_quadratic):
    # the feasible set does not depend on the index, so one classification serves both
    return classified_demands(paper_quadratic, N_RANDOM, 300, SEED)


_SOLVERS: dict[tuple, ForceDistribution] = {}


def solver(cfg: ForceDistributionConfig, method: str) -> ForceDistribution:
    """One built solver per (config, method) for the whole module (the builds are cached)."""
    key = (cfg, method)
    if key not in _SOLVERS:
        _SOLVERS[key] = ForceDistribution(
            ForceDistributionConfig.from_dict({**vars(cfg), "method": method})
        )
    return _SOLVERS[key]


# -- against the independent solvers ------------------------------------------------


def test_reference_generator_yields_both_classes(demands):
    feasible, infeasible = demands
    assert len(feasible) == N_RANDOM and len(infeasible) == 300


@pytest.mark.parametrize("method", METHODS)
def test_quadratic_matches_enumeration(paper_quadratic, demands, method):
    feasible, _ = demands
    fd = solver(paper_quadratic, method)
    worst = 0.0
    for phi, acc, mass, inertia in feasible:
        ref = reference_qp(paper_quadratic, phi, acc, mass, inertia)
        assert ref is not None
        forces, status = fd.solve(phi, acc, mass=mass)
        assert status is Status.OPTIMAL, (phi, acc, mass)
        assert reference_violation(paper_quadratic, forces, phi, acc, mass, inertia) <= FEAS_TOL
        worst = max(worst, float(np.max(np.abs(forces - ref))))
    assert worst <= FORCE_TOL


def test_closed_form_alone_certifies_the_feasible_and_rejects_the_infeasible(paper_quadratic, demands):
    """The compiled path's closed form by itself: every feasible demand certified at the optimum, no infeasible one.

    (It is only a shortcut: the iterative solve takes over where it is not certified, so the
    compiled path's own tests cannot tell whether it is used.)
    """
    feasible, infeasible = demands
    assert closed_form_applies(paper_quadratic)
    assert not closed_form_applies(ForceDistributionConfig(objective="linear", linear_weights=PAPER_LINEAR_C))
    assert not closed_form_applies(ForceDistributionConfig(**K3))
    solve = closed_form_solve_function(paper_quadratic)
    n_x, n_g = 4, 7
    start = np.zeros(2 * n_x + n_g)
    worst = 0.0
    for phi, acc, mass, inertia in feasible:
        w = np.asarray(solve(np.concatenate([[phi, *acc, mass, inertia], start]))).ravel()
        feas, kkt = w[2 * n_x + n_g], w[2 * n_x + n_g + 1]
        assert feas <= paper_quadratic.feas_tol and kkt <= paper_quadratic.opt_tol, (phi, acc, mass)
        ref = reference_qp(paper_quadratic, phi, acc, mass, inertia)
        worst = max(worst, float(np.max(np.abs(w[:n_x].reshape(2, 2) - ref))))
    assert worst <= FORCE_TOL
    for phi, acc, mass, inertia in infeasible:
        w = np.asarray(solve(np.concatenate([[phi, *acc, mass, inertia], start]))).ravel()
        assert w[2 * n_x + n_g] > paper_quadratic.feas_tol


@pytest.mark.parametrize("method", METHODS)
def test_linear_matches_highs(paper_linear, demands, method):
    feasible, _ = demands
    fd = solver(paper_linear, method)
    c = np.asarray(paper_linear.weights)
    n_unique = 0
    for phi, acc, mass, inertia in feasible:
        ref, ref_obj, unique = reference_lp(paper_linear, phi, acc, mass, inertia)
        assert ref is not None
        forces, status = fd.solve(phi, acc, mass=mass)
        assert status is Status.OPTIMAL, (phi, acc, mass)
        assert reference_violation(paper_linear, forces, phi, acc, mass, inertia) <= FEAS_TOL
        assert float(np.sum(c * forces)) == pytest.approx(ref_obj, abs=FORCE_TOL)
        if unique:
            n_unique += 1
            assert np.max(np.abs(forces - ref)) <= FORCE_TOL
    assert n_unique >= 0.99 * len(feasible)


@pytest.mark.parametrize("objective", ["quadratic", "linear"])
@pytest.mark.parametrize("method", METHODS)
def test_random_infeasible_demands_flagged(paper_quadratic, paper_linear, demands, method,
                                           objective):
    cfg = paper_quadratic if objective == "quadratic" else paper_linear
    _, infeasible = demands
    if method == "ipopt":
        infeasible = infeasible[:60]  # IPOPT needs its restoration phase: slow
    fd = solver(cfg, method)
    for phi, acc, mass, _ in infeasible:
        _, status = fd.solve(phi, acc, mass=mass)
        assert status is Status.INFEASIBLE, (phi, acc, mass)


@pytest.mark.parametrize("contacts", [K3, K4], ids=["k3", "k4"])
def test_more_contacts_certified(contacts):
    """k = 3, 4: every method optimal, KKT certified by NNLS, methods agree; k = 3 exact."""
    cfg = ForceDistributionConfig(**contacts)
    feasible, infeasible = classified_demands(cfg, 60, 20, SEED + cfg.n_contacts)
    for phi, acc, mass, inertia in feasible:
        results = [solver(cfg, m).solve(phi, acc, mass=mass) for m in METHODS]
        for forces, status in results:
            assert status is Status.OPTIMAL
            assert reference_violation(cfg, forces, phi, acc, mass, inertia) <= FEAS_TOL
            assert kkt_certificate(cfg, forces, phi, acc, mass, inertia) <= 1e-7
        for forces, _ in results[1:]:
            assert np.max(np.abs(forces - results[0][0])) <= FORCE_TOL
    if cfg.n_contacts == 3:
        for phi, acc, mass, inertia in feasible[:20]:
            ref = reference_qp(cfg, phi, acc, mass, inertia)
            forces, _ = solver(cfg, "compiled").solve(phi, acc, mass=mass)
            assert np.max(np.abs(forces - ref)) <= FORCE_TOL
    for phi, acc, mass, _ in infeasible:
        for m in METHODS:
            assert solver(cfg, m).solve(phi, acc, mass=mass)[1] is Status.INFEASIBLE


def test_single_contact_is_determined():
    """k = 1 at the centre (support from below): F = m (a + g) when the cone allows it."""
    cfg = ForceDistributionConfig(
        n_contacts=1, contact_positions=((0.0, 0.0),), contact_normals=((0.0, 1.0),)
    )
    for method in METHODS:
        fd = solver(cfg, method)
        forces, status = fd.solve(0.0, (1.0, 0.5, 0.0))
        assert status is Status.OPTIMAL
        np.testing.assert_allclose(forces, [[1.0, 10.31]], atol=1e-9)
        assert fd.solve(0.0, (0.0, 0.0, 3.0))[1] is Status.INFEASIBLE  # no torque
        assert fd.solve(0.0, (6.0, 0.0, 0.0))[1] is Status.INFEASIBLE  # outside the cone


# -- closed form and specific infeasible demands ------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("mass", [0.8, 1.0, 1.4])
@pytest.mark.parametrize("mu", [0.3, DEFAULT_MU, 0.9])
def test_symmetric_grasp_closed_form(method, mass, mu):
    cfg = ForceDistributionConfig(mu=mu)
    forces, status = solver(cfg, method).solve(0.0, (0.0, 0.0, 0.0), mass=mass)
    assert status is Status.OPTIMAL
    weight = mass * cfg.g
    np.testing.assert_allclose(np.linalg.norm(forces, axis=1),
                               weight / 2 * math.sqrt(1 + 1 / mu**2), atol=1e-8)
    np.testing.assert_allclose(forces, [[weight / (2 * mu), weight / 2],
                                        [-weight / (2 * mu), weight / 2]], atol=1e-8)


def test_paper_value_10_97_newton():
    forces, status = solver(ForceDistributionConfig(), "compiled").solve(0.0, (0.0, 0.0, 0.0))
    assert status is Status.OPTIMAL
    assert np.linalg.norm(forces, axis=1) == pytest.approx([10.9679, 10.9679], abs=1e-4)
    assert forces[0, 0] == pytest.approx(-forces[1, 0], abs=1e-12)


@pytest.mark.parametrize("objective", ["quadratic", "linear"])
@pytest.mark.parametrize("method", METHODS)
def test_specific_infeasible_demands(method, objective):
    weights = PAPER_LINEAR_C if objective == "linear" else None
    cfg = ForceDistributionConfig(objective=objective, linear_weights=weights)
    fd = solver(cfg, method)
    # 200 m/s^2 sideways needs 200 N > 2 x 50 N
    assert fd.solve(0.0, (200.0, 0.0, 0.0))[1] is Status.INFEASIBLE
    # 60 m/s^2 upwards: each contact would carry 35 N of F_z, which needs F_x = 70 N > 50 N
    assert fd.solve(0.0, (0.0, 60.0, 0.0))[1] is Status.INFEASIBLE
    # then a feasible demand is solved again (the warm start was reset)
    assert fd.solve(0.0, (0.0, 0.0, 0.0))[1] is Status.OPTIMAL
    slippery = ForceDistributionConfig(mu=0.01, objective=objective, linear_weights=weights)
    fd = solver(slippery, method)
    # at rest the weight is tangential to both contacts: F_x = m g / (2 mu) = 490 N > 50 N
    assert fd.solve(0.0, (0.0, 0.0, 0.0))[1] is Status.INFEASIBLE
    # rod vertical: normals vertical, a lateral 5 m/s^2 needs more than mu * 100 N = 1 N
    assert fd.solve(math.pi / 2, (5.0, 0.0, 0.0))[1] is Status.INFEASIBLE
    assert fd.solve(math.pi / 2, (0.0, 0.0, 0.0))[1] is Status.OPTIMAL


# -- methods agree, generated code = interpreted ----------------------------------------


@pytest.mark.parametrize("objective", ["quadratic", "linear"])
def test_methods_agree_on_mixed_demands(objective):
    weights = PAPER_LINEAR_C if objective == "linear" else None
    cfg = ForceDistributionConfig(objective=objective, linear_weights=weights)
    rng = np.random.default_rng(SEED + 7)
    n_optimal = 0
    for _ in range(200):
        phi, acc, mass = random_demand(rng)
        results = [solver(cfg, m).solve(phi, acc, mass=mass) for m in METHODS]
        statuses = {s for _, s in results}
        margin = feasibility_margin(cfg, phi, acc, mass, cfg.inertia_for(mass))
        if abs(margin) < 1e-6:
            continue  # on the boundary: the class depends on the tolerances
        assert len(statuses) == 1, (phi, acc, mass, results)
        if results[0][1] is Status.OPTIMAL:
            n_optimal += 1
            for forces, _ in results[1:]:
                assert np.max(np.abs(forces - results[0][0])) <= FORCE_TOL
    assert 40 <= n_optimal <= 160


def test_generated_code_equals_interpreted(paper_quadratic, paper_linear):
    rng = np.random.default_rng(SEED + 11)
    for cfg in (paper_quadratic, paper_linear):
        backend = solver(cfg, "compiled")._backend
        demand, state, tol = (b.reshape(-1) for b in backend.fast.input_buffers)
        for _ in range(200):
            phi, acc, mass = random_demand(rng)
            demand[:] = [phi, *acc, mass, cfg.inertia_for(mass)]
            expected = [np.asarray(v).ravel() for v in backend.interpreted(demand, state, tol)]
            backend.fast.call()
            got = [b.reshape(-1).copy() for b in backend.fast.output_buffers]
            for g, e in zip(got, expected, strict=True):
                np.testing.assert_allclose(g, e, rtol=1e-12, atol=1e-11)
            state[:] = got[1]  # walk along warm starts as in use


def test_compiled_certificate_equals_python_checks(paper_quadratic, paper_linear):
    """The C certificate and the plain-Python checks compute the same numbers."""
    rng = np.random.default_rng(SEED + 13)
    for cfg in (paper_quadratic, paper_linear, ForceDistributionConfig(**K3)):
        fd = solver(cfg, "sqp")
        consts = _Constants.of(cfg)
        n, ng = 2 * cfg.n_contacts, 3 + 2 * cfg.n_contacts
        for _ in range(100):
            phi, acc, mass = random_demand(rng)
            params = [phi, *acc, mass, cfg.inertia_for(mass)]
            x = rng.uniform(-60, 60, n)
            lam_x = rng.normal(size=n) * (rng.uniform(size=n) < 0.5)
            lam_g = rng.normal(size=ng)
            feas, kkt = (float(v) for v in fd.problem.check(x, lam_x, lam_g, params))
            assert feas == pytest.approx(
                constraint_violation(cfg, x.reshape(-1, 2), phi, acc, mass, params[5]),
                rel=1e-12, abs=1e-12)
            assert feas == pytest.approx(
                reference_violation(cfg, x, phi, acc, mass, params[5]), rel=1e-9, abs=1e-9)
            assert kkt == pytest.approx(
                _kkt_violation(consts, x.tolist(), lam_x.tolist(), lam_g.tolist(), phi),
                rel=1e-12, abs=1e-12)


def test_warm_start_does_not_change_results(paper_quadratic, demands):
    feasible, infeasible = demands
    cold = ForceDistribution(ForceDistributionConfig(warm_start=False))
    warm = solver(paper_quadratic, "compiled")
    warm.reset()
    sequence = feasible[:150] + infeasible[:30] + feasible[150:200]
    for phi, acc, mass, _ in sequence:
        f_cold, s_cold = cold.solve(phi, acc, mass=mass)
        f_warm, s_warm = warm.solve(phi, acc, mass=mass)
        assert s_cold is s_warm
        if s_cold is Status.OPTIMAL:
            assert np.max(np.abs(f_cold - f_warm)) <= 1e-9


def test_blocks_in_two_threads_solve_as_in_one(paper_quadratic, demands):
    """Each thread has the generated SQP's memory pool (controllers.compiled.thread_local_statics).

    A shared pool made a call that found it taken by the other thread fail
    (status 1, at once in a local sweep of threads).
    """
    feasible, infeasible = demands
    sequence = (feasible[:150] + infeasible[:30]) * 4

    def solve_all(block: ForceDistribution) -> list[tuple[np.ndarray, Status]]:
        block.reset()
        return [(np.array(f), s) for f, s in (block.solve(phi, acc, mass=mass) for phi, acc, mass, _ in sequence)]

    blocks = [ForceDistribution(paper_quadratic) for _ in range(2)]
    expected = solve_all(blocks[0])
    got: list[list[tuple[np.ndarray, Status]]] = [[], []]
    threads = [threading.Thread(target=lambda i=i: got[i].extend(solve_all(blocks[i]))) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for results in got:
        assert [s for _, s in results] == [s for _, s in expected]
        assert all(np.array_equal(f, e) for (f, _), (e, _) in zip(results, expected, strict=True))


def test_warm_start_from_a_degenerate_optimum():
    """Regression: qrqp stalled when warm-started with the multipliers of this grasp at rest."""
    cfg = ForceDistributionConfig(**K4)
    for method in ("sqp", "compiled"):
        fd = ForceDistribution(ForceDistributionConfig.from_dict({**vars(cfg), "method": method}))
        assert fd.solve(0.0, (0.0, 0.0, 0.0))[1] is Status.OPTIMAL
        forces, status = fd.solve(0.0, (1.0, 0.0, 0.0))
        assert status is Status.OPTIMAL
        assert kkt_certificate(cfg, forces, 0.0, (1.0, 0.0, 0.0), 1.0, cfg.inertia_for(1.0)) < 1e-7


# -- the block ---------------------------------------------------------------------------


def test_block_interface(paper_quadratic):
    fd = solver(paper_quadratic, "compiled")
    assert isinstance(fd, Block)
    assert fd.name == "force" and fd.dt is None
    assert fd.inputs == INPUTS == (
        "object.phi_d", "object.ddx_d", "object.ddz_d", "object.ddphi_d")
    assert fd.outputs == (
        "arm1.F_d.x", "arm1.F_d.z", "arm2.F_d.x", "arm2.F_d.z", "force.status")
    assert fd.outputs == force_output_names(2)
    assert fd.unit_of("arm2.F_d.z") == "N"
    assert fd.unit_of("object.ddphi_d") == "rad/s2"
    assert fd.unit_of("force.status") == "1"
    u = fd.input_vector({"object.phi_d": 0.1, "object.ddx_d": 1.0, "object.ddz_d": -2.0,
                         "object.ddphi_d": 30.0})
    y = fd.step(0.0, u)
    forces, status = fd.solve(0.1, (1.0, -2.0, 30.0))
    assert y.shape == (5,) and y[-1] == 0.0
    np.testing.assert_allclose(y[:4], forces.ravel(), atol=1e-12)
    out = fd.output_dict(fd.step(0.0, np.array([0.0, 200.0, 0.0, 0.0])))
    assert out["force.status"] == float(Status.INFEASIBLE)
    fd.reset()
    with pytest.raises(SignalError, match="shape"):
        fd.step(0.0, np.zeros(3))
    with pytest.raises(SignalError, match="finite"):
        fd.step(0.0, np.array([0.0, math.nan, 0.0, 0.0]))


def test_block_mass_sweep(paper_quadratic):
    fd = ForceDistribution(paper_quadratic)
    u = np.array([0.2, 1.0, 2.0, 50.0])
    for mass in (0.8, 1.1, 1.4):
        fd.mass = mass
        y = fd.step(0.0, u).copy()
        assert y[-1] == 0.0
        forces = y[:4].reshape(2, 2)
        np.testing.assert_allclose(forces.sum(axis=0), [mass * 1.0, mass * (2.0 + 9.81)],
                                   atol=1e-9)
        np.testing.assert_allclose(fd.solve(0.2, u[1:], mass=mass)[0], forces, atol=1e-12)
        inertia = mass * 0.2**2 / 12
        assert constraint_violation(paper_quadratic, forces, 0.2, u[1:], mass, inertia) <= 1e-9
    with pytest.raises(SignalError, match="mass"):
        fd.mass = -1.0


def test_explicit_inertia_is_used():
    cfg = ForceDistributionConfig(inertia=0.01)
    forces, status = solver(cfg, "compiled").solve(0.0, (0.0, 0.0, 100.0), mass=1.2)
    assert status is Status.OPTIMAL
    torque = 0.1 * (forces[1, 1] - forces[0, 1])
    assert torque == pytest.approx(0.01 * 100.0, abs=1e-9)
    forces, _ = solver(cfg, "compiled").solve(0.0, (0.0, 0.0, 100.0), inertia=0.02)
    assert 0.1 * (forces[1, 1] - forces[0, 1]) == pytest.approx(2.0, abs=1e-9)


def test_solve_validates_demand():
    fd = solver(ForceDistributionConfig(), "sqp")
    with pytest.raises(SignalError, match="acc"):
        fd.solve(0.0, (1.0, 2.0))
    with pytest.raises(SignalError, match="acc"):
        fd.solve(0.0, (1.0, math.inf, 2.0))
    with pytest.raises(SignalError, match="phi"):
        fd.solve(math.nan, (0.0, 0.0, 0.0))
    with pytest.raises(SignalError, match="mass"):
        fd.solve(0.0, (0.0, 0.0, 0.0), mass=0.0)
    with pytest.raises(SignalError, match="inertia"):
        fd.solve(0.0, (0.0, 0.0, 0.0), inertia=-1.0)


def test_status_labels():
    assert [s.label for s in Status] == ["optimal", "infeasible", "failed"]
    assert [int(s) for s in Status] == [0, 1, 2]


# -- configuration validation -----------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"n_contacts": 0}, "n_contacts"),
        ({"n_contacts": 5}, "n_contacts"),
        ({"n_contacts": 2.0}, "n_contacts"),
        ({"n_contacts": 3}, "contact_positions"),
        ({"contact_positions": ((0.0, 0.0),)}, "contact_positions"),
        ({"contact_positions": ((0.0, math.nan), (0.1, 0.0))}, "contact_positions"),
        ({"contact_normals": ((1.0, 0.0), (-2.0, 0.0))}, "contact_normals"),
        ({"contact_normals": "up"}, "contact_normals"),
        ({"mu": 0.0}, "mu"),
        ({"mu": -0.5}, "mu"),
        ({"mu": math.inf}, "mu"),
        ({"f_max": 0.0}, "f_max"),
        ({"mass": "1"}, "mass"),
        ({"mass": True}, "mass"),
        ({"object_length": -0.2}, "object_length"),
        ({"inertia": 0.0}, "inertia"),
        ({"g": -9.81}, "g"),
        ({"g": math.nan}, "g"),
        ({"objective": "cubic"}, "objective"),
        ({"objective": "linear"}, "linear_weights"),
        ({"linear_weights": PAPER_LINEAR_C}, "linear_weights"),
        ({"objective": "linear", "linear_weights": ((1.0, 2.0),)}, "linear_weights"),
        ({"quadratic_weights": ((1.0, 1.0), (1.0, 0.0))}, "quadratic_weights"),
        ({"objective": "linear", "linear_weights": PAPER_LINEAR_C,
          "quadratic_weights": ((1.0, 1.0), (1.0, 1.0))}, "quadratic_weights"),
        ({"method": "osqp"}, "method"),
        ({"feas_tol": 0.0}, "feas_tol"),
        ({"opt_tol": -1.0}, "opt_tol"),
        ({"warm_start": 1}, "warm_start"),
    ],
)
def test_config_errors_name_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=rf"ForceDistributionConfig\.{field}: expected") as err:
        ForceDistributionConfig(**kwargs)
    assert isinstance(err.value, ValueError)
    assert "got" in str(err.value)


def test_config_from_dict():
    cfg = ForceDistributionConfig.from_dict(
        {"mu": 0.6, "linear_weights": [[1, 2], [3, 4]], "objective": "linear", "method": "sqp"}
    )
    assert cfg.mu == 0.6 and cfg.linear_weights == ((1.0, 2.0), (3.0, 4.0))
    assert hash(cfg) == hash(ForceDistributionConfig.from_dict(vars(cfg)))
    with pytest.raises(ConfigError, match="unknown.*'friction'"):
        ForceDistributionConfig.from_dict({"friction": 0.5})
    with pytest.raises(TypeError, match="mapping"):
        ForceDistributionConfig.from_dict([("mu", 0.5)])


def test_paper_defaults():
    cfg = ForceDistributionConfig()
    assert (cfg.n_contacts, cfg.mu, cfg.f_max, cfg.mass, cfg.g) == (2, 0.5, 50.0, 1.0, 9.81)
    np.testing.assert_allclose(cfg.positions, [[-0.1, 0.0], [0.1, 0.0]])
    np.testing.assert_allclose(cfg.normals, [[1.0, 0.0], [-1.0, 0.0]])
    assert cfg.inertia_for(1.2) == pytest.approx(1.2 * 0.04 / 12)
    assert cfg.method == "compiled"
    with pytest.raises(TypeError, match="ForceDistributionConfig"):
        ForceDistribution({"mu": 0.5})  # type: ignore[arg-type]
