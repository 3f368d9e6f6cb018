"""A multiprocessing context whose processes are forked from a fork server of its own.

:mod:`multiprocessing`'s ``forkserver`` start method forks every process from
a server process that imported a list of modules first, but it keeps one
server per process, shared by every user of the method (the sweep's workers
use it: :mod:`cosim.worker_server`). :class:`OwnForkServer` is the same start
method with a server of its own: its own list of modules, started and ended
with its owner, and no effect on that shared server. The figure workers
(:mod:`cosim.rendering`) use one: matplotlib is imported once, in the server,
instead of once in each worker (0.6-0.8 s of CPU per worker, measured).

The server is a fresh interpreter (not a fork of its owner) started with the
owner's environment and working directory. It should preload third-party
modules only: a child runs with its owner's ``sys.path`` (set after the fork),
and the toolchain's own modules imported then come from where its owner's do,
whatever the server's ``sys.path`` would have found.

A server may also run a warm-up (``warm_up``) before it serves: the figure
workers' server draws a figure, so that the workers inherit matplotlib's font
look-ups and mathtext's grammar instead of each making them. It runs as source code in the
server, not as a module: a module of the toolchain imported there would be the
children's, found on the server's ``sys.path``.

Import this module only where the method exists (``"forkserver" in
multiprocessing.get_all_start_methods()``; not on Windows).
"""

from __future__ import annotations

import io
import multiprocessing
import multiprocessing.context
import os
import signal
import types
from collections.abc import Callable, Sequence
from multiprocessing import forkserver, popen_forkserver, reduction, spawn, util
from multiprocessing.context import set_spawning_popen
from typing import Any


class OwnForkServer(multiprocessing.context.ForkServerContext):
    """The ``forkserver`` start method with a server of its own that imports ``preload`` first.

    Pass it as ``mp_context`` (e.g. to :class:`concurrent.futures.ProcessPoolExecutor`).
    :meth:`start` starts the server at once (it imports ``preload`` on its own while
    the caller goes on; a process asked for meanwhile waits for it); :meth:`stop` ends it.

    Parameters
    ----------
    preload : sequence of str
        The modules the server imports (third-party ones: see the module docstring).
    warm_up : callable, optional
        A function the server calls before it serves, whose effects (caches, loaded
        files) its children inherit. Its source is run there, not its module: a
        function of a module's top level that refers to no name of that module
        (it imports what it uses). An error in it is ignored: the server serves
        without; Ctrl-C does not end the server meanwhile (its owner ends it).
    """

    def __init__(self, preload: Sequence[str], warm_up: Callable[[], object] | None = None) -> None:
        if isinstance(preload, str) or not all(isinstance(m, str) for m in preload):
            raise TypeError(f"preload: expected a sequence of module names, got {preload!r}")
        self._server = _StoppableServer()
        modules = list(preload) if warm_up is None else _PreloadAndWarmUp(preload, _warm_up_code(warm_up))
        self._server.set_forkserver_preload(modules)

    def Process(self, *args: Any, **kwargs: Any) -> multiprocessing.process.BaseProcess:  # noqa: N802
        """A process (as ``multiprocessing.Process`` takes) forked from this context's server."""
        process = _ServerProcess(*args, **kwargs)
        process._fork_server = self._server
        return process

    def start(self) -> int:
        """Start the server unless it runs; its pid."""
        self._server.ensure_running()
        return self._server._forkserver_pid

    @property
    def server_pid(self) -> int | None:
        """The server's pid, None before :meth:`start` and after :meth:`stop`."""
        return self._server._forkserver_pid

    def stop(self) -> None:
        """End the server at once (killed: it may still be importing) and reap it; nothing when not running.

        Its children are not ended: the caller ends them first. A process asked for afterwards
        is refused (``OSError``), not forked from a new server.
        """
        self._server.stopped = True
        pid = self._server._forkserver_pid
        if pid is None:
            return
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self._server._stop()  # closes the pipe the server watches, reaps it, removes its socket


class _StoppableServer(forkserver.ForkServer):
    """multiprocessing's fork server, which would start again when asked for a process after its end: not this one."""

    stopped = False

    def ensure_running(self) -> None:
        if self.stopped:
            raise OSError("the fork server was stopped")
        super().ensure_running()


def _warm_up_code(warm_up: Callable[[], object]) -> str:
    """Python source that defines ``warm_up`` and calls it, ignoring its errors and Ctrl-C."""
    if (not isinstance(warm_up, types.FunctionType) or warm_up.__qualname__ != warm_up.__name__
            or warm_up.__name__ == "<lambda>" or warm_up.__closure__):
        raise TypeError(f"warm_up: expected a function of a module's top level, got {warm_up!r}")
    import inspect

    source = inspect.getsource(warm_up)
    code = (f"import signal as _signal\n_signal.signal(_signal.SIGINT, _signal.SIG_IGN)\n{source}\n"
            f"try:\n    {warm_up.__name__}()\nexcept Exception:\n    pass\n")
    compile(code, inspect.getsourcefile(warm_up) or "<warm_up>", "exec")  # a syntax error here, not in the server
    return code


class _PreloadAndWarmUp(list):
    """The server's modules (a list of names), and the warm-up it runs first.

    ``multiprocessing.forkserver`` starts the server with the command
    ``main(..., <repr of the preload list>, ...)``: this list's repr is an
    expression that runs the warm-up, then is the list of names (checked on
    Python 3.11-3.13, as the rest of this module).
    """

    def __init__(self, modules: Sequence[str], code: str) -> None:
        super().__init__(modules)
        self.code = code

    def __repr__(self) -> str:
        return f"(exec({self.code!r}, {{'__name__': '__warm_up__'}}), {list(self)!r})[1]"


class _ServerProcess(multiprocessing.process.BaseProcess):
    """A process started by its context's own fork server (``_fork_server``, not pickled into the child)."""

    _start_method = "forkserver"
    _fork_server: Any = None

    @staticmethod
    def _Popen(process_obj: _ServerProcess) -> _ServerPopen:  # noqa: N802 (multiprocessing's name)
        return _ServerPopen(process_obj, process_obj._fork_server)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state.pop("_fork_server", None)
        return state


class _ServerPopen(popen_forkserver.Popen):
    """``popen_forkserver.Popen`` asking ``server`` for the fork, not the process's one server."""

    def __init__(self, process_obj: _ServerProcess, server: Any) -> None:
        self._server = server
        super().__init__(process_obj)

    def _launch(self, process_obj: _ServerProcess) -> None:
        # What the base class does, but for the server: the child's preparation and its process object go
        # through a pipe to the forked child, whose pid (then its exit status) the server writes back.
        data = io.BytesIO()
        set_spawning_popen(self)
        try:
            reduction.dump(spawn.get_preparation_data(process_obj._name), data)
            reduction.dump(process_obj, data)
        finally:
            set_spawning_popen(None)
        self.sentinel, to_child = self._server.connect_to_new_process(self._fds)
        kept = os.dup(to_child)  # held until this object goes: the child's sign that its parent lives
        self.finalizer = util.Finalize(self, util.close_fds, (kept, self.sentinel))
        with open(to_child, "wb", closefd=True) as f:
            f.write(data.getbuffer())
        self.pid = forkserver.read_signed(self.sentinel)
