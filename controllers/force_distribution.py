"""Upper level of the two-level control: the optimal contact-force distribution.

A rigid planar object (mass ``m``, inertia ``J`` about its centre, gravity
``g`` along ``-z``) is held by ``k`` hard point contacts with friction. Given
the desired object motion, the upper-level coordinator computes the contact
forces ``F^j = (F_x^j, F_z^j)`` (inertial frame, force of contact ``j`` *on*
the object) that realise it, following eq. (3)-(7) of Ivanescu et al., "A
Robust Control System for Tentacle Robots in Cooperative Tasks":

* equalities (3)-(4), Newton-Euler for the object with pose ``r = (x, z, phi)``::

      sum_j F^j               = m (xdd, zdd) + (0, m g)
      sum_j (R(phi) c_j) x F^j = J phidd        (a x b = a_x b_z - a_z b_x)

* inequalities (6): the friction cone of every contact, with the inertial
  inward normal ``N_j = R(phi) n_j`` and tangent ``T_j = (-N_jz, N_jx)``::

      F^j . N_j >= 0,   |F^j . T_j| <= mu F^j . N_j

  and the force limits ``|F_x^j| <= f_max``, ``|F_z^j| <= f_max``;

* the index: quadratic ``sum_j wx_j F_x^j**2 + wz_j F_z^j**2`` (the numerical
  section's ``min sum F_x^2``, ``min sum F_z^2``; unit weights by default) or
  the linear index (7) ``sum_j C^j . F^j``.

``c_j`` and ``n_j`` are given in the object frame. ``F . N >= 0`` is implied
by the two cone inequalities (their sum is ``2 mu F . N >= 0``), so the solvers
only see the two cone rows; the independent verification checks all three.

The problem is built once per configuration with CasADi's NLP interface
(``nlpsol`` with the parameter vector ``p = (phi, xdd, zdd, phidd, m, J)``:
what changes from call to call, including the mass of a mass sweep). The
geometry, ``mu``, ``f_max``, ``g`` and the index weights are construction-time
constants. Each solve starts from the previous optimum. Three methods share one
interface:

``'sqp'``
    ``nlpsol('sqpmethod')`` with the ``qrqp`` active-set QP solver, called from
    Python; exact.
``'ipopt'``
    ``nlpsol('ipopt')``, the general interior-point NLP path (tolerance
    1e-10, no bound relaxation, so its forces pass the 1e-9 feasibility check).
``'compiled'``
    the same sqpmethod/qrqp solver wrapped as a CasADi Function of the
    parameters, together with the feasibility and KKT checks, generated to C
    and called through :mod:`controllers.compiled` (the fast path). For two
    distinct contacts and the quadratic index (the paper's grasp) a closed-form
    solve comes first (:func:`closed_form_solve_function`: one free force
    direction, the optimum a clipped scalar); the iterative solve runs only
    where the certificate does not accept the closed form's point (infeasible
    demands, ties), so the infeasible demands are classified by the same
    iterative solve as before.

Status
------
Every solve returns the forces and a :class:`Status`. The forces are checked
independently of the solver: the equalities and all inequalities must hold to
``feas_tol`` (absolute, N and N m) and the KKT conditions with the solver's
multipliers to ``opt_tol`` (relative); the problem is convex, so a feasible KKT
point is a certified optimum. ``'sqp'`` and ``'ipopt'`` must in addition report
success. The generated C code of sqpmethod does not report its success flag, so
the compiled path relies on the certificate alone.

* ``OPTIMAL`` (0): forces feasible and certified optimal.
* ``INFEASIBLE`` (1): the returned forces violate a constraint, i.e. no force
  meeting the demand within the friction cones and force limits was found
  (qrqp and IPOPT return such points on infeasible demands). The returned
  forces are the solver's last iterate: they do not meet the demand.
* ``FAILED`` (2): anything else (non-finite values, a feasible point that is
  not certified optimal, a solver exception). Non-finite forces are replaced by
  zeros.

After a non-optimal solve the warm start is reset; a non-optimal warm-started
solve is retried once from ``x0 = 0``.

Solver notes (casadi 3.8.2, measured here)
------------------------------------------
* Warm start: ``'sqp'`` keeps the primal ``x0`` only. Passing the previous
  multipliers as well makes qrqp start from the previous active set, and from
  there it stalls (and returns an infeasible point) on about 5 % of unrelated
  demands on the paper grasp, and on degenerate optima such as four contacts at
  rest. ``'compiled'`` passes them all the same (consecutive demands of a
  trajectory are related: the solve takes 3.9 instead of 5.8 us on the paper
  trajectory, with the same forces to 3e-14 N): a stalled solve fails the
  certificate and is retried from zero, like any non-optimal warm solve.
* The linear index has a zero Hessian: qrqp then returns non-optimal vertices
  on about half of the demands. The Hessian is regularised by ``1e-12 I``
  (sqpmethod's ``convexify_strategy='regularize'``), which reaches the LP vertex
  with multipliers accurate enough for the KKT check.
* The generated C of sqpmethod returns 0 even when the solve fails
  (``error_on_fail`` has no effect there), hence the certificate in C.
* If all contacts coincide (e.g. ``k = 1``) the torque row is fixed by the
  force rows; the solver sees it as a free row and the verification enforces it.

Paper defaults: a rod of length 0.2 m and mass 1 kg (``J = m L^2 / 12``) held at
its ends by two arms, force limit 50 N, ``g = 9.81``. The paper gives no
friction coefficient; ``mu = 0.5`` is this project's choice.

Modules: this one holds the block, :mod:`controllers.force_config` the
configuration, :mod:`controllers.force_solvers` the CasADi problem and its
solvers (the closed form among them), :mod:`controllers.force_certificate` the
independent checks.
"""

