"""The block convention shared by every controller block and wired by ``cosim``.

A block is a discrete-time system with named scalar inputs and outputs, in the
spirit of python-control's named I/O systems. Signal names follow the FMI
structured naming convention with 1-based indices, e.g. ``arm1.q[5]``, so that a
block output can be wired to an FMU input by name.

Each block owns one ``step`` method::

    y = block.step(t, u)

``u`` is a float array ordered as ``block.inputs`` holding the input values at
communication point ``t``; the returned array is ordered as ``block.outputs``
and holds the outputs at ``t``. A block with internal state (an integrator)
advances it from ``t`` to ``t + block.dt`` inside ``step``, after computing the
outputs. ``reset()`` returns the block to its initial state.

The returned array may be a buffer the block reuses on the next call: copy it
if you keep it.

A block may offer ``input_buffer``, a float array of ``len(inputs)`` that it
reads its inputs from: the master then gathers the inputs straight into it and
passes it as ``u``, which saves the block one copy per step (the controllers'
compiled C reads it directly). Blocks without one (``None``) get the master's
own buffer.

A block whose step is C may also offer ``native_step()``, a :class:`NativeStep`:
the master then runs the whole communication loop in C (``cosim.native_loop``)
when every block of the run offers one, calling the same C in the same order
as the Python loop does (the same results, bit for bit). Blocks without one
(``None``, the default) run in the Python loop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np


@dataclass(frozen=True, eq=False)
class NativeStep:
    """A block's step as a C function, for the master's loop in C.

    Attributes
    ----------
    function : int
        Address of ``int step(void *state, double t)``: reads :attr:`inputs`,
        writes :attr:`outputs`, advances the block's state like ``step(t, u)``;
        returns 0, or a code that :attr:`explain` turns into the error
        ``step(t, u)`` would have raised.
    state : int
        Address of what ``function`` takes as ``state`` (kept alive by :attr:`keep`).
    inputs : numpy.ndarray
        The float64 buffer of ``len(block.inputs)`` it reads (the block's ``input_buffer``).
    outputs : numpy.ndarray
        The float64 buffer of ``len(block.outputs)`` it writes.
    explain : callable
        ``explain(t, code)`` raises the block's error for a non-zero code.
    sync : callable, optional
        Brings the block's Python-side state up to date after native steps (the master
        calls it whenever the loop returns to Python).
    keep : tuple
        Objects that must outlive the loop (ctypes structures, libraries).
    """

    function: int
    state: int
    inputs: np.ndarray
    outputs: np.ndarray
    explain: Callable[[float, int], NoReturn]
    sync: Callable[[], None] | None = None
    keep: tuple[Any, ...] = ()


class SignalError(ValueError):
    """A signal name, shape or value does not fit a block's interface."""


def indexed(prefix: str, count: int) -> tuple[str, ...]:
    """Return ``prefix[1] ... prefix[count]`` (FMI structured names, 1-based)."""
    return tuple(f"{prefix}[{i}]" for i in range(1, count + 1))


def arm_signals(field: str, n_arms: int, n_segments: int) -> tuple[str, ...]:
    """Names ``arm1.<field>[1] ... arm<K>.<field>[n]``, arm-major order."""
    return tuple(
        name for j in range(1, n_arms + 1) for name in indexed(f"arm{j}.{field}", n_segments)
    )


class Block:
    """Base class of every controller block.

    Subclasses set ``name``, ``inputs``, ``outputs`` (tuples of names) and
    ``units`` (a dict from signal name to unit string), and implement
    :meth:`step`. ``dt`` is the block's step in seconds (``None`` for a
    memoryless block, which may be called at any rate).
    """

    name: str = "block"
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    units: dict[str, str]
    dt: float | None = None
    input_buffer: np.ndarray | None = None

    def step(self, t: float, u: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def reset(self) -> None:
        """Return to the initial state (memoryless blocks do nothing)."""

    def native_step(self) -> NativeStep | None:
        """This block's step in C for the master's native loop, or ``None`` (the default: the Python loop).

        Called by the master at the start of a run, after :meth:`reset`.
        """
        return None

    def initial_outputs(self) -> np.ndarray:
        """Outputs before the first :meth:`step`: what a delayed (Jacobi) connection carries at the start.

        Zeros unless a block knows better (an estimator starts at its prior).
        """
        return np.zeros(len(self.outputs))

    # -- helpers for users and the master ---------------------------------
    def unit_of(self, signal: str) -> str:
        """Unit string of an input or output (``"1"`` when dimensionless)."""
        if signal not in self.inputs and signal not in self.outputs:
            raise SignalError(
                f"{self.name}: expected one of its signals, got {signal!r}"
            )
        return getattr(self, "units", {}).get(signal, "1")

    def input_vector(self, values: dict[str, float]) -> np.ndarray:
        """Build the input array from a name->value mapping (all inputs required)."""
        missing = [n for n in self.inputs if n not in values]
        unknown = [n for n in values if n not in self.inputs]
        if unknown:
            raise SignalError(f"{self.name}: expected input names, got unknown {unknown[:5]}")
        if missing:
            raise SignalError(f"{self.name}: expected a value for every input, missing {missing[:5]}")
        return np.array([float(values[n]) for n in self.inputs])

    def output_dict(self, y: np.ndarray) -> dict[str, float]:
        """Map an output array to ``{name: value}``."""
        return dict(zip(self.outputs, np.asarray(y, dtype=float).tolist(), strict=True))


def check_vector(name: str, value: object, shape: Sequence[int] | int) -> np.ndarray:
    """Return ``value`` as a finite float array of ``shape`` or raise a named error."""
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SignalError(f"{name}: expected numbers of shape {shape}, got {value!r}") from exc
    if arr.shape != shape:
        raise SignalError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise SignalError(f"{name}: expected finite values, got {arr}")
    return arr
