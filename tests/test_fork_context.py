"""A multiprocessing context with a fork server of its own (cosim.fork_context)."""

from __future__ import annotations

import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor

import pytest

pytestmark = pytest.mark.skipif("forkserver" not in multiprocessing.get_all_start_methods(),
                                reason="no fork server on this platform")

PRELOADED = "wave"  # imported by nothing here: in a child only when its server imported it


def _child_facts() -> tuple[int, bool, str]:
    import cosim

    return os.getppid(), PRELOADED in sys.modules, cosim.__file__


def test_processes_are_forked_from_the_own_server_after_its_imports():
    from multiprocessing import forkserver

    from cosim.fork_context import OwnForkServer

    shared_before = forkserver._forkserver._forkserver_pid
    context = OwnForkServer([PRELOADED])
    server = context.start()
    try:
        with ProcessPoolExecutor(2, mp_context=context) as pool:
            facts = [pool.submit(_child_facts).result(timeout=60) for _ in range(3)]
        import cosim

        for parent, preloaded, cosim_file in facts:
            assert parent == server  # forked by the server, not spawned by this process
            assert preloaded  # the server's import, inherited
            assert cosim_file == cosim.__file__  # the toolchain from where this process has it
        assert forkserver._forkserver._forkserver_pid == shared_before  # the process's own server untouched
    finally:
        context.stop()
    assert context.server_pid is None
    with pytest.raises(ChildProcessError):
        os.waitpid(server, os.WNOHANG)  # ended and reaped
    context.stop()  # a second stop does nothing


def test_a_stopped_server_forks_nothing_more():
    """Asked for a process after its end, the context refuses: multiprocessing's would start a new server."""
    from cosim.fork_context import OwnForkServer

    context = OwnForkServer([])
    context.start()
    context.stop()
    with pytest.raises(OSError, match="fork server was stopped"):
        context.start()
    pool = ProcessPoolExecutor(1, mp_context=context)
    try:
        with pytest.raises(OSError, match="fork server was stopped"):
            pool.submit(os.getpid)
    finally:
        pool.shutdown()
    assert context.server_pid is None


def test_preload_must_be_module_names():
    from cosim.fork_context import OwnForkServer

    with pytest.raises(TypeError, match="expected a sequence of module names"):
        OwnForkServer("numpy")
    with pytest.raises(TypeError, match="expected a sequence of module names"):
        OwnForkServer(["numpy", 3])


WARMED = "COSIM_TEST_WARMED_BY"  # set by _mark_warmed in the server: its children inherit the environment


def _mark_warmed() -> None:
    import os

    os.environ["COSIM_TEST_WARMED_BY"] = str(os.getpid())


def _fail_warming() -> None:
    raise RuntimeError("a warm-up that fails")


def _warmed_by() -> tuple[int, str | None]:
    return os.getppid(), os.environ.get(WARMED)


def test_the_warm_up_runs_in_the_server_before_it_forks():
    from cosim.fork_context import OwnForkServer

    assert WARMED not in os.environ
    context = OwnForkServer([PRELOADED], warm_up=_mark_warmed)
    server = context.start()
    try:
        with ProcessPoolExecutor(1, mp_context=context) as pool:
            parent, warmed_by = pool.submit(_warmed_by).result(timeout=60)
        assert parent == server and warmed_by == str(server)
    finally:
        context.stop()
    assert WARMED not in os.environ  # run there, not here


def test_a_failing_warm_up_leaves_the_server_serving():
    from cosim.fork_context import OwnForkServer

    context = OwnForkServer([PRELOADED], warm_up=_fail_warming)
    server = context.start()
    try:
        with ProcessPoolExecutor(1, mp_context=context) as pool:
            facts = pool.submit(_child_facts).result(timeout=60)
        assert facts[0] == server and facts[1]  # forked by the server, after its imports
    finally:
        context.stop()


def test_warm_up_must_be_a_function_of_a_modules_top_level():
    from cosim.fork_context import OwnForkServer

    def nested() -> None:
        pass

    for bad in (lambda: None, nested, print, "os.getpid"):
        with pytest.raises(TypeError, match="expected a function of a module's top level"):
            OwnForkServer([PRELOADED], warm_up=bad)
