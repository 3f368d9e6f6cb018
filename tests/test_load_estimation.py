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


def _ellipse(t: float, a: float, b: float, w: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity, acceleration and 4th derivative of position of x = a sin wt, z = b cos wt."""
    vel = np.array([a * w * math.cos(w * t), -b * w * math.sin(w * t)])
    acc = np.array([-a * w * w * math.sin(w * t), -b * w * w * math.cos(w * t)])
    return vel, acc, w**2 * w**2 * np.array([a * math.sin(w * t), b * math.cos(w * t)])


@pytest.mark.parametrize("h", [1e-3, 4e-3])
def test_moving_load_error_within_the_trapezoidal_bound(h):
    """A rigid object on a fast ellipse, held with a time-varying squeeze.

    y_k - m phi_k is the trapezoidal rule's error on the force integral,
    -(h^3 / 12) m a''(xi) per step; the filter (unit DC gain, positive
    impulse response) keeps that bound, and |m_hat - m| = |phi_f . (y_f - m phi_f)| / |phi_f|^2
    <= (h^2 / 12) m max|a''| / (g - max|a|) once the prior has decayed.
    """
    mass, prior, tau = 1.3, 1.0, 0.02
    a, b, w = 0.1, 0.05, 6.0
    est = LoadEstimator(LoadEstimatorConfig(prior_mass=prior, time_constant=tau), dt=h)
    max_a, max_a4 = w * w * max(a, b), w**4 * max(a, b)
    bound = h * h / 12 * mass * max_a4 / (G - max_a)
    worst = 0.0
    n = int(round(3.0 / h))
    for k in range(n + 1):
        t = k * h
        vel, acc, _ = _ellipse(t, a, b, w)
        total = mass * (acc + np.array([0.0, G]))
        squeeze = np.array([5.0 * math.cos(3 * t), 1.0])
        m_hat = est.step(t, _inputs(vel, [total / 2 + squeeze, total / 2 - squeeze]))[0]
        if t > 20 * tau:  # prior decayed below exp(-20) |m - m_prior| g h / |phi_f|
            worst = max(worst, abs(m_hat - mass))
    assert worst <= bound
    assert worst > 1e-3 * bound  # the bound is tight enough to mean something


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
    # free fall after a held phase: no force, v_z drops by g h per step -> regressor -> 0, estimate held
    est = LoadEstimator(LoadEstimatorConfig(time_constant=0.01), dt=h)
    held = _inputs((0.0, 0.0), [[0.0, 0.6 * G], [0.0, 0.6 * G]])
    for k in range(300):
        est.step(k * h, held)
    before = est.estimate
    assert before == pytest.approx(1.2, rel=1e-6)
    held_at = None
    for k in range(300, 1500):
        est.step(k * h, _inputs((0.0, -G * (k - 299) * h), np.zeros((2, 2))))
        if held_at is None and est._phx**2 + est._phz**2 < (FREE_FALL_FRACTION * G * h) ** 2:
            held_at = (k, est.estimate)
    assert held_at is not None and held_at[0] < 1400  # the regressor decays with the filter: ~5 tau
    # once the regressor is gone the estimate is frozen (the force step at the release moved it a little:
    # the trapezoid straddles the jump)
    assert est.estimate == held_at[1] and abs(est.estimate - before) < 0.1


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
    # the vertical sum carries the input mass: sum F_z = m (zdd + g)
    assert y[1] + y[3] == pytest.approx(1.4 * (demand[2] + cfg.g), abs=1e-9)
    with pytest.raises(SignalError, match="mass expected a finite number > 0"):
        fd.step(0.0, np.array([*demand, 0.0]))
    with pytest.raises(SignalError, match=r"expected inputs of shape \(5,\)"):
        fd.step(0.0, np.array(demand))
    with pytest.raises(TypeError, match="mass_input expected a bool"):
        ForceDistribution(cfg, mass_input=1)  # type: ignore[arg-type]
