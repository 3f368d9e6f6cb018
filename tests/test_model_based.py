"""Tests of controllers.model_based: the controller's copy of model (1), the law, the scenario wiring."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import dsmc
from controllers.dsmc import GainsError, paper_gains
from controllers.model_based import (
    ArmModel,
    ModelBasedConventionalController,
    ModelBasedDsmcController,
    default_arm_model,
    equivalent_gains,
)
from cosim.scenario import DISTRIBUTED_SOLVER, ScenarioError, load

DELTA = 0.06
G = 9.81


# ---------------------------------------------------- an independent model (1) ----
def _centres(q: np.ndarray) -> np.ndarray:
    """Element centres of one arm with its base at 0: rods of length DELTA."""
    u = np.column_stack([np.cos(q), np.sin(q)])
    ends = np.vstack([[0.0, 0.0], DELTA * np.cumsum(u, axis=0)])
    return (ends[:-1] + ends[1:]) / 2


def _inertia(q: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """M(q) = sum_i m_i Jc_i^T Jc_i + m_i delta^2 / 12 e_i e_i^T (centre Jacobians written out)."""
    n = q.size
    out = np.diag(mass * DELTA**2 / 12)
    for i in range(n):
        jac = np.zeros((2, n))
        for k in range(i + 1):
            w = DELTA if k < i else DELTA / 2
            jac[:, k] = w * np.array([-np.sin(q[k]), np.cos(q[k])])
        out += mass[i] * jac.T @ jac
    return out


def _bias(q: np.ndarray, dq: np.ndarray, mass: np.ndarray, h: float = 1e-5) -> np.ndarray:
    """Velocity and gravity terms from the Lagrangian by central differences (error ~h^2)."""
    n = q.size
    dm = np.zeros((n, n))  # dM/dt = sum_k dM/dq_k dq_k
    grad_ke = np.zeros(n)  # d/dq (1/2 dq^T M dq)
    grad_v = np.zeros(n)
    for k in range(n):
        step = np.zeros(n)
        step[k] = h
        m_p, m_m = _inertia(q + step, mass), _inertia(q - step, mass)
        dm += (m_p - m_m) / (2 * h) * dq[k]
        grad_ke[k] = 0.5 * dq @ ((m_p - m_m) / (2 * h)) @ dq
        v_p = G * mass @ _centres(q + step)[:, 1]
        v_m = G * mass @ _centres(q - step)[:, 1]
        grad_v[k] = (v_p - v_m) / (2 * h)
    return dm @ dq - grad_ke + grad_v


def _random_inputs(rng: np.random.Generator, n_arms: int, n_seg: int) -> np.ndarray:
    n = n_arms * n_seg
    q = rng.uniform(-np.pi, np.pi, n)
    rest = rng.normal(size=4 * n) * 0.3
    return np.concatenate([q, rest, rng.normal(size=2 * n_arms) * 5.0])


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    rng = np.random.default_rng(3)
    return ArmModel(2, 7, rng.uniform(0.2, 0.8, (2, 7)), rng.uniform(0.0, 0.1, (2, 7)), G, 240.0, 0.25)


def test_inertia_matches_an_independent_computation(arm: ArmModel) -> None:
    q = np.random.default_rng(0).uniform(-np.pi, np.pi, (2, 7))
    for j, m in enumerate(arm.inertia(q, DELTA)):
        np.testing.assert_allclose(m, _inertia(q[j], arm.m[j]), rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("cls", [ModelBasedDsmcController, ModelBasedConventionalController])
def test_law_is_the_paper_feedback_around_an_independent_model(arm: ArmModel, cls: type) -> None:
    """T = M(q) a + C (dq_d - sigma e) + b(q, dq) + D(q) F^M with a from the paper law's own outputs."""
    gains = paper_gains()
    block = cls(gains, arm)
    paper = (dsmc.DsmcController if cls is ModelBasedDsmcController else dsmc.ConventionalController)(
        gains, backend="numpy")
    rng = np.random.default_rng(1)
    n = 14
    for _ in range(5):
        u = _random_inputs(rng, 2, 7)
        y = np.array(block.step(0.0, u))
        ref = paper.step(0.0, u)
        np.testing.assert_allclose(y[n:], ref[n:], rtol=1e-12, atol=1e-12)  # e, de, s, k, uF unchanged
        e, de, s, k, u_f = (ref[i * n:(i + 1) * n] for i in range(1, 6))
        q, dq, dq_d, ddq_d = u[:n], u[n:2 * n], u[3 * n:4 * n], u[4 * n:5 * n]
        accel = ddq_d + e + (u_f - k * s) / 0.05 - 240.0 * (240.0 * e + 0.5 * de)
        for j in range(2):
            sl = slice(7 * j, 7 * j + 7)
            fx, fz = u[5 * n + 2 * j], u[5 * n + 2 * j + 1]
            want = (_inertia(q[sl], arm.m[j]) @ accel[sl] + arm.c[j] * (dq_d[sl] - e[sl])
                    + _bias(q[sl], dq[sl], arm.m[j]) + DELTA * (-np.sin(q[sl]) * fx + np.cos(q[sl]) * fz))
            # finite differences (h = 1e-5) of O(1) terms: ~1e-10 N m
            np.testing.assert_allclose(y[sl], want, rtol=0, atol=1e-7 * max(1.0, np.max(np.abs(want))))


