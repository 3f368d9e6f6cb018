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
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import control as ct
import numpy as np
import scipy.linalg

from controllers import fuzzy
from controllers.conditions import (
    Condition20,
    condition20,
    condition23,
    least_k23,
    switching_slope,
)
from controllers.dsmc import DsmcGains, casadi_law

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

#: Gain levels of :class:`~controllers.dsmc.DsmcGains` analyzed per element: the
#: conventional gain, the Table 2 averages off (``v1``) and on (``v2``) the DSMC line.
GAIN_LEVELS: tuple[str, ...] = ("k_conv", "v1", "v2")


class StabilityError(ValueError):
    """An argument of a stability-analysis function is invalid."""


def _finite(name: str, value: object, positive: bool = False) -> float:
    try:
        out = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise StabilityError(f"{name}: expected a finite number, got {value!r}") from exc
    if not math.isfinite(out) or (positive and out <= 0):
        raise StabilityError(f"{name}: expected a finite number{' > 0' if positive else ''}, got {value!r}")
    return out


# ---------------------------------------------------------------------------
# 1. Switching-line dynamics (A2.2)
# ---------------------------------------------------------------------------
def error_dynamics(m: float, c: float, k: float, sigma: float, h: float, name: str | None = None) -> ct.StateSpace:
    """Error dynamics near the switching line (A2.2) as a python-control LTI system.

    ``m e'' + (c + k) e' + (sigma (c + k) - m sigma^2 + h) e = d``.

    Parameters
    ----------
    m : float
        Inertia (kg m^2), > 0.
    c, k : float
        Damping and controller gain (N m s/rad).
    sigma : float
        Slope of the switching line ``s = de + sigma e`` (1/s), > 0.
    h : float
        Load-uncertainty coefficient of A2.3 (N m/rad).
    name : str, optional
        System name (default ``"A2_2"``; python-control allows no dots in names).

    Returns
    -------
    control.StateSpace
        States ``e`` (rad), ``de`` (rad/s); input ``d`` (disturbance torque,
        N m); outputs ``e``, ``de``, ``s`` (rad, rad/s, rad/s).
    """
    m_f = _finite("m", m, positive=True)
    s_f = _finite("sigma", sigma, positive=True)
    c_f, k_f, h_f = _finite("c", c), _finite("k", k), _finite("h", h)
    ck = c_f + k_f
    c0 = s_f * ck - m_f * s_f * s_f + h_f
    a = np.array([[0.0, 1.0], [-c0 / m_f, -ck / m_f]])
    b = np.array([[0.0], [1.0 / m_f]])
    cmat = np.array([[1.0, 0.0], [0.0, 1.0], [s_f, 1.0]])
    return ct.ss(a, b, cmat, np.zeros((3, 1)), states=["e", "de"], inputs=["d"],
                 outputs=["e", "de", "s"], name=name or "A2_2")


def analytic_roots(m: float, c: float, k: float, sigma: float, h: float) -> np.ndarray:
    """Roots of ``m l^2 + (c + k) l + c0``, ``c0 = sigma (c + k) - m sigma^2 + h``.

    Computed without cancellation: for a non-negative discriminant ``D`` the
    roots are ``q / m`` and ``c0 / q`` with ``q = -((c + k) + sign(c + k) sqrt(D)) / 2``;
    otherwise ``(-(c + k) +- i sqrt(-D)) / (2 m)``.

    Returns
    -------
    numpy.ndarray
        Two complex roots, ordered by ascending real part, then imaginary part.
    """
    m_f = _finite("m", m, positive=True)
    s_f = _finite("sigma", sigma, positive=True)
    ck = _finite("c", c) + _finite("k", k)
    c0 = s_f * ck - m_f * s_f * s_f + _finite("h", h)
    disc = ck * ck - 4.0 * m_f * c0
    if disc >= 0:
        q = -0.5 * (ck + math.copysign(math.sqrt(disc), ck))
        if q == 0.0:  # ck = 0 and c0 = 0: a double root at 0
            roots = np.array([0.0, 0.0], dtype=complex)
        else:
            roots = np.array([q / m_f, c0 / q], dtype=complex)
    else:
        re, im = -ck / (2.0 * m_f), math.sqrt(-disc) / (2.0 * m_f)
        roots = np.array([re - 1j * im, re + 1j * im])
    return roots[np.lexsort((roots.imag, roots.real))]


@dataclass(frozen=True)
class GainLevel:
    """One element at one gain: conditions (20), (23) and the A2.2 poles.

    Attributes
    ----------
    name : str
        ``"k_conv"``, ``"v1"``, ``"v2"`` or ``"least_k"``.
    k : float
        The gain (N m s/rad).
    margin_20 : float
        ``k - m sigma + c``: the element's eigenvalue of ``K - M sigma + C``
        for a diagonal ``K`` (condition (20) needs > 0).
    margin_23 : float
        Margin of (23), the discriminant ``(c + k)^2 - 4 m (sigma (-m sigma + c + k) + h)``
        (needs >= 0).
    poles : numpy.ndarray
        Poles of :func:`error_dynamics` (``control.poles``), sorted like
        :func:`analytic_roots`.
    natural_frequency, damping : numpy.ndarray
        From ``control.damp`` (rad/s, 1), in the order of ``poles``.
    p : float
        Slope of the DSMC line ``de + p e = 0`` (:func:`~controllers.conditions.switching_slope`);
        ``nan`` where (23) fails or ``c + k <= 0``.
    system : control.StateSpace
        The A2.2 system.
    """

    name: str
    k: float
    margin_20: float
    margin_23: float
    poles: np.ndarray
    natural_frequency: np.ndarray
    damping: np.ndarray
    p: float
    system: ct.StateSpace = field(repr=False, compare=False)

    @property
    def holds_20(self) -> bool:
        """Condition (20) for this element (diagonal ``K``): ``margin_20 > 0``."""
        return bool(self.margin_20 > 0)

    @property
    def holds_23(self) -> bool:
        """Condition (23): ``margin_23 >= 0`` (real poles, straight-line motion)."""
        return bool(self.margin_23 >= 0)

    @property
    def stable(self) -> bool:
        """Both A2.2 poles in the open left half-plane."""
        return bool(np.all(self.poles.real < 0))


