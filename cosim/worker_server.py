"""How local sweep workers start: forked from a server process that has imported the toolchain.

A spawned worker process starts a new interpreter and imports Dask, NumPy,
CasADi, fmpy and the toolchain itself: about 1 s of CPU per worker, paid by
every worker of every sweep. With the ``forkserver`` start method of
:mod:`multiprocessing`, one server process imports them once (see
:data:`PRELOAD`) and every worker is a fork of it: 0.15-0.2 s of CPU per
worker with Dask's own start-up after the fork (measured). The server is a
fresh interpreter, not a fork of the client: no thread or lock of the client
(Dask's event loop, the progress bar) is inherited.

:func:`start` starts the server if it is not running; the ``sweep`` command
calls it first, so the server's imports overlap the planning of the sweep, and
the local cluster calls it again when it starts its workers. The server lives
until this process exits (it watches a pipe to it), and later sweeps of this
process reuse it, unless the toolchain's sources changed since it started
(edited in a live session): then it is restarted, so workers never run stale
code. Where the method does not exist (Windows), the workers are spawned.
"""

from __future__ import annotations

import contextlib
import hashlib
import multiprocessing
import os
from collections.abc import Iterator, Mapping
from pathlib import Path

#: Modules the server imports before it forks any worker: what a sweep worker runs (every worker, local or
#: remote, imports them when the sweep connects: cosim.sweep_worker.import_toolchain).
PRELOAD = ("distributed", "numpy", "casadi", "fmpy", "controllers.dsmc", "controllers.force_solvers",
           "controllers.force_distribution", "controllers.trajectory", "cosim.metrics", "cosim.assembly", "cosim.run",
           "cosim.sweep_worker")

#: The toolchain's packages, whose sources decide whether a running server is current.
_PACKAGES = ("cosim", "controllers", "fmu_plant")

#: The source stamp of the server this process started, if any (see :func:`start`).
_RUNNING: list[str] = []


def source_stamp(root: Path | None = None) -> str:
    """A hash of the paths, sizes and modification times of the toolchain's Python sources.

    ``root`` is the directory that holds the packages (default: this toolchain's).
    """
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent.parent if root is None else Path(root)
    for package in _PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            st = path.stat()
            h.update(f"{path}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def available() -> bool:
    """Whether this platform has the ``forkserver`` start method."""
    return "forkserver" in multiprocessing.get_all_start_methods()


def start(environ: Mapping[str, str]) -> str:
    """Start the fork server of sweep workers unless a current one runs; return the start method to use.

    Parameters
    ----------
    environ : mapping
        Environment variables the server (and so every worker) starts with, on
        top of this process's (e.g. ``OMP_NUM_THREADS``, which must be set before
        NumPy is imported).

    Returns
    -------
    str
        ``"forkserver"``, or ``"spawn"`` where the platform has no fork server or
        a stale one cannot be stopped.
    """
    if not available():
        return "spawn"
    from multiprocessing import forkserver

    server = forkserver._forkserver  # the process's one server, as multiprocessing itself uses it
    stamp = source_stamp()
    if _RUNNING and _RUNNING[0] != stamp:
        stop = getattr(server, "_stop", None)
        if stop is None:  # no way to replace the stale server on this Python: spawn fresh workers
            return "spawn"
        stop()
        _RUNNING.clear()
    # Dask sets its own preload list once, the first time it asks for a fork-server context; a server
    # already running keeps ours.
    server.set_forkserver_preload(list(PRELOAD))
    with _environment(environ), sigint_ignored():
        server.ensure_running()  # returns at once: the server imports PRELOAD on its own core
    _RUNNING[:] = [stamp]
    return "forkserver"


@contextlib.contextmanager
def _environment(environ: Mapping[str, str]) -> Iterator[None]:
    """Set ``environ`` in ``os.environ`` for this block (the server process inherits it)."""
    saved = {k: os.environ.get(k) for k in environ}
    os.environ.update(environ)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT in this block (main thread only; elsewhere nothing changes).

    A process started meanwhile inherits the ignored SIGINT, and Python keeps it
    ignored: Ctrl-C reaches the whole process group, and only the client handles
    it (it cancels the runs, then closes the cluster). The fork server's children
    restore the disposition the server started with.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