from __future__ import annotations

import ctypes
import math
from typing import NoReturn

import numpy as np

from controllers.block import Block, NativeStep, SignalError, check_vector
from controllers.force_certificate import constraint_violation
from controllers.force_config import (
    _INPUT_UNITS,
    DEFAULT_MU,
    INPUTS,
    MASS_INPUT,
    METHODS,
    OBJECTIVES,
    ConfigError,
    ForceDistributionConfig,
    Status,
    force_output_names,
)
from controllers.force_solvers import _FROM_STEP, _build_problem, _CompiledBackend, _NlpsolBackend

__all__ = [
    "ConfigError",
    "DEFAULT_MU",
    "ForceDistribution",
    "ForceDistributionConfig",
    "INPUTS",
    "METHODS",
    "OBJECTIVES",
    "Status",
    "constraint_violation",
    "force_output_names",
]


# -- the block -------------------------------------------------------------------------


class ForceDistribution(Block):
    """Upper-level coordinator: desired object motion -> optimal contact forces.

    A memoryless :class:`~controllers.block.Block` named ``'force'``.

    Inputs: ``object.phi_d`` (rad), ``object.ddx_d``, ``object.ddz_d``
    (m/s^2), ``object.ddphi_d`` (rad/s^2). Outputs: ``arm{j}.F_d.x``,
    ``arm{j}.F_d.z`` (N) for ``j = 1..k``, then ``force.status`` (0 optimal,
    1 infeasible, 2 failed; see :class:`Status`).

    Parameters
    ----------
    config : ForceDistributionConfig, optional
        Problem and solver settings; the paper defaults if omitted.
    mass_input : bool, optional
        Add a fifth input ``object.mass_estimate`` (kg): each step then solves
        for that mass (and, unless ``config.inertia`` is set, ``J = m L^2 / 12``)
        instead of :attr:`mass`, e.g. from a
        :class:`~controllers.load_estimation.LoadEstimator`.

    Notes
    -----
    The solver is built once here (for ``'compiled'``: generated to C and
    compiled into the build cache, about 1 s the first time). The mass used by
    :meth:`step` is :attr:`mass` (the nominal mass initially); assign it to
    follow a mass estimate. The solver keeps the last optimum as a warm start:
    :meth:`reset` clears it.
    """

    name = "force"
    dt = None

    def __init__(self, config: ForceDistributionConfig | None = None, *, mass_input: bool = False) -> None:
        if config is None:
            config = ForceDistributionConfig()
        if not isinstance(config, ForceDistributionConfig):
            raise TypeError(
                f"ForceDistribution: expected a ForceDistributionConfig, got {type(config).__name__}"
            )
        self.config = config
        k = config.n_contacts
        self.n_contacts = k
        if not isinstance(mass_input, bool):
            raise TypeError(f"ForceDistribution: mass_input expected a bool, got {mass_input!r}")
        self.mass_input = mass_input
        self.inputs = (*INPUTS, MASS_INPUT) if mass_input else INPUTS
        self.outputs = force_output_names(k)
        self.units = dict(zip(INPUTS, _INPUT_UNITS, strict=True))
        if mass_input:
            self.units[MASS_INPUT] = "kg"
        self.units.update({name: "N" for name in self.outputs[:-1]})
        self.units["force.status"] = "1"
        self.problem = _build_problem(config)
        if config.method == "compiled":
            self._backend: _NlpsolBackend | _CompiledBackend = _CompiledBackend(
                config, self.problem
            )
        else:
            self._backend = _NlpsolBackend(config, self.problem, config.method)
        self._mass = config.mass
        self._inertia = config.inertia_for(config.mass)
        self._y = np.zeros(2 * k + 1)
        self._in_shape = (len(self.inputs),)
        self._last: Status | object | None = None
        # The compiled path at the configured mass: the master gathers the four inputs into the demand.
        self._fast_inputs = None
        self._mass_inputs = np.zeros(len(self.inputs)) if mass_input else None  # gathered here by the master
        if isinstance(self._backend, _CompiledBackend) and not mass_input:
            self._fast_inputs = self._backend.demand[:4]
            self._backend.demand[4:] = (self._mass, self._inertia)

    # -- mass -------------------------------------------------------------------
    @property
    def mass(self) -> float:
        """Object mass (kg) used by :meth:`step` and by :meth:`solve` without ``mass``."""
        return self._mass

    @mass.setter
    def mass(self, value: float) -> None:
        self._mass = self._check_mass(value)
        self._inertia = self.config.inertia_for(self._mass)
        self._restore_demand()

    @staticmethod
    def _check_mass(value: object) -> float:
        try:
            mass = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise SignalError(f"force: mass expected a finite number > 0, got {value!r}") from None
        if not (math.isfinite(mass) and mass > 0.0):
            raise SignalError(f"force: mass expected a finite number > 0, got {value!r}")
        return mass

    # -- plain-Python API ---------------------------------------------------------
    def solve(
        self,
        phi: float,
        acc: np.ndarray | tuple[float, float, float],
        mass: float | None = None,
        inertia: float | None = None,
    ) -> tuple[np.ndarray, Status]:
        """Optimal contact forces for one desired object motion.

        Parameters
        ----------
        phi : float
            Object angle (rad).
        acc : array_like, shape (3,)
            Desired ``(xdd, zdd, phidd)`` (m/s^2, m/s^2, rad/s^2).
        mass : float, optional
            Object mass (kg); :attr:`mass` if omitted.
        inertia : float, optional
            Object inertia (kg m^2); if omitted, ``config.inertia`` or, when
            that is ``None``, ``mass L^2 / 12``.

        Returns
        -------
        forces : ndarray, shape (k, 2)
            Row ``j`` is ``(F_x^j, F_z^j)`` (N, inertial frame, on the object).
            Only meaningful when ``status`` is ``Status.OPTIMAL``.
        status : Status
        """
        phi_f, xdd, zdd, phidd = self._demand(phi, acc)
        if mass is None:
            m, j_default = self._mass, self._inertia
        else:
            m = self._check_mass(mass)
            j_default = self.config.inertia_for(m)
        inertia_f = j_default if inertia is None else self._check_inertia(inertia)
        x, status = self._backend.solve((phi_f, xdd, zdd, phidd, m, inertia_f))
        self._restore_demand()
        self._last = status
        return x.reshape(self.n_contacts, 2).copy(), status

    def _restore_demand(self) -> None:
        """After a :meth:`solve` for another mass: the fast path's demand at :attr:`mass` again."""
        if self._fast_inputs is not None:
            self._backend.demand[4:] = (self._mass, self._inertia)

    @staticmethod
    def _demand(phi: object, acc: object) -> tuple[float, float, float, float]:
        """Validated ``(phi, xdd, zdd, phidd)`` (a fast path for plain numbers)."""
        try:
            if np.shape(acc) == (3,):
                phi_f = float(phi)  # type: ignore[arg-type]
                xdd, zdd, phidd = (float(a) for a in acc)  # type: ignore[union-attr]
                if (math.isfinite(phi_f) and math.isfinite(xdd) and math.isfinite(zdd)
                        and math.isfinite(phidd)):
                    return phi_f, xdd, zdd, phidd
        except (TypeError, ValueError):
            pass
        # slow path: a named error from check_vector (or a value that passes it)
        phi_f = float(check_vector("phi", phi, ()))
        xdd, zdd, phidd = check_vector("acc", acc, 3).tolist()
        return phi_f, xdd, zdd, phidd

    @staticmethod
    def _check_inertia(value: object) -> float:
        try:
            inertia = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise SignalError(
                f"force: inertia expected a finite number > 0, got {value!r}"
            ) from None
        if not (math.isfinite(inertia) and inertia > 0.0):
            raise SignalError(f"force: inertia expected a finite number > 0, got {value!r}")
        return inertia

    # -- block interface ----------------------------------------------------------
    @property
    def input_buffer(self) -> np.ndarray | None:
        """Where the master gathers the inputs: the compiled solver's own demand (no copy per step)."""
        return self._fast_inputs if self._fast_inputs is not None else self._mass_inputs

    def step(self, t: float, u: np.ndarray) -> np.ndarray:
        """Outputs ``[F_x^1, F_z^1, ..., F_z^k, status]`` for inputs ``u`` (reused buffer)."""
        if not isinstance(u, np.ndarray) or u.shape != self._in_shape:
            u = np.asarray(u, dtype=float)
            if u.shape != self._in_shape:
                raise SignalError(f"force: expected inputs of shape {self._in_shape}, got {u.shape}")
        backend = self._backend
        if self._fast_inputs is not None:  # compiled, the nominal mass: u is (a copy into) the demand
            if u is not self._fast_inputs:
                self._fast_inputs[:] = u
            if backend.step() != 0.0:
                self._check_finite(u)  # a non-finite demand is the caller's error, not a failed solve
            self._last = _FROM_STEP
            return backend.y
        values = u.tolist()
        self._check_finite(u)
        if self.mass_input:  # this step only: :attr:`mass` keeps the configured value
            mass = self._check_mass(values[4])
            inertia = self.config.inertia_for(mass)
        else:
            mass, inertia = self._mass, self._inertia
        x, status = backend.solve((*values[:4], mass, inertia))
        self._last = status
        y = self._y
        y[:-1] = x
        y[-1] = status  # an IntEnum: its code
        return y

    def native_step(self) -> NativeStep | None:
        """The compiled solve as a native step (the interpreted backends have none)."""
        backend = self._backend
        if not isinstance(backend, _CompiledBackend):
            return None
        nominal = self._fast_inputs is not None
        inputs = self._fast_inputs if nominal else self._mass_inputs
        state = backend.native_state(None if nominal else inputs)

        def sync() -> None:
            self._last = _FROM_STEP

        def explain(t: float, code: int) -> NoReturn:
            sync()
            if code == 1:
                self._check_finite(inputs)
            if code == 3:
                self._check_mass(inputs.tolist()[4])  # a Python float, as the Python step passes it
            if code == 4:
                Status(int(backend.y[-1]))  # raises, as the Python step does
            backend.fast.raise_status(state.status if code == 2 else code)

        function = backend.fast.symbol("force_step" if nominal else "force_mass_step")
        return NativeStep(function, ctypes.addressof(state), inputs, backend.y, explain, sync,
                          keep=(backend.fast, state))

    @staticmethod
    def _check_finite(u: np.ndarray) -> None:
        if not all(math.isfinite(v) for v in u.tolist()[:4]):
            raise SignalError(f"force: expected finite inputs, got {u}")

    @property
    def last_status(self) -> Status | None:
        """Status of the last :meth:`step` or :meth:`solve` (None after :meth:`reset`)."""
        if self._last is _FROM_STEP:  # the fast path leaves the status in the output buffer only
            return Status(int(self._backend.y[-1]))
        return self._last

    def reset(self) -> None:
        """Clear the warm start (the block has no other state)."""
        self._backend.reset()
        self._last = None
