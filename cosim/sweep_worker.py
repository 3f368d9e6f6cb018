"""What runs on a sweep worker: one point of the sweep, from its task to its row.

The functions here are submitted to the Dask workers by reference (module
path), and :mod:`cosim.worker_server` imports this module in the server the
local workers are forked from.

A worker is a process or, in a local cluster of threads, one thread of the
sweep's own process: each keeps the loop of its thread (:func:`worker_loop`).
The master's loop in C releases the GIL, so threads run their points in
parallel; what is not safe to share runs one thread at a time: assembling a
loop (CasADi builds expressions, a user's module is imported) and a run whose
loop has a block without a native step (its Python ``step`` may call a CasADi
solver, IPOPT's linear solver keeps global state, or be a user's code).
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import socket
import tempfile
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cosim.recorder import write_atomic
from cosim.scenario import Scenario
from cosim.sweep_plan import Point, SweepPlan, content_hash
from cosim.sweep_table import METRICS, table_cell

_LOCAL_FMUS: dict[str, Path] = {}


def fmu_payload(data: bytes) -> bytes:
    """The plant FMU's bytes, as a task of their own (recomputable if a worker is lost)."""
    return data


def local_fmu(data: bytes, sha256: str, name: str) -> Path:
    """Write the shipped FMU bytes to this machine's temporary directory once per content hash.

    Parameters
    ----------
    data : bytes
        The FMU file.
    sha256 : str
        Its SHA-256 (hex), checked once per process.
    name : str
        The FMU's file name (kept as a suffix, for the logs).

    Returns
    -------
    Path
        The local ``.fmu`` file.
    """
    if sha256 in _LOCAL_FMUS and _LOCAL_FMUS[sha256].is_file():
        return _LOCAL_FMUS[sha256]
    if hashlib.sha256(data).hexdigest() != sha256:
        raise ValueError(f"plant FMU: expected bytes of SHA-256 {sha256[:12]}..., got others")
    path = Path(tempfile.gettempdir()) / "tentacle-cosim-sweep" / f"{sha256[:20]}-{name}"
    if not (path.is_file() and path.stat().st_size == len(data)):
        write_atomic(path, data)  # a temporary file and a rename: safe between workers
    _LOCAL_FMUS[sha256] = path
    return path


def point_task(plan: SweepPlan, p: Point) -> dict[str, Any]:
    """The task of :func:`run_point` for the point ``p`` of ``plan`` (plain data, sent to a worker)."""
    return {"run": p.run, "point": p.point, "values": p.values, "scenario": p.scenario.data,
            "source": p.scenario.source, "fmu_sha256": p.plant, "fmu_name": plan.plants[p.plant].path.name}


#: Steps of a worker's loop in C between its returns to Python (``Master.chunk_steps``): a worker shows no
#: progress, and each return takes the GIL, for which a thread waits up to the interpreter's switch interval
#: (5 ms by default, 0.5 ms in a local sweep: cosim.sweep_cluster.SWITCH_INTERVAL_S) while another thread runs
#: Python (the metrics of its point); a cancel lands within these steps.
WORKER_CHUNK_STEPS = 1024
#: The names of a local cluster's worker threads: ``THREAD_PREFIX_N`` (:mod:`cosim.sweep_cluster`).
THREAD_PREFIX = "tentacle-sweep"
#: Each thread's assembled loop, ``.kept = (key, assembly)``; see :func:`worker_loop`.
_WORKER_LOOP = threading.local()
#: Held while a loop is assembled and while a run without the master's loop in C runs (see the module's doc).
_EXCLUSIVE = threading.Lock()
#: A loop assembled by the client, ``(key, assembly)``, for the first thread that needs it (:func:`offer_loop`).
_SPARE: tuple[str, Any] | None = None
_SPARE_LOCK = threading.Lock()
#: Set by the client of a local cluster of threads when the sweep stops: the threads' runs end at their next
#: chunk (a thread cannot be killed as a process can).
_CANCELLED = threading.Event()


class _Cancel:
    """The ``stop`` of :func:`cosim.run.run_assembly` for a run on a thread: it ends when the sweep is cancelled."""

    signame: str | None = None

    def check(self) -> str | None:
        if _CANCELLED.is_set():
            self.signame = "cancel"
            return "the sweep was cancelled"
        return None


def cancel_thread_runs() -> None:
    """End the runs of this process's worker threads within a chunk (the sweep is stopping)."""
    _CANCELLED.set()


def allow_thread_runs() -> None:
    """Let this process's worker threads run (a new sweep)."""
    _CANCELLED.clear()


def _loop_key(scn: Scenario, path: Path) -> str:
    """Everything an assembled loop depends on except the plant's start values (``plant.parameters``)."""
    data = {**scn.data, "plant": {k: v for k, v in scn.data["plant"].items() if k != "parameters"}}
    return content_hash(str(path), json.dumps(data, sort_keys=True, default=repr))


def worker_loop(scn: Scenario, path: Path) -> Any:
    """The assembled loop (blocks, wiring, plant) of ``scn``, kept from point to point in this process.

    Points of a sweep over plant parameters (``object.m``, ``arm1.c[3]``)
    differ only in the plant's start values: the loop built for the first
    point is reused, with the new values (:func:`cosim.assembly.with_plant_parameters`);
    ``Master.run`` resets the blocks and initializes the plant anew at the start of
    every run, so a run does not see its predecessor. Any other difference
    (a gain, the step, the controller) builds a new loop, which replaces the kept one.
    """
    from cosim.assembly import assemble, with_plant_parameters

    key = _loop_key(scn, path)
    kept = getattr(_WORKER_LOOP, "kept", None)
    if kept is None or kept[0] != key:
        # The old loop goes before a new one is built (its plant holds a library).
        _WORKER_LOOP.kept = kept = _take_spare(key)
    if kept is not None:
        return with_plant_parameters(kept[1], scn)
    with _EXCLUSIVE:
        asm = assemble(scn, fmu_path=path)
    asm.master.chunk_steps = WORKER_CHUNK_STEPS
    _WORKER_LOOP.kept = (key, asm)
    return asm


