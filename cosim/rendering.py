"""Which figures a run gets, and rendering them on worker processes where the machine has two cores.

:mod:`cosim.figures` draws one figure from saved results; this module plans
the figures of a run directory (a user's controller without ``e``/``de`` gets
no phase portraits, a conventional-only run no DSMC portrait, ...) and renders
them. Matplotlib draws on one core, so a :class:`FigureWorker` of two processes
renders them, forked from a server that imports matplotlib once for both and
draws a figure (:mod:`cosim.fork_context`, :func:`warm_up_figure_server`),
started before the simulations so that this work is off the critical path; the
processes are forked as soon as the server is ready. They draw the figures of
the main run alone (and the animation) while the baseline still runs
(:func:`start_ready`), the rest once it is saved (:func:`render_all`); the
caller never imports matplotlib. Without a worker (one
core, or a caller that does not ask) this process renders them all. Either way
every figure is the same file: the workers run the same drawing code on the same rows."""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import queue
import signal
import sys
import tempfile
import threading
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING

from cosim.progress import PhaseTimer, shown_path, status_logger

if TYPE_CHECKING:
    import numpy as np

_log = status_logger(__name__)

#: The rows of a run's results.csv, by run directory: ``{dir: (names, rows)}``.
Tables = Mapping[Path, tuple[list[str], "np.ndarray"]]  # numpy imported where used: a CLI starts workers first

ANIMATION = "animation"


#: The figures drawn from the main run alone (no baseline): rendered while the baseline runs (:func:`start_ready`).
MAIN_RUN_ONLY = frozenset({"gain", "errors", "forces", "mass_estimate", ANIMATION})

#: The figures that take longest to draw, longest first (measured on the default run: the animation 0.4 s of
#: CPU, Fig. 12 0.3 s, the forces 0.25 s, every other 0.15-0.25 s): a batch of jobs starts with them, so
#: that the last one to end on either worker is a short one, and Figs. 10 and 11 (the same formulas) follow
#: each other.
LONGEST_FIRST = (ANIMATION, "object_path", "forces")


def _runs(directory: Path, tables: Tables, with_baseline: bool = True):
    from cosim.saved_run import Results

    main = Results(directory, tables.get(directory))
    baseline_dir = directory / "conventional"
    base = None
    if (with_baseline and main.meta.get("controller", "dsmc") != "conventional"
            and (baseline_dir in tables or (baseline_dir / "results.csv").exists())):
        base = Results(baseline_dir, tables.get(baseline_dir))
        base.meta = {**main.meta, **base.meta}
    return main, base


def figure_jobs(directory: Path, tables: Tables | None = None, with_animation: bool = True) -> list[str]:
    """The names of the figures :func:`render_job` renders for the run in ``directory``, in order."""
    from cosim.metrics import MASS_ESTIMATE
    from cosim.saved_run import followed_element

    main, base = _runs(Path(directory), tables or {})
    controller = main.meta.get("controller", "dsmc")
    j, i = followed_element(main.meta)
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
    """Render the figure ``name`` (one of :func:`figure_jobs`) of the run in ``directory``; its path.

    A figure of :data:`MAIN_RUN_ONLY` does not read the baseline (which may still be running).
    """
    from cosim import figures as f
    from cosim.saved_run import followed_element

    directory = Path(directory)
    main, base = _runs(directory, tables or {}, with_baseline=name not in MAIN_RUN_ONLY)
    out = directory / "figures"
    out.mkdir(exist_ok=True)  # not its parents: a run directory removed meanwhile is an error, not made again
    j, i = followed_element(main.meta)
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
        from cosim.animation import animate

        return animate(main, directory)
    raise ValueError(f"figure: expected one of the names of figure_jobs(), got {name!r}")


def _worker_init(parent: int) -> None:
    # The parent handles SIGINT/SIGTERM (it ends the worker); a terminal's Ctrl-C reaches the whole group.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _die_with(parent)
    import cosim.figures  # noqa: F401  (the imports, while the parent simulates)


