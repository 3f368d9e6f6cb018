"""The co-simulation master: FMU and Python blocks wired by named signals.

Signals are addressed as ``block.signal`` (``plant.arm1.q[5]``). The wiring is
checked before the first step: an unknown name, an input left unconnected or
driven twice gets an error listing the nearest candidates.

Ordering (fixed communication step ``h``)
-----------------------------------------
``gauss-seidel`` (default): at each communication point ``t_k`` the plant's
outputs at ``t_k`` are read, the Python blocks are evaluated in dependency
order on them, and the plant then integrates over ``[t_k, t_k + h]`` with its
inputs held. The only delay is the sample-and-hold of a sampled controller.

``jacobi``: every block reads the values its sources had at the previous
communication point, so each connection adds one step of delay. At the first
point a Python block's outputs are its ``initial_outputs()`` (zeros unless the
block defines them).

A block with ``every = N`` runs only at every N-th communication point and
holds its outputs in between (multi-rate control).

Per step
--------
The wiring is turned into index arrays once (:meth:`Master._layout`): every
signal has a column in one float row, the *bus* (time, the plant's outputs,
the blocks' outputs in dependency order: the recorded row), and every input
of a block is a column of it. A communication step is then one ``take`` per
block into its input buffer (the block's own ``input_buffer`` when it offers
one), one slice assignment of its outputs, one copy of the bus into the
table, and the three FMI calls: no dictionaries and no allocation of arrays.

Where every block offers a native step (``loop = "auto"``, the default), the
same loop runs in C (:mod:`cosim.native_loop`) with the same results bit for
bit; ``loop = "python"`` keeps it in Python (user blocks in Python, Jacobi
ordering and multi-rate blocks always run there).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from difflib import get_close_matches
from typing import Any

import numpy as np

from controllers.block import Block
from cosim import native_loop
from cosim.fmu_block import FmuBlock
from fmu_plant.cache import BuildError, CacheError

_log = logging.getLogger(__name__)

ORDERINGS = ("gauss-seidel", "jacobi")
LOOPS = ("auto", "python", "native")


class WiringError(ValueError):
    """The connections do not fit the blocks' signals."""


class DivergenceError(RuntimeError):
    """The run left its valid region (non-finite values, drift, solver failure)."""


@dataclass(frozen=True)
class Connection:
    source: str  # "block.signal"
    target: str  # "block.signal"


@dataclass
class _Group:
    """All connections from one source block to one target block, as index arrays."""

    source: str
    target: str
    src_idx: np.ndarray
    dst_idx: np.ndarray


def _split(path: str, blocks: Mapping[str, object]) -> tuple[str, str]:
    name, _, signal = path.partition(".")
    if not signal or name not in blocks:
        close = get_close_matches(name, list(blocks), n=3)
        hint = f"; nearest blocks: {', '.join(close)}" if close else f"; blocks are {', '.join(blocks)}"
        raise WiringError(f"expected 'block.signal' with a known block, got {path!r}{hint}")
    return name, signal


def _nearest(signal: str, candidates: Sequence[str]) -> str:
    close = get_close_matches(signal, list(candidates), n=3, cutoff=0.5)
    return f"; nearest: {', '.join(close)}" if close else ""


@dataclass
class RunResult:
    """What a run produced: the recorded table and how the run ended."""

    names: list[str]
    units: list[str]
    data: np.ndarray  # (n_rows, 1 + n_signals): time first
    completed: bool
    message: str
    wall_time_s: float
    steps: int
    loop: str = "python"  # where the loop ran: "python" or "native"
    part_seconds: dict[str, float] | None = None  # with Master.run(time_parts=True) in the native loop

    def column(self, name: str) -> np.ndarray:
        try:
            return self.data[:, 1 + self.names.index(name)]
        except ValueError:
            raise KeyError(f"expected a recorded signal, got {name!r}{_nearest(name, self.names)}") from None