@dataclass(frozen=True)
class ElementAnalysis:
    """Switching-line analysis of one element (see :func:`analyze_element`)."""

    m: float
    c: float
    sigma: float
    h: float
    p_scenario: float
    least_k: float
    levels: dict[str, GainLevel]


def _level(name: str, m: float, c: float, k: float, sigma: float, h: float) -> GainLevel:
    system = error_dynamics(m, c, k, sigma, h, name=f"A2_2_{name}")
    wn, zeta, poles = ct.damp(system, doprint=False)
    order = np.lexsort((np.imag(poles), np.real(poles)))
    poles = np.asarray(poles, dtype=complex)[order]
    margin23 = float(condition23(m, c, k, sigma, h))
    slope = float(switching_slope(m, c, k, sigma, h)) if c + k > 0 else math.nan
    return GainLevel(
        name=name, k=float(k), margin_20=float(k - m * sigma + c), margin_23=margin23,
        poles=poles, natural_frequency=np.asarray(wn)[order], damping=np.asarray(zeta)[order],
        p=slope, system=system,
    )


def analyze_element(
    m: float, c: float, sigma: float, h: float, gains: Mapping[str, float], p_scenario: float
) -> ElementAnalysis:
    """Conditions (20), (23), A2.2 poles and DSMC slope of one element at several gains.

    Parameters
    ----------
    m, c, sigma, h : float
        Element parameters (see the module docstring).
    gains : Mapping[str, float]
        Gain levels by name, e.g. ``{"k_conv": 0.5, "v1": 0.5, "v2": 10}``. The
        least gain of (23) is added as ``"least_k"``.
    p_scenario : float
        The scenario's DSMC slope ``p`` (reported beside the computed ones).

    Returns
    -------
    ElementAnalysis
    """
    m_f, c_f = _finite("m", m, positive=True), _finite("c", c)
    s_f, h_f = _finite("sigma", sigma, positive=True), _finite("h", h)
    if "least_k" in gains:
        raise StabilityError("gains: 'least_k' is reserved for the least gain of (23)")
    k_star = float(least_k23(m_f, c_f, s_f, h_f))
    levels = {name: _level(name, m_f, c_f, _finite(f"gains[{name!r}]", k), s_f, h_f) for name, k in gains.items()}
    levels["least_k"] = _level("least_k", m_f, c_f, k_star, s_f, h_f)
    return ElementAnalysis(m=m_f, c=c_f, sigma=s_f, h=h_f, p_scenario=_finite("p_scenario", p_scenario),
                           least_k=k_star, levels=levels)


@dataclass(frozen=True)
class ArmAnalysis:
    """Conditions of one arm: (20) for each gain level (whole matrix) and every element."""

    arm: int
    condition_20: dict[str, Condition20]
    elements: list[ElementAnalysis]


@dataclass(frozen=True)
class GainsAnalysis:
    """Result of :func:`analyze_gains`."""

    gains: DsmcGains
    h: np.ndarray
    arms: list[ArmAnalysis]

    def margin_20(self, level: str) -> np.ndarray:
        """Per-element (20) margins ``k - m sigma + c`` at ``level``, shape ``(n_arms, n_segments)``."""
        return np.array([[e.levels[level].margin_20 for e in a.elements] for a in self.arms])

    def margin_23(self, level: str) -> np.ndarray:
        """Per-element (23) margins at ``level``, shape ``(n_arms, n_segments)``."""
        return np.array([[e.levels[level].margin_23 for e in a.elements] for a in self.arms])


def analyze_gains(gains: DsmcGains, h: object) -> GainsAnalysis:
    """Conditions (20) and (23) and the A2.2 dynamics for every arm and element.

    Condition (20) is evaluated per arm on the diagonal matrix
    ``K - M sigma + C`` for ``K = k_conv I``, ``diag(v1)`` and ``diag(v2)``;
    the DSMC's scheduled ``k_i`` stays between ``v1`` and ``v2`` and (20) is
    linear in ``K``, so the two ends cover every scheduled value.

    Parameters
    ----------
    gains : DsmcGains
        Controller gains and model.
    h : array_like
        A2.3 coefficients, broadcast to ``(n_arms, n_segments)`` (N m/rad).

    Returns
    -------
    GainsAnalysis
    """
    if not isinstance(gains, DsmcGains):
        raise TypeError(f"gains: expected DsmcGains, got {type(gains).__name__}")
    shape = (gains.n_arms, gains.n_segments)
    try:
        h_arr = np.broadcast_to(np.asarray(h, dtype=float), shape).copy()
    except (TypeError, ValueError) as exc:
        raise StabilityError(f"h: expected numbers broadcastable to {shape}, got {h!r}") from exc
    if not np.all(np.isfinite(h_arr)):
        raise StabilityError(f"h: expected finite values, got {h_arr.tolist()}")
    sigma = gains.sigma
    arms = []
    for j in range(gains.n_arms):
        cond = {lvl: condition20(gains.m[j], gains.c[j], getattr(gains, lvl)[j], sigma[j]) for lvl in GAIN_LEVELS}
        elements = [
            analyze_element(gains.m[j, i], gains.c[j, i], sigma[j, i], h_arr[j, i],
                            {lvl: float(getattr(gains, lvl)[j, i]) for lvl in GAIN_LEVELS}, gains.p[j, i])
            for i in range(gains.n_segments)
        ]
        arms.append(ArmAnalysis(arm=j + 1, condition_20=cond, elements=elements))
    return GainsAnalysis(gains=gains, h=h_arr, arms=arms)


# ---------------------------------------------------------------------------
# 2. Root locus over k
# ---------------------------------------------------------------------------
def loop_transfer(m: float, c: float, sigma: float, h: float) -> ct.TransferFunction:
    """``L(s) = (s + sigma) / (m s^2 + c s + c sigma - m sigma^2 + h)``: ``1 + k L = 0`` is A2.2."""
    m_f, c_f = _finite("m", m, positive=True), _finite("c", c)
    s_f, h_f = _finite("sigma", sigma, positive=True), _finite("h", h)
    return ct.tf([1.0, s_f], [m_f, c_f, c_f * s_f - m_f * s_f * s_f + h_f], inputs="u", outputs="y",
                 name="A2_2_loop")


