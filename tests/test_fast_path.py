"""The optimized per-step path reproduces a plain reference loop bit for bit.

The master, the FMU block and the controller blocks precompute index arrays
and reuse buffers to make a communication step cheap. Each case here runs a
short closed loop twice on separately assembled blocks: once through
``Master.run`` and once through the reference below, which is the master's
loop written plainly (dicts of arrays, fancy indexing per connection) and
drives every block through a different path: the plant through fmpy's own
``getReal``/``setReal``/``doStep``, the compiled controllers through
:meth:`CompiledFunction.__call__` on fresh buffers, the force distribution
through the solver's certificate written out again, the load estimator as
its update equations. The recorded tables must be equal, not close.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from controllers.compiled import compile_function
from controllers.dsmc import DsmcController, casadi_law
from controllers.force_distribution import ForceDistribution, Status
from controllers.load_estimation import FREE_FALL_FRACTION, LoadEstimator
from controllers.trajectory import TrajectoryBlock, parameter_vector
from cosim.assembly import CONTROLLER, FORCE, LOAD, TRAJECTORY, assemble
from cosim.master import Master
from cosim.run import divergence_check
from cosim.scenario import load

Step = Callable[[float, np.ndarray], np.ndarray]


def _trajectory(blk: TrajectoryBlock) -> Step:
    fast = compile_function(blk.functions.ik_step)
    p = parameter_vector(blk.config, blk.dt)
    q = blk.config.q0_array.ravel().copy()

    def step(t: float, u: np.ndarray) -> np.ndarray:
        y, q_next, _sigma, _check = fast(t, q, p)
        q[:] = q_next.ravel()
        return y.ravel().copy()

    return step


def _force(blk: ForceDistribution) -> Step:
    """The certified solve with its warm start (x and multipliers), retry and classification, in plain Python.

    The solves are the interpreted CasADi functions (not the generated C): the closed form where it applies, and
    where it does not certify its point the iterative solve; everything around them follows the module docstring
    of force_distribution, independently of compiled_step_function.
    """
    from controllers.force_solvers import closed_form_applies, closed_form_solve_function, compiled_solve_function

    cfg, n_x, n_g = blk.config, blk.problem.n_x, blk.problem.n_g
    solve = compiled_solve_function(cfg, blk.problem)
    closed = closed_form_solve_function(cfg, blk.problem) if closed_form_applies(cfg) else None
    i_feas = 2 * n_x + n_g
    start = np.zeros(2 * n_x + n_g)  # x0, lam_x0, lam_g0
    warm = [False]

    def classify(w: np.ndarray) -> Status:
        feas, kkt, total = w[i_feas], w[i_feas + 1], w[i_feas + 2]
        if not total < math.inf:
            return Status.FAILED
        if feas > cfg.feas_tol:
            return Status.INFEASIBLE
        return Status.OPTIMAL if kkt <= cfg.opt_tol else Status.FAILED

    def attempt(params: tuple[float, ...]) -> tuple[np.ndarray, Status]:
        z = np.concatenate([params, start])
        w = None if closed is None else np.asarray(closed(z)).ravel()
        if w is None or classify(w) is not Status.OPTIMAL:
            w = np.asarray(solve(z)).ravel()
        status = classify(w)
        x = w[:n_x]
        warm[0] = status is Status.OPTIMAL and cfg.warm_start
        start[:] = w[:i_feas] if warm[0] else 0.0
        if status is Status.FAILED and not np.all(np.isfinite(x)):
            x = np.zeros(n_x)
        return x, status

    def step(t: float, u: np.ndarray) -> np.ndarray:
        phi, xdd, zdd, phidd = (float(v) for v in u[:4])
        mass = float(u[4]) if blk.mass_input else cfg.mass
        params = (phi, xdd, zdd, phidd, mass, cfg.inertia_for(mass))
        was_warm = warm[0]
        x, status = attempt(params)
        if status is not Status.OPTIMAL and was_warm:
            start[:] = 0.0
            x, status = attempt(params)
        return np.array([*x, float(status)])

    return step


def _controller(blk: DsmcController) -> Step:
    fast = compile_function(casadi_law(blk.n_arms, blk.n_segments, blk._with_fuzzy))
    par = blk.gains.parameter_vector()

    def step(t: float, u: np.ndarray) -> np.ndarray:
        return fast(u, par)[0].ravel().copy()

    return step


def _load(blk: LoadEstimator) -> Step:
    cfg = blk.config
    s = {"t": None, "vx": 0.0, "vz": 0.0, "px": 0.0, "pz": 0.0, "yx": 0.0, "yz": 0.0, "m": cfg.prior_mass,
         "started": False}

    def step(t: float, u: np.ndarray) -> np.ndarray:
        vx, vz = float(u[0]), float(u[1])
        rx = rz = 0.0  # left to right, as the block adds them
        for fx, fz in zip(u[2::2].tolist(), u[3::2].tolist(), strict=True):
            rx, rz = rx + fx, rz + fz
        if s["t"] is not None:
            h = t - s["t"]
            g_h = cfg.g * h
            if not s["started"]:
                s["pz"], s["yz"], s["started"] = g_h, cfg.prior_mass * g_h, True
            beta = -math.expm1(-h / cfg.time_constant)
            s["px"] += beta * (vx - s["vx"] - s["px"])
            s["pz"] += beta * (vz - s["vz"] + g_h - s["pz"])
            s["yx"] += beta * (h * rx - s["yx"])
            s["yz"] += beta * (h * rz - s["yz"])
            excitation = s["px"] * s["px"] + s["pz"] * s["pz"]
            if excitation > (FREE_FALL_FRACTION * g_h) * (FREE_FALL_FRACTION * g_h):
                s["m"] = cfg.clip((s["px"] * s["yx"] + s["pz"] * s["yz"]) / excitation)
        s["t"], s["vx"], s["vz"] = t, vx, vz
        return np.array([s["m"]])

    return step


REFERENCES = {TRAJECTORY: _trajectory, FORCE: _force, CONTROLLER: _controller, LOAD: _load}


def reference_run(master: Master, stop: float) -> np.ndarray:
    """The master's loop written plainly; returns the recorded table (time first)."""
    plant, blocks, h = master.plant, master.blocks, master.step
    order = master._order
    steps = {n: REFERENCES[n](b) for n, b in blocks.items()}
    everything = {plant.name: plant, **blocks}
    wires = []  # (source block, source index, target block, target index)
    for c in master.connections:
        sb, ss = c.source.split(".", 1)
        tb, ts = c.target.split(".", 1)
        wires.append((sb, everything[sb].outputs.index(ss), tb, everything[tb].inputs.index(ts)))
    outputs = {n: np.zeros(len(b.outputs)) for n, b in everything.items()}
    for n, b in blocks.items():
        outputs[n][:] = b.initial_outputs()
    jacobi = master.ordering == "jacobi"
    n_steps = int(round(stop / h))
    rows = []
    plant.initialize(0.0)
    fmu = plant._fmu
    out_vr = [plant.variables[s].valueReference for s in plant.outputs]
    in_vr = [plant.variables[s].valueReference for s in plant.inputs]
    get = fmu.getReal if plant.fmi_version == "2" else fmu.getFloat64
    put = fmu.setReal if plant.fmi_version == "2" else fmu.setFloat64
    try:
        for k in range(n_steps + 1):
            t = k * h
            outputs[plant.name] = np.array(get(out_vr))
            source = {n: v.copy() for n, v in outputs.items()} if jacobi else outputs

            def inputs_of(name: str, source: dict = source) -> np.ndarray:
                u = np.zeros(len(everything[name].inputs))
                for sb, si, tb, ti in wires:
                    if tb == name:
                        u[ti] = source[sb][si]
                return u

            for n in order:
                if k % master.every.get(n, 1) == 0:
                    outputs[n] = steps[n](t, inputs_of(n))
            rows.append(np.concatenate([[t], *(outputs[n] for n in [plant.name, *order])]))
            if k == n_steps:
                break
            put(in_vr, list(inputs_of(plant.name)))
            fmu.doStep(t, h)
    finally:
        plant.close()
    return np.array(rows)


