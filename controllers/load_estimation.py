"""Online estimate of the load mass from the measured contact forces (an extension of the paper).

Why
---
The paper's coordinator distributes the forces for a nominal load mass, and its
robustness analysis (A2.3) models the load error as ``h_i e_i``, which vanishes
at ``e = 0``. A real mass error does not vanish: the coordinator's forces miss
``(m - m_nom)(a + g)``, a disturbance that does not go to zero with the
tracking error, and the static fuzzy DSMC law leaves a steady offset that is
the same in every cycle of the ellipse (measured on the paper scenario:
0.58 mm at 1.4 kg, 2nd cycle / 1st cycle = 0.995). This block removes the
cause: the coordinator uses the estimated mass instead of the nominal one.

Method
------
The object is a rigid body, so the resultant of the forces the arms exert on
it satisfies ``R = sum_j F^j = m (a + g e_z)`` whatever the arms do. Over one
communication step ``[t_{k-1}, t_k]`` with ``h = t_k - t_{k-1}``::

    phi_k = v_k - v_{k-1} + g h e_z        (m/s)
    y_k   = h R_k                          (N s)
    y_k   = m phi_k + m (h a(t_k) - integral of a over the step)

``R_k`` is read at ``t_k`` from the plant's outputs at the end of the step,
under the torques held over it: the right-end rectangle rule of the step's own
force integral. Inside a step ``a`` is smooth, so the error term is at most
``m (h^2 / 2) max|da/dt|`` however the torques jump at the sample points. (A
trapezoid would pair the step with ``R_{k-1}``, read under the previous
torques: a first-order error at every torque update that a multi-rate
controller makes large.)

``y`` and ``phi`` pass through the same first-order low-pass filter (time
constant ``tau``, exact discretization ``beta = 1 - exp(-h / tau)``), and the
estimate is the least-squares ratio of the filtered vectors::

    m_hat = (phi_f . y_f) / (phi_f . phi_f),   clipped to [min_mass, max_mass]

The filter's weights are positive and sum to at most 1, so after the prior has
decayed ``|m_hat - m| <= m (h / 2) max|da/dt| / (g - max|a|)``: first order in
``h``: 3.7e-6 kg for 1.4 kg on the paper's ellipse at 1 ms (the closed loop's own
within-step jerk adds to it: up to 4e-5 kg measured in the paper scenario).

The filters start, on the first interval ``h_0``, at ``phi_f = g h_0 e_z`` and
``y_f = m_prior phi_f``, so the estimate starts at the prior (the
coordinator's nominal mass) and, for a load at rest, moves to ``m`` as
``m + (m_prior - m)(1 - beta)^k``. While the object is held, ``phi_f`` is close
to ``g h e_z``: gravity is the excitation, so the estimate needs no persistently
exciting motion. Near free fall (``|phi_f| < 1 %`` of ``g h``) the ratio is
ill-conditioned and the estimate is held. The only model assumption is the
rigid object; the measured signals are the object's velocity and the tip forces
(force sensors at the grippers).
"""

from __future__ import annotations

import ctypes
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from controllers.block import Block, NativeStep, SignalError
from fmu_plant.paper import GRAVITY_M_S2, OBJECT_MASS_KG

__all__ = ["LoadEstimationError", "LoadEstimatorConfig", "LoadEstimator", "MASS_SIGNAL", "FREE_FALL_FRACTION",
           "input_names"]

#: The estimator's output and the force distribution's optional mass input.
MASS_SIGNAL = "object.mass_estimate"
MAX_CONTACTS = 4
#: Below this fraction of ``g dt`` the regressor is too small to divide by (free fall).
FREE_FALL_FRACTION = 0.01


class LoadEstimationError(ValueError):
    """A load-estimator setting is malformed or out of its range."""


