"""Lower-level per-arm controllers: the fuzzy DSMC controller and the conventional one.

Both implement the control law of Theorem 1 of "A Robust Control System for
Tentacle Robots in Cooperative Tasks" (Ivanescu et al.), per arm ``j`` and
element ``i`` (diagonal ``M, C, K, sigma``; eq. (13), (17)-(21), (A1.3))::

    e  = q - q_d,   de = dq - dq_d,   sigma = G_e / G_de,   s = de + sigma e
    H  = M sigma^2 e - C sigma e + M ddq_d + C dq_d + D(q) F^M
    T  = -K s + H + u_F

``D(q) = J(q)^T`` has the rows ``delta (-sin q_i, cos q_i)`` (absolute angles,
evaluated at the measured ``q``) and ``F^M = (F_x, F_z)`` is the force the arm
must exert on the object (the force distribution's desired force ``F_d``).

* :class:`DsmcController`: ``u_F,i = T_N,i / G_c`` with ``T_N`` the Table 1
  fuzzy output for ``(e_N, de_N) = (G_e e, G_de de)`` (it approximates
  ``-k_F sgn(s)`` with ``k_F = T_N_MAX / G_c``), and the gain ``k_i``
  scheduled by Table 2: ``k = (mu_S v1 + mu_B v2) / (mu_S + mu_B)`` with the
  Table 2 inputs ``(G_de p e, G_de de)``, so that the table's diagonal is the
  DSMC switching line ``de + p e = 0`` (slip 3 of the reading notes).
* :class:`ConventionalController`: ``K = k_conv I``, ``u_F = 0``.

The blocks follow :mod:`controllers.block`: memoryless (``dt = None``),
inputs and outputs named ``arm<j>.<field>[<i>]`` (1-based, arm-major).
The per-step work is one call of a CasADi-generated, compiled C function
(``backend="compiled"``, the default); ``backend="numpy"`` evaluates the same
law with the readable numpy reference of :mod:`controllers.fuzzy`.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import casadi as ca
import numpy as np

from controllers import fuzzy
from controllers.block import Block, NativeStep, SignalError, arm_signals
from controllers.compiled import CompiledFunction, compile_function
from controllers.conditions import condition20, condition23

__all__ = [
    "GainsError",
    "DsmcGains",
    "paper_gains",
    "PAPER_DEFAULTS",
    "input_names",
    "output_names",
    "signal_units",
    "control_law",
    "casadi_law",
    "DsmcController",
    "ConventionalController",
]

MAX_ARMS = 4
MAX_SEGMENTS = 50


class GainsError(SignalError):
    """A controller gain or parameter is malformed (a ``ValueError``)."""


# --------------------------------------------------------------------------
# Gains
# --------------------------------------------------------------------------
#: Per-element array fields of :class:`DsmcGains`: (name, unit, lower bound kind).
_ARRAY_FIELDS: tuple[tuple[str, str, str], ...] = (
    ("m", "kg.m2", "positive"),
    ("c", "N.m.s/rad", "nonnegative"),
    ("G_e", "1/rad", "positive"),
    ("G_de", "s/rad", "positive"),
    ("G_c", "1/(N.m)", "positive"),
    ("v1", "N.m.s/rad", "positive"),
    ("v2", "N.m.s/rad", "positive"),
    ("p", "1/s", "positive"),
    ("k_conv", "N.m.s/rad", "positive"),
)


def _check_count(name: str, value: object, upper: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise GainsError(f"{name}: expected an int in 1..{upper}, got {value!r}")
    if not 1 <= int(value) <= upper:
        raise GainsError(f"{name}: expected an int in 1..{upper}, got {value}")
    return int(value)


@dataclass(frozen=True, eq=False)
class DsmcGains:
    """Gains and model parameters of the per-arm controllers (validated, immutable).

    Per-element fields accept a scalar (same value everywhere) or an array of
    shape ``(n_arms, n_segments)``; they are stored as read-only float arrays
    of that shape.

    Parameters
    ----------
    n_arms : int
        Number of arms, 1..4.
    n_segments : int
        Elements per arm, 1..50.
    m : array_like
        Diagonal inertia ``m_i`` of model (10) (kg m^2), > 0.
    c : array_like
        Diagonal damping ``c_i`` of model (10) (N m s/rad), >= 0.
    delta : float
        Element length (m), > 0; the rows of ``D(q)`` are ``delta (-sin q_i, cos q_i)``.
    G_e, G_de : array_like
        Input scale factors of eq. (15) (1/rad, s/rad), > 0; ``sigma = G_e / G_de``.
    G_c : array_like
        Output scale factor of eq. (15), ``T_N = G_c T`` (1/(N m)), > 0.
    v1, v2 : array_like
        Table 2 gain averages (N m s/rad), > 0: ``v1`` off the DSMC line
        (condition (20)), ``v2`` on it (condition (23)).
    p : array_like
        Slope of the DSMC switching line ``de + p e = 0`` (1/s), > 0.
    k_conv : array_like
        Gain of the conventional controller (N m s/rad), > 0.

    Raises
    ------
    GainsError
        Naming the field: wrong type or shape, non-finite, or out of range.
    """

    n_arms: int
    n_segments: int
    m: np.ndarray
    c: np.ndarray
    delta: float
    G_e: np.ndarray
    G_de: np.ndarray
    G_c: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    p: np.ndarray
    k_conv: np.ndarray

    def __post_init__(self) -> None:
        n_arms = _check_count("n_arms", self.n_arms, MAX_ARMS)
        n_seg = _check_count("n_segments", self.n_segments, MAX_SEGMENTS)
        object.__setattr__(self, "n_arms", n_arms)
        object.__setattr__(self, "n_segments", n_seg)
        shape = (n_arms, n_seg)
        for name, _unit, bound in _ARRAY_FIELDS:
            raw = getattr(self, name)
            try:
                arr = np.array(raw, dtype=float)
            except (TypeError, ValueError) as exc:
                raise GainsError(
                    f"{name}: expected a number or an array of shape {shape}, got {raw!r}"
                ) from exc
            if arr.ndim == 0:
                arr = np.full(shape, float(arr))
            if arr.shape != shape:
                raise GainsError(
                    f"{name}: expected a number or an array of shape {shape}, got shape {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise GainsError(f"{name}: expected finite values, got {arr.tolist()}")
            bad = arr <= 0 if bound == "positive" else arr < 0
            if np.any(bad):
                rel = "> 0" if bound == "positive" else ">= 0"
                raise GainsError(f"{name}: expected values {rel}, got {arr[bad].tolist()}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        try:
            delta = float(self.delta)  # type: ignore[arg-type]
        except (TypeError, ValueError) as exc:
            raise GainsError(f"delta: expected a positive number (m), got {self.delta!r}") from exc
        if not np.isfinite(delta) or delta <= 0:
            raise GainsError(f"delta: expected a finite number > 0 (m), got {delta}")
        object.__setattr__(self, "delta", delta)

    # -- derived quantities ------------------------------------------------
    @property
    def sigma(self) -> np.ndarray:
        """Slope ``G_e / G_de`` of the first switching line (1/s), shape (n_arms, n_segments)."""
        return self.G_e / self.G_de

    @property
    def k_F(self) -> np.ndarray:
        """Amplitude ``T_N_MAX / G_c`` of the fuzzy robust term (N m)."""
        return fuzzy.T_N_MAX / self.G_c

    def margins(self, h: object = 0.0) -> dict[str, np.ndarray]:
        """Margins of conditions (20) and (23) for the three gain levels.

        Parameters
        ----------
        h : array_like
            Load-uncertainty coefficient of Appendix 2 (N m/rad), broadcast to
            ``(n_arms, n_segments)``.

        Returns
        -------
        dict
            ``"20:v1"``, ``"20:v2"``, ``"20:k_conv"``: per-element eigenvalues of
            ``K - M sigma + C`` (must be > 0); ``"23:v1"``, ``"23:v2"``: margin of
            (23) (must be >= 0 for ``v2``). All of shape ``(n_arms, n_segments)``.
        """
        out: dict[str, np.ndarray] = {}
        for name in ("v1", "v2", "k_conv"):
            out[f"20:{name}"] = condition20(self.m, self.c, getattr(self, name), self.sigma)[0]
        for name in ("v1", "v2"):
            out[f"23:{name}"] = condition23(self.m, self.c, getattr(self, name), self.sigma, h)
        return out

    # -- conversion ----------------------------------------------------------
    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of the fields, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], defaults: DsmcGains | None = None) -> DsmcGains:
        """Build gains from a mapping (e.g. a scenario file's table).

        Parameters
        ----------
        d : Mapping
            Field name -> value. Unknown keys are rejected.
        defaults : DsmcGains, optional
            Values for the keys missing from ``d``; without it every field is
            required. Scalars in ``d`` broadcast to ``(n_arms, n_segments)``.

        Returns
        -------
        DsmcGains

        Raises
        ------
        GainsError
            Naming unknown or missing keys, or the first invalid field.
        """
        if not isinstance(d, Mapping):
            raise GainsError(f"gains: expected a mapping, got {type(d).__name__}")
        names = cls.field_names()
        unknown = sorted(str(k) for k in d if k not in names)
        if unknown:
            raise GainsError(f"gains: expected keys among {list(names)}, got unknown {unknown}")
        values: dict[str, Any] = {}
        if defaults is not None:
            values = {n: getattr(defaults, n) for n in names}
            # a new shape in d invalidates the default arrays: broadcast their scalar value
            if any(k in d for k in ("n_arms", "n_segments")):
                for name, _unit, _bound in _ARRAY_FIELDS:
                    arr = values[name]
                    if np.all(arr == arr.flat[0]):
                        values[name] = float(arr.flat[0])
        values.update(d)
        missing = [n for n in names if n not in values]
        if missing:
            raise GainsError(f"gains: expected a value for every field, missing {missing}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python mapping (lists for arrays) accepted by :meth:`from_dict`."""
        out: dict[str, Any] = {}
        for name in self.field_names():
            value = getattr(self, name)
            out[name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    def replace(self, **changes: Any) -> DsmcGains:
        """Copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def parameter_vector(self) -> np.ndarray:
        """Flat parameters of the compiled law: the array fields (arm-major), then delta."""
        parts = [getattr(self, name).ravel() for name, _u, _b in _ARRAY_FIELDS]
        return np.concatenate(parts + [np.array([self.delta])])


#: Default gains of the paper scenario; the one place to retune them.
#:
#: * ``m = 0.05 kg m^2``, ``c = 0.05 N m s/rad`` (all elements; the paper gives
#:   no values). The inertia is set by the sampled loop: the fuzzy boundary layer
#:   (``|s| <~ 1/G = 0.1 rad/s`` with the paper's ``G_e = G_de = 10``) leaves a
#:   steady offset ``s ~ dH / k_eff`` under a load mismatch, and the tips sag by
#:   about ``sum_i delta^2 cos^2 q_i * dF_z / k_eff ~ 0.025 N m / k_eff`` per N.
#:   Holding the object within 1 mm over 0.8-1.4 kg needs ``k_eff ~ 25-35``
#:   N m s/rad, and a 1 ms sampled loop stays well damped only for
#:   ``k_eff * dt / m <~ 1``, hence ``m >= 0.035``; 0.05 leaves margin. With
#:   ``sigma = 1``, ``m sigma - c = 0``: condition (20) holds for every ``k > 0``.
#: * ``delta = 0.06 m``, ``G_e = G_de = 10`` (``sigma = 1``), ``p = 1.03``,
#:   ``k_conv = 0.5``: the paper's numerical section.
#: * ``v1 = 0.5 N m s/rad`` (off the DSMC line): the conventional gain; (20)
#:   holds with margin 0.5.
#: * ``v2 = 10 N m s/rad`` (on the line): condition (23) holds for every
#:   ``h <= ((c + v2) - 2 m sigma)^2 / (4 m) = 495 N m/rad``. The larger gain
#:   makes the fast root ``~(c + k)/m = 200 1/s`` dominate the slow one
#:   (``p ~ 1``) by two orders of magnitude, so the error collapses onto the
#:   straight line ``de = -p e`` within a few ms and then slides to 0.
#:   ``p = 1.03`` corresponds to ``h = (p - sigma)((c + v2) - m (p + sigma)) = 0.30``.
#: * ``G_c = T_N_MAX / k_F`` with ``k_F = 2.5 N m``: the robust term must cover
#:   ``|H(F) - H(F^M)|_i = |D(q)(F - F^M)|_i <= delta (|dF_x| + |dF_z|)``; for
#:   ``dm <= 0.4 kg`` shared by two arms, ``dF_z ~ dm (g + b omega^2) / 2 ~ 2 N``
#:   and the load-scaled squeeze adds ``dF_x`` of 1-2 N, so ``k_F >= 0.24 N m``.
#:   The ten-fold margin is there for the gain inside the boundary layer,
#:   ``~ k_F G``, which sets the offset above; ``G_c = (5/6) / 2.5 = 1/3``.
PAPER_DEFAULTS: dict[str, float] = {
    "m": 0.05,
    "c": 0.05,
    "delta": 0.06,
    "G_e": 10.0,
    "G_de": 10.0,
    "G_c": fuzzy.T_N_MAX / 2.5,
    "v1": 0.5,
    "v2": 10.0,
    "p": 1.03,
    "k_conv": 0.5,
}


def paper_gains(n_arms: int = 2, n_segments: int = 7, **overrides: Any) -> DsmcGains:
    """Default gains of the paper scenario (see :data:`PAPER_DEFAULTS` for the reasons).

    Parameters
    ----------
    n_arms, n_segments : int
        Shape of the per-element arrays (paper: 2 arms of 7 elements).
    **overrides
        Field values replacing the defaults (validated; unknown names rejected).

    Returns
    -------
    DsmcGains
    """
    values: dict[str, Any] = dict(PAPER_DEFAULTS, n_arms=n_arms, n_segments=n_segments)
    return DsmcGains.from_dict({**values, **overrides})


# --------------------------------------------------------------------------
# Signals
# --------------------------------------------------------------------------
_INPUT_FIELDS = (("q", "rad"), ("dq", "rad/s"), ("q_d", "rad"), ("dq_d", "rad/s"),
                 ("ddq_d", "rad/s2"))
_OUTPUT_FIELDS = (("T", "N.m"), ("e", "rad"), ("de", "rad/s"), ("s", "rad/s"),
                  ("k", "N.m.s/rad"), ("uF", "N.m"))


def input_names(n_arms: int, n_segments: int) -> tuple[str, ...]:
    """Input names: ``q, dq, q_d, dq_d, ddq_d`` (each arm-major), then ``arm<j>.F_d.x/z``."""
    names: list[str] = []
    for field, _unit in _INPUT_FIELDS:
        names += arm_signals(field, n_arms, n_segments)
    for j in range(1, n_arms + 1):
        names += [f"arm{j}.F_d.x", f"arm{j}.F_d.z"]
    return tuple(names)


def output_names(n_arms: int, n_segments: int) -> tuple[str, ...]:
    """Output names: ``T, e, de, s, k, uF``, each arm-major."""
    names: list[str] = []
    for field, _unit in _OUTPUT_FIELDS:
        names += arm_signals(field, n_arms, n_segments)
    return tuple(names)


def signal_units(n_arms: int, n_segments: int) -> dict[str, str]:
    """Unit of every input and output signal."""
    units: dict[str, str] = {}
    for field, unit in _INPUT_FIELDS + _OUTPUT_FIELDS:
        for name in arm_signals(field, n_arms, n_segments):
            units[name] = unit
    for j in range(1, n_arms + 1):
        units[f"arm{j}.F_d.x"] = "N"
        units[f"arm{j}.F_d.z"] = "N"
    return units


# --------------------------------------------------------------------------
# The law, written once for numpy arrays and CasADi SX
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class _Backend:
    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    #: ``(e_n, de_n, e_k, v1, v2) -> (T_N, k)``: Table 1 output and Table 2 gain.
    fuzzy_terms: Callable[[Any, Any, Any, Any, Any], tuple[Any, Any]]


def _numpy_fuzzy_terms(e_n: Any, de_n: Any, e_k: Any, v1: Any, v2: Any) -> tuple[Any, Any]:
    """Readable reference: breakpoint centroid and separate table evaluations."""
    return fuzzy.fuzzy_torque(e_n, de_n, "breakpoints"), fuzzy.scheduled_gain(e_k, de_n, v1, v2)


_NUMPY = _Backend(np.sin, np.cos, _numpy_fuzzy_terms)
_CASADI = _Backend(ca.sin, ca.cos, fuzzy.torque_and_gain_sx)


def _law(x: Mapping[str, Any], g: Mapping[str, Any], be: _Backend, with_fuzzy: bool) -> list[Any]:
    """``[T, e, de, s, k, uF]`` from per-channel signals ``x`` and parameters ``g``."""
    sigma = g["G_e"] / g["G_de"]
    e = x["q"] - x["q_d"]
    de = x["dq"] - x["dq_d"]
    s = de + sigma * e
    m, c = g["m"], g["c"]
    h = (m * sigma * sigma * e - c * sigma * e + m * x["ddq_d"] + c * x["dq_d"]
         + g["delta"] * (-be.sin(x["q"]) * x["fx"] + be.cos(x["q"]) * x["fz"]))
    if with_fuzzy:
        t_n, k = be.fuzzy_terms(
            g["G_e"] * e, g["G_de"] * de, g["G_de"] * g["p"] * e, g["v1"], g["v2"]
        )
        u_f = t_n / g["G_c"]
    else:
        u_f = 0.0 * e
        k = g["k_conv"] + 0.0 * e
    return [-k * s + h + u_f, e, de, s, k, u_f]


def _split_inputs(u: Any, n_arms: int, n_seg: int, repeat: Callable[[Any], Any]) -> dict[str, Any]:
    n = n_arms * n_seg
    x = {field: u[i * n:(i + 1) * n] for i, (field, _unit) in enumerate(_INPUT_FIELDS)}
    base = len(_INPUT_FIELDS) * n
    x["fx"] = repeat([u[base + 2 * j] for j in range(n_arms)])
    x["fz"] = repeat([u[base + 2 * j + 1] for j in range(n_arms)])
    return x


def control_law(
    gains: DsmcGains, u: object, with_fuzzy: bool = True
) -> np.ndarray:
    """Numpy reference of the law: block input vector -> block output vector.

    Parameters
    ----------
    gains : DsmcGains
        Gains and model parameters.
    u : array_like
        Inputs ordered as :func:`input_names`.
    with_fuzzy : bool
        True for the DSMC law (Tables 1 and 2), False for the conventional one.

    Returns
    -------
    numpy.ndarray
        Outputs ordered as :func:`output_names`.
    """
    n_arms, n_seg = gains.n_arms, gains.n_segments
    u_a = np.asarray(u, dtype=float)
    n_in = len(_INPUT_FIELDS) * n_arms * n_seg + 2 * n_arms
    if u_a.shape != (n_in,):
        raise SignalError(f"u: expected shape ({n_in},), got {u_a.shape}")
    x = _split_inputs(u_a, n_arms, n_seg, lambda vals: np.repeat(np.asarray(vals), n_seg))
    g = {name: getattr(gains, name).ravel() for name, _u, _b in _ARRAY_FIELDS}
    g["delta"] = gains.delta
    return np.concatenate(_law(x, g, _NUMPY, with_fuzzy))


@functools.lru_cache(maxsize=16)
def casadi_law(n_arms: int, n_segments: int, with_fuzzy: bool = True) -> ca.Function:
    """The law as a CasADi SX Function ``(u, par) -> y`` for code generation.

    Built once per process and shape (20 of the 90 ms of a scenario's assembly, measured); nothing
    modifies the Function it returns.

    Parameters
    ----------
    n_arms, n_segments : int
        Block shape.
    with_fuzzy : bool
        DSMC law (True) or conventional law (False).

    Returns
    -------
    casadi.Function
        ``u`` ordered as :func:`input_names`, ``par`` as
        :meth:`DsmcGains.parameter_vector`, ``y`` as :func:`output_names`.

    Notes
    -----
    The DSMC law is one channel's SX law mapped over the channels (an MX
    Function): Tables 1 and 2 expand to about 800 operations per channel, and
    the generated C is then a loop over one channel's code instead of all of
    them written out, 7x smaller (15 against 111 KB) and faster where the
    plant and the force distribution share the instruction cache with it. The
    operations of each channel are the same, so are the results, bit for bit.
    """
    n_arms = _check_count("n_arms", n_arms, MAX_ARMS)
    n_seg = _check_count("n_segments", n_segments, MAX_SEGMENTS)
    if with_fuzzy:
        return _mapped_law(n_arms, n_seg)
    n = n_arms * n_seg
    u = ca.SX.sym("u", len(_INPUT_FIELDS) * n + 2 * n_arms)
    par = ca.SX.sym("par", len(_ARRAY_FIELDS) * n + 1)

    def repeat(vals: list[Any]) -> ca.SX:
        return ca.vertcat(*[ca.repmat(v, n_seg, 1) for v in vals])

    x = _split_inputs(u, n_arms, n_seg, repeat)
    g: dict[str, Any] = {name: par[i * n:(i + 1) * n] for i, (name, _u, _b) in
                         enumerate(_ARRAY_FIELDS)}
    g["delta"] = par[len(_ARRAY_FIELDS) * n]
    y = ca.vertcat(*_law(x, g, _CASADI, with_fuzzy))
    kind = "dsmc" if with_fuzzy else "conventional"
    return ca.Function(f"{kind}_law_{n_arms}x{n_seg}", [u, par], [y], ["u", "par"], ["y"])


def _mapped_law(n_arms: int, n_seg: int) -> ca.Function:
    """The DSMC law of :func:`casadi_law`: one channel's SX law mapped over the ``n_arms * n_seg`` channels."""
    n = n_arms * n_seg
    x = {field: ca.SX.sym(field) for field, _unit in _INPUT_FIELDS}
    x["fx"], x["fz"] = ca.SX.sym("fx"), ca.SX.sym("fz")
    g = {name: ca.SX.sym(name) for name, _u, _b in _ARRAY_FIELDS}
    g["delta"] = ca.SX.sym("delta")
    channel = ca.Function("dsmc_channel", [*x.values(), *g.values()], _law(x, g, _CASADI, True))
    u = ca.MX.sym("u", len(_INPUT_FIELDS) * n + 2 * n_arms)
    par = ca.MX.sym("par", len(_ARRAY_FIELDS) * n + 1)
    base = len(_INPUT_FIELDS) * n
    # each argument a 1 x n row: channel i gets column i (arm-major, as the signals)
    args = [u[i * n:(i + 1) * n].T for i in range(len(_INPUT_FIELDS))]
    args += [ca.horzcat(*[ca.repmat(u[base + 2 * j + axis], 1, n_seg) for j in range(n_arms)]) for axis in (0, 1)]
    args += [par[i * n:(i + 1) * n].T for i in range(len(_ARRAY_FIELDS))]
    args.append(ca.repmat(par[len(_ARRAY_FIELDS) * n], 1, n))
    y = ca.vertcat(*[out.T for out in channel.map(n, "serial")(*args)])
    return ca.Function(f"dsmc_law_{n_arms}x{n_seg}", [u, par], [y], ["u", "par"], ["y"])


# --------------------------------------------------------------------------
# Blocks
# --------------------------------------------------------------------------
class _ArmLawController(Block):
    """Common implementation of the two controllers (they differ by ``_with_fuzzy``)."""

    _with_fuzzy: ClassVar[bool]
    _default_name: ClassVar[str]
    dt = None

    def __init__(
        self,
        gains: DsmcGains | None = None,
        *,
        backend: Literal["compiled", "numpy"] = "compiled",
        name: str | None = None,
    ) -> None:
        gains = paper_gains() if gains is None else gains
        if not isinstance(gains, DsmcGains):
            raise TypeError(f"gains: expected DsmcGains, got {type(gains).__name__}")
        if backend not in ("compiled", "numpy"):
            raise ValueError(f"backend: expected 'compiled' or 'numpy', got {backend!r}")
        self.gains = gains
        self.backend = backend
        self.name = self._default_name if name is None else str(name)
        self.n_arms, self.n_segments = gains.n_arms, gains.n_segments
        self.inputs = input_names(self.n_arms, self.n_segments)
        self.outputs = output_names(self.n_arms, self.n_segments)
        self.units = signal_units(self.n_arms, self.n_segments)
        self._n_in = len(self.inputs)
        self._fast: CompiledFunction | None = None
        if backend == "compiled":
            self._fast = compile_function(self._law_function())
            u_buf, p_buf = self._fast.input_buffers
            p_buf[:, 0] = self._parameters()
            self._u_buf = u_buf[:, 0]
            self.input_buffer = self._u_buf  # the master gathers the inputs straight into the C input
            self._y_buf = self._fast.output_buffers[0][:, 0]
            self._call = self._fast.call

    def _law_function(self) -> ca.Function:
        """The CasADi law ``(u, par) -> y`` this block generates to C."""
        return casadi_law(self.n_arms, self.n_segments, self._with_fuzzy)

    def _parameters(self) -> np.ndarray:
        """The ``par`` vector of :meth:`_law_function`."""
        return self.gains.parameter_vector()

    def _reference(self, u: np.ndarray) -> np.ndarray:
        """The ``backend="numpy"`` evaluation."""
        return control_law(self.gains, u, self._with_fuzzy)

    def step(self, t: float, u: np.ndarray) -> np.ndarray:
        """Outputs ``T, e, de, s, k, uF`` at time ``t`` for the inputs ``u``.

        Parameters
        ----------
        t : float
            Time (s); unused (memoryless block).
        u : numpy.ndarray
            Inputs ordered as :attr:`inputs` (not checked for finiteness).

        Returns
        -------
        numpy.ndarray
            Outputs ordered as :attr:`outputs`; with the compiled backend a
            buffer reused by the next call.
        """
        if self._fast is None:
            return self._reference(u)
        if len(u) != self._n_in:
            raise SignalError(f"{self.name}: expected {self._n_in} inputs, got {len(u)}")
        if u is not self._u_buf:
            self._u_buf[:] = u
        self._call()
        return self._y_buf

    def native_step(self) -> NativeStep | None:
        """The compiled law as a native step (the numpy backend has none)."""
        fast = self._fast
        if fast is None:
            return None
        return NativeStep(fast.symbol("step"), fast.context_address, self._u_buf, self._y_buf,
                          lambda t, code: fast.raise_status(code), keep=(fast,))


class DsmcController(_ArmLawController):
    """Fuzzy DSMC controller (Theorem 1 with the Table 1 term and Table 2 gains).

    Parameters
    ----------
    gains : DsmcGains, optional
        Default :func:`paper_gains` (2 arms x 7 elements).
    backend : {"compiled", "numpy"}
        Generated C via ctypes (fast) or the numpy reference.
    name : str, optional
        Block name (default ``"dsmc"``).

    Notes
    -----
    Inputs ``arm<j>.q[i]``, ``arm<j>.dq[i]`` (rad, rad/s; measured),
    ``arm<j>.q_d[i]``, ``arm<j>.dq_d[i]``, ``arm<j>.ddq_d[i]`` (desired),
    ``arm<j>.F_d.x``, ``arm<j>.F_d.z`` (N, force on the object). Outputs
    ``arm<j>.T[i]`` (N m) and the diagnostics ``arm<j>.e[i]``, ``arm<j>.de[i]``,
    ``arm<j>.s[i]``, ``arm<j>.k[i]`` (scheduled gain), ``arm<j>.uF[i]``.
    """

    _with_fuzzy = True
    _default_name = "dsmc"


class ConventionalController(_ArmLawController):
    """Conventional controller: the same law with ``K = k_conv I`` and ``u_F = 0``.

    Same parameters and signals as :class:`DsmcController` (``k`` outputs
    ``k_conv``, ``uF`` outputs 0); only ``m, c, delta, G_e, G_de, k_conv`` of
    the gains are used. Default name ``"conventional"``.
    """

    _with_fuzzy = False
    _default_name = "conventional"