@dataclass(frozen=True)
class RootLocus:
    """Closed-loop poles of A2.2 over a range of gains (see :func:`root_locus`)."""

    gains: np.ndarray
    #: ``(len(gains), 2)`` complex poles (``control.root_locus_map``).
    loci: np.ndarray
    open_loop: ct.TransferFunction = field(repr=False)


def root_locus(m: float, c: float, sigma: float, h: float, gains: Sequence[float] | np.ndarray) -> RootLocus:
    """Root locus of the A2.2 poles over ``k`` (python-control's ``root_locus_map``).

    Parameters
    ----------
    m, c, sigma, h : float
        Element parameters.
    gains : array_like
        Gains ``k >= 0`` (N m s/rad).

    Returns
    -------
    RootLocus
    """
    k = np.asarray(gains, dtype=float)
    if k.ndim != 1 or k.size == 0 or not np.all(np.isfinite(k)) or np.any(k < 0):
        raise StabilityError("gains: expected a non-empty 1-D array of finite values >= 0")
    loop = loop_transfer(m, c, sigma, h)
    data = ct.root_locus_map(loop, k)
    return RootLocus(gains=np.asarray(data.gains, dtype=float), loci=np.asarray(data.loci, dtype=complex),
                     open_loop=loop)


# ---------------------------------------------------------------------------
# 3. The fuzzy DSMC near the line
# ---------------------------------------------------------------------------
def fuzzy_error_dynamics(
    m: float, c: float, sigma: float, h: float, *, G_e: float, G_de: float, G_c: float,
    v1: float, v2: float, p: float, name: str | None = None,
) -> ct.NonlinearIOSystem:
    """The element's error dynamics under the fuzzy DSMC, as a python-control ``nlsys``.

    ``m e'' = -(c + k) e' - (sigma (c + k) - m sigma^2 + h) e + u_F + d`` with the
    Table 2 gain ``k = scheduled_gain(G_de p e, G_de e', v1, v2)`` and the
    Table 1 term ``u_F = fuzzy_torque(G_e e, G_de e') / G_c``
    (:mod:`controllers.fuzzy`, as in :mod:`controllers.dsmc`).

    Returns
    -------
    control.NonlinearIOSystem
        States ``e``, ``de``; input ``d`` (N m); outputs ``e``, ``de``, ``s``.
    """
    m_f, c_f = _finite("m", m, positive=True), _finite("c", c)
    s_f, h_f = _finite("sigma", sigma, positive=True), _finite("h", h)
    ge, gde, gc = (_finite(n, v, positive=True) for n, v in (("G_e", G_e), ("G_de", G_de), ("G_c", G_c)))
    lo, hi, slope = (_finite(n, v, positive=True) for n, v in (("v1", v1), ("v2", v2), ("p", p)))

    def update(t: float, x: np.ndarray, u: np.ndarray, params: Mapping[str, Any]) -> np.ndarray:
        e, de = float(x[0]), float(x[1])
        k = float(fuzzy.scheduled_gain(np.array([gde * slope * e]), np.array([gde * de]), lo, hi)[0])
        u_f = float(fuzzy.fuzzy_torque(np.array([ge * e]), np.array([gde * de]))[0]) / gc
        ck = c_f + k
        acc = (-ck * de - (s_f * ck - m_f * s_f * s_f + h_f) * e + u_f + float(u[0])) / m_f
        return np.array([de, acc])

    def output(t: float, x: np.ndarray, u: np.ndarray, params: Mapping[str, Any]) -> np.ndarray:
        return np.array([x[0], x[1], x[1] + s_f * x[0]])

    return ct.nlsys(update, output, states=["e", "de"], inputs=["d"], outputs=["e", "de", "s"],
                    name=name or "A2_2_fuzzy_dsmc")


def fuzzy_sector(radius: float = 1e-6, samples: int = 720) -> tuple[float, float]:
    """Sector of the Table 1 term at the origin: ``T_N = -g s_N``, ``g`` in ``[g_lo, g_hi]``.

    ``T_N(e_N, de_N)`` is positively homogeneous near the origin but not
    linear (it has kinks: the min/max of the inference), so it has no
    Jacobian there. It vanishes on the line ``s_N = e_N + de_N = 0`` and
    ``T_N / s_N`` depends only on the direction. This samples
    ``g = -T_N / s_N`` on a circle of ``radius`` (normalized units) in
    ``samples`` directions ``2 pi l / samples`` (leaving out those within ``1e-3 radius``
    of the line; a multiple of 8 includes the extreme directions of the project's sets).

    Returns
    -------
    tuple of float
        ``(g_lo, g_hi)``; with the project's sets ``(0.75, 1.5)``.
    """
    r = _finite("radius", radius, positive=True)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 8:
        raise StabilityError(f"samples: expected an integer >= 8, got {samples!r}")
    theta = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    e_n, de_n = r * np.cos(theta), r * np.sin(theta)
    s_n = e_n + de_n
    keep = np.abs(s_n) > 1e-3 * r
    g = -fuzzy.fuzzy_torque(e_n[keep], de_n[keep]) / s_n[keep]
    return float(np.min(g)), float(np.max(g))


def dsmc_equivalent_gains(gains: DsmcGains, sector: tuple[float, float] | None = None) -> dict[str, np.ndarray]:
    """Gains on ``s`` of the DSMC law near ``s = 0``, at the two ends of the fuzzy sector.

    At a point of the desired trajectory ``e = de = 0``: the Table 2 gain is
    ``v2`` (on the line) and ``u_F = T_N / G_c = -g G_de s / G_c`` with ``g``
    in :func:`fuzzy_sector`. Both act on ``s`` only, so the DSMC law is
    locally the conventional law ``-k_eff s + H`` with
    ``k_eff = v2 + g G_de / G_c``.

    Returns
    -------
    dict
        ``{"dsmc_lower": ..., "dsmc_upper": ...}``, arrays ``(n_arms, n_segments)``.
    """
    g_lo, g_hi = fuzzy_sector() if sector is None else sector
    scale = gains.G_de / gains.G_c
    return {"dsmc_lower": gains.v2 + g_lo * scale, "dsmc_upper": gains.v2 + g_hi * scale}