@dataclass
class Master:
    """Fixed-step co-simulation of one FMU block and Python blocks.

    Parameters
    ----------
    plant : FmuBlock
        The FMU (initialized by :meth:`run`).
    blocks : mapping of name to Block
        The Python blocks.
    connections : iterable of Connection
        Source and target signal paths.
    step : float
        Communication step (s).
    ordering : {"gauss-seidel", "jacobi"}
    every : mapping of block name to int, optional
        Run a block only every N-th step (outputs held in between).
    loop : {"auto", "python", "native"}
        Where the communication loop runs: in C when every block offers a
        native step (``"auto"``; ``"native"`` insists and says why it cannot),
        or in Python.
    chunk_steps : int
        The loop in C returns to Python (the check's Python part, a stop
        request, Ctrl-C) at least every this many steps (default
        :data:`cosim.native_loop.CHUNK_STEPS`). More steps per return hold
        the GIL less often: a sweep's worker threads use more.
    """

    plant: FmuBlock
    blocks: Mapping[str, Block]
    connections: Iterable[Connection]
    step: float
    ordering: str = "gauss-seidel"
    every: Mapping[str, int] = field(default_factory=dict)
    loop: str = "auto"
    chunk_steps: int = native_loop.CHUNK_STEPS

    def __post_init__(self) -> None:
        if self.ordering not in ORDERINGS:
            raise WiringError(f"ordering: expected one of {ORDERINGS}, got {self.ordering!r}")
        if self.loop not in LOOPS:
            raise WiringError(f"loop: expected one of {LOOPS}, got {self.loop!r}")
        self._check_chunk_steps()
        if not (np.isfinite(self.step) and self.step > 0):
            raise WiringError(f"step: expected a positive communication step, got {self.step!r}")
        self.connections = list(self.connections)
        for name, n in self.every.items():
            if name not in self.blocks or not isinstance(n, int) or n < 1:
                raise WiringError(f"every: expected a Python block name and an integer >= 1, got {name!r}={n!r}")
        self._all = {self.plant.name: self.plant, **self.blocks}
        if len(self._all) != len(self.blocks) + 1:
            raise WiringError(f"block names must be unique; {self.plant.name!r} is used twice")
        self._check_and_index()
        self._order = self._dependency_order()
        self._layout()

    # -- wiring -------------------------------------------------------------------
    def _check_and_index(self) -> None:
        driven: dict[tuple[str, str], str] = {}
        pairs: dict[tuple[str, str], tuple[list[int], list[int]]] = {}
        for c in self.connections:
            sb, ss = _split(c.source, self._all)
            tb, ts = _split(c.target, self._all)
            outs, ins = self._all[sb].outputs, self._all[tb].inputs
            if ss not in outs:
                raise WiringError(f"{c.source}: expected an output of {sb}{_nearest(ss, outs)}")
            if ts not in ins:
                raise WiringError(f"{c.target}: expected an input of {tb}{_nearest(ts, ins)}")
            if (tb, ts) in driven:
                raise WiringError(f"{c.target}: expected one source, got {driven[(tb, ts)]} and {c.source}")
            driven[(tb, ts)] = c.source
            src, dst = pairs.setdefault((sb, tb), ([], []))
            src.append(outs.index(ss))
            dst.append(ins.index(ts))
        for name, blk in self._all.items():
            missing = [s for s in blk.inputs if (name, s) not in driven]
            if missing:
                raise WiringError(f"{name}: inputs left unconnected: {', '.join(missing[:6])}"
                                  + (f" (+{len(missing) - 6} more)" if len(missing) > 6 else ""))
        self._groups = [_Group(s, t, np.array(i), np.array(j)) for (s, t), (i, j) in pairs.items()]

    def _dependency_order(self) -> list[str]:
        """Python blocks sorted so that each runs after the blocks feeding it."""
        deps = {n: {g.source for g in self._groups if g.target == n and g.source in self.blocks}
                for n in self.blocks}
        order: list[str] = []
        while deps:
            ready = sorted(n for n, d in deps.items() if not d - set(order))
            if not ready:
                raise WiringError(f"algebraic loop between Python blocks: {', '.join(sorted(deps))}; "
                                  "use ordering = 'jacobi' or break the loop")
            order += ready
            for n in ready:
                del deps[n]
        return order

    # -- running ------------------------------------------------------------------
    def signal_names(self) -> list[str]:
        """Recorded columns: every output of every block, as ``block.signal``."""
        names = [f"{self.plant.name}.{s}" for s in self.plant.outputs]
        for n in self._order:
            names += [f"{n}.{s}" for s in self.blocks[n].outputs]
        return names

    def signal_units(self) -> list[str]:
        units = [self.plant.units.get(s, "1") for s in self.plant.outputs]
        for n in self._order:
            blk = self.blocks[n]
            units += [getattr(blk, "units", {}).get(s, "1") for s in blk.outputs]
        return units

    def _layout(self) -> None:
        """Columns of the signal bus and, per block, where its inputs come from (computed once).

        The bus is one float row: time, then every output of the plant and of the
        Python blocks in dependency order (the recorded row). Each consumer gets
        an index array into it, so a step gathers its inputs with one ``take``.
        """
        col = 1
        self._cols: dict[str, slice] = {}
        for n in [self.plant.name, *self._order]:
            width = len(self._all[n].outputs)
            self._cols[n] = slice(col, col + width)
            col += width
        self._width = col
        self._in_cols: dict[str, np.ndarray] = {}
        for n, blk in self._all.items():
            idx = np.zeros(len(blk.inputs), dtype=np.intp)
            for g in self._groups:
                if g.target == n:
                    idx[g.dst_idx] = self._cols[g.source].start + g.src_idx
            self._in_cols[n] = idx

    @staticmethod
    def _input_buffer(block: Block | FmuBlock) -> np.ndarray:
        """Where the master gathers a block's inputs: the block's own ``input_buffer`` if it offers one."""
        n = len(block.inputs)
        buf = getattr(block, "input_buffer", None)
        if isinstance(buf, np.ndarray) and buf.shape == (n,) and buf.dtype == np.float64 and buf.flags.writeable:
            return buf
        return np.zeros(n)

    def run(
        self,
        stop_time: float,
        start_time: float = 0.0,
        progress: Callable[[float], None] | None = None,
        check: Callable[[int, np.ndarray], str | None] | None = None,
        time_parts: bool = False,
    ) -> RunResult:
        """Run from ``start_time`` to ``stop_time``.

        ``check(k, row)`` may return a message to stop the run (divergence); the
        rows recorded so far are returned with ``completed = False``. For the
        native loop it carries its C part as ``check.native``
        (:class:`cosim.native_loop.NativeCheck`) and is called on the rows that
        part flags and on the last row of every chunk (at most
        :data:`cosim.native_loop.CHUNK_STEPS` steps, and at the progress points).
        ``time_parts`` (native loop) records the seconds of each part in
        :attr:`RunResult.part_seconds`. The plant's instance is freed on every path
        (:meth:`FmuBlock.free_instance`; ``plant.close()`` also unloads its library).
        """
        self._check_chunk_steps()  # an attribute: it may have been set since
        n_steps = int(round((stop_time - start_time) / self.step))
        if n_steps < 1:
            raise WiringError(f"stop_time: expected > start_time + step, got {stop_time!r}")
        names = self.signal_names()
        data = np.empty((n_steps + 1, self._width))  # every returned row is written in full (rows[:n_rows])
        bus = np.zeros(self._width)  # this communication point's values (the row being recorded)
        jacobi = self.ordering == "jacobi"
        prev = np.zeros(self._width) if jacobi else bus  # what the blocks read: the bus, or its copy (Jacobi)
        for n, blk in self.blocks.items():
            blk.reset()
            start = np.asarray(blk.initial_outputs(), dtype=float)  # what Jacobi's delayed connections carry at t0
            width = self._cols[n].stop - self._cols[n].start
            if start.shape != (width,):
                raise WiringError(f"{n}.initial_outputs(): expected shape {(width,)}, got {start.shape}")
            bus[self._cols[n]] = start
        # Per block, in order: (step, input columns, input buffer, output columns, every).
        stages = [(self.blocks[n].step, self._in_cols[n] if len(self._in_cols[n]) else None,
                   self._input_buffer(self.blocks[n]), self._cols[n], self.every.get(n, 1)) for n in self._order]
        every_step = all(stage[-1] == 1 for stage in stages)  # then the loop skips the k % every test
        plant, h = self.plant, self.step
        out_lo, out_hi = self._cols[plant.name].start, self._cols[plant.name].stop
        plant_cols = self._in_cols[plant.name]
        plant_in = self._input_buffer(plant)
        get_outputs, set_inputs, do_step = plant.get_outputs, plant.set_inputs, plant.do_step
        # A plant that can write its outputs straight into the bus saves the copy per step.
        direct = hasattr(plant, "output_into")
        natives = self._native_steps(every_step, check)
        message, completed, k, n_rows = "completed", True, 0, 0
        native: native_loop.NativeLoop | None = None
        started = time.perf_counter()
        try:
            if direct:
                plant.output_into(bus[out_lo:out_hi])
            plant.initialize(start_time)
            report_every = max(1, n_steps // 100) if progress is not None else n_steps + 1
            if natives is not None:
                native = native_loop.NativeLoop(
                    bus, data, start_time, h,
                    [(n, natives[n], self._in_cols[n], self._cols[n]) for n in self._order],
                    plant.native_plant(h), plant_cols, self._cols[plant.name],
                    getattr(check, "native", None), time_parts)
                message, completed = native.drive(n_steps, report_every, check, progress, self.chunk_steps)
            else:
                for k in range(n_steps + 1):
                    t = start_time + k * h
                    bus[0] = t
                    if direct:
                        get_outputs()
                    else:
                        bus[out_lo:out_hi] = get_outputs()
                    if jacobi:
                        prev[:] = bus
                    for step, cols, u, out, every in stages:
                        if every_step or k % every == 0:
                            if cols is not None:  # None: a block without inputs (the trajectory)
                                prev.take(cols, out=u, mode="clip")  # indices are in range: clip skips a buffer
                            bus[out] = step(t, u)
                    row = data[k]
                    row[:] = bus
                    n_rows = k + 1
                    if check is not None:
                        problem = check(k, row)
                        if problem:
                            message, completed = f"stopped at t = {t:.4f} s: {problem}", False
                            break
                    if k == n_steps:
                        break
                    prev.take(plant_cols, out=plant_in, mode="clip")
                    set_inputs(plant_in)
                    do_step(t, h)
                    if progress is not None and k % report_every == 0:
                        progress((k + 1) / n_steps)
        except (RuntimeError, ValueError, ArithmeticError) as exc:
            if native is not None:
                k = native.k
            message, completed = f"stopped at t = {start_time + k * h:.4f} s: {exc}", False
        finally:
            if native is not None:
                n_rows = native.rows
            plant.free_instance()  # the library stays loaded: the next run instantiates from it
            if direct:
                plant.output_into(None)
        wall = time.perf_counter() - started
        return RunResult(names, self.signal_units(), data[:n_rows], completed, message, wall, max(n_rows - 1, 0),
                         "python" if native is None else "native", None if native is None else native.parts())

    def _check_chunk_steps(self) -> None:
        if isinstance(self.chunk_steps, bool) or not isinstance(self.chunk_steps, int) or self.chunk_steps < 1:
            raise WiringError(f"chunk_steps: expected an integer >= 1, got {self.chunk_steps!r}")

    def python_loop_reason(self) -> str | None:
        """Why a run of this master (with a check that has its C part) takes the Python loop; ``None``: in C.

        ``None`` unless ``loop`` is ``"python"`` or a setting or a block keeps the
        loop out of C (a loop library that cannot be built is found by the run,
        which then warns and goes on in Python).
        """
        if self.loop == "python":
            return "loop 'python'"
        return self._native_plan(all(self.every.get(n, 1) == 1 for n in self._order), None)[0]

    def _native_plan(self, every_step: bool, check: object) -> tuple[str | None, dict[str, Any]]:
        """(why the loop cannot run in C, as the master and the blocks decide, or None; the blocks' native steps)."""
        why = native_loop.unavailable(self.plant, self.ordering, every_step, check)
        steps = {}
        if why is None:
            for n in self._order:
                step = native_loop.offered_step(self.blocks[n])
                if step is None:
                    return f"block {n!r} ({type(self.blocks[n]).__name__}) has no native step of its own", {}
                steps[n] = step
        return why, steps

    def _native_steps(self, every_step: bool, check: object) -> dict[str, Any] | None:
        """The blocks' native steps when this run's loop runs in C (``None``: in Python)."""
        if self.loop == "python":
            return None
        why, steps = self._native_plan(every_step, check)
        if why is None:
            try:
                native_loop.library()  # built (or loaded) before the run: its error is not a run's failure
            except (BuildError, CacheError, OSError) as exc:
                if self.loop == "native":
                    raise
                _log.warning("the master's loop in C is not available (%s): the run goes on in Python", exc)
                return None
            return steps
        if self.loop == "native":
            raise WiringError(f"loop: 'native' expected every block to run in C, but {why}")
        return None