def _die_with(parent: int) -> None:
    """End this worker when ``parent`` dies (Linux): a killed CLI leaves no worker drawing into a removed run.

    The kernel kills it when its own parent dies. Forked by a fork server
    (:mod:`cosim.fork_context`), its parent is that server, which outlives ``parent``
    while any child of it lives: a thread of this worker waits for ``parent`` to end
    then, and ends the worker. Elsewhere the worker lives until its current figure is done.
    """
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c") if sys.platform.startswith("linux") else None
    if name is None:
        return
    pr_set_pdeathsig = 1
    ctypes.CDLL(name, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:  # forked by a server, or the parent died before the request took effect
        _watch(parent)


def _watch(parent: int) -> None:
    """End this process (at once, as SIGKILL would) when the process ``parent`` ends."""
    import select
    import threading

    try:
        handle = os.pidfd_open(parent)
    except ProcessLookupError:  # ended already
        os._exit(1)
    except OSError:  # pragma: no cover - a kernel before 5.3: the worker ends when its figure is done
        return

    def wait() -> None:
        select.select([handle], [], [])
        os._exit(1)

    threading.Thread(target=wait, name=f"watch-{parent}", daemon=True).start()


#: What the fork server of the figure workers imports: the costly third-party part of what a figure needs
#: (0.6-0.8 s of CPU, measured), not the toolchain's own modules (see cosim.fork_context). Not pyplot: the figures
#: are drawn without it (0.19 s of the server's imports, measured).
SERVER_PRELOAD = ("numpy", "matplotlib", "matplotlib.ticker", "matplotlib.backends.backend_agg",
                  "matplotlib.figure", "PIL.Image", "PIL.PngImagePlugin", "PIL.GifImagePlugin",
                  "concurrent.futures.process")


def warm_up_figure_server() -> None:
    """Draw and encode, to memory, a figure with what :mod:`cosim.figures` draws: in the workers' fork server.

    The workers forked from it then inherit what a process's first figure
    loads (0.1-0.15 s of CPU per worker, measured): the font look-ups at the
    figures' sizes, mathtext's grammar, the modules drawing imports on first use,
    Pillow's PNG and GIF encoders (matplotlib reopens its font files in a forked
    child, and a formula parsed here is not a worker's: their parsers differ). Self-contained
    (run as source in the server, see :class:`cosim.fork_context.OwnForkServer`):
    it imports what it uses and leaves no figure or setting behind.
    """
    import io

    import matplotlib
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image, PngImagePlugin

    # one of each: the text sizes, mathtext's symbols, a log axis, legends, boxed labels (not more: each formula
    # or tick costs the server as much as a worker, and only what a process loads once is inherited)
    fig = Figure(figsize=(4.0, 3.0))
    FigureCanvasAgg(fig)
    with matplotlib.rc_context({"axes.titley": 1.0}):
        ax = fig.subplots()
    t = np.linspace(0.0, 1.0, 50)
    ax.plot(t, np.logspace(-2.0, 0.0, t.size), lw=1.2, drawstyle="steps-post", label=r"$s^* = \dot e + \sigma e$")
    ax.plot(t[0], 0.1, "o", color="tab:green", label="start")
    ax.plot(t, t + 0.01, "k--", lw=1)
    ax.plot([0.5], [0.5], "s", ms=9, color="0.2")
    ax.axhline(0.5, color="tab:red", ls=":", lw=1)
    ax.axvspan(0.0, 0.1, color="0.85", zorder=0)
    ax.annotate("arm 1 base", (0.5, 0.5), xytext=(0, -11), textcoords="offset points", ha="center", va="top",
                fontsize=8, bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1})
    ax.set_yscale("log")
    ax.set_xlabel(r"$\dot e_5^1$ [mrad]")
    ax.set_title("t = 0.00 s", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="best")
    fig.legend(["x"], fontsize=8, loc="lower center")
    fig.suptitle("Fig. 8", fontsize=11)
    fig.set_dpi(110)  # cosim.figures.PNG_DPI
    fig.canvas.draw()
    rgb = np.ascontiguousarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", "warm-up")
    image = Image.fromarray(rgb)
    image.save(io.BytesIO(), format="png", dpi=(110, 110), pnginfo=info, compress_level=3)
    palette = image.crop((0, 0, 32, 32)).quantize(colors=126, method=Image.Quantize.MEDIANCUT).getpalette()
    frame = Image.fromarray(np.zeros((8, 8), dtype=np.uint8), mode="P")
    frame.putpalette(palette)
    frame.save(io.BytesIO(), format="GIF", save_all=True, append_images=[frame.copy()], duration=83, loop=0,
               optimize=False, transparency=1)