# ---------------------------------------------------------------------------
# 4. Closed-loop linearization of plant + controller
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ClosedLoopPoint:
    """Linearization of the closed loop at one point ``x_d(t)``.

    Attributes
    ----------
    time : float
        ``t`` (s).
    system : control.StateSpace
        ``dx' = A dx + B d``: states as :meth:`fmu_plant.model.PlantModel.state_names`
        with ``_`` for ``.`` (python-control forbids dots: ``arm1_q[1]``, ``object_phi``),
        inputs ``arm<j>_d[<i>]`` (disturbance torques added to ``T``, N m),
        outputs ``arm<j>_e[<i>]``, ``arm<j>_de[<i>]``, ``arm<j>_s[<i>]``.
    reduced : control.StateSpace
        The same restricted to the tangent space of the constraint manifold
        (states ``xi[1..n]``, an orthonormal basis ``N`` of ``ker Z``).
    eigenvalues : numpy.ndarray
        All eigenvalues of ``A``.
    motion_eigenvalues : numpy.ndarray
        Eigenvalues of ``N^T A N`` (the motion modes).
    constraint_eigenvalues : numpy.ndarray
        Eigenvalues of ``Z A Z^+`` (frozen-time constraint-error modes).
    baumgarte_residual : float
        ``max |Z A + Z' - F_alpha Z| / max |F_alpha Z|``: the constraint
        errors obey ``z' = F_alpha z`` exactly (rounding level expected).
    invariance_residual : float
        ``|(I - N N^T) A N| / |A N|`` (Frobenius): how far the frozen ``A``
        is from leaving the tangent space invariant (0 at rest; grows with the
        speed along the trajectory).
    tangent_basis : numpy.ndarray
        ``N``, ``(n_x, n_x - dim z)``.
    solution_residual : float
        ``max |f(x, T(x)) - x_d'|`` (SI units of the rates) when the rate of the
        reference was given, else ``nan``: 0 (rounding) when ``x_d(t)`` is a
        solution of the closed loop. Off a solution the frozen ``A`` carries a
        spurious ``Z'`` (``Z A + Z' = F_alpha Z`` with ``Z'`` along ``f``, not
        along the motion), so ``eigenvalues`` are unreliable there while
        ``motion_eigenvalues`` (which do not involve ``Z'``) vary continuously
        with the point.
    """

    time: float
    system: ct.StateSpace = field(repr=False)
    reduced: ct.StateSpace = field(repr=False)
    eigenvalues: np.ndarray
    motion_eigenvalues: np.ndarray
    constraint_eigenvalues: np.ndarray
    baumgarte_residual: float
    invariance_residual: float
    tangent_basis: np.ndarray = field(repr=False)
    solution_residual: float = math.nan

    @property
    def max_real_motion(self) -> float:
        """Largest real part of the motion eigenvalues (1/s)."""
        return float(np.max(self.motion_eigenvalues.real))

    def dominant_states(self, count: int = 3) -> list[tuple[str, float]]:
        """States with the largest share in the least stable motion mode.

        The mode's eigenvector ``N w`` (full state), restricted to the
        position states (angles in rad, object position in m), normalized to a
        largest entry of 1.

        Returns
        -------
        list of (str, float)
            ``count`` pairs ``(state name, |component|)``, largest first.
        """
        values, vectors = np.linalg.eig(self.reduced.A)
        full = self.tangent_basis @ vectors[:, int(np.argmax(values.real))]
        n_pos = full.size // 2
        mag = np.abs(full[:n_pos])
        mag = mag / max(float(mag.max()), 1e-300)
        order = np.argsort(mag)[::-1][:count]
        return [(self.system.state_labels[i], float(mag[i])) for i in order]


@dataclass(frozen=True)
class ClosedLoopSweep:
    """Linearizations along the desired trajectory for one controller case."""

    label: str
    k_eff: np.ndarray
    points: list[ClosedLoopPoint]

    @property
    def times(self) -> np.ndarray:
        """Times of the points (s)."""
        return np.array([pt.time for pt in self.points])

    @property
    def max_real_motion(self) -> np.ndarray:
        """Largest real part of the motion eigenvalues at each point (1/s)."""
        return np.array([pt.max_real_motion for pt in self.points])

    @property
    def max_real_full(self) -> np.ndarray:
        """Largest real part of all eigenvalues of ``A`` at each point (1/s)."""
        return np.array([float(np.max(pt.eigenvalues.real)) for pt in self.points])

    @property
    def stable(self) -> bool:
        """Every frozen motion eigenvalue in the open left half-plane at every point."""
        return bool(np.all(self.max_real_motion < 0))

    @property
    def solution_residual(self) -> float:
        """Largest :attr:`ClosedLoopPoint.solution_residual` over the points (``nan`` if unknown)."""
        values = np.array([pt.solution_residual for pt in self.points])
        return float(np.max(values)) if np.all(np.isfinite(values)) else math.nan


