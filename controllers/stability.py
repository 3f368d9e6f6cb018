"""Stability analysis of the paper's controller with python-control (no I/O).

Everything here computes; :mod:`cosim.analyze` draws and writes. Notation as in
:mod:`controllers.conditions` and "A Robust Control System for Tentacle Robots
in Cooperative Tasks" (Ivanescu et al.), per element ``i`` of one arm:
inertia ``m``, damping ``c``, gain ``k``, slope ``sigma = G_e / G_de`` of the
switching line ``s = de + sigma e``, and the linearized load-uncertainty
coefficient ``h`` of Appendix 2 (``(Delta H)_i = h_i e_i``, N m/rad).

1. Switching-line dynamics (Appendix 2, A2.2). Near the line (``u_F = 0``)::

       m e'' + (c + k) e' + (sigma (c + k) - m sigma^2 + h) e = d

   with a disturbance torque ``d`` (N m) is an LTI system
   (:func:`error_dynamics`: state ``(e, de)``, input ``d``, outputs ``e, de,
   s``). Its poles are the roots of ``m l^2 + (c + k) l + c0``
   (:func:`analytic_roots`), condition (23) is "the discriminant is >= 0",
   :func:`controllers.conditions.least_k23` the least gain from which it holds
   and :func:`controllers.conditions.switching_slope` the slope ``p`` of the
   new line ``de + p e = 0`` (the slow root). :func:`analyze_gains` evaluates
   all of it, with condition (20), for the gain levels of a
   :class:`~controllers.dsmc.DsmcGains`.
2. Root locus over ``k`` (:func:`root_locus`): the characteristic polynomial is
   ``m l^2 + c l + (c sigma - m sigma^2 + h) + k (l + sigma)``, i.e. the
   negative-feedback locus of ``L(s) = (s + sigma) / (m s^2 + c s + c sigma -
   m sigma^2 + h)``. The least ``k`` of (23) is where the complex pair breaks
   in on the real axis.
3. Phase portraits: :func:`error_dynamics` (linear) and
   :func:`fuzzy_error_dynamics` (the fuzzy DSMC near the line: Table 1 torque
   and Table 2 gain, a ``control.NonlinearIOSystem``).
4. Closed-loop linearization (:class:`ClosedLoopLinearizer`): the CasADi plant
   of :mod:`fmu_plant.model` (the functions behind the FMU and its directional
   derivatives) closed by the law of :func:`controllers.dsmc.casadi_law`,
   linearized at points ``x_d(t)`` of the desired trajectory (see the class
   docstring for the DSMC's non-smooth fuzzy term and for the constraint
   modes).
5. Lyapunov check along a recorded run (:func:`lyapunov_check`): ``V = 1/2 s^T
   M s``, its numerical derivative, the identity (A1.7) and the bound (A1.8).

Items 1-3 are computed in :mod:`controllers.switching_line`, item 4 in
:mod:`controllers.closed_loop_linearization`, item 5 in
:mod:`controllers.lyapunov`; this module gathers their names.
"""

from __future__ import annotations

from controllers.closed_loop_linearization import (
    ClosedLoopLinearizer,
    ClosedLoopPoint,
    ClosedLoopSweep,
    critical_gain,
    reference_states,
)
from controllers.lyapunov import LyapunovArm, lyapunov_check
from controllers.switching_line import (
    GAIN_LEVELS,
    ArmAnalysis,
    ElementAnalysis,
    GainLevel,
    GainsAnalysis,
    RootLocus,
    StabilityError,
    analytic_roots,
    analyze_element,
    analyze_gains,
    dsmc_equivalent_gains,
    error_dynamics,
    fuzzy_error_dynamics,
    fuzzy_sector,
    loop_transfer,
    root_locus,
)

__all__ = [
    "StabilityError",
    "GAIN_LEVELS",
    "error_dynamics",
    "analytic_roots",
    "GainLevel",
    "ElementAnalysis",
    "ArmAnalysis",
    "GainsAnalysis",
    "analyze_element",
    "analyze_gains",
    "loop_transfer",
    "RootLocus",
    "root_locus",
    "fuzzy_error_dynamics",
    "fuzzy_sector",
    "dsmc_equivalent_gains",
    "ClosedLoopPoint",
    "ClosedLoopSweep",
    "ClosedLoopLinearizer",
    "reference_states",
    "critical_gain",
    "LyapunovArm",
    "lyapunov_check",
]
