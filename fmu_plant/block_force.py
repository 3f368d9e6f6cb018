"""Block models of the force distribution and the load estimator (see :mod:`fmu_plant.block_models`)."""

from __future__ import annotations

from typing import Any

import casadi as ca

from fmu_plant.block_models import POSITIVE, BlockModel, BlockParam, BlockState, _functions, _step, _stop, _symbols

__all__ = ["force_model", "load_model"]


def force_model(scn: Any, configs: Any) -> BlockModel:
    """The force distribution: the compiled sqpmethod + qrqp solve, its warm start and retry as state."""
    from controllers.force_config import _INPUT_UNITS, INPUTS, MASS_INPUT, N_PARAMS, force_output_names
    from controllers.force_solvers import _build_problem, compiled_step_function, warm_state_size

    cfg = configs.force
    if cfg.method != "compiled":
        raise ValueError(f"force_distribution.method: expected 'compiled' for a block FMU (the solve generated to "
                         f"C), got {cfg.method!r}")
    k = cfg.n_contacts
    mass_input = configs.load is not None
    inputs = (*INPUTS, MASS_INPUT) if mass_input else INPUTS
    outputs = force_output_names(k)
    units = dict(zip(INPUTS, _INPUT_UNITS, strict=True))
    if mass_input:
        units[MASS_INPUT] = "kg"
    units.update({name: "N" for name in outputs[:-1]})
    units["force.status"] = "1"
    problem = _build_problem(cfg)
    step_function = compiled_step_function(cfg, problem, retry=True)  # the Python block's solve, and its retry
    nx, ng = problem.n_x, problem.n_g
    n_s = warm_state_size(problem)

    params: list[BlockParam] = []
    if not mass_input:
        params.append(BlockParam("force.mass", float(cfg.mass), "kg", "object mass the forces are distributed for",
                                 "tunable", POSITIVE))
    if cfg.inertia is not None:
        params.append(BlockParam("force.inertia", float(cfg.inertia), "kg.m2", "object inertia about its centre",
                                 "tunable", POSITIVE))
    params.append(BlockParam("force.feas_tol", float(cfg.feas_tol), "1",
                             "tolerance of the feasibility check (N, N m): above it the status is 1 (infeasible)",
                             "tunable", 0.0))
    params.append(BlockParam("force.opt_tol", float(cfg.opt_tol), "1",
                             "tolerance of the KKT check: above it the status is 2 (failed)", "tunable", 0.0))
    index = {prm.name: i for i, prm in enumerate(params)}
    npar = len(params)
    t, x, u, p = _symbols(n_s, len(inputs), npar)
    mass = u[4] if mass_input else p[index["force.mass"]]
    if cfg.inertia is not None:
        inertia = p[index["force.inertia"]]
    else:
        inertia = mass * cfg.object_length**2 / 12.0  # ForceDistributionConfig.inertia_for
    demand = ca.vertcat(u[0], u[1], u[2], u[3], mass, inertia)
    if demand.size1() != N_PARAMS:
        raise ValueError("force: the solver parameters do not match N_PARAMS")
    tol = ca.vertcat(p[index["force.feas_tol"]], p[index["force.opt_tol"]])
    y, x_next = step_function(demand, x, tol)
    status = ca.if_else(mass > 0, 0, 1) if mass_input else ca.DM(0.0)
    init, step = _functions("force", n_s, len(inputs), npar, ca.DM.zeros(n_s), (y, x_next, status),
                            p, t, x, u)
    states = tuple(BlockState(f"force.state.warm_start[{i + 1}]", "N", "primal warm start of the next solve (the "
                              "last optimum, or 0)") for i in range(nx))
    states += tuple(BlockState(f"force.state.lam_x[{i + 1}]", "N", "multiplier of the force bounds at the last "
                               "optimum (warm start), or 0") for i in range(nx))
    states += tuple(BlockState(f"force.state.lam_g[{i + 1}]", "1", "multiplier of the constraints at the last "
                               "optimum (warm start), or 0") for i in range(ng))
    states += (BlockState("force.state.is_warm", "1", "1 if the warm start holds an optimum, else 0"),)
    messages = (f"{MASS_INPUT}: expected a finite mass > 0 kg",)
    return BlockModel("force", "tentacle_force",
                      f"force distribution of {k} point contacts (sqpmethod + qrqp generated to C, "
                      f"{cfg.objective} index, mu = {cfg.mu:g}, f_max = {cfg.f_max:g} N, g = {cfg.g:g} m/s2)",
                      _step(scn), _stop(scn), inputs, outputs, units, states, tuple(params), init, step, messages,
                      {MASS_INPUT: float(cfg.mass)} if mass_input else {})