class ClosedLoopLinearizer:
    """Plant (CasADi, :class:`fmu_plant.model.PlantModel`) closed by the law of Theorem 1.

    The closed loop is ``x' = f(x, T(x, r) + d, p)`` with ``f`` the model's
    ``rhs`` (the function the FMU is generated from), ``T`` the conventional
    law of :func:`controllers.dsmc.casadi_law` (``-k s + H(e, q_d, F^M)``) with
    a per-element gain ``k`` and ``r = (q_d, dq_d, ddq_d, F_d)`` the reference.
    ``A = f_x + f_u T_x`` and ``B = f_u`` are exact CasADi Jacobians.

    *The DSMC law.* Its fuzzy term is not differentiable at ``s = 0`` (see
    :func:`fuzzy_sector`); near the reference it acts as an extra gain on
    ``s`` between two bounds, so the DSMC is linearized as this law with the
    gains of :func:`dsmc_equivalent_gains` (both ends reported).

    *Constraint modes.* The state ``(q, r_obj, dq, dr_obj)`` is redundant: the
    tips are bound to the object, ``G(y) = 0``. The constraint errors
    ``z = (G, Phi v)`` obey ``z' = F_alpha z`` exactly (Baumgarte,
    ``F_alpha = [[0, I], [-alpha^2 I, -2 alpha I]]``, eigenvalues ``-alpha``
    double), whatever the controller, and their linearization along any
    solution obeys ``d/dt(Z dx) = F_alpha (Z dx)`` with ``Z = dz/dx``
    (checked: :attr:`ClosedLoopPoint.baumgarte_residual`, the identity
    ``Z A + Z' = F_alpha Z`` with ``Z'`` the derivative of ``Z`` along ``f``).
    So the ``dim z`` constraint modes are numerical stabilization, not
    motion. With ``dx = N xi + Z^+ zeta`` for an orthonormal basis ``N(t)`` of
    ``ker Z`` carried along without rotation (``N^T N' = 0``), the
    linearization along a solution is exactly block-triangular:
    ``zeta' = F_alpha zeta`` and ``xi' = N^T A N xi + (coupling) zeta``. The
    motion modes are therefore the eigenvalues of ``N^T A N`` (frozen in time;
    they do not depend on the choice of ``N``); equivalently the eigenvalues of
    ``A + Z^+ Z'`` other than those of ``F_alpha``. The frozen ``A`` itself
    carries ``Z'``, so ``eig(A)`` differs from this split by ``O(|Z'|)``
    (:attr:`ClosedLoopPoint.invariance_residual` measures it). Off a solution
    (a true load other than the nominal one, or the distributed plant) the
    same matrices are evaluated at ``x_d(t)`` as they are.

    Parameters
    ----------
    model : fmu_plant.model.PlantModel
        The plant model.
    plant_parameters : array_like
        The model's parameter vector (order of ``model.params``).
    gains : DsmcGains
        Controller gains (``m, c, delta, G_e, G_de`` are used; ``k`` is given per call).
    arm : controllers.model_based.ArmModel, optional
        With it, the law is the model-based one of
        :func:`controllers.model_based.casadi_model_based_law` (feed-forward from this
        copy of model (1)) instead of the paper's.
    """

    def __init__(self, model: Any, plant_parameters: object, gains: DsmcGains, arm: Any = None) -> None:
        self.arm = arm
        if not isinstance(gains, DsmcGains):
            raise TypeError(f"gains: expected DsmcGains, got {type(gains).__name__}")
        spec = model.spec
        if (spec.n_arms, spec.n_segments) != (gains.n_arms, gains.n_segments):
            raise StabilityError(f"gains: expected {spec.n_arms} x {spec.n_segments} arms, "
                                 f"got {gains.n_arms} x {gains.n_segments}")
        p = np.asarray(plant_parameters, dtype=float).ravel()
        if p.shape != (len(model.params),) or not np.all(np.isfinite(p)):
            raise StabilityError(f"plant_parameters: expected {len(model.params)} finite values, got shape {p.shape}")
        self.model, self.gains, self.p = model, gains, p
        self.n_arms, self.n_segments = spec.n_arms, spec.n_segments
        self.n_q, self.n_pos, self.n_x = spec.n_q, spec.n_pos, spec.n_x
        self.alpha = float(p[model.param_index["solver.alpha"]])
        self.n_ref = 3 * self.n_q + 2 * self.n_arms
        # python-control forbids '.' in signal names: "arm1.q[1]" -> "arm1_q[1]"
        self.state_names = [name.replace(".", "_") for name in model.state_names()]
        k, n = self.n_arms, self.n_segments
        self.input_names = [f"arm{j}_d[{i}]" for j in range(1, k + 1) for i in range(1, n + 1)]
        self.output_names = [f"arm{j}_{f}[{i}]" for f in ("e", "de", "s")
                             for j in range(1, k + 1) for i in range(1, n + 1)]
        sigma = gains.sigma.ravel()
        nq = self.n_q
        c_out = np.zeros((3 * nq, self.n_x))
        c_out[:nq, :nq] = np.eye(nq)
        c_out[nq:2 * nq, self.n_pos:self.n_pos + nq] = np.eye(nq)
        c_out[2 * nq:, :nq] = np.diag(sigma)
        c_out[2 * nq:, self.n_pos:self.n_pos + nq] = np.eye(nq)
        self._c = c_out
        n_z = 4 * k
        self._f_alpha = np.block([[np.zeros((n_z // 2, n_z // 2)), np.eye(n_z // 2)],
                                  [-self.alpha**2 * np.eye(n_z // 2), -2 * self.alpha * np.eye(n_z // 2)]])
        self._build()

    def _constraint(self, x: ca.SX, p: ca.SX) -> ca.SX:
        """``G(y)``: tip of arm j minus the object point it holds (the model's constraint)."""
        idx, n = self.model.param_index, self.n_segments
        y = x[: self.n_pos]
        ox, oz, ophi = y[self.n_q], y[self.n_q + 1], y[self.n_q + 2]
        length = p[idx["object.length"]]
        rows = []
        for j in range(1, self.n_arms + 1):
            q = y[(j - 1) * n: j * n]
            base = ca.vertcat(p[idx[f"arm{j}.base.x"]], p[idx[f"arm{j}.base.z"]])
            tip = base + p[idx[f"arm{j}.delta"]] * ca.vertcat(ca.sum1(ca.cos(q)), ca.sum1(ca.sin(q)))
            cx = p[idx[f"arm{j}.contact.s"]] * length / 2
            rows.append(tip - ca.vertcat(ox + ca.cos(ophi) * cx, oz + ca.sin(ophi) * cx))
        return ca.vertcat(*rows)

    def _build(self) -> None:
        nq, npos = self.n_q, self.n_pos
        x = ca.SX.sym("x", self.n_x)
        ref = ca.SX.sym("r", self.n_ref)
        par = ca.SX.sym("par", self.gains.parameter_vector().size)
        p = ca.SX.sym("p", self.p.size)
        d = ca.SX.sym("d", nq)
        if self.arm is None:
            law = casadi_law(self.n_arms, self.n_segments, with_fuzzy=False)
        else:
            from controllers.model_based import casadi_model_based_law

            law = casadi_model_based_law(self.n_arms, self.n_segments, with_fuzzy=False)
            par = ca.SX.sym("par", law.size1_in(1))
        u_ctrl = ca.vertcat(x[:nq], x[npos:npos + nq], ref)
        torque = law(u_ctrl, par)[:nq]
        xdot = self.model.rhs(x, torque + d, p)
        g = self._constraint(x, p)
        z = ca.vertcat(g, ca.jacobian(g, x[:npos]) @ x[npos:])
        zx = ca.jacobian(z, x)
        zdot = ca.reshape(ca.jtimes(ca.vec(zx), x, xdot), zx.shape[0], zx.shape[1])
        self._jac = ca.Function("closed_loop_jac", [x, ref, par, p, d],
                                [ca.jacobian(xdot, x), ca.jacobian(xdot, d), xdot, zx, zdot, g],
                                ["x", "r", "par", "p", "d"], ["A", "B", "xdot", "Z", "Zdot", "G"])
        xdot0 = self.model.rhs(x, torque, p)
        self._a_only = ca.Function("closed_loop_A", [x, ref, par, p], [ca.jacobian(xdot0, x), zx], {"cse": True})
        self._d0 = np.zeros(nq)

    def _par(self, k_eff: object) -> np.ndarray:
        k = np.broadcast_to(np.asarray(k_eff, dtype=float), (self.n_arms, self.n_segments))
        if not np.all(np.isfinite(k)) or np.any(k <= 0):
            raise StabilityError(f"k_eff: expected finite gains > 0, got {np.asarray(k_eff).tolist()}")
        vec = self.gains.replace(k_conv=k.copy()).parameter_vector()
        return vec if self.arm is None else np.concatenate([vec, self.arm.parameter_vector()])

    def _check(self, x: object, ref: object) -> tuple[np.ndarray, np.ndarray]:
        x_a = np.asarray(x, dtype=float).ravel()
        r_a = np.asarray(ref, dtype=float).ravel()
        if x_a.shape != (self.n_x,) or r_a.shape != (self.n_ref,):
            raise StabilityError(f"expected x of shape ({self.n_x},) and ref of shape ({self.n_ref},), "
                                 f"got {x_a.shape} and {r_a.shape}")
        return x_a, r_a

    def constraint_residual(self, x: object) -> float:
        """``max |G(y)|`` at the state ``x`` (m)."""
        x_a = np.asarray(x, dtype=float).ravel()
        return float(np.max(np.abs(np.asarray(self._jac(x_a, np.zeros(self.n_ref), self._par(1.0), self.p,
                                                        self._d0)[5]))))

    def jacobians(self, x: object, ref: object, k_eff: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, x')`` of the closed loop at state ``x``, reference ``ref`` and gains ``k_eff``."""
        x_a, r_a = self._check(x, ref)
        a, b, xdot, *_ = self._jac(x_a, r_a, self._par(k_eff), self.p, self._d0)
        return np.array(a), np.array(b), np.array(xdot).ravel()

    def _split(self, a: np.ndarray, zx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        basis = scipy.linalg.null_space(zx)
        reduced = basis.T @ a @ basis
        quotient = zx @ a @ np.linalg.pinv(zx)
        return basis, reduced, quotient

    def point(self, t: float, x: object, ref: object, k_eff: object, name: str = "closed_loop",
              rate: object = None) -> ClosedLoopPoint:
        """Linearize at one point.

        Parameters
        ----------
        t : float
            Time of the point (s), for the record.
        x : array_like
            Plant state (``n_x``).
        ref : array_like
            ``(q_d, dq_d, ddq_d, F_d)`` (``3 n_q + 2 n_arms``).
        k_eff : array_like
            Gain on ``s`` per element (scalar or ``(n_arms, n_segments)``), > 0.
        name : str
            Name of the python-control systems.
        rate : array_like, optional
            ``x_d'`` at the point (``n_x``), for :attr:`ClosedLoopPoint.solution_residual`.

        Returns
        -------
        ClosedLoopPoint
        """
        x_a, r_a = self._check(x, ref)
        a, b, xdot, zx, zdot, _g = (np.array(v) for v in self._jac(x_a, r_a, self._par(k_eff), self.p, self._d0))
        residual = math.nan
        if rate is not None:
            rate_a = np.asarray(rate, dtype=float).ravel()
            if rate_a.shape != (self.n_x,):
                raise StabilityError(f"rate: expected shape ({self.n_x},), got {rate_a.shape}")
            residual = float(np.max(np.abs(xdot.ravel() - rate_a)))
        basis, reduced, quotient = self._split(a, zx)
        lhs = zx @ a + zdot - self._f_alpha @ zx
        baumgarte = float(np.max(np.abs(lhs)) / max(np.max(np.abs(self._f_alpha @ zx)), 1e-300))
        an = a @ basis
        invariance = float(np.linalg.norm(an - basis @ reduced) / max(np.linalg.norm(an), 1e-300))
        system = ct.ss(a, b, self._c, np.zeros((self._c.shape[0], b.shape[1])), states=self.state_names,
                       inputs=self.input_names, outputs=self.output_names, name=f"{name}_t{round(t * 1000)}ms")
        xi = [f"xi[{i}]" for i in range(1, basis.shape[1] + 1)]
        red = ct.ss(reduced, basis.T @ b, self._c @ basis, np.zeros((self._c.shape[0], b.shape[1])), states=xi,
                    inputs=self.input_names, outputs=self.output_names, name=f"{name}_tangent_t{round(t * 1000)}ms")
        return ClosedLoopPoint(
            time=float(t), system=system, reduced=red, eigenvalues=np.linalg.eigvals(a),
            motion_eigenvalues=ct.poles(red), constraint_eigenvalues=np.linalg.eigvals(quotient),
            baumgarte_residual=baumgarte, invariance_residual=invariance, tangent_basis=basis,
            solution_residual=residual,
        )

    def sweep(self, times: object, states: object, refs: object, k_eff: object, label: str,
              rates: object = None) -> ClosedLoopSweep:
        """:meth:`point` at every ``(times[i], states[i], refs[i])`` (and ``rates[i]`` if given)."""
        t_a = np.asarray(times, dtype=float).ravel()
        x_a = np.asarray(states, dtype=float).reshape(t_a.size, -1)
        r_a = np.asarray(refs, dtype=float).reshape(t_a.size, -1)
        d_a = [None] * t_a.size if rates is None else list(np.asarray(rates, dtype=float).reshape(t_a.size, -1))
        k_arr = np.broadcast_to(np.asarray(k_eff, dtype=float), (self.n_arms, self.n_segments)).copy()
        points = [self.point(t, x, r, k_arr, name=label, rate=d)
                  for t, x, r, d in zip(t_a, x_a, r_a, d_a, strict=True)]
        return ClosedLoopSweep(label=label, k_eff=k_arr, points=points)

    def max_real_motion(self, states: object, refs: object, k_eff: object) -> float:
        """Largest real part of the motion eigenvalues over the given points (fast path)."""
        par = self._par(k_eff)
        worst = -math.inf
        x_all = np.atleast_2d(np.asarray(states, dtype=float))
        r_all = np.atleast_2d(np.asarray(refs, dtype=float))
        for x_a, r_a in zip(x_all, r_all, strict=True):
            a, zx = (np.array(v) for v in self._a_only(x_a, r_a, par, self.p))
            basis = scipy.linalg.null_space(zx)
            worst = max(worst, float(np.max(np.linalg.eigvals(basis.T @ a @ basis).real)))
        return worst


def reference_states(trajectory: Any, forces: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plant states ``x_d(t)`` and references ``r(t)`` along a desired trajectory.

    Parameters
    ----------
    trajectory : controllers.trajectory.JointTrajectory
        Desired joint and object motion (``q``, ``dq``, ``ddq``, ``pose``, ``dpose``).
    forces : array_like
        Desired contact forces ``F_d`` at the same times, shape ``(T, n_arms, 2)`` (N).

    Returns
    -------
    states : numpy.ndarray
        ``(T, n_x)``: ``(q_d, pose_d, dq_d, dpose_d)`` (the model's state order).
    refs : numpy.ndarray
        ``(T, 3 n_q + 2 n_arms)``: ``(q_d, dq_d, ddq_d, F_d)``, the controller's inputs
        besides the measured ``q, dq``.
    rates : numpy.ndarray
        ``(T, n_x)``: ``x_d' = (dq_d, dpose_d, ddq_d, ddpose_d)``.
    """
    n_t = trajectory.times.size
    f = np.asarray(forces, dtype=float)
    if f.shape != (n_t, trajectory.q.shape[1], 2):
        raise StabilityError(f"forces: expected shape {(n_t, trajectory.q.shape[1], 2)}, got {f.shape}")
    q, dq, ddq = (a.reshape(n_t, -1) for a in (trajectory.q, trajectory.dq, trajectory.ddq))
    states = np.hstack([q, trajectory.pose, dq, trajectory.dpose])
    refs = np.hstack([q, dq, ddq, f.reshape(n_t, -1)])
    rates = np.hstack([dq, trajectory.dpose, ddq, trajectory.ddpose])
    return states, refs, rates


def critical_gain(linearizer: ClosedLoopLinearizer, states: object, refs: object, low: float, high: float,
                  rtol: float = 1e-3) -> float | None:
    """Least uniform gain ``k`` that makes every frozen motion eigenvalue stable (bisection).

    Parameters
    ----------
    linearizer : ClosedLoopLinearizer
    states, refs : array_like
        Points of :func:`reference_states`.
    low, high : float
        Bracket (N m s/rad), ``0 < low < high``.
    rtol : float
        Relative width of the final bracket.

    Returns
    -------
    float or None
        ``low`` if already stable there; ``None`` if unstable at ``high``;
        else the upper end of the final bracket. Assumes one crossing in
        the bracket (the report shows the eigenvalues to judge it).
    """
    lo, hi = _finite("low", low, positive=True), _finite("high", high, positive=True)
    if lo >= hi:
        raise StabilityError(f"expected low < high, got {lo} and {hi}")
    if linearizer.max_real_motion(states, refs, lo) < 0:
        return lo
    if linearizer.max_real_motion(states, refs, hi) >= 0:
        return None
    while hi - lo > rtol * hi:
        mid = math.sqrt(lo * hi)
        if linearizer.max_real_motion(states, refs, mid) < 0:
            hi = mid
        else:
            lo = mid
    return hi


# ---------------------------------------------------------------------------
# 5. Lyapunov function along a recorded run
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class LyapunovArm:
    """``V = 1/2 s^T M s`` of one arm along a run, and the terms of (A1.7)/(A1.8).

    The run is a sampled loop: the torque ``T_k`` computed at ``t_k`` is held
    over ``[t_k, t_k + h)``, and the recorded plant outputs at ``t_k`` (the
    contact force ``F``) belong to the torque ``T_{k-1}`` held before. So the
    recorded signals give the *left* derivative at ``t_k`` exactly:
    ``dV/dt(t_k^-) = (A1.7) + s_k^T (T_{k-1} - T_k)``, the continuous-time
    law's value plus a sample-and-hold term.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times (s).
    V : numpy.ndarray
        ``1/2 sum_i m_i s_i^2`` (kg m^2 rad^2/s^2).
    dV_numeric : numpy.ndarray
        ``dV/dt`` by backward differences ``(V_k - V_{k-1}) / h`` (the first
        sample takes the second's value).
    dV_model : numpy.ndarray
        The identity (A1.7) from recorded signals:
        ``-sum (k_i - m_i sigma_i + c_i) s_i^2 - sum s_i dH_i + sum s_i u_F,i``
        (the value under a continuously applied law).
    hold : numpy.ndarray
        ``s_k^T (T_{k-1} - T_k)`` (0 at the first sample, or without torques).
    dV_left : numpy.ndarray
        ``dV_model + hold``: the exact left derivative for the lightweight
        plant whose ``M, C`` are the controller's.
    bound_realized : numpy.ndarray
        (A1.8) with the realized ``u_F``:
        ``-lambda_min ||s||^2 + sum |s_i| |dH_i| + sum s_i u_F,i`` (>= ``dV_model``).
    bound_paper : numpy.ndarray
        (A1.8) as written, for the ideal ``u_F = -k_F sgn s``:
        ``-lambda_min ||s||^2 + sum |s_i| (|dH_i| - k_F,i)``.
    covers_21 : numpy.ndarray
        ``(T, n)`` booleans: condition (21), ``k_F,i >= |dH_i|``.
    """

    t: np.ndarray
    V: np.ndarray
    dV_numeric: np.ndarray
    dV_model: np.ndarray
    hold: np.ndarray
    dV_left: np.ndarray
    bound_realized: np.ndarray
    bound_paper: np.ndarray
    covers_21: np.ndarray

    def summary(self) -> dict[str, float]:
        """Fractions and levels reported for the run (plain floats).

        ``identity_rel_rms`` compares the backward differences with
        ``dV_left`` (RMS of the difference over RMS of the differences);
        ``hold_rel_rms`` is the RMS of the hold term over that of (A1.7).
        """

        def rms(x: np.ndarray) -> float:
            return float(np.sqrt(np.mean(x**2)))

        tail = self.t >= self.t[0] + 0.5 * (self.t[-1] - self.t[0])
        return {
            "samples": int(self.t.size),
            "V_start": float(self.V[0]),
            "V_max": float(np.max(self.V)),
            "V_end": float(self.V[-1]),
            "V_mean_second_half": float(np.mean(self.V[tail])),
            "fraction_dV_nonpositive": float(np.mean(self.dV_numeric[1:] <= 0)),
            "fraction_A17_nonpositive": float(np.mean(self.dV_model <= 0)),
            "fraction_paper_bound_negative": float(np.mean(self.bound_paper < 0)),
            "fraction_dV_within_paper_bound": float(np.mean(self.dV_numeric[1:] <= self.bound_paper[1:])),
            "fraction_dV_within_realized_bound": float(np.mean(self.dV_numeric[1:] <= self.bound_realized[1:])),
            "fraction_condition_21": float(np.mean(self.covers_21)),
            "identity_rel_rms": rms(self.dV_numeric[1:] - self.dV_left[1:]) / max(rms(self.dV_numeric[1:]), 1e-300),
            "hold_rel_rms": rms(self.hold) / max(rms(self.dV_model), 1e-300),
        }


def lyapunov_check(
    t: object, s: object, k: object, u_f: object, delta_h: object, m: object, c: object, sigma: object,
    k_f: object, torque: object = None,
) -> LyapunovArm:
    """Evaluate ``V = 1/2 s^T M s`` and the terms of (A1.7) and (A1.8) for one arm.

    Parameters
    ----------
    t : array_like
        ``(T,)`` strictly increasing sample times (s), ``T >= 3``.
    s : array_like
        ``(T, n)`` recorded ``s_i = de_i + sigma_i e_i`` (rad/s).
    k : array_like
        ``(T, n)`` the gains ``k_i`` the controller applied (N m s/rad).
    u_f : array_like
        ``(T, n)`` the robust term ``u_F,i`` applied (N m); 0 for the conventional law.
    delta_h : array_like
        ``(T, n)`` ``dH_i = (D(q) (F - F^M))_i`` from the recorded force ``F`` and the
        controller's ``F^M`` (N m).
    m, c, sigma, k_f : array_like
        ``(n,)`` controller model, slope and robust amplitude ``k_F,i`` (0 if none).
    torque : array_like, optional
        ``(T, n)`` the recorded torques ``T_k`` (N m), for the hold term.

    Returns
    -------
    LyapunovArm
    """
    t_a = np.asarray(t, dtype=float).ravel()
    if t_a.size < 3 or not np.all(np.isfinite(t_a)) or np.any(np.diff(t_a) <= 0):
        raise StabilityError("t: expected at least 3 strictly increasing finite times")
    arrays = {}
    named = [("s", s), ("k", k), ("u_f", u_f), ("delta_h", delta_h)]
    if torque is not None:
        named.append(("torque", torque))
    for name, value in named:
        arr = np.asarray(value, dtype=float)
        if arr.ndim != 2 or arr.shape[0] != t_a.size:
            raise StabilityError(f"{name}: expected shape ({t_a.size}, n), got {arr.shape}")
        arrays[name] = arr
    n = arrays["s"].shape[1]
    if any(a.shape != (t_a.size, n) for a in arrays.values()):
        raise StabilityError(f"{', '.join(arrays)}: expected the same shape ({t_a.size}, {n})")
    m_a, c_a, sg, kf = (np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in (m, c, sigma, k_f))
    s_a, k_a, uf, dh = arrays["s"], arrays["k"], arrays["u_f"], arrays["delta_h"]
    v = 0.5 * np.sum(m_a * s_a**2, axis=1)
    dv_num = np.empty_like(v)
    dv_num[1:] = np.diff(v) / np.diff(t_a)
    dv_num[0] = dv_num[1]
    eig = k_a - m_a * sg + c_a  # diagonal K - M sigma + C at each sample
    dv_model = -np.sum(eig * s_a**2, axis=1) - np.sum(s_a * dh, axis=1) + np.sum(s_a * uf, axis=1)
    hold = np.zeros_like(v)
    if "torque" in arrays:
        tq = arrays["torque"]
        hold[1:] = np.sum(s_a[1:] * (tq[:-1] - tq[1:]), axis=1)
    lam = np.min(eig, axis=1)
    norm2 = np.sum(s_a**2, axis=1)
    bound_real = -lam * norm2 + np.sum(np.abs(s_a) * np.abs(dh), axis=1) + np.sum(s_a * uf, axis=1)
    bound_paper = -lam * norm2 + np.sum(np.abs(s_a) * (np.abs(dh) - kf), axis=1)
    return LyapunovArm(t=t_a, V=v, dV_numeric=dv_num, dV_model=dv_model, hold=hold, dV_left=dv_model + hold,
                       bound_realized=bound_real, bound_paper=bound_paper, covers_21=kf >= np.abs(dh))
