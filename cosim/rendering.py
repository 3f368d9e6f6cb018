"""Which figures a run gets, and rendering them, on two processes where the machine has two cores.

:mod:`cosim.figures` draws one figure from saved results; this module plans
the figures of a run directory (a user's controller without ``e``/``de`` gets
no phase portraits, a conventional-only run no DSMC portrait, ...) and renders
them. Matplotlib draws on one core, so with a :class:`FigureWorker` (a second
process, started before the simulations so that its imports cost nothing on
the critical path) the animation and a share of the figures are rendered there
while this process renders the rest. Either way every figure is the same file:
the worker runs the same drawing code on the same rows.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

import numpy as np

from cosim.progress import PhaseTimer, shown_path, status_logger

_log = status_logger(__name__)

#: The rows of a run's results.csv, by run directory: ``{dir: (names, rows)}``.
Tables = Mapping[Path, tuple[list[str], np.ndarray]]

ANIMATION = "animation"


def _runs(directory: Path, tables: Tables):
    from cosim.figures import Results

    main = Results(directory, tables.get(directory))
    baseline_dir = directory / "conventional"
    base = None
    if main.meta.get("controller", "dsmc") != "conventional" and (baseline_dir / "results.csv").exists():
        base = Results(baseline_dir, tables.get(baseline_dir))
        base.meta = {**main.meta, **base.meta}
    return main, base


def figure_jobs(directory: Path, tables: Tables | None = None, with_animation: bool = True) -> list[str]:
    """The names of the figures :func:`render_job` renders for the run in ``directory``, in order."""
    from cosim.figures import _element
    from cosim.metrics import MASS_ESTIMATE

    main, base = _runs(Path(directory), tables or {})
    controller = main.meta.get("controller", "dsmc")
    j, i = _element(main.meta)
    jobs = []
    if main.has(f"controller.arm{j}.k[{i}]"):
        jobs.append("gain")
    # A user's controller (controller.type = "module:Class") need not publish e and de: no Figs. 9 and 11 then.
    has_errors = main.has(f"controller.arm{j}.e[{i}]") and main.has(f"controller.arm{j}.de[{i}]")
    if has_errors:
        jobs.append("errors")
    if controller == "conventional":
        jobs.append("phase_conventional_alone")
    else:
        if has_errors:
            jobs.append("phase_dsmc")
        if base is not None:
            jobs.append("phase_conventional")
    jobs += ["object_path", "forces"]
    if main.has(MASS_ESTIMATE):
        jobs.append("mass_estimate")
    if with_animation:
        jobs.append(ANIMATION)
    return jobs


def render_job(directory: Path, name: str, tables: Tables | None = None) -> Path:
    """Render the figure ``name`` (one of :func:`figure_jobs`) of the run in ``directory``; its path."""
    from cosim import figures as f

    directory = Path(directory)
    main, base = _runs(directory, tables or {})
    out = directory / "figures"
    j, i = f._element(main.meta)
    has_errors = main.has(f"controller.arm{j}.e[{i}]") and main.has(f"controller.arm{j}.de[{i}]")
    limits = f.phase_limits(main, base) if base is not None and has_errors else None
    if name == "gain":
        return f.fig_gain(main, out)
    if name == "errors":
        return f.fig_errors(main, out)
    if name == "phase_conventional_alone":
        return f.fig_phase(main, out, "conventional controller", "fig10_phase_conventional.png", 10)
    if name == "phase_dsmc":
        return f.fig_phase(main, out, "DSMC", "fig11_phase_dsmc.png", 11, limits)
    if name == "phase_conventional":
        return f.fig_phase(base, out, "conventional controller", "fig10_phase_conventional.png", 10, limits)
    if name == "object_path":
        return f.fig_object_path(main, out, base)
    if name == "forces":
        return f.fig_forces(main, out)
    if name == "mass_estimate":
        return f.fig_mass_estimate(main, out)
    if name == ANIMATION:
        _log.info("rendering %s ...", shown_path(directory / "animation.gif"))
        return f.animate(main, directory)
    raise ValueError(f"figure: expected one of the names of figure_jobs(), got {name!r}")


def _worker_init() -> None:
    # The parent handles SIGINT/SIGTERM (it ends the worker); a terminal's Ctrl-C reaches the whole group.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    import cosim.figures  # noqa: F401  (the imports, while the parent simulates)


def _ready() -> bool:
    return True


def usable_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class FigureWorker:
    """A second process that renders a share of a run's figures (see the module docstring).

    Start it early (:meth:`start`, which returns None on a one-core machine), pass
    it to :func:`render_all`, and :meth:`close` it (also on an interruption).
    """

    def __init__(self) -> None:
        self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_worker_init)
        self._warm: Future = self._pool.submit(_ready)

    @classmethod
    def start(cls) -> FigureWorker | None:
        return cls() if usable_cores() >= 2 else None

    def submit(self, directory: Path, names: Sequence[str], tables: Tables) -> list[Future]:
        return [self._pool.submit(render_job, directory, name, dict(tables)) for name in names]

    def close(self, wait: bool = True) -> None:
        """End the worker: when idle after its last figure (``wait``), or at once (an interruption, an error)."""
        processes = list((self._pool._processes or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            if wait:
                process.join(timeout=5.0)
            if process.is_alive():  # busy (it ignores SIGTERM: the parent decides)
                process.kill()
                process.join()


def render_all(directory: Path, with_animation: bool = True, tables: Tables | None = None,
               timer: PhaseTimer | None = None, worker: FigureWorker | None = None) -> list[Path]:
    """Render every figure of the run saved in ``directory`` into ``directory/figures`` (and the animation).

    ``tables`` maps a run directory (``directory``, ``directory/conventional``) to
    the rows of its ``results.csv`` when the caller holds them (else each file is
    read once here); ``timer`` gets the phase ``figures``; with ``worker``, the animation and
    about half of the rest are rendered in that process meanwhile.
    """
    from cosim.recorder import read_results_csv

    directory = Path(directory)
    timer = timer or PhaseTimer()
    with timer.phase("figures"):
        tables = dict(tables or {})
        for run in (directory, directory / "conventional"):  # read once, not once per figure
            if run not in tables and (run / "results.csv").is_file():
                tables[run] = read_results_csv(run)
        jobs = figure_jobs(directory, tables, with_animation)
        _log.info("rendering %d figures%s ...", len(jobs), " on 2 processes" if worker else "")
        if worker is None:
            return [render_job(directory, name, tables) for name in jobs]
        # The animation costs about two figures: the worker takes it and every third of the others.
        theirs = [n for n in jobs if n == ANIMATION] + [n for k, n in enumerate(jobs) if n != ANIMATION and k % 3 == 2]
        futures = dict(zip(theirs, worker.submit(directory, theirs, tables), strict=True))
        paths = {name: render_job(directory, name, tables) for name in jobs if name not in futures}
        for name, fut in futures.items():
            paths[name] = fut.result()
        return [paths[name] for name in jobs]