def offer_loop(scn: Scenario, path: Path, asm: Any) -> None:
    """Give ``asm``, assembled for ``scn`` on this process's copy of the FMU at ``path`` (:func:`local_scenario`),
    to the first thread of this process that needs that loop (the sweep's client assembled it to warm the build
    cache: a worker thread then assembles one loop less in the start-up). It replaces an earlier offer."""
    global _SPARE
    asm.master.chunk_steps = WORKER_CHUNK_STEPS
    with _SPARE_LOCK:
        _SPARE = (_loop_key(scn, path), asm)


def withdraw_offer() -> None:
    """Drop the loop :func:`offer_loop` gave, if no thread took it (the sweep is over)."""
    global _SPARE
    with _SPARE_LOCK:
        _SPARE = None


def _take_spare(key: str) -> tuple[str, Any] | None:
    global _SPARE
    with _SPARE_LOCK:
        spare, _SPARE = (_SPARE, None) if _SPARE is not None and _SPARE[0] == key else (None, _SPARE)
    return spare


def _every_block_native(asm: Any) -> bool:
    """Whether every block of ``asm`` offers a native step: its ``step`` is then safe beside another thread's."""
    from cosim.native_loop import offered_step

    return all(offered_step(b) is not None for b in asm.master.blocks.values())


def prime_worker(task: Mapping[str, Any], fmu_data: bytes) -> None:
    """Assemble this worker's kept loop for ``task`` (see :func:`worker_loop`) without running it.

    A point that cannot be assembled is left to its run, which records the error.
    """
    scn, path = local_scenario(task, fmu_data)
    try:
        worker_loop(scn, path)
    except (ValueError, TypeError, RuntimeError):
        release_worker_loop()


def local_scenario(task: Mapping[str, Any], fmu_data: bytes) -> tuple[Scenario, Path]:
    """The scenario of ``task`` with ``plant.fmu`` at this machine's copy of the shipped FMU, and that copy."""
    path = local_fmu(fmu_data, task["fmu_sha256"], task["fmu_name"])
    data = copy.deepcopy(dict(task["scenario"]))
    data["plant"]["fmu"] = str(path)
    return Scenario(data, task["source"]), path


def release_worker_loop() -> None:
    """Drop this thread's kept loop (the next point builds a new one)."""
    _WORKER_LOOP.kept = None


def run_point(task: Mapping[str, Any], fmu_data: bytes, keep: bool = False) -> dict[str, Any]:
    """Run one point of a sweep (on a worker) and return its row as plain data.

    Parameters
    ----------
    task : mapping
        ``run``, ``point``, ``values``, ``scenario`` (the scenario table),
        ``source``, ``fmu_sha256``, ``fmu_name``.
    fmu_data : bytes
        The plant FMU.
    keep : bool
        Also return the recorded table and the run's metadata (``--keep-runs``).

    Returns
    -------
    dict
        The row of ``sweep.csv`` (and ``_result``/``_meta`` when ``keep``).

    Raises
    ------
    OSError, MemoryError
        Environmental errors of this worker, raised so that Dask retries the
        run (on any worker); every other error of the run is returned as a
        failed row.
    ValueError
        The FMU bytes do not match their hash (a corrupted transfer; retried too).
    """
    from cosim.metrics import summarize
    from cosim.run import metric_spec, run_assembly

    row: dict[str, Any] = {"run": task["run"], "point": task["point"], **task["values"],
                           "worker": worker_label(), "error": ""}
    row.update(dict.fromkeys(METRICS))
    scn, path = local_scenario(task, fmu_data)
    try:
        asm = worker_loop(scn, path)
        label, stop = f"run {task['run']}", _Cancel()
        if _every_block_native(asm):
            result = run_assembly(asm, scn, label, show_progress=False, stop=stop)
        else:
            with _EXCLUSIVE:
                result = run_assembly(asm, scn, label, show_progress=False, stop=stop)
    except (OSError, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - a failing point is a result of the sweep, not a crash of it
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        return row
    if len(result.data) > 1:
        row.update(summarize(result.names, result.data, metric_spec(asm.meta, scn)))
    simulated = float(result.data[-1, 0] - result.data[0, 0]) if len(result.data) > 1 else 0.0
    row.update(simulated_time_s=simulated, wall_time_s=result.wall_time_s,
               real_time_factor=simulated / result.wall_time_s if result.wall_time_s > 0 else None)
    if result.completed:
        row["status"] = "ok"
    else:
        row.update(status="diverged" if result.steps >= 1 else "failed", error=result.message)
    row = {k: table_cell(v) for k, v in row.items()}
    if keep:
        row["_result"] = result
        row["_meta"] = asm.meta
    return row


def worker_label() -> str:
    """``host:pid`` of this worker process, ``host:pid/thread N`` on the N-th thread of a local cluster of threads."""
    label = f"{socket.gethostname()}:{os.getpid()}"
    prefix, _, index = threading.current_thread().name.rpartition("_")
    return f"{label}/thread {index}" if prefix == THREAD_PREFIX else label


def import_toolchain() -> None:
    """Run on every worker when the sweep connects: import what a run needs (the fork server's preload)."""
    import importlib

    from cosim.worker_server import PRELOAD

    for module in PRELOAD:
        importlib.import_module(module)