def _positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise LoadEstimationError(f"{name}: expected a finite number > 0, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise LoadEstimationError(f"{name}: expected a finite number > 0, got {value!r}")
    return v


@dataclass(frozen=True)
class LoadEstimatorConfig:
    """Validated settings of :class:`LoadEstimator`.

    Parameters
    ----------
    n_contacts : int
        Number of arms holding the object, 1..4.
    prior_mass : float
        Estimate at the start (kg): the coordinator's nominal mass.
    time_constant : float
        Time constant ``tau`` of the regression filter (s), > 0. Smaller is
        faster and passes more of the controller's force ripple.
    min_mass, max_mass : float
        The estimate is clipped to ``[min_mass, max_mass]`` (kg); the prior
        must lie inside.
    g : float
        Gravity (m/s^2), > 0, along ``-z``: the same as the force distribution's.
    """

    n_contacts: int = 2
    prior_mass: float = OBJECT_MASS_KG
    time_constant: float = 0.05
    min_mass: float = 0.1
    max_mass: float = 10.0
    g: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        k = self.n_contacts
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 1 <= k <= MAX_CONTACTS:
            raise LoadEstimationError(f"n_contacts: expected an integer in 1..{MAX_CONTACTS}, got {k!r}")
        object.__setattr__(self, "n_contacts", int(k))
        for name in ("prior_mass", "time_constant", "min_mass", "max_mass", "g"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        if not self.min_mass < self.max_mass:
            raise LoadEstimationError(
                f"min_mass: expected less than max_mass = {self.max_mass} kg, got {self.min_mass}")
        if not self.min_mass <= self.prior_mass <= self.max_mass:
            raise LoadEstimationError(
                f"prior_mass: expected within [min_mass, max_mass] = [{self.min_mass}, {self.max_mass}] kg, "
                f"got {self.prior_mass}")

    def clip(self, mass: float) -> float:
        """``mass`` clipped to ``[min_mass, max_mass]``: where the estimate of that load settles."""
        return min(max(mass, self.min_mass), self.max_mass)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LoadEstimatorConfig:
        """Build from a mapping, rejecting unknown keys."""
        if not isinstance(data, Mapping):
            raise TypeError(f"LoadEstimatorConfig: expected a mapping, got {type(data).__name__}")
        known = sorted(f.name for f in fields(cls))
        unknown = sorted(str(key) for key in data if key not in known)
        if unknown:
            raise LoadEstimationError(f"LoadEstimatorConfig: expected keys among {known}, got unknown {unknown}")
        return cls(**dict(data))


def input_names(n_contacts: int) -> tuple[str, ...]:
    """``object.dx, object.dz, arm1.F.x, arm1.F.z, ..., arm<k>.F.z`` (plant outputs)."""
    forces = [f"arm{j}.F.{axis}" for j in range(1, n_contacts + 1) for axis in ("x", "z")]
    return ("object.dx", "object.dz", *forces)


class LoadEstimator(Block):
    """Least-squares load-mass estimate from the object's velocity and the tip forces.

    A stateful :class:`~controllers.block.Block` named ``'load'``. Inputs (see
    :func:`input_names`): the object's velocity ``object.dx, object.dz`` (m/s)
    and the forces the arms exert on it, ``arm<j>.F.x, arm<j>.F.z`` (N). Output:
    ``object.mass_estimate`` (kg). See the module docstring for the method.

    Parameters
    ----------
    config : LoadEstimatorConfig
    dt : float
        The block's rate for the master: the nominal communication step (s).
        The update itself uses the actual time between calls, which must increase.
    """

    name = "load"

    def __init__(self, config: LoadEstimatorConfig, dt: float) -> None:
        if not isinstance(config, LoadEstimatorConfig):
            raise TypeError(f"LoadEstimator: expected a LoadEstimatorConfig, got {type(config).__name__}")
        self.config = config
        self.dt = _positive("dt", dt)
        self.inputs = input_names(config.n_contacts)
        self.outputs = (MASS_SIGNAL,)
        self.units = {"object.dx": "m/s", "object.dz": "m/s", MASS_SIGNAL: "kg"}
        self.units.update({name: "N" for name in self.inputs[2:]})
        self._y = np.zeros(1)
        self.input_buffer = np.zeros(len(self.inputs))  # where the master gathers the inputs (and the C reads them)
        self.reset()

    def reset(self) -> None:
        """Back to the prior; the next call only stores its inputs."""
        self._t_prev: float | None = None
        self._started = False
        # previous velocity; filtered regressor phi_f and data y_f
        self._vx = self._vz = 0.0
        self._phx = self._phz = self._yx = self._yz = 0.0
        self.estimate = self.config.prior_mass

    def initial_outputs(self) -> np.ndarray:
        """The prior mass: the estimate before any data."""
        return np.array([self.config.prior_mass])

    def step(self, t: float, u: np.ndarray) -> np.ndarray:
        """Update with the inputs at ``t`` and return ``[m_hat]`` (reused buffer)."""
        # plain floats: this runs every communication step and numpy's per-call overhead dominates
        u = np.asarray(u, dtype=float)
        if u.shape != (len(self.inputs),):
            raise SignalError(f"load: expected inputs of shape ({len(self.inputs)},), got {u.shape}")
        values = u.tolist()
        if not all(map(math.isfinite, values)):
            bad = [n for n, x in zip(self.inputs, values, strict=True) if not math.isfinite(x)]
            raise SignalError(f"load: expected finite inputs, got non-finite {bad}")
        vx, vz = values[0], values[1]
        rx = rz = 0.0  # added left to right (sum() compensates since Python 3.12; the C does not)
        for fx, fz in zip(values[2::2], values[3::2], strict=True):
            rx += fx
            rz += fz
        cfg = self.config
        if self._t_prev is not None:
            h = float(t) - self._t_prev
            if not h > 0.0:
                raise SignalError(f"load: expected t > {self._t_prev} (time must increase), got {t}")
            g_h = cfg.g * h
            if not self._started:  # first interval: start the filters at the prior
                self._phz, self._yz = g_h, cfg.prior_mass * g_h
                self._started = True
            beta = -math.expm1(-h / cfg.time_constant)
            self._phx += beta * (vx - self._vx - self._phx)
            self._phz += beta * (vz - self._vz + g_h - self._phz)
            self._yx += beta * (h * rx - self._yx)
            self._yz += beta * (h * rz - self._yz)
            excitation = self._phx * self._phx + self._phz * self._phz
            threshold = FREE_FALL_FRACTION * g_h
            if excitation > threshold * threshold:  # a product, not ** 2 (libm's pow can differ by an ulp)
                ratio = (self._phx * self._yx + self._phz * self._yz) / excitation
                self.estimate = cfg.clip(ratio)
        self._t_prev = float(t)
        self._vx, self._vz = vx, vz
        self._y[0] = self.estimate
        return self._y

    def native_step(self) -> NativeStep:
        """:meth:`step` in C (``controllers/c/load_estimator.c``), from the current state."""
        cfg = self.config
        state = _NativeState(self.input_buffer.ctypes.data, self._y.ctypes.data, len(self.inputs), cfg.g,
                             cfg.prior_mass, cfg.time_constant, cfg.min_mass, cfg.max_mass, FREE_FALL_FRACTION,
                             self._t_prev is not None, self._started,
                             0.0 if self._t_prev is None else self._t_prev, self._vx, self._vz, self._phx,
                             self._phz, self._yx, self._yz, self.estimate)

        def sync() -> None:
            if state.has_prev:
                self._t_prev = state.t_prev
            self._started = bool(state.started)
            self._vx, self._vz, self._phx, self._phz = state.vx, state.vz, state.phx, state.phz
            self._yx, self._yz, self.estimate = state.yx, state.yz, state.estimate

        def explain(t: float, code: int) -> NoReturn:
            sync()
            self.step(t, self.input_buffer)  # raises the Python step's error for the same inputs and state
            raise RuntimeError(f"load: native step returned {code} where the Python step did not fail")

        lib = _native_library()
        return NativeStep(ctypes.cast(lib.load_estimator_step, ctypes.c_void_p).value, ctypes.addressof(state),
                          self.input_buffer, self._y, explain, sync, keep=(lib, state))


_D = ctypes.c_double


class _NativeState(ctypes.Structure):
    """``load_estimator`` of ``controllers/c/load_estimator.c``."""

    _fields_ = [("inputs", ctypes.c_void_p), ("output", ctypes.c_void_p), ("n_inputs", ctypes.c_longlong),
                ("g", _D), ("prior_mass", _D), ("time_constant", _D), ("min_mass", _D), ("max_mass", _D),
                ("free_fall_fraction", _D), ("has_prev", ctypes.c_longlong), ("started", ctypes.c_longlong),
                ("t_prev", _D), ("vx", _D), ("vz", _D), ("phx", _D), ("phz", _D), ("yx", _D), ("yz", _D),
                ("estimate", _D)]


_SOURCE = Path(__file__).with_name("c") / "load_estimator.c"
_FLAGS = ("-ffp-contract=off",)  # every product and sum rounded on its own, as in Python (no fused multiply-add)


@functools.cache
def _library(root: Path) -> ctypes.CDLL:
    from fmu_plant.cache import cached_library

    return ctypes.CDLL(str(cached_library("functions", "load_estimator", [_SOURCE], extra_flags=_FLAGS,
                                          key_parts=["load-estimator-v2"])))


def _native_library() -> ctypes.CDLL:
    """The compiled ``load_estimator.c``: built into the build cache on first use, then loaded once per cache."""
    from fmu_plant.cache import cache_root

    return _library(cache_root())
