"""The master's communication loop in C, for runs whose blocks all offer a native step.

:class:`cosim.master.Master` runs its loop here (``c/native_loop.c``) when the
plant is an FMU, the ordering is Gauss-Seidel with every block at every step,
every Python block offers :meth:`controllers.block.Block.native_step`, and the
run's check (if any) has a :class:`NativeCheck`. The C calls the same
functions in the same order as the Python loop, on the same buffers and index
arrays, so the recorded table is the same bit for bit; it only leaves out the
interpreter between the calls (about two thirds of a step's cost).

The loop returns to Python in chunks (at most :data:`CHUNK_STEPS` communication
steps, and at the progress points), so progress, the run's check (a stop
request: the run stops at the end of the chunk) and Ctrl-C keep working, and on
anything it does not decide itself: a block's failure (the block's
``explain`` raises the error its Python ``step`` would have raised), the
plant's failure (the FMU block raises its error) and a row that the check's C
part flags (the Python check then decides, and the loop resumes when it lets
the row pass).
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from controllers.block import NativeStep
from fmu_plant.cache import cache_root, cached_library

_SOURCE = Path(__file__).with_name("c") / "native_loop.c"
_FLAGS = ("-ffp-contract=off",)  # t = t0 + k h rounded as Python rounds it (no fused multiply-add)

# native_run's results and the plant calls (c/native_loop.c)
DONE, STAGE_FAILED, PLANT_FAILED, CHECK_FLAGGED = 0, 1, 2, 3
PLANT_CALLS = ("getReal(outputs)", "setReal(inputs)", "doStep")
#: The most communication steps the loop runs before it returns to Python (a stop request is seen there).
CHUNK_STEPS = 32


@dataclass(frozen=True)
class NativeCheck:
    """The C part of a run's check: it flags every row the Python check could stop at (or more).

    A row that none of these flags passes the Python check unread; a flagged row
    goes to the Python check, which decides. The Python check also sees the last
    row of every chunk (its other conditions, a stop request, take effect there).

    Attributes
    ----------
    finite : bool
        Flag a row with a non-finite value.
    upper : tuple of (int, float)
        Flag a row with ``row[column] > limit``.
    nonzero : tuple of int
        Flag a row with ``row[column] != 0``.
    """

    finite: bool = True
    upper: tuple[tuple[int, float], ...] = ()
    nonzero: tuple[int, ...] = ()


@dataclass(frozen=True, eq=False)
class NativePlant:
    """An initialized FMU's per-step calls for the native loop (see :meth:`cosim.fmu_block.FmuBlock.native_plant`).

    ``explain(call, status, t)`` raises the error of the failed ``call``
    (an index into :data:`PLANT_CALLS`); ``sync(time)`` sets the block's time
    after the loop's last step.
    """

    fmi_version: int
    instance: int
    get_real: int
    set_real: int
    do_step: int
    in_vr: ctypes.Array
    inputs: np.ndarray
    out_vr: ctypes.Array
    n_out: int
    step_flags: tuple[int, int, int, int]  # fmi3DoStep's output arguments (0 for FMI 2)
    explain: Callable[[int, int, float], NoReturn]
    sync: Callable[[float], None]
    keep: tuple[Any, ...] = ()


_P = ctypes.c_void_p
_I64 = ctypes.c_int64


class _Stage(ctypes.Structure):
    _fields_ = [("step", _P), ("state", _P), ("in_cols", _P), ("inputs", _P), ("n_in", _I64),
                ("outputs", _P), ("out_col", _I64), ("n_out", _I64)]


class _Plant(ctypes.Structure):
    _fields_ = [("fmi_version", ctypes.c_int32), ("instance", _P), ("get_real", _P), ("set_real", _P),
                ("do_step", _P), ("in_vr", _P), ("n_in", _I64), ("inputs", _P), ("in_cols", _P), ("out_vr", _P),
                ("n_out", _I64), ("out_col", _I64), ("event_needed", _P), ("terminate", _P), ("early_return", _P),
                ("last_time", _P)]


class _Check(ctypes.Structure):
    _fields_ = [("finite", ctypes.c_int32), ("n_upper", _I64), ("upper_cols", _P), ("upper_limits", _P),
                ("n_nonzero", _I64), ("nonzero_cols", _P)]


class _Loop(ctypes.Structure):
    _fields_ = [("bus", _P), ("width", _I64), ("data", _P), ("t0", ctypes.c_double), ("h", ctypes.c_double),
                ("n_stages", _I64), ("stages", _P), ("plant", _Plant), ("check", _Check), ("part_seconds", _P),
                ("k", _I64), ("where", ctypes.c_int32), ("status", ctypes.c_int32)]


@functools.cache
def _library(root: Path) -> ctypes.CDLL:
    from fmu_plant.build import fmi_include_dir

    include = fmi_include_dir("3")
    headers = [(include / h).read_bytes() for h in ("fmi2FunctionTypes.h", "fmi2TypesPlatform.h",
                                                    "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")]
    path = cached_library("native", "native_loop", [_SOURCE], [fmi_include_dir("2"), include], extra_flags=_FLAGS,
                          key_parts=[*headers, "native-loop-v1"])
    lib = ctypes.CDLL(str(path))
    lib.native_run.restype = ctypes.c_int
    lib.native_run.argtypes = [ctypes.POINTER(_Loop), ctypes.c_int64, ctypes.c_int64, ctypes.c_int32]
    return lib


def library() -> ctypes.CDLL:
    """The compiled loop: built into the build cache on first use, then loaded once per process and cache."""
    return _library(cache_root())


def _address(a: np.ndarray | ctypes.Array | None) -> int | None:
    if a is None:
        return None
    if isinstance(a, np.ndarray):
        return a.ctypes.data if a.size else None
    return ctypes.addressof(a)


class NativeLoop:
    """One run's loop in C over the master's bus, table and index arrays.

    Parameters
    ----------
    bus, data : numpy.ndarray
        The master's bus (one row) and table (``(n_steps + 1, width)``), C-contiguous float64.
    t0, h : float
        Start time and communication step (s).
    stages : sequence of (name, NativeStep, input columns, output slice)
        The Python blocks in dependency order.
    plant : NativePlant
        With the bus columns of its inputs (``plant_cols``) and of its outputs (``plant_out``).
    check : NativeCheck or None
    time_parts : bool
        Accumulate the time of each part (:attr:`part_seconds`), at about 0.1 us per step.
    """

    def __init__(self, bus: np.ndarray, data: np.ndarray, t0: float, h: float,
                 stages: Sequence[tuple[str, NativeStep, np.ndarray, slice]], plant: NativePlant,
                 plant_cols: np.ndarray, plant_out: slice, check: NativeCheck | None, time_parts: bool) -> None:
        for a, what in ((bus, "bus"), (data, "data")):
            if not (a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable):
                raise ValueError(f"native loop: expected a writeable C-contiguous float64 {what}")
        width = bus.shape[0]
        self._lib = library()
        self.names = [name for name, *_ in stages]
        self.steps = [step for _, step, *_ in stages]
        self.plant = plant
        keep: list[Any] = [bus, data]
        stage_array = (_Stage * max(len(stages), 1))()
        for i, (name, step, cols, out) in enumerate(stages):
            cols = np.ascontiguousarray(cols, dtype=np.int64)
            n_in, n_out = len(cols), out.stop - out.start
            if not isinstance(step, NativeStep) or not (step.function and step.state):
                raise ValueError(f"{name}.native_step(): expected a NativeStep with a function and a state, "
                                 f"got {step!r}")
            if step.inputs.shape != (n_in,) or step.outputs.shape != (n_out,) or not all(
                    b.dtype == np.float64 and b.flags.c_contiguous for b in (step.inputs, step.outputs)) \
                    or not step.inputs.flags.writeable:
                raise ValueError(f"{name}.native_step(): expected contiguous float64 buffers of {n_in} inputs "
                                 f"(writeable) and {n_out} outputs, got shapes {step.inputs.shape} and "
                                 f"{step.outputs.shape}")
            stage_array[i] = _Stage(step.function, step.state, _address(cols), _address(step.inputs), n_in,
                                    _address(step.outputs), out.start, n_out)
            keep += [cols, step]
        p_cols = np.ascontiguousarray(plant_cols, dtype=np.int64)
        if plant.inputs.shape != (len(p_cols),) or plant.n_out != plant_out.stop - plant_out.start:
            raise ValueError("plant.native_plant(): expected as many inputs and outputs as the wiring has")
        flags = [f or None for f in plant.step_flags]
        c_plant = _Plant(plant.fmi_version, plant.instance, plant.get_real, plant.set_real, plant.do_step,
                         _address(plant.in_vr), len(p_cols), _address(plant.inputs), _address(p_cols),
                         _address(plant.out_vr), plant.n_out, plant_out.start, *flags)
        keep += [p_cols, plant]
        check = NativeCheck(finite=False) if check is None else check
        upper_cols = np.array([c for c, _ in check.upper], dtype=np.int64)
        upper_limits = np.array([v for _, v in check.upper], dtype=np.float64)
        nonzero_cols = np.array(check.nonzero, dtype=np.int64)
        for c in (*upper_cols.tolist(), *nonzero_cols.tolist()):
            if not 0 <= c < width:
                raise ValueError(f"native check: expected columns in [0, {width}), got {c}")
        c_check = _Check(int(check.finite), len(upper_cols), _address(upper_cols), _address(upper_limits),
                         len(nonzero_cols), _address(nonzero_cols))
        keep += [upper_cols, upper_limits, nonzero_cols]
        self.part_seconds = np.zeros(len(stages) + 3) if time_parts else None
        self._loop = _Loop(_address(bus), width, _address(data), t0, h, len(stages), ctypes.addressof(stage_array),
                           c_plant, c_check, _address(self.part_seconds))
        self._keep = (keep, stage_array)
        self._data, self._t0, self._h = data, t0, h
        self.k = 0  # the iteration the loop is in (for the caller's error message)
        self.rows = 0  # rows of the table written in full

    @property
    def part_names(self) -> list[str]:
        """What :attr:`part_seconds` holds, in order."""
        return ["plant: get outputs", *self.names, "record + check", "plant: set inputs + doStep"]

    def _sync(self) -> None:
        for step in self.steps:
            if step.sync is not None:
                step.sync()

    def drive(self, n_steps: int, report_every: int, check: Callable[[int, np.ndarray], str | None] | None,
              progress: Callable[[float], None] | None, chunk_steps: int = CHUNK_STEPS) -> tuple[str, bool]:
        """Run iterations 0 .. ``n_steps`` (as :meth:`cosim.master.Master.run` does); returns (message, completed).

        Returns to Python at least every ``chunk_steps`` steps. Raises what a block
        or the plant raises; :attr:`k` and :attr:`rows` then say where.
        """
        loop, run, t0, h = self._loop, self._lib.native_run, self._t0, self._h
        pointer = ctypes.byref(loop)
        k, resume = 0, False
        try:
            while True:
                last = k if not resume and k % report_every == 0 else (k // report_every + 1) * report_every
                last = min(last, n_steps, k + chunk_steps)
                result = run(pointer, k, last, int(resume))
                self.k = k = loop.k  # first: what follows may raise (a block's sync, Ctrl-C)
                self._sync()
                t = t0 + k * h
                if result == STAGE_FAILED:
                    self.rows = k
                    i = loop.where
                    self.steps[i].explain(t, loop.status)
                    raise RuntimeError(f"{self.names[i]}: native step returned {loop.status}")
                if result == PLANT_FAILED:
                    self.rows = k if loop.where == 0 else k + 1
                    self.plant.explain(loop.where, loop.status, t)
                    raise RuntimeError(f"plant: {PLANT_CALLS[loop.where]} failed ({loop.status})")
                if result not in (DONE, CHECK_FLAGGED):
                    raise RuntimeError(f"native loop: unexpected result {result}")
                self.rows = k + 1
                problem = check(k, self._data[k]) if check is not None else None
                if problem:
                    return f"stopped at t = {t:.4f} s: {problem}", False
                if k == n_steps:
                    return "completed", True
                if progress is not None and k % report_every == 0:
                    progress((k + 1) / n_steps)  # before the plant's step of k (the Python loop: after it)
                resume = True
        finally:
            steps = min(self.k, n_steps)  # plant steps done: one per iteration before k
            if steps:
                self.plant.sync(t0 + (steps - 1) * h + h)

    def parts(self) -> dict[str, float] | None:
        """Seconds spent in each part (with ``time_parts``), by :attr:`part_names`."""
        if self.part_seconds is None:
            return None
        return dict(zip(self.part_names, self.part_seconds.tolist(), strict=True))


def offered_step(block: Any) -> NativeStep | None:
    """``block.native_step()`` when it stands for the block's ``step``; ``None`` otherwise.

    A subclass that overrides ``step`` (a user's controller derived from ours) and
    not ``native_step`` inherits a native step that is not its own: it runs in the
    Python loop.
    """
    native = getattr(block, "native_step", None)
    if not callable(native) or "step" in vars(block) or "native_step" in vars(block):
        return None
    mro = type(block).__mro__
    step_owner = next((c for c in mro if "step" in vars(c)), None)
    native_owner = next((c for c in mro if "native_step" in vars(c)), None)
    if step_owner is None or native_owner is None or not issubclass(native_owner, step_owner):
        return None
    return native()


def unavailable(plant: Any, ordering: str, every_step: bool, check: object) -> str | None:
    """Why a run cannot use the native loop, as far as the master decides it (``None``: the blocks decide)."""
    if ordering != "gauss-seidel":
        return f"ordering {ordering!r} (the native loop is Gauss-Seidel)"
    if not every_step:
        return "a block runs every N steps"
    if not callable(getattr(plant, "native_plant", None)):
        return f"the plant ({type(plant).__name__}) has no native calls"
    if check is not None and not isinstance(getattr(check, "native", None), NativeCheck):
        return "the run's check has no native part (check.native)"
    return None

