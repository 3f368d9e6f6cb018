"""The fork server of local sweep workers (cosim.worker_server): started once, current, and clean."""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from multiprocessing import forkserver

import pytest

from cosim import worker_server

pytestmark = pytest.mark.skipif(not worker_server.available(), reason="no fork server on this platform")


def _server_pid() -> int | None:
    return forkserver._forkserver._forkserver_pid


def _child_view(name: str) -> tuple[str | None, bool, list[str]]:
    """In a worker: an environment variable, whether SIGINT is ignored, which preloaded modules are there."""
    return (os.environ.get(name), signal.getsignal(signal.SIGINT) is signal.SIG_IGN,
            [m for m in worker_server.PRELOAD if m in sys.modules])


def _in_worker(name: str) -> tuple[str | None, bool, list[str]]:
    ctx = multiprocessing.get_context("forkserver")
    with ctx.Pool(1) as pool:
        return pool.apply(_child_view, (name,))


@pytest.fixture
def fresh_server(monkeypatch):
    """A server started anew for the test (its stamp differs from the running one's), replaced afterwards."""
    monkeypatch.setattr(worker_server, "source_stamp", lambda root=None: f"test-{os.getpid()}-{id(monkeypatch)}")
    yield
    monkeypatch.undo()
    worker_server.start({})  # the real stamp again: the next sweep gets a server of the current sources


def test_the_server_starts_once_and_its_workers_have_the_toolchain_the_environment_and_no_sigint(fresh_server):
    name = "TENTACLE_COSIM_TEST_WORKER_ENV"
    assert name not in os.environ
    assert worker_server.start({name: "42"}) == "forkserver"
    pid = _server_pid()
    assert worker_server.start({name: "other"}) == "forkserver"
    assert _server_pid() == pid  # current: kept, not restarted
    assert name not in os.environ  # the variable was set for the server only
    value, sigint_ignored, loaded = _in_worker(name)
    assert value == "42"
    assert sigint_ignored  # Ctrl-C on the process group reaches only the client
    assert set(loaded) == set(worker_server.PRELOAD)  # imported in the server, before the fork


def test_a_server_of_other_sources_is_replaced(fresh_server, monkeypatch):
    worker_server.start({})
    old = _server_pid()
    monkeypatch.setattr(worker_server, "source_stamp", lambda root=None: "edited sources")
    assert worker_server.start({}) == "forkserver"
    new = _server_pid()
    assert new != old
    with pytest.raises(ChildProcessError):  # the stale server was stopped and reaped
        os.waitpid(old, os.WNOHANG)


def test_a_stale_server_that_cannot_be_stopped_gives_spawned_workers(fresh_server, monkeypatch):
    worker_server.start({})
    monkeypatch.setattr(worker_server, "source_stamp", lambda root=None: "edited again")
    monkeypatch.delattr(type(forkserver._forkserver), "_stop")
    assert worker_server.start({}) == "spawn"


def test_source_stamp_follows_the_sources(tmp_path):
    src = tmp_path / "cosim" / "a.py"
    src.parent.mkdir()
    src.write_text("x = 1\n")
    first = worker_server.source_stamp(tmp_path)
    assert worker_server.source_stamp(tmp_path) == first
    os.utime(src, ns=(src.stat().st_atime_ns, src.stat().st_mtime_ns + 1_000_000))
    assert worker_server.source_stamp(tmp_path) != first
    (tmp_path / "controllers").mkdir()
    second = worker_server.source_stamp(tmp_path)
    (tmp_path / "controllers" / "b.py").write_text("")
    assert worker_server.source_stamp(tmp_path) != second


def test_worker_environment_caps_threads_without_importing_distributed_and_keeps_the_users_settings():
    """Read before the server starts, so it must not pay for importing distributed; Dask's defaults and the
    user's Dask configuration give the same result as with distributed imported, minus the malloc trim."""
    import subprocess

    code = ("import sys, dask\n"
            "from cosim.sweep_cluster import worker_environment\n"
            "before = worker_environment(); assert 'distributed' not in sys.modules, 'distributed imported'\n"
            "import distributed\n"
            "assert worker_environment() == before, (worker_environment(), before)\n"
            "with dask.config.set({'distributed.nanny.pre-spawn-environ.OMP_NUM_THREADS': 3,\n"
            "                      'distributed.nanny.pre-spawn-environ.MY_VAR': 'x'}):\n"
            "    env = worker_environment()\n"
            "print(sorted(before.items()), sorted(env.items()))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    before, env = proc.stdout.strip().split("] [")
    assert before == "[('MKL_NUM_THREADS', '1'), ('OMP_NUM_THREADS', '1'), ('OPENBLAS_NUM_THREADS', '1')"
    assert env == "('MKL_NUM_THREADS', '1'), ('MY_VAR', 'x'), ('OMP_NUM_THREADS', '3'), ('OPENBLAS_NUM_THREADS', '1')]"