CASES = {  # name: (scenario, overrides, where Master.run's loop runs)
    "paper": ("paper", {}, "native"),
    "estimated": ("paper-estimated", {}, "native"),
    "estimated, jacobi, controller every 3": (
        "paper-estimated", {"simulation": {"ordering": "jacobi", "controller_every": 3}}, "python"),
    "conventional": ("paper", {"controller": {"type": "conventional"}}, "native"),
    "table3, FMI 3": ("paper-table3", {"plant": {"fmi": "3"}}, "native"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_master_run_equals_the_reference_loop_bit_for_bit(case, plant_fmu):
    name, over, loop = CASES[case]
    over = {**over, "controller": {**over.get("controller", {}), "compare_conventional": False}}
    scn = load(name, over)
    fmu = plant_fmu(fmi=scn.data["plant"]["fmi"])
    stop = 0.3
    expected = reference_run(assemble(scn, fmu_path=fmu).master, stop)
    master = assemble(scn, fmu_path=fmu).master
    result = master.run(stop, check=divergence_check(master, 1e-6))
    assert result.completed, result.message
    assert result.loop == loop
    assert result.data.shape == expected.shape
    differ = np.flatnonzero(np.any(result.data != expected, axis=0))
    assert differ.size == 0, f"columns differ: {[(['time', *result.names])[i] for i in differ[:8]]}"
    # the table changes during the run (the comparison is not between two constant tables)
    assert np.ptp(result.column("force.arm1.F_d.z")) > 0 and np.ptp(result.column("plant.arm1.q[1]")) > 0


def test_a_second_run_of_one_master_repeats_the_first(plant_fmu):
    scn = load("paper-estimated", {"controller": {"compare_conventional": False}})
    master = assemble(scn, fmu_path=plant_fmu()).master
    first = master.run(0.1).data
    second = master.run(0.1).data
    assert np.array_equal(first, second)


def test_desired_joint_trajectory_equals_stepping_the_compiled_function():
    from controllers.trajectory import desired_joint_trajectory

    cfg = assemble(load("paper", {"controller": {"compare_conventional": False}})).master.blocks[TRAJECTORY].config
    dt = 2.0**-10  # exact in binary, so every span of ``times`` is dt exactly
    times = np.arange(200) * dt
    got = desired_joint_trajectory(cfg, times, max_step=dt)
    step = _trajectory(TrajectoryBlock(cfg, dt=dt))
    expected = np.array([step(t, np.zeros(0)) for t in times])
    k, n = cfg.n_arms, cfg.n_segments
    off = 9 + 2 * k  # object pose and derivatives, then the tips, then q_d
    assert np.array_equal(got.q.reshape(len(times), -1), expected[:, off:off + k * n])
    assert np.array_equal(got.pose, expected[:, 0:3])
    assert np.ptp(got.q) > 0


def test_a_sweep_worker_reuses_its_loop_and_gets_the_rows_of_fresh_loops():
    from cosim import sweep_worker
    from cosim.sweep_plan import plan_sweep

    plan = plan_sweep(None, ["object.m=0.8,1.3"], ["simulation.stop=0.2", "controller.compare_conventional=false"])
    fmu = next(iter(plan.plants.values())).data

    def row(p, fresh: bool) -> dict:
        if fresh:
            sweep_worker.release_worker_loop()
        out = sweep_worker.run_point(sweep_worker.point_task(plan, p), fmu)
        assert out["status"] == "ok", out["error"]
        return {k: v for k, v in out.items() if k not in ("wall_time_s", "real_time_factor")}

    light, heavy = plan.points
    fresh = [row(light, True), row(heavy, True)]
    loop = sweep_worker._WORKER_LOOP.kept[1].master
    reused = [row(light, False), row(heavy, False), row(light, False)]
    assert sweep_worker._WORKER_LOOP.kept[1].master is loop  # one loop for the three runs
    assert reused == [fresh[0], fresh[1], fresh[0]]
    assert fresh[0]["max_error_m"] != fresh[1]["max_error_m"]  # the mass reached the plant
    sweep_worker.release_worker_loop()
