"""What a long command tells the person watching it, and where its time goes.

Three pieces, all on stderr and all silent off a terminal (a log file or a pipe
gets only results and errors):

* :class:`Progress`: the one-line bar of a simulation or a sweep.
* Status lines of the steps that are not a loop (generating C, compiling,
  writing the results, rendering the figures): the toolchain logs them at INFO
  on the ``tentacle_cosim`` logger (see :data:`LOGGER`); :func:`show_status`
  attaches the handler that prints them, which the CLI does unless ``--quiet``.
* :class:`PhaseTimer`: wall seconds per named phase of a run, written to
  ``summary.json`` (``timings_s``) so that the split of a run's time can be read
  (and is printed by ``benchmarks/bench_end_to_end.py``).
"""

from __future__ import annotations

import logging
import re
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

#: The logger of the toolchain's status lines; modules log to children of it.
LOGGER = logging.getLogger("tentacle_cosim")


def status_logger(name: str) -> logging.Logger:
    """The child of :data:`LOGGER` a module logs its status lines to (``name``: the module's ``__name__``)."""
    return LOGGER.getChild(name)


_TEMPORARY_RUN = re.compile(r"^\.(.+)\.tmp-\d+-[^/]+$")


def shown_path(path: Path) -> str:
    """``path`` as the user will find it: a run's temporary directory (``.NAME.tmp-PID-XXXX``) named as ``NAME``."""
    return str(Path(*[_TEMPORARY_RUN.sub(r"\1", part) for part in Path(path).parts]))


class _TerminalHandler(logging.StreamHandler):
    """Prints the status lines (INFO and above) to stderr, message only."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)
        self.setFormatter(logging.Formatter("%(message)s"))


def show_status(enabled: bool = True) -> None:
    """Print the toolchain's status lines on stderr when it is a terminal (and ``enabled``).

    Idempotent; with ``enabled=False`` (``--quiet``) or off a terminal, no handler is
    attached and only warnings and errors reach the default handler of ``logging``.
    """
    handlers = [h for h in LOGGER.handlers if isinstance(h, _TerminalHandler)]
    if enabled and sys.stderr.isatty():
        if not handlers:
            LOGGER.addHandler(_TerminalHandler())
        LOGGER.setLevel(logging.INFO)
    else:
        for h in handlers:
            LOGGER.removeHandler(h)
        LOGGER.setLevel(logging.WARNING)


class Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal.

    Parameters
    ----------
    label : str
        Printed before the bar.
    enabled : bool
        ``False`` (``--quiet``) draws nothing.
    """

    def __init__(self, label: str, enabled: bool = True) -> None:
        self.label = label
        self.tty = sys.stderr.isatty()
        self.enabled = enabled and self.tty
        self.started = time.perf_counter()
        self.last = -1

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        pct = int(fraction * 100)
        if pct == self.last:
            return
        self.last = pct
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        elapsed = time.perf_counter() - self.started
        print(f"{self.label} [{bar}] {pct:3d}% {elapsed:5.1f} s", end="\r", file=sys.stderr, flush=True)

    def done(self, message: str) -> None:
        """End the bar's line with ``message`` (on a terminal)."""
        if self.enabled:
            elapsed = time.perf_counter() - self.started
            print(f"{self.label}: {message} ({elapsed:.1f} s)" + " " * 20, file=sys.stderr, flush=True)

    def end_line(self) -> None:
        """End the bar's line without a message."""
        if self.enabled and self.last >= 0:
            print(file=sys.stderr, flush=True)


class PhaseTimer:
    """Wall seconds spent in each named phase; a phase entered twice adds up."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def phase(self, name: str) -> Iterator[None]:
        started = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - started
