"""The load-mass estimator against closed forms, and the force distribution's mass input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.block import SignalError
from controllers.force_distribution import ForceDistribution, ForceDistributionConfig
from controllers.load_estimation import (
    FREE_FALL_FRACTION,
    LoadEstimationError,
    LoadEstimator,
    LoadEstimatorConfig,
    input_names,
)

G = 9.81


def _inputs(v: tuple[float, float], forces: np.ndarray) -> np.ndarray:
    return np.concatenate([np.asarray(v, dtype=float), np.asarray(forces, dtype=float).ravel()])


def test_signals_are_the_plant_outputs_it_reads():
    assert input_names(2) == ("object.dx", "object.dz", "arm1.F.x", "arm1.F.z", "arm2.F.x", "arm2.F.z")
    est = LoadEstimator(LoadEstimatorConfig(n_contacts=3), dt=1e-3)
    assert est.outputs == ("object.mass_estimate",) and est.unit_of("object.mass_estimate") == "kg"
    assert len(est.inputs) == 8 and est.unit_of("arm3.F.z") == "N"


@pytest.mark.parametrize(("prior", "mass"), [(1.0, 1.4), (1.0, 0.8), (2.0, 0.5)])
def test_load_at_rest_converges_as_the_closed_form(prior, mass):
    """At rest every regressor is g h e_z, so m_hat_k = m + (m_prior - m)(1 - beta)^k exactly."""
    h, tau = 1e-3, 0.05
    est = LoadEstimator(LoadEstimatorConfig(prior_mass=prior, time_constant=tau), dt=h)
    u = _inputs((0.0, 0.0), [[3.0, 0.5 * mass * G], [-3.0, 0.5 * mass * G]])  # squeeze cancels in the sum
    beta = -math.expm1(-h / tau)
    assert est.step(0.0, u)[0] == prior
    for k in range(1, 400):
        got = est.step(k * h, u)[0]
        assert got == pytest.approx(mass + (prior - mass) * (1 - beta) ** k, rel=1e-12, abs=1e-13)


def _moving_load_worst_error(h: float, jumps: float) -> tuple[float, float]:
    """Largest |m_hat - m| over 3 s of a fast ellipse, and the bound of the module docstring.

    Inside each step the acceleration is the smooth ellipse's plus a constant
    offset ``d_k`` drawn per step (|d_k| <= ``jumps``): the force resultant
    jumps at every sample, as under a sampled controller. The arms hold the
    object with a time-varying squeeze, which cancels in the resultant.
    """
    mass, prior, tau = 1.3, 1.0, 0.02
    a, b, w = 0.1, 0.05, 6.0
    est = LoadEstimator(LoadEstimatorConfig(prior_mass=prior, time_constant=tau), dt=h)
    rng = np.random.default_rng(7)
    max_jerk, max_acc = w**3 * max(a, b), w * w * max(a, b) + jumps
    beta = -math.expm1(-h / tau)
    worst_ratio, worst = 0.0, 0.0
    offset_v = np.zeros(2)  # velocity gained from the offsets so far
    for k in range(int(round(3.0 / h)) + 1):
        t = k * h
        d = rng.uniform(-jumps, jumps, 2) if k else np.zeros(2)
        offset_v += h * d
        vel = np.array([a * w * math.cos(w * t), -b * w * math.sin(w * t)]) + offset_v
        acc = np.array([-a * w * w * math.sin(w * t), -b * w * w * math.cos(w * t)]) + d  # at t_k^-
        total = mass * (acc + np.array([0.0, G]))
        squeeze = np.array([5.0 * math.cos(3 * t), 1.0])
        m_hat = est.step(t, _inputs(vel, [total / 2 + squeeze, total / 2 - squeeze]))[0]
        if k == 0:
            continue
        # per-step error <= m (h^2/2) max|a'|, kept by the filter; the prior's share decays as (1 - beta)^k;
        # |phi_f| >= h (g - max|a|)
        bound = (mass * h / 2 * max_jerk + abs(prior - mass) * G * (1 - beta) ** (k - 1)) / (G - max_acc)
        worst_ratio = max(worst_ratio, abs(m_hat - mass) / bound)
        if t > 20 * tau:
            worst = max(worst, abs(m_hat - mass))
    return worst, worst_ratio


@pytest.mark.parametrize("jumps", [0.0, 2.0])
def test_moving_load_error_within_the_first_order_bound(jumps):
    """|m_hat - m| stays within the docstring's bound at every step, jumps or not, and scales with h."""
    fine, ratio_fine = _moving_load_worst_error(1e-3, jumps)
    coarse, ratio_coarse = _moving_load_worst_error(4e-3, jumps)
    assert ratio_fine <= 1.0 and ratio_coarse <= 1.0
    assert coarse / fine == pytest.approx(4.0, rel=0.1)  # first order: 4x the step, 4x the error
    assert ratio_fine > 0.2  # the bound is tight enough to mean something


