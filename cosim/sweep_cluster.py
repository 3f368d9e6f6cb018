"""Where a sweep's points run: Dask's local threaded scheduler on threads of this process, or a Dask cluster.

Both engines offer the same few calls to :func:`cosim.sweep.run_sweep`:
``label``, ``prime(task, fmu_data)`` (each worker assembles the first point's
loop), ``run(plan, pending, keep_runs, retries, on_row)`` (``on_row(point, row)``
in the calling thread as each run finishes, in the order they finish) and
``close()``.

* :class:`LocalThreads`: the workers are threads of this process, run by Dask's
  local threaded scheduler (``dask.threaded``) on a thread pool of the sweep's own.
  The master's loop in C releases the GIL, so the threads run their points in
  parallel. No process is started and Dask's ``distributed`` is not imported (that
  import and its in-process cluster took 0.4-0.5 s of a sweep's start-up, measured).
  A thread cannot be killed: a cancelled sweep ends each thread's run at its next
  chunk (:func:`cosim.sweep_worker.cancel_thread_runs`).
* :class:`DaskCluster`: a ``distributed`` client on an existing scheduler, or on an
  embedded local cluster of worker processes forked from a server that has
  imported the toolchain (:mod:`cosim.worker_server`).
"""

from __future__ import annotations

import functools
import os
import sys
import threading
import uuid
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from cosim import sweep_worker
from cosim.sweep_plan import Point, SweepError, SweepPlan
from cosim.sweep_table import METRICS
from cosim.sweep_worker import fmu_payload, import_toolchain, point_task, prime_worker, run_point

#: Seconds ``--scheduler`` waits for the scheduler (and for ``--workers`` workers) by default.
CONNECT_TIMEOUT_S = 10.0
#: How a local cluster runs its workers: ``auto`` (threads when the first point's loop runs in C), or either.
LOCAL_WORKERS = ("auto", "threads", "processes")
#: One BLAS/OpenMP thread per worker process (a worker runs one task at a time): Dask's own defaults.
_THREAD_CAPS = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
#: The interpreter's switch interval (s) while a local sweep's threads run their points (see LocalThreads.run).
SWITCH_INTERVAL_S = 5e-4
#: Seconds a worker thread waits for the others to start when the loops are primed.
_PRIME_TIMEOUT_S = 120.0

OnRow = Callable[[Point, dict[str, Any]], None]


class SchedulerUnreachable(OSError):
    """The ``--scheduler`` did not answer within the connect timeout."""


class LocalThreads:
    """``workers`` threads of this process that run the points with Dask's local threaded scheduler."""

    kind = "threads"

    def __init__(self, workers: int) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise SweepError(f"workers: expected an integer >= 1, got {workers!r}")
        self.workers = workers
        self.label = f"local cluster of {workers} worker threads"
        # Dask's scheduler imported here, in the cluster's start-up (0.13-0.16 s, measured), as the
        # distributed engine imports distributed in its own
        import dask.threaded  # noqa: F401

        sweep_worker.allow_thread_runs()
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix=sweep_worker.THREAD_PREFIX)

    def prime(self, task: dict[str, Any], fmu_data: bytes) -> None:
        """Assemble ``task``'s loop in every thread of the pool (the barrier puts one task on each)."""
        barrier = threading.Barrier(self.workers, timeout=_PRIME_TIMEOUT_S)
        futures = [self._pool.submit(_prime_after, barrier, task, fmu_data) for _ in range(self.workers)]
        for fut in futures:
            fut.result()

    def run(self, plan: SweepPlan, pending: Sequence[Point], keep_runs: bool, retries: int, on_row: OnRow) -> None:
        """Run ``pending`` on the threads; ``on_row`` gets each row here as its run finishes."""
        import dask.threaded

        # Dask orders independent tasks by their keys, the greatest first: the first point gets the greatest key,
        # so that the points run in their order (as the distributed engine's priorities ask for).
        keys = [f"tentacle-run-{len(pending) - 1 - i:06d}" for i in range(len(pending))]
        by_key = dict(zip(keys, pending, strict=True))
        # A task is a callable alone: its task data is not a graph of Dask's to look into.
        graph = {key: (functools.partial(run_point_retrying, point_task(plan, p), plan.plants[p.plant].data,
                                         keep_runs, retries),)
                 for key, p in by_key.items()}

        def finished(key: str, result: Any, dsk: Any, state: Any, worker_id: Any) -> None:
            p = by_key[key]
            on_row(p, collect(result, p))  # a kept run's table leaves the row there (the scheduler keeps it)

        # A thread back from a chunk of its loop in C waits for the GIL while the other runs Python (the metrics of
        # its point, 30-40 ms), up to the interpreter's switch interval: 0.5 ms instead of 5 while the points run
        # (8-point sweep, 10 interleaved pairs: 1.24 s instead of 1.34 s, a point 0.178 s instead of 0.204 s).
        previous = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        try:
            dask.threaded.get(graph, keys, pool=self._pool, callbacks=[(None, None, None, finished, None)])
        finally:
            sys.setswitchinterval(previous)

    def close(self) -> None:
        """End the threads' runs within a chunk and wait for the threads."""
        sweep_worker.cancel_thread_runs()
        try:
            self._pool.shutdown(wait=True, cancel_futures=True)
        finally:
            sweep_worker.withdraw_offer()
            sweep_worker.allow_thread_runs()


