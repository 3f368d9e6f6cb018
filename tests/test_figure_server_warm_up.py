"""The figure workers' fork server draws a figure before it forks them (cosim.rendering.warm_up_figure_server)."""

from __future__ import annotations

import inspect
import multiprocessing
import sys

import pytest


def _parser_built() -> bool:
    """Whether mathtext's grammar (built at a process's first formula, 0.05 s) is there."""
    import matplotlib.mathtext

    return matplotlib.mathtext.MathTextParser._parser is not None


@pytest.mark.skipif("forkserver" not in multiprocessing.get_all_start_methods() or sys.version_info >= (3, 14),
                    reason="the figure workers are spawned here: no server to warm")
def test_the_workers_inherit_what_the_warm_up_drew():
    from cosim.rendering import FigureWorker

    worker = FigureWorker(2)
    try:
        built = [f.result(timeout=120) for f in [worker._pool.submit(_parser_built) for _ in range(2)]]
    finally:
        worker.close()
    assert built == [True, True]


def test_spawned_workers_go_without_the_warm_up(monkeypatch):
    from cosim.rendering import FigureWorker

    monkeypatch.setattr(multiprocessing, "get_all_start_methods", lambda: ["fork", "spawn"])
    worker = FigureWorker(1)
    try:
        assert worker._server is None
        built = worker._pool.submit(_parser_built).result(timeout=120)
    finally:
        worker.close()
    assert not built  # nothing drew there before


def test_the_warm_up_is_self_contained_and_leaves_nothing_behind():
    import matplotlib
    import matplotlib.pyplot as plt

    from cosim.rendering import warm_up_figure_server

    before = (plt.get_fignums(), dict(matplotlib.rcParams))
    namespace: dict = {"__name__": "elsewhere"}
    exec(inspect.getsource(warm_up_figure_server), namespace)  # as the server runs it: no name of its module
    namespace["warm_up_figure_server"]()
    assert (plt.get_fignums(), dict(matplotlib.rcParams)) == before
