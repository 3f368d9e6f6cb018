"""The switching line's stability, per element: its LTI dynamics, conditions (20) and (23), the root locus over k.

Items 1-3 of :mod:`controllers.stability` (its docstring gives the notation
and the equations): :func:`error_dynamics` and :func:`analytic_roots`, the
gain levels of a :class:`~controllers.dsmc.DsmcGains` (:func:`analyze_gains`),
:func:`root_locus`, and the fuzzy DSMC near the line
(:func:`fuzzy_error_dynamics`, :func:`fuzzy_sector`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import control as ct
import numpy as np

from controllers import fuzzy
from controllers.conditions import (
    Condition20,
    condition20,
    condition23,
    least_k23,
    switching_slope,
)
from controllers.dsmc import DsmcGains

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
        Element parameters (see the docstring of :mod:`controllers.stability`).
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