def _prime_after(barrier: threading.Barrier, task: dict[str, Any], fmu_data: bytes) -> None:
    barrier.wait()  # every thread of the pool holds one of these tasks: each primes its own loop
    prime_worker(task, fmu_data)


def run_point_retrying(task: dict[str, Any], fmu_data: bytes, keep: bool, retries: int) -> Any:
    """:func:`cosim.sweep_worker.run_point` on a worker thread, run again up to ``retries`` times on an
    environmental error (``OSError``, ``MemoryError``), as Dask retries a task; the last such error is
    returned (:func:`collect` makes it a failed row)."""
    error: BaseException | None = None
    for _ in range(retries + 1):
        try:
            return run_point(task, fmu_data, keep)
        except (OSError, MemoryError) as exc:
            sweep_worker.release_worker_loop()  # the next attempt builds its loop anew
            error = exc
    return error


class DaskCluster:
    """A Dask ``distributed`` client on an existing scheduler, or on an embedded local cluster of processes."""

    kind = "processes"

    def __init__(self, scheduler: str | None, workers: int | None, timeout: float = CONNECT_TIMEOUT_S) -> None:
        import logging

        from distributed import Client, LocalCluster

        self.cluster = None
        if scheduler:
            self.kind = "remote"
            try:
                self.client = Client(scheduler, timeout=timeout)
            except OSError as exc:  # distributed: "Timed out trying to connect to ... after N s"
                raise SchedulerUnreachable(f"--scheduler {scheduler}: cannot connect within {timeout:g} s ({exc}); "
                                           "check the address, or use --connect-timeout") from None
            try:
                if workers:
                    self.client.wait_for_workers(workers, timeout=timeout)
                self.label = f"{scheduler} ({len(self.client.scheduler_info()['workers'])} workers)"
            except BaseException:
                self.client.close()
                raise
        else:
            import dask

            from cosim import worker_server

            n = workers or os.cpu_count() or 1
            # No statistical profiler in the workers: it samples the running task's stack every 10 ms,
            # which slows a pure-Python loop like ours (measured 10-30 % of a run's CPU time).
            # And fewer wake-ups of a worker's event loop while a run holds the GIL: its tick (20 ms), memory
            # monitor (100 ms) and system monitor (500 ms) each take the GIL from the run; at 1-2 s an 8-point
            # sweep on 2 workers took 5-7 % less time (measured; the memory limit is then enforced within 2 s).
            settings: dict[str, Any] = {"distributed.worker.profile.enabled": False,
                                        "distributed.admin.tick.interval": "1s",
                                        "distributed.worker.memory.monitor-interval": "2s",
                                        "distributed.admin.system-monitor.interval": "2s"}
            environ = worker_environment()
            # Workers forked from a server that has imported the toolchain (cosim.worker_server): 0.15-0.2 s
            # of CPU each instead of about 1 s for a spawned interpreter's imports (measured).
            settings.update({"distributed.worker.multiprocessing-method": worker_server.start(environ),
                             "distributed.nanny.pre-spawn-environ": environ})
            options: dict[str, Any] = {"n_workers": n, "threads_per_worker": 1, "dashboard_address": None,
                                       "silence_logs": logging.ERROR, "processes": True, "host": "127.0.0.1"}
            self.label = f"local cluster of {n} worker processes"
            # The worker processes start with SIGINT ignored (see worker_server.sigint_ignored).
            with dask.config.set(settings), worker_server.sigint_ignored(), warnings.catch_warnings():
                # The in-process scheduler's HTTP server falls back to another port when 8787 is taken
                # (another cluster on this machine) and warns; the sweep does not use that server.
                warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
                self.cluster = LocalCluster(**options)
            try:
                self.client = Client(self.cluster)
            except BaseException:
                self.cluster.close()
                raise
        # Import the toolchain in the workers now, not in their first run (part of the start-up);
        # a worker without it installed is an error here, before anything runs.
        try:
            self.client.run(import_toolchain)
        except ImportError as exc:
            self.close()
            raise SweepError(f"--scheduler {scheduler}: a worker cannot import the toolchain ({exc}); "
                             "install tentacle-cosim on the workers") from exc
        except BaseException:
            self.close()
            raise

    def prime(self, task: dict[str, Any], fmu_data: bytes) -> None:
        """Assemble ``task``'s loop on every worker, in the thread that runs its tasks (part of the start-up)."""
        token = uuid.uuid4().hex[:8]
        futures = [self.client.submit(prime_worker, task, fmu_data, workers=[address], allow_other_workers=False,
                                      pure=False, key=f"tentacle-prime-{i}-{token}")
                   for i, address in enumerate(self.client.scheduler_info()["workers"])]
        self.client.gather(futures)

    def run(self, plan: SweepPlan, pending: Sequence[Point], keep_runs: bool, retries: int, on_row: OnRow) -> None:
        """Submit ``pending`` and give each row to ``on_row`` as it comes."""
        from distributed import as_completed

        token = uuid.uuid4().hex[:8]
        futures = []
        try:
            payloads = {sha: self.client.submit(fmu_payload, p.data, key=f"tentacle-fmu-{sha[:16]}-{token}",
                                                pure=False)
                        for sha, p in plan.plants.items()}
            for i, p in enumerate(pending):
                futures.append(self.client.submit(run_point, point_task(plan, p), payloads[p.plant], keep_runs,
                                                  retries=retries, key=f"tentacle-run-{p.run}-{p.point[:12]}-{token}",
                                                  pure=False, priority=len(pending) - i))  # in run order
            key_to_point = {f.key: p for f, p in zip(futures, pending, strict=True)}
            # with_results: each result is fetched on its own, so a run rescheduled after a lost
            # worker does not hold back the rows of the runs that finish meanwhile.
            for fut, result in as_completed(futures, with_results=True, raise_errors=False):
                p = key_to_point[fut.key]
                on_row(p, collect(result, p))
                fut.release()
        except BaseException:
            for f in futures:
                f.cancel()
            raise

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def collect(result: Any, p: Point) -> dict[str, Any]:
    """The row of a finished run; a task that erred, or was lost or cancelled, becomes a failed row."""
    if isinstance(result, dict):
        return result
    if isinstance(result, tuple) and len(result) == 3 and isinstance(result[1], BaseException):
        result = result[1]  # (type, exception, traceback) of a task that raised
    text = f"{type(result).__name__}: {result}" if isinstance(result, BaseException) else repr(result)
    if isinstance(result, BaseException) and type(result).__name__ == "CancelledError":
        text = f"{text} (the scheduler lost or cancelled the run)"
    return {"run": p.run, "point": p.point, **p.values, **dict.fromkeys(METRICS), "worker": "",
            "status": "failed", "error": text}