def _ready() -> bool:
    return True


def usable_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class FigureWorker:
    """Processes that render a run's figures (see the module docstring).

    Start it early (:meth:`start`, which returns None on a one-core machine), pass
    it to :func:`render_all`, and :meth:`close` it (also on an interruption).
    Given to :func:`render_all`, it renders every figure (the caller never imports matplotlib).
    """

    def __init__(self, processes: int = 1) -> None:
        if not isinstance(processes, int) or processes < 1:
            raise ValueError(f"processes: expected an integer >= 1, got {processes!r}")
        self.processes = processes
        self._server = None
        if "forkserver" in multiprocessing.get_all_start_methods() and sys.version_info < (3, 14):
            # cosim.fork_context reuses multiprocessing's launch code, checked on Python 3.11-3.13: a later
            # Python spawns its workers until it is checked there too.
            from cosim.fork_context import OwnForkServer

            # The server imports matplotlib and draws a figure once while the caller goes on.
            self._server = OwnForkServer(SERVER_PRELOAD, warm_up=warm_up_figure_server)
            self._server.start()
            context = self._server
        else:  # pragma: no cover - Windows, Python 3.14+: spawned, each importing everything, all started now
            context = multiprocessing.get_context("spawn")
        self._pool = ProcessPoolExecutor(processes, mp_context=context, initializer=_worker_init,
                                         initargs=(os.getpid(),))
        self._submitted: list[Future] = []
        self._closed = False
        self._dir: tempfile.TemporaryDirectory | None = None  # the rows of the tables the jobs read
        self._files: dict[int, tuple[np.ndarray, str]] = {}
        # Only the dispatcher thread calls the pool's submit, which forks a process (from the server, once it has
        # imported matplotlib) when no idle one is there: it starts the processes at once, and they do their own
        # imports while the caller simulates (forked at the first figure, they began drawing 0.15-0.2 s after it
        # was asked for, measured); the caller's submit never waits for the server.
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()  # (arguments of _render_shared, its future); None ends
        self._lock = threading.Lock()
        self._broken: BaseException | None = None  # why the dispatcher ended early
        self._started = threading.Event()  # every process is forked
        self._dispatcher = threading.Thread(target=self._dispatch, name="figure-worker-dispatch", daemon=True)
        self._dispatcher.start()

    def _dispatch(self) -> None:
        """Start every process of the pool (a trivial job each), then give it each job of :meth:`submit`.

        Whatever ends this thread early (its server stopped as the worker closes, a broken
        pool, anything else) is the error of every job not drawn, the one in hand too: no
        future is left waiting, and :meth:`submit` refuses new jobs with it.
        """
        future: Future | None = None
        try:
            for _ in range(self.processes):
                self._pool.submit(_ready)
            self._started.set()
            while (job := self._jobs.get()) is not None:
                args, future = job
                if future.set_running_or_notify_cancel():  # not cancelled meanwhile
                    _chain(self._pool.submit(_render_shared, *args), future)
                future = None
        except BaseException as exc:  # noqa: BLE001 - a thread's end: its error goes to the futures, as the pool's own do
            with self._lock:
                self._broken = exc
            if future is not None:
                future.set_exception(exc)
            while not self._jobs.empty():
                job = self._jobs.get_nowait()
                if job is not None and job[1].set_running_or_notify_cancel():
                    job[1].set_exception(exc)

    @classmethod
    def start(cls, processes: int = 1) -> FigureWorker | None:
        """A worker of ``processes`` processes (at most the usable cores), or None on a one-core machine."""
        cores = usable_cores()
        return cls(min(processes, cores)) if cores >= 2 else None

    def submit(self, directory: Path, names: Sequence[str], tables: Tables) -> list[Future]:
        """Render the figures ``names`` of ``directory`` from ``tables`` (see :func:`render_job`)."""
        shared = {run: self._shared(names_rows) for run, names_rows in tables.items()}
        futures: list[Future] = []
        with self._lock:  # the dispatcher either takes these jobs or has ended (and says why)
            if self._closed or self._broken is not None:
                why = "it is closed" if self._closed else str(self._broken)
                raise RuntimeError(f"figure worker: cannot render {', '.join(names)}: {why}")
            for name in names:
                futures.append(Future())
                self._jobs.put(((directory, name, shared), futures[-1]))
        self._submitted += futures
        return futures

    def _shared(self, table: tuple[list[str], np.ndarray]) -> tuple[list[str], str]:
        """``table`` as (names, the path of its rows in a .npy file of this worker's), saved once.

        The jobs carry paths, not megabytes of rows: a job is pickled with its tables
        into the pipe the worker processes read (4-9 MB each for the default run).
        """
        names, rows = table
        key = id(rows)
        if key not in self._files:
            if self._dir is None:
                self._dir = tempfile.TemporaryDirectory(prefix="tentacle-figures-")
            path = Path(self._dir.name) / f"rows-{len(self._files)}.npy"
            import numpy as np

            np.save(path, rows)
            self._files[key] = (rows, str(path))  # rows kept: their id() is not reused meanwhile
        return list(names), self._files[key][1]

    def close(self, wait: bool = True) -> None:
        """End the worker: after its last figure (``wait``), or at once (an interruption, an error).

        A second call does nothing (the futures of a worker ended at once never complete).
        """
        if self._closed:
            return
        try:
            if wait:
                concurrent.futures.wait(self._submitted)
        finally:  # also when the wait is interrupted: the worker ends either way
            with self._lock:
                self._closed = True
            for future in self._submitted:
                future.cancel()  # those the dispatcher has not taken (the others are done, or end below)
            if self._server is not None and not self._started.is_set():
                self._server.stop()  # the dispatcher may wait for it (importing): its fork fails, and it ends
            self._jobs.put(None)
            self._dispatcher.join()
            processes = list((self._pool._processes or {}).values())
            manager = self._pool._executor_manager_thread  # None before the first submit
            self._pool.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                # Every figure is written (renamed into place) before its future is done, so an idle worker
                # holds nothing: ended at once, not after its interpreter's teardown (0.1-0.2 s, measured). A
                # busy one ignores SIGTERM (the parent decides), so it is killed too.
                process.kill()
                process.join()
            if self._server is not None:
                self._server.stop()
            if manager is not None:
                # Python 3.11's exit handler of concurrent.futures wakes every live pool's manager thread
                # through a pipe that thread closes when it sees the killed processes: ended here first,
                # the handler no longer knows it (otherwise, now and then, "OSError: [Errno 9] Bad file
                # descriptor" at exit).
                manager.join(timeout=10)
            if self._dir is not None:
                self._dir.cleanup()
                self._dir, self._files = None, {}