def test_estimate_is_clipped_and_held_in_free_fall():
    h = 1e-3
    cfg = LoadEstimatorConfig(min_mass=0.5, max_mass=2.0, time_constant=0.01)
    est = LoadEstimator(cfg, dt=h)
    heavy = _inputs((0.0, 0.0), [[0.0, 100.0], [0.0, 100.0]])
    for k in range(200):
        est.step(k * h, heavy)
    assert est.estimate == 2.0
    est.reset()
    assert est.estimate == 1.0
    pulling = _inputs((0.0, 0.0), [[0.0, -10.0], [0.0, -10.0]])
    for k in range(200):
        est.step(k * h, pulling)
    assert est.estimate == 0.5
    # free fall after a held phase: no force, v_z drops by g h per step -> the regressor decays to 0 with the
    # filter, y_f = m phi_f all the way down (the release is exact with the held-force rule)
    tau = 0.01
    est = LoadEstimator(LoadEstimatorConfig(time_constant=tau), dt=h)
    held = _inputs((0.0, 0.0), [[0.0, 0.6 * G], [0.0, 0.6 * G]])
    for k in range(300):
        est.step(k * h, held)
    assert est.estimate == pytest.approx(1.2, rel=1e-9)
    beta = -math.expm1(-h / tau)
    frozen_after = math.ceil(math.log(FREE_FALL_FRACTION) / math.log(1 - beta))  # |phi_f| = g h (1 - beta)^n
    estimates = []
    for k in range(300, 600):
        estimates.append(est.step(k * h, _inputs((0.0, -G * (k - 299) * h), np.zeros((2, 2))))[0])
        below = est._phx**2 + est._phz**2 < (FREE_FALL_FRACTION * G * h) ** 2
        assert below == (k - 299 >= frozen_after)
    assert estimates == pytest.approx([1.2] * len(estimates), rel=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_contacts": 5}, r"n_contacts: expected an integer in 1\.\.4, got 5"),
        ({"time_constant": 0.0}, r"time_constant: expected a finite number > 0, got 0\.0"),
        ({"prior_mass": float("nan")}, r"prior_mass: expected a finite number > 0"),
        ({"g": True}, r"g: expected a finite number > 0, got True"),
        ({"min_mass": 3.0, "max_mass": 2.0}, r"min_mass: expected less than max_mass = 2\.0 kg, got 3\.0"),
        ({"prior_mass": 20.0}, r"prior_mass: expected within \[min_mass, max_mass\]"),
    ],
)
def test_bad_settings_name_the_field(kwargs, message):
    with pytest.raises(LoadEstimationError, match=message):
        LoadEstimatorConfig(**kwargs)


def test_unknown_keys_and_bad_calls_are_rejected():
    with pytest.raises(LoadEstimationError, match=r"got unknown \['tau'\]"):
        LoadEstimatorConfig.from_dict({"tau": 0.1})
    with pytest.raises(TypeError, match="expected a LoadEstimatorConfig"):
        LoadEstimator({"n_contacts": 2}, dt=1e-3)  # type: ignore[arg-type]
    est = LoadEstimator(LoadEstimatorConfig(), dt=1e-3)
    with pytest.raises(SignalError, match=r"expected inputs of shape \(6,\)"):
        est.step(0.0, np.zeros(4))
    with pytest.raises(SignalError, match=r"non-finite \['arm2.F.x'\]"):
        est.step(0.0, np.array([0.0, 0.0, 1.0, 1.0, np.nan, 1.0]))
    # huge but finite forces are data, not an error (math.fsum used to overflow on them)
    est.step(0.0, np.array([0.0, 0.0, 0.0, 1e308, 0.0, 1e308]))
    assert est.step(1e-3, np.array([0.0, 0.0, 0.0, 1e308, 0.0, 1e308]))[0] == est.config.max_mass
    est.reset()
    est.step(0.0, np.zeros(6))
    with pytest.raises(SignalError, match="time must increase"):
        est.step(0.0, np.zeros(6))


def test_force_distribution_solves_for_the_mass_input():
    cfg = ForceDistributionConfig(method="sqp")
    fd = ForceDistribution(cfg, mass_input=True)
    assert fd.inputs[-1] == "object.mass_estimate" and fd.unit_of("object.mass_estimate") == "kg"
    demand = (0.0, 0.02, -0.05, 0.0)
    y = fd.step(0.0, np.array([*demand, 1.4])).copy()
    reference, status = ForceDistribution(cfg).solve(demand[0], demand[1:], mass=1.4)
    np.testing.assert_allclose(y[:-1], reference.ravel(), atol=1e-9)
    assert y[-1] == float(status) == 0.0
    assert fd.mass == cfg.mass  # the input is per step; the configured mass stays
    # the vertical sum carries the input mass: sum F_z = m (zdd + g)
    assert y[1] + y[3] == pytest.approx(1.4 * (demand[2] + cfg.g), abs=1e-9)
    with pytest.raises(SignalError, match="mass expected a finite number > 0"):
        fd.step(0.0, np.array([*demand, 0.0]))
    with pytest.raises(SignalError, match=r"expected inputs of shape \(5,\)"):
        fd.step(0.0, np.array(demand))
    with pytest.raises(TypeError, match="mass_input expected a bool"):
        ForceDistribution(cfg, mass_input=1)  # type: ignore[arg-type]