def worker_environment() -> dict[str, str]:
    """Environment variables of the local cluster's worker processes, set before they start.

    Dask's ``distributed.nanny.pre-spawn-environ`` (one BLAS/OpenMP thread per
    worker, and what the user's Dask configuration adds or overrides) without its
    ``MALLOC_TRIM_THRESHOLD_ = 64 KiB``: glibc then hands every freed block above
    64 KiB back to the system, and each step's and each metric's temporaries fault
    their pages in again: a point cost 0.9-1.2 s of CPU in a worker instead of
    0.55-0.8 s (measured). Read without importing ``distributed`` (0.3 s), so that
    the sweep command starts the workers' fork server at once.
    """
    import dask

    configured = dask.config.get("distributed.nanny.pre-spawn-environ", default=None) or {}
    return {k: str(v) for k, v in {**_THREAD_CAPS, **configured}.items() if k != "MALLOC_TRIM_THRESHOLD_"}


def open_cluster(scheduler: str | None, workers: int | None, timeout: float, kind: str) -> LocalThreads | DaskCluster:
    """The engine of a sweep: ``kind`` ``"threads"`` (local), ``"processes"`` (local) or any with ``scheduler``."""
    if scheduler or kind == "processes":
        return DaskCluster(scheduler, workers, timeout)
    if kind != "threads":
        raise SweepError(f"local_workers: expected 'threads' or 'processes' here, got {kind!r}")
    return LocalThreads(workers or os.cpu_count() or 1)


__all__ = ["CONNECT_TIMEOUT_S", "LOCAL_WORKERS", "DaskCluster", "LocalThreads", "SchedulerUnreachable", "collect",
           "open_cluster", "run_point_retrying", "worker_environment"]