def test_compiled_and_casadi_backends_agree(arm: ArmModel) -> None:
    fast, ref = ModelBasedDsmcController(paper_gains(), arm), ModelBasedDsmcController(paper_gains(), arm,
                                                                                        backend="numpy")
    rng = np.random.default_rng(2)
    for _ in range(5):
        u = _random_inputs(rng, 2, 7)
        np.testing.assert_allclose(fast.step(0.0, u), ref.step(0.0, u), rtol=1e-12, atol=1e-10)


def test_arm_model_validation() -> None:
    with pytest.raises(GainsError, match="unknown"):
        ArmModel.from_dict({"mass": 1.0}, 2, 7)
    with pytest.raises(GainsError, match="m: expected"):
        ArmModel.from_dict({"m": -0.1}, 2, 7)
    with pytest.raises(GainsError, match="shape"):
        ArmModel.from_dict({"c": [0.1, 0.2]}, 2, 7)
    with pytest.raises(GainsError, match="omega"):
        ArmModel.from_dict({"omega": float("nan")}, 2, 7)
    with pytest.raises(GainsError, match="shape"):
        ModelBasedDsmcController(paper_gains(), default_arm_model(1, 7))
    assert ArmModel.from_dict(default_arm_model().to_dict(), 2, 7).to_dict() == default_arm_model().to_dict()


def test_equivalent_gains_scale_with_the_smallest_element_inertia() -> None:
    arm = default_arm_model()
    q = np.tile(np.full((2, 7), np.pi / 2), (3, 1, 1))
    eq = equivalent_gains(paper_gains(), arm, q)
    diag = np.diag(arm.inertia(q[0], DELTA)[0])
    np.testing.assert_allclose(eq.m[0], diag, rtol=1e-13)
    np.testing.assert_allclose(eq.v2[0], 10.0 * diag / 0.05, rtol=1e-13)
    # distal element: a uniform rod about its end, m delta^2 / 3
    np.testing.assert_allclose(eq.m[0, -1], 0.5 * DELTA**2 / 3, rtol=1e-13)


# ------------------------------------------------------------- the scenario ----
def test_derived_defaults_follow_the_arm_model() -> None:
    light = load()
    assert light.data["controller"]["model"] == "constant"
    assert "solver.h" not in light.data["plant"]["parameters"]
    dist = load(overrides={"plant": {"arm_model": "distributed"}})
    assert dist.data["controller"]["model"] == "plant"
    for name, value in DISTRIBUTED_SOLVER.items():
        assert dist.data["plant"]["parameters"][name] == value
    assert 'model = "plant"' in dist.to_toml()
    given = load(overrides={"plant": {"arm_model": "distributed", "parameters": {"solver.h": 1e-4}},
                            "controller": {"model": "constant"}})
    assert given.data["plant"]["parameters"]["solver.h"] == 1e-4
    assert given.data["controller"]["model"] == "constant"
    with pytest.raises(ScenarioError, match="controller.model"):
        load(overrides={"controller": {"model": "exact"}})
    with pytest.raises(ScenarioError, match="arm_mass_scale"):
        load(overrides={"plant": {"arm_mass_scale": 0.0}})


def test_arm_scales_reach_the_plant_and_not_the_controller() -> None:
    from cosim.assembly import block_configs, plant_parameters

    scn = load(overrides={"plant": {"arm_model": "distributed", "arm_mass_scale": 1.2, "arm_damping_scale": 0.8}})
    cfg = block_configs(scn)
    params = plant_parameters(scn, cfg)
    assert params["arm2.m[7]"] == pytest.approx(0.6, rel=1e-15)
    assert params["arm1.c[1]"] == pytest.approx(0.04, rel=1e-15)
    np.testing.assert_array_equal(cfg.arm.m, 0.5)
    with pytest.raises(ScenarioError, match=r"\[controller.arm\]"):
        block_configs(load(overrides={"plant": {"arm_model": "distributed"}, "controller": {"arm": {"x": 1}}}))


