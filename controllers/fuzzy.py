"""Mamdani fuzzy inference for the paper's two rule tables, with an exact centroid.

The rule tables of "A Robust Control System for Tentacle Robots in Cooperative
Tasks" (Ivanescu et al.) are encoded once, below, as data: :data:`TABLE1` (the
normalized torque ``T_N`` from the normalized error ``e_N`` and error rate
``de_N``) and :data:`TABLE2` (the level, ``S`` or ``B``, of the DSMC gain
``k_i``). Everything else (numpy reference, CasADi expressions, the compiled
controller step) reads these tuples.

Fuzzy sets (our choice: the paper's Fig. 4 is missing from the text)
--------------------------------------------------------------------
All variables live on the normalized universe ``[-1, 1]`` of eq. (14). There
are five triangular sets ``NB, NS, ZR, PS, PB`` with peaks at
``-1, -0.5, 0, 0.5, 1`` and half-width 0.5, so adjacent sets cross at
membership 0.5 and the memberships of any point sum to 1.

* Inputs are saturated (clipped to ``[-1, 1]``) before fuzzification and the
  end sets ``NB`` / ``PB`` are shoulders: membership 1 beyond their peak.
  On the clipped value every set is ``max(0, 1 - 2 |x - peak|)``.
  A consequence of the saturation: a point far from the switching line whose
  two inputs both saturate at a corner of the table that lies on the line
  (``(e_N, de_N) = (1, -1)`` or ``(-1, 1)``) gets the on-line output.
* Output sets: the interior sets are full triangles; the end sets are
  half-triangles on ``[-1, -0.5]`` (``NB``, value 1 at -1) and ``[0.5, 1]``
  (``PB``). The output therefore never leaves ``[-5/6, 5/6]``
  (:data:`T_N_MAX`: the centroid of a lone end half-triangle).

Inference: AND = min, implication = min (clipping the consequent set at the
rule's firing strength), aggregation of the rules = max, defuzzification =
centroid over ``[-1, 1]``. If the aggregate is identically zero (impossible with
a complete rule base such as Table 1, where some rule always fires at >= 0.5)
the output is 0.

Exact centroid
--------------
The aggregate is piecewise linear, so its centroid can be computed exactly.
Between two adjacent peaks only two output sets are non-zero, a falling edge
``f = 1 - u`` and a rising edge ``g = u`` (``u`` in ``[0, 1]`` across the
interval) clipped at levels ``a`` and ``b``. The aggregate
``max(min(a, f), min(b, g))`` has its kinks among
``u = 0, 1, 1 - a, b, a, 1 - b, 1/2`` (an edge meets its own clip level, an
edge meets the other set's clip level, the two edges cross). Two independent
exact evaluations are provided:

* ``method="breakpoints"`` (the readable numpy reference): sort the seven
  candidates in each interval and integrate the linear pieces (trapezoids and
  first moments) exactly.
* ``method="closed_form"`` (used for the fast compiled path, branch-free):
  ``max(F, G) = F + G - min(F, G)``; each clipped set has a closed-form area
  and moment, and ``min(F, G)`` on an interval is the tent ``min(u, 1 - u)``
  clipped at ``min(a, b, 1/2)``, again in closed form.

All functions are vectorized over any number of channels (arrays of any
shape); the CasADi builders work on SX column vectors.

Properties of Table 1 with these sets (checked in ``tests/test_fuzzy.py``)
-------------------------------------------------------------------------
* The table is odd (``T(-e, -de) = -T(e, de)``) and symmetric in ``e, de``,
  so ``T_N = 0`` exactly on the switching line ``e_N + de_N = 0``.
* Strictly negative above the line, strictly positive below it inside the
  square (``|T_N| >= 0.36 |e_N + de_N|`` there); with saturated inputs the
  sign is that of the clipped distance.
* ``|T_N|`` grows monotonically along the normals through the on-line rule
  centres. Along other normals it is only nearly monotone: between rule
  centres the max-min level of a consequent can dip, by at most ~0.0025 inside
  the square; in the saturated band a lone ``NB`` (``PB``) set whose clip level
  falls from 1 to 1/2 moves its centroid inward by up to 1/36.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np

__all__ = [
    "SET_LABELS",
    "SET_PEAKS",
    "HALF_WIDTH",
    "T_N_MAX",
    "TABLE1_ROWS",
    "TABLE1_COLS",
    "TABLE1",
    "TABLE1_OUTPUTS",
    "TABLE2_ROWS",
    "TABLE2_COLS",
    "TABLE2",
    "TABLE2_OUTPUTS",
    "RuleTable",
    "RULES_T",
    "RULES_K",
    "FuzzyError",
    "memberships",
    "clip_levels",
    "centroid",
    "fuzzy_torque",
    "gain_strengths",
    "scheduled_gain",
    "fuzzy_torque_sx",
    "gain_strengths_sx",
    "scheduled_gain_sx",
    "torque_and_gain_sx",
    "casadi_function",
]


class FuzzyError(ValueError):
    """A rule table or a fuzzy-engine argument is malformed."""


#: Linguistic labels of the five sets, in order of their peaks.
SET_LABELS: tuple[str, ...] = ("NB", "NS", "ZR", "PS", "PB")
#: Peaks of the five triangular sets on the normalized universe.
SET_PEAKS: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
#: Half-width of every triangle (distance from the peak to a foot).
HALF_WIDTH = 0.5
#: Largest output magnitude: centroid of a lone end half-triangle, 1 - 0.5/3.
T_N_MAX = 5.0 / 6.0

# --- Table 1 of the paper, cell by cell: rows are de (e-dot), columns are e. ---
TABLE1_ROWS: tuple[str, ...] = ("PBDE", "PSDE", "ZRDE", "NSDE", "NBDE")
TABLE1_COLS: tuple[str, ...] = ("NBE", "NSE", "ZRE", "PSE", "PBE")
TABLE1: tuple[tuple[str, ...], ...] = (
    ("ZRC", "NBC", "NBC", "NBC", "NBC"),
    ("PBC", "ZRC", "NSC", "NSC", "NBC"),
    ("PBC", "PSC", "ZRC", "NSC", "NBC"),
    ("PBC", "PSC", "PSC", "ZRC", "NBC"),
    ("PBC", "PBC", "PBC", "PBC", "ZRC"),
)
#: Output labels of Table 1, in the order of the output sets (peaks -1 ... 1).
TABLE1_OUTPUTS: tuple[str, ...] = ("NBC", "NSC", "ZRC", "PSC", "PBC")

# --- Table 2 of the paper: level of the gain k_i (B on the switching line). ---
TABLE2_ROWS: tuple[str, ...] = TABLE1_ROWS
TABLE2_COLS: tuple[str, ...] = TABLE1_COLS
TABLE2: tuple[tuple[str, ...], ...] = (
    ("B", "S", "S", "S", "S"),
    ("S", "B", "S", "S", "S"),
    ("S", "S", "B", "S", "S"),
    ("S", "S", "S", "B", "S"),
    ("S", "S", "S", "S", "B"),
)
#: Output labels of Table 2: S (the gain v1 of condition (20)), B (v2, condition (23)).
TABLE2_OUTPUTS: tuple[str, ...] = ("S", "B")


def _set_index(label: str, what: str) -> int:
    """Index in :data:`SET_LABELS` of a paper label such as ``"PSDE"`` or ``"NBE"``."""
    prefix = label[:2]
    if prefix not in SET_LABELS:
        raise FuzzyError(f"{what}: expected a label starting with one of {SET_LABELS}, got {label!r}")
    return SET_LABELS.index(prefix)


@dataclass(frozen=True)
class RuleTable:
    """A complete two-input rule table, kept as the paper prints it.

    Parameters
    ----------
    rows : tuple of str
        Labels of the ``de_N`` (error-rate) sets, one per table row; the first
        two letters name the set (``"PBDE"`` -> ``PB``).
    cols : tuple of str
        Labels of the ``e_N`` (error) sets, one per column (``"NBE"`` -> ``NB``).
    cells : tuple of tuple of str
        ``cells[r][c]`` is the consequent of the rule
        "IF de_N is rows[r] AND e_N is cols[c]".
    outputs : tuple of str
        The consequent labels, in the order of the output sets.

    Attributes
    ----------
    row_sets, col_sets : tuple of int
        Indices (into :data:`SET_LABELS`) of the row and column sets.
    rules : tuple of (int, int, int)
        ``(row_set, col_set, output_index)`` for every cell, row by row.
    """

    rows: tuple[str, ...]
    cols: tuple[str, ...]
    cells: tuple[tuple[str, ...], ...]
    outputs: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.cells) != len(self.rows):
            raise FuzzyError(f"cells: expected {len(self.rows)} rows, got {len(self.cells)}")
        for r, row in enumerate(self.cells):
            if len(row) != len(self.cols):
                raise FuzzyError(
                    f"cells[{r}]: expected {len(self.cols)} columns, got {len(row)}"
                )
            for c, cell in enumerate(row):
                if cell not in self.outputs:
                    raise FuzzyError(
                        f"cells[{r}][{c}]: expected one of {self.outputs}, got {cell!r}"
                    )
        row_sets = tuple(_set_index(label, "rows") for label in self.rows)
        col_sets = tuple(_set_index(label, "cols") for label in self.cols)
        object.__setattr__(self, "row_sets", row_sets)
        object.__setattr__(self, "col_sets", col_sets)
        object.__setattr__(
            self,
            "rules",
            tuple(
                (row_sets[r], col_sets[c], self.outputs.index(self.cells[r][c]))
                for r in range(len(self.rows))
                for c in range(len(self.cols))
            ),
        )

    def lookup(self, de_label: str, e_label: str) -> str:
        """Consequent of the rule for the sets ``de_label`` and ``e_label`` (e.g. ``"PS"``)."""
        r = [_set_index(x, "rows") for x in self.rows].index(_set_index(de_label, "de_label"))
        c = [_set_index(x, "cols") for x in self.cols].index(_set_index(e_label, "e_label"))
        return self.cells[r][c]


#: Table 1 as a rule table (torque output).
RULES_T = RuleTable(TABLE1_ROWS, TABLE1_COLS, TABLE1, TABLE1_OUTPUTS)
#: Table 2 as a rule table (gain level).
RULES_K = RuleTable(TABLE2_ROWS, TABLE2_COLS, TABLE2, TABLE2_OUTPUTS)


# --------------------------------------------------------------------------
# Backend-neutral core: the same formulas evaluate numpy arrays or CasADi SX.
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class _Ops:
    fmin: Callable[[Any, Any], Any]
    fmax: Callable[[Any, Any], Any]
    fabs: Callable[[Any], Any]
    where: Callable[[Any, Any, Any], Any]


def _np_where(cond: Any, a: Any, b: Any) -> Any:
    return np.where(cond, a, b)


def _sx_min(a: Any, b: Any) -> Any:
    return ca.if_else(a < b, a, b)


def _sx_max(a: Any, b: Any) -> Any:
    return ca.if_else(a > b, a, b)


_NP = _Ops(np.minimum, np.maximum, np.abs, _np_where)
# In generated C, casadi's fmin/fmax become calls to the libm functions (NaN
# semantics prevent inlining at -O2); the comparison + select form compiles to
# branch-free selects and makes the 14-channel controller step about 3x faster.
_SX = _Ops(_sx_min, _sx_max, ca.fabs, ca.if_else)


def _safe_div(num: Any, den: Any, fallback: Any, ops: _Ops) -> Any:
    """``num / den`` where ``den > 0``, else ``fallback`` (no division by zero)."""
    return ops.where(den > 0, num / ops.fmax(den, 1e-300), fallback)


def _memberships(x: Any, ops: _Ops) -> list[Any]:
    """Memberships of the saturated input ``x`` in the five sets (shoulders at the ends)."""
    xc = ops.fmin(ops.fmax(x, -1.0), 1.0)
    return [ops.fmax(0.0, 1.0 - ops.fabs(xc - peak) / HALF_WIDTH) for peak in SET_PEAKS]


def _fire(table: RuleTable, mu_e: Sequence[Any], mu_de: Sequence[Any], ops: _Ops) -> list[Any]:
    """Clip level of each output set: max over its rules of min(mu_de, mu_e).

    The rules of one row and one output share their ``min``:
    ``max(min(d, e1), min(d, e2)) = min(d, max(e1, e2))``, exact for min and max
    (each returns one of its operands), so the levels are those of the rule by
    rule evaluation, with Table 1's 45 and Table 2's 48 min/max at 37 and 33.
    """
    grouped: dict[tuple[int, int], Any] = {}  # (output, row) -> max of the row's mu_e for that output
    for r, c, k in table.rules:
        e = grouped.get((k, r))
        grouped[(k, r)] = mu_e[c] if e is None else ops.fmax(e, mu_e[c])
    levels: list[Any] = [None] * len(table.outputs)
    for (k, r), e in grouped.items():
        w = ops.fmin(mu_de[r], e)
        levels[k] = w if levels[k] is None else ops.fmax(levels[k], w)
    return [0.0 * mu_e[0] if lv is None else lv for lv in levels]


def _centroid_closed_form(levels: Sequence[Any], ops: _Ops) -> Any:
    """Exact centroid of the clipped-and-maxed output sets, branch-free.

    Uses ``max(F, G) = F + G - min(F, G)`` on each interval between peaks.
    """
    w = HALF_WIDTH
    l0, l4 = levels[0], levels[-1]
    # End half-triangles: area w (c - c^2/2); first moment about the outer end
    # w^2 (c/2 - c^2/2 + c^3/6).
    end0 = w * (l0 - 0.5 * l0 * l0)
    end4 = w * (l4 - 0.5 * l4 * l4)
    tail0 = w * w * (0.5 * l0 - 0.5 * l0 * l0 + l0 * l0 * l0 / 6.0)
    tail4 = w * w * (0.5 * l4 - 0.5 * l4 * l4 + l4 * l4 * l4 / 6.0)
    area = end0 + end4
    moment = SET_PEAKS[0] * end0 + tail0 + SET_PEAKS[-1] * end4 - tail4
    # Interior full triangles: area w c (2 - c), centred on the peak.
    for k in range(1, len(levels) - 1):
        a_k = w * levels[k] * (2.0 - levels[k])
        area = area + a_k
        moment = moment + SET_PEAKS[k] * a_k
    # Overlaps: tent of height 1/2 between adjacent peaks, clipped at m.
    for k in range(len(levels) - 1):
        m = ops.fmin(ops.fmin(levels[k], levels[k + 1]), 0.5)
        o_k = w * (m - m * m)
        area = area - o_k
        moment = moment - (SET_PEAKS[k] + 0.5 * w) * o_k
    return _safe_div(moment, area, 0.0 * area, ops)


def _centroid_breakpoints(levels: np.ndarray) -> np.ndarray:
    """Exact centroid by explicit breakpoints and linear-piece integration (numpy)."""
    area = np.zeros(levels.shape[1:])
    moment = np.zeros(levels.shape[1:])
    for k in range(len(SET_PEAKS) - 1):
        a, b = levels[k], levels[k + 1]  # falling set k, rising set k+1
        zero, one = np.zeros_like(a), np.ones_like(a)
        u = np.sort(np.stack([zero, one, 1.0 - a, b, np.full_like(a, 0.5), a, 1.0 - b]), axis=0)
        agg = np.maximum(np.minimum(a, 1.0 - u), np.minimum(b, u))
        du = np.diff(u, axis=0)
        u0, u1, y0, y1 = u[:-1], u[1:], agg[:-1], agg[1:]
        int_a = np.sum(du * (y0 + y1) / 2.0, axis=0)  # integral of A du
        int_ua = np.sum(du * (u0 * (2 * y0 + y1) + u1 * (y0 + 2 * y1)) / 6.0, axis=0)
        # x = peak_k + w u, dx = w du
        area += HALF_WIDTH * int_a
        moment += HALF_WIDTH * SET_PEAKS[k] * int_a + HALF_WIDTH**2 * int_ua
    out = np.zeros_like(area)
    np.divide(moment, area, out=out, where=area > 0)
    return out


# --------------------------------------------------------------------------
# Public numpy API
# --------------------------------------------------------------------------
def _as_float(name: str, x: object) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise FuzzyError(f"{name}: expected an array of numbers, got {x!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise FuzzyError(f"{name}: expected finite values, got {arr}")
    return arr


def memberships(x: object) -> np.ndarray:
    """Memberships of normalized inputs in ``NB, NS, ZR, PS, PB``.

    Parameters
    ----------
    x : array_like
        Normalized input values; saturated to ``[-1, 1]`` first.

    Returns
    -------
    numpy.ndarray
        Shape ``(5, *x.shape)``; row ``k`` is the membership in ``SET_LABELS[k]``.
    """
    return np.stack(_memberships(_as_float("x", x), _NP))


def clip_levels(table: RuleTable, e_n: object, de_n: object) -> np.ndarray:
    """Firing strength (clip level) of each consequent of ``table``.

    Parameters
    ----------
    table : RuleTable
        :data:`RULES_T` or :data:`RULES_K` (or any table of the same kind).
    e_n, de_n : array_like
        Normalized error and error rate (broadcast together).

    Returns
    -------
    numpy.ndarray
        Shape ``(len(table.outputs), *shape)``: for each consequent the max over
        its rules of ``min(mu_de(row), mu_e(col))``.
    """
    e, de = np.broadcast_arrays(_as_float("e_n", e_n), _as_float("de_n", de_n))
    return np.stack(_fire(table, _memberships(e, _NP), _memberships(de, _NP), _NP))


def centroid(
    levels: object, method: Literal["breakpoints", "closed_form"] = "breakpoints"
) -> np.ndarray:
    """Exact centroid of the aggregate of the five output sets clipped at ``levels``.

    Parameters
    ----------
    levels : array_like
        Shape ``(5, ...)``: clip level in ``[0, 1]`` of ``NB ... PB``.
    method : {"breakpoints", "closed_form"}
        Two independent exact evaluations (see the module docstring).

    Returns
    -------
    numpy.ndarray
        The centroid, shape ``levels.shape[1:]``; 0 where the aggregate is zero.
    """
    lv = _as_float("levels", levels)
    if lv.ndim < 1 or lv.shape[0] != len(SET_LABELS):
        raise FuzzyError(f"levels: expected shape (5, ...), got {lv.shape}")
    if np.any(lv < 0) or np.any(lv > 1):
        raise FuzzyError("levels: expected values in [0, 1], got values outside")
    if method == "breakpoints":
        return _centroid_breakpoints(lv)
    if method == "closed_form":
        return np.asarray(_centroid_closed_form(list(lv), _NP))
    raise FuzzyError(f"method: expected 'breakpoints' or 'closed_form', got {method!r}")


def fuzzy_torque(
    e_n: object,
    de_n: object,
    method: Literal["breakpoints", "closed_form"] = "breakpoints",
) -> np.ndarray:
    """Normalized fuzzy torque ``T_N`` of Table 1 (Mamdani, exact centroid).

    Parameters
    ----------
    e_n, de_n : array_like
        Normalized error ``G_e e`` and error rate ``G_de de`` (any shape, broadcast).
    method : {"breakpoints", "closed_form"}
        Centroid evaluation, see :func:`centroid`.

    Returns
    -------
    numpy.ndarray
        ``T_N`` in ``[-T_N_MAX, T_N_MAX]``: zero on ``e_N + de_N = 0``, negative
        above the line, positive below.
    """
    return centroid(clip_levels(RULES_T, e_n, de_n), method)


def gain_strengths(e_n: object, de_n: object) -> tuple[np.ndarray, np.ndarray]:
    """Firing strengths ``(mu_S, mu_B)`` of the S and B rules of Table 2.

    Parameters
    ----------
    e_n, de_n : array_like
        Normalized inputs whose diagonal ``e_n + de_n = 0`` is the line where
        the gain is big. For the DSMC these are ``(G_de p e, G_de de)``.

    Returns
    -------
    mu_S, mu_B : numpy.ndarray
        Max firing strength of the ``S`` rules and of the ``B`` rules.
    """
    lv = clip_levels(RULES_K, e_n, de_n)
    return lv[RULES_K.outputs.index("S")], lv[RULES_K.outputs.index("B")]


def scheduled_gain(e_n: object, de_n: object, v1: object, v2: object) -> np.ndarray:
    """Gain ``k = (mu_S v1 + mu_B v2) / (mu_S + mu_B)`` of Table 2.

    The output sets of ``k`` are reduced to their averages ``v1`` (S) and
    ``v2`` (B) (the paper's Fig. 6 is missing; this is our choice), so the
    defuzzified gain is the firing-strength weighted average; ``v1`` if no rule
    fires (impossible with the complete Table 2).

    Parameters
    ----------
    e_n, de_n : array_like
        As in :func:`gain_strengths`.
    v1, v2 : array_like
        Gains satisfying condition (20) and condition (23), respectively.

    Returns
    -------
    numpy.ndarray
        The scheduled gain, broadcast shape of the inputs.
    """
    mu_s, mu_b = gain_strengths(e_n, de_n)
    v1a, v2a = _as_float("v1", v1), _as_float("v2", v2)
    return np.asarray(_safe_div(mu_s * v1a + mu_b * v2a, mu_s + mu_b, v1a + 0 * mu_s, _NP))


# --------------------------------------------------------------------------
# CasADi SX builders (for code generation)
# --------------------------------------------------------------------------
def fuzzy_torque_sx(e_n: ca.SX, de_n: ca.SX) -> ca.SX:
    """Table 1 inference as an SX expression (element-wise, closed-form centroid).

    Parameters
    ----------
    e_n, de_n : casadi.SX
        Normalized inputs of equal shape.

    Returns
    -------
    casadi.SX
        ``T_N`` of the same shape; no branches other than ``fmin``/``fmax`` and
        one ``if_else`` guard.
    """
    levels = _fire(RULES_T, _memberships(e_n, _SX), _memberships(de_n, _SX), _SX)
    return _centroid_closed_form(levels, _SX)


def gain_strengths_sx(e_n: ca.SX, de_n: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Table 2 firing strengths ``(mu_S, mu_B)`` as SX expressions."""
    levels = _fire(RULES_K, _memberships(e_n, _SX), _memberships(de_n, _SX), _SX)
    return levels[RULES_K.outputs.index("S")], levels[RULES_K.outputs.index("B")]


def scheduled_gain_sx(e_n: ca.SX, de_n: ca.SX, v1: ca.SX, v2: ca.SX) -> ca.SX:
    """Table 2 scheduled gain as an SX expression (see :func:`scheduled_gain`)."""
    mu_s, mu_b = gain_strengths_sx(e_n, de_n)
    return _safe_div(mu_s * v1 + mu_b * v2, mu_s + mu_b, v1, _SX)


def torque_and_gain_sx(
    e_n: ca.SX, de_n: ca.SX, e_k: ca.SX, v1: ca.SX, v2: ca.SX
) -> tuple[ca.SX, ca.SX]:
    """Table 1 output and Table 2 gain sharing the memberships of ``de_n``.

    Parameters
    ----------
    e_n, de_n : casadi.SX
        Table 1 inputs ``(G_e e, G_de de)``.
    e_k : casadi.SX
        Table 2 error input (``G_de p e`` for the DSMC); its error-rate input is
        ``de_n``.
    v1, v2 : casadi.SX
        Gain averages of the S and B sets.

    Returns
    -------
    T_N, k : casadi.SX
    """
    mu_de = _memberships(de_n, _SX)
    t_n = _centroid_closed_form(_fire(RULES_T, _memberships(e_n, _SX), mu_de, _SX), _SX)
    lv = _fire(RULES_K, _memberships(e_k, _SX), mu_de, _SX)
    mu_s, mu_b = lv[RULES_K.outputs.index("S")], lv[RULES_K.outputs.index("B")]
    return t_n, _safe_div(mu_s * v1 + mu_b * v2, mu_s + mu_b, v1, _SX)


def casadi_function(n_channels: int) -> ca.Function:
    """CasADi Function ``(e_n, de_n) -> (T_N, mu_S, mu_B)`` over ``n_channels``.

    Parameters
    ----------
    n_channels : int
        Number of independent channels (e.g. 14 = 2 arms x 7 elements).

    Returns
    -------
    casadi.Function
        Named ``fuzzy_tables_<n>``; Table 1 output and Table 2 strengths
        evaluated on the same inputs. Suitable for
        :func:`controllers.compiled.compile_function`.
    """
    if not isinstance(n_channels, int) or isinstance(n_channels, bool) or n_channels < 1:
        raise FuzzyError(f"n_channels: expected a positive int, got {n_channels!r}")
    e = ca.SX.sym("e_n", n_channels)
    de = ca.SX.sym("de_n", n_channels)
    mu_s, mu_b = gain_strengths_sx(e, de)
    return ca.Function(
        f"fuzzy_tables_{n_channels}",
        [e, de],
        [fuzzy_torque_sx(e, de), mu_s, mu_b],
        ["e_n", "de_n"],
        ["T_N", "mu_S", "mu_B"],
    )