def load_model(scn: Any, configs: Any) -> BlockModel:
    """The load estimator: the filtered least-squares update of ``LoadEstimator.step`` in CasADi."""
    from controllers.load_estimation import FREE_FALL_FRACTION, LoadEstimator

    cfg = configs.load
    dt = _step(scn)
    block = LoadEstimator(cfg, dt)  # plain Python: for its signal names and units
    inputs, outputs, units = block.inputs, block.outputs, dict(block.units)
    params = (
        BlockParam("load.prior_mass", float(cfg.prior_mass), "kg", "estimate at the start", "fixed", POSITIVE),
        BlockParam("load.time_constant", float(cfg.time_constant), "s", "regression filter time constant",
                   "tunable", POSITIVE),
        BlockParam("load.min_mass", float(cfg.min_mass), "kg", "lower clip of the estimate", "tunable", POSITIVE),
        BlockParam("load.max_mass", float(cfg.max_mass), "kg", "upper clip of the estimate", "tunable", POSITIVE),
        BlockParam("load.g", float(cfg.g), "m/s2", "gravitational acceleration (along -z)", "tunable", POSITIVE),
    )
    names = ("has_prev", "t_prev", "started", "vx_prev", "vz_prev", "phi_x", "phi_z", "y_x", "y_z", "estimate")
    nxs = len(names)
    t, x, u, p = _symbols(nxs, len(inputs), len(params))
    prior, tau, lo, hi, g = (p[i] for i in range(5))
    has_prev, t_prev, started, vxp, vzp, phx, phz, yx, yz, est = (x[i] for i in range(nxs))
    vx, vz = u[0], u[1]
    rx, rz = u[2], u[3]
    for j in range(1, cfg.n_contacts):
        rx = rx + u[2 + 2 * j]
        rz = rz + u[3 + 2 * j]
    # The same operations, in the same order, as LoadEstimator.step.
    h = t - t_prev
    g_h = g * h
    first = ca.logic_and(has_prev, ca.logic_not(started))
    phz0 = ca.if_else(first, g_h, phz)
    yz0 = ca.if_else(first, prior * g_h, yz)
    beta = -ca.expm1(-h / tau)
    phx1 = phx + beta * (vx - vxp - phx)
    phz1 = phz0 + beta * (vz - vzp + g_h - phz0)
    yx1 = yx + beta * (h * rx - yx)
    yz1 = yz0 + beta * (h * rz - yz0)
    excitation = phx1 * phx1 + phz1 * phz1
    ratio = (phx1 * yx1 + phz1 * yz1) / excitation
    threshold = FREE_FALL_FRACTION * g_h
    est1 = ca.if_else(excitation > threshold * threshold, ca.fmin(ca.fmax(ratio, lo), hi), est)
    updated = ca.vertcat(1, t, 1, vx, vz, phx1, phz1, yx1, yz1, est1)
    stored = ca.vertcat(1, t, started, vx, vz, phx, phz, yx, yz, est)
    x_next = ca.if_else(has_prev, updated, stored)
    status = ca.if_else(ca.logic_and(has_prev, ca.logic_not(h > 0)), 1, 0)
    x0 = ca.vertcat(ca.DM.zeros(nxs - 1), prior)
    init, step = _functions("load", nxs, len(inputs), len(params), x0, (x_next[nxs - 1], x_next, status), p, t, x, u)
    units_s = {"has_prev": "1", "t_prev": "s", "started": "1", "vx_prev": "m/s", "vz_prev": "m/s",
               "phi_x": "m/s", "phi_z": "m/s", "y_x": "N.s", "y_z": "N.s", "estimate": "kg"}
    states = tuple(BlockState(f"load.state.{n}", units_s[n], f"estimator state {n}") for n in names)
    return BlockModel("load", "tentacle_load",
                      f"load-mass estimator from the object's velocity and {cfg.n_contacts} tip forces", dt,
                      _stop(scn), inputs, outputs, units, states, params, init, step,
                      ("the time must increase between block steps",))