def _chain(source: Future, target: Future) -> None:
    """Complete ``target`` (running) as ``source`` completes: its result, its exception, or cancelled."""

    def copy(done: Future) -> None:
        if done.cancelled():
            target.set_exception(concurrent.futures.CancelledError(f"{done!r} was cancelled"))
        elif done.exception() is not None:
            target.set_exception(done.exception())
        else:
            target.set_result(done.result())

    source.add_done_callback(copy)


def _render_shared(directory: Path, name: str, shared: Mapping[Path, tuple[list[str], str]]) -> Path:
    """:func:`render_job` in a worker, on the rows :meth:`FigureWorker.submit` saved (mapped, not read)."""
    import numpy as np

    tables = {run: (names, np.load(path, mmap_mode="r")) for run, (names, path) in shared.items()}
    return render_job(directory, name, tables)


def _longest_first(name: str) -> int:
    """A sort key: the figures of :data:`LONGEST_FIRST` in its order, then the others (a stable sort keeps theirs)."""
    return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)


def start_ready(directory: Path, worker: FigureWorker, with_animation: bool = True, tables: Tables | None = None,
                started: Mapping[str, Future] | None = None) -> dict[str, Future]:
    """Start on ``worker`` the figures of ``directory`` whose runs are saved, but for those ``started``.

    Called once the main run is saved (its summary.json written; ``tables`` holds its
    rows), it starts the figures of that run alone (:data:`MAIN_RUN_ONLY`, those of
    :data:`LONGEST_FIRST` first); called again once the baseline is saved (``tables`` then holds
    both), the rest. The figures are drawn while the caller goes on; pass every
    future to :func:`render_all` as ``early``.
    """
    directory = Path(directory)
    tables = dict(tables or {})
    baseline = directory / "conventional"
    ready = [n for n in figure_jobs(directory, tables, with_animation)
             if n not in (started or {}) and (baseline in tables or n in MAIN_RUN_ONLY)]
    ready.sort(key=_longest_first)
    if ready:
        _log.info("rendering %d figures%s ...", len(ready),
                  " of this run while the baseline runs" if baseline not in tables else "")
    return dict(zip(ready, worker.submit(directory, ready, tables), strict=True))