@pytest.mark.slow
def test_distributed_closed_loop_holds_the_object(tmp_path) -> None:
    """Model (1) in closed loop with the model-based DSMC, element masses 20 % off, 1.4 kg."""
    from cosim.assembly import assemble
    from cosim.run import run_assembly

    scn = load(overrides={"plant": {"arm_model": "distributed", "arm_mass_scale": 0.8,
                                    "parameters": {"object.m": 1.4}},
                          "simulation": {"stop": 1.0}, "controller": {"compare_conventional": False}})
    res = run_assembly(assemble(scn), scn, "test", show_progress=False)
    assert res.completed, res.message
    names = list(res.names)
    drift = res.data[:, 1 + names.index("plant.constraint.residual")]
    force = np.hypot(res.data[:, 1 + names.index("plant.arm1.F.x")], res.data[:, 1 + names.index("plant.arm1.F.z")])
    assert drift.max() < 1e-6 and force.max() < 50.0


@pytest.mark.slow
def test_linearized_distributed_loop_is_stable_on_its_solution(plant_model) -> None:
    from controllers.stability import fuzzy_sector
    from cosim.analyze import _closed_loop, _per_element_gains
    from cosim.assembly import block_configs

    scn = load(overrides={"plant": {"arm_model": "distributed"}, "analysis": {"points_per_cycle": 4,
                                                                             "compare_mu": []}})
    configs = block_configs(scn)
    cases, _notes, _alpha = _closed_loop(scn, configs, fuzzy_sector())
    assert {c.case for c in cases} == {"conventional", "dsmc_lower", "dsmc_upper"}
    for c in cases:
        assert c.sweep.stable, c.case
        assert c.sweep.solution_residual < 1e-6  # x_d(t) solves the loop: the feed-forward is the plant's model
    eq = _per_element_gains(scn, configs)
    assert np.all(eq.margins(0.0)["20:v1"] > 0)


# -- acceptance on the built-in scenarios --------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["paper", "paper-table3"])
def test_run_arm_model_distributed_alone_meets_the_issue(tmp_path, scenario) -> None:
    """``tentacle-cosim run SCENARIO --arm-model distributed``: derived defaults, both controllers to the end."""
    import json
    import subprocess
    import sys

    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", scenario, "--arm-model", "distributed",
                           "--out", str(out), "-q", "--no-figures"], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["meta"]["controller_model"] == "plant"
    as_run = (out / "scenario.toml").read_text()
    assert 'model = "plant"' in as_run and '"solver.h" = 0.0005' in as_run
    assert s["max_abs_force_N"] <= 50.0 and s["max_constraint_drift_m"] <= 1e-6
    assert s["rms_error_cycle2_m"] <= 1e-3 and s["rms_error_cycle2_m"] <= 0.1 * s["rms_error_cycle1_m"]
    conv = s["conventional"]
    assert conv["completed"], conv["message"]  # the README says the baseline runs to the end on model (1)


def _distributed(overrides: dict) -> dict:
    from plant_util import closed_loop_summary

    base = {"plant": {"arm_model": "distributed"}, "controller": {"compare_conventional": False}}
    for key, value in overrides.items():
        base.setdefault(key, {}).update(value)
    return closed_loop_summary(load("paper", base))


@pytest.mark.slow
@pytest.mark.parametrize("mass", [0.8, 1.4])
@pytest.mark.parametrize("estimation", [False, True])
def test_distributed_paper_over_the_load_range(mass, estimation) -> None:
    s = _distributed({"plant": {"parameters": {"object.m": mass}}, "load_estimation": {"enabled": estimation}})
    assert s["rms_error_cycle2_m"] <= 1e-3 and s["max_abs_force_N"] <= 50.0 and s["max_constraint_drift_m"] <= 1e-6
    if estimation:
        assert s["rms_error_cycle2_m"] <= 0.1 * s["rms_error_cycle1_m"]


@pytest.mark.slow
@pytest.mark.parametrize("scale, mass", [(0.8, 0.8), (1.2, 1.4)])
def test_distributed_paper_with_arm_model_error(scale, mass) -> None:
    """The true element masses and damping off the controller's copy, with the load off the coordinator's."""
    s = _distributed({"plant": {"arm_mass_scale": scale, "arm_damping_scale": scale, "parameters": {"object.m": mass}},
                      "load_estimation": {"enabled": False}})
    assert s["rms_error_cycle2_m"] <= 1e-3 and s["max_abs_force_N"] <= 50.0