def render_all(directory: Path, with_animation: bool = True, tables: Tables | None = None,
               timer: PhaseTimer | None = None, worker: FigureWorker | None = None,
               early: Mapping[str, Future] | None = None) -> list[Path]:
    """Render every figure of the run saved in ``directory`` into ``directory/figures`` (and the animation).

    ``tables`` maps a run directory (``directory``, ``directory/conventional``) to
    the rows of its ``results.csv`` when the caller holds them (else each file is
    read once here); ``timer`` gets the phase ``figures``. With ``worker`` every
    figure is rendered there (``early``: those :func:`start_ready` gave it already,
    awaited); without, in this process. On an error or an interruption the worker
    is ended (nothing of it writes into ``directory`` afterwards).
    """
    from cosim.recorder import read_results_csv

    directory = Path(directory)
    timer = timer or PhaseTimer()
    try:
        with timer.phase("figures"):
            tables = dict(tables or {})
            for run in (directory, directory / "conventional"):  # read once, not once per figure
                if run not in tables and (run / "results.csv").is_file():
                    tables[run] = read_results_csv(run)
            jobs = figure_jobs(directory, tables, with_animation)
            futures = {name: fut for name, fut in (early or {}).items() if name in jobs}
            rest = sorted((n for n in jobs if n not in futures), key=_longest_first)
            if rest:
                where = ("" if worker is None else " on a worker process" if worker.processes == 1
                         else f" on {worker.processes} worker processes")
                _log.info("rendering %d figures%s ...", len(rest), where)
            if worker is not None:
                futures.update(zip(rest, worker.submit(directory, rest, tables), strict=True))
            paths = {name: render_job(directory, name, tables) for name in jobs if name not in futures}
            names = {fut: name for name, fut in futures.items()}
            for fut in as_completed(names):  # the worker's status lines, as its figures are done
                paths[names[fut]] = fut.result()
                _log.info("wrote %s", shown_path(paths[names[fut]]))
            return [paths[name] for name in jobs]
    except BaseException:
        if worker is not None:
            worker.close(wait=False)
        raise
