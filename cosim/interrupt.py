"""SIGINT and SIGTERM during a run: stop within a few communication steps, then save.

While a :class:`StopRequest` is installed, the first SIGINT or SIGTERM is
recorded. In the simulation loop the master's ``check`` callback sees it and
ends the run at the next communication step (the master's loop in C: at the end
of its chunk, within 32 steps), so the rows recorded so far are kept. In the
phases that do not step (building the FMU, compiling the controllers, rendering
figures) :meth:`StopRequest.immediate` makes the signal
raise :class:`Interrupted` at once. Further signals after the first are
recorded only: saving what was recorded is not interrupted.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: Exit status of a command stopped by SIGINT or SIGTERM (128 + SIGINT, as a shell reports Ctrl-C).
EXIT_INTERRUPTED = 130


class Interrupted(KeyboardInterrupt):
    """A run was stopped by a signal; ``message`` says what was kept."""

    def __init__(self, signame: str, message: str = "") -> None:
        super().__init__(signame)
        self.signame = signame
        self.message = message


class StopRequest:
    """Record SIGINT/SIGTERM while installed (a context manager, main thread only).

    Outside the main thread (a Dask worker) nothing is installed and no
    signal is ever recorded.
    """

    def __init__(self) -> None:
        self.signame: str | None = None
        self._immediate = False
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        first = self.signame is None
        if first:
            self.signame = signal.Signals(signum).name
        if first and self._immediate:
            self._immediate = False
            raise Interrupted(self.signame)

    @contextmanager
    def immediate(self) -> Iterator[None]:
        """Within the block, a signal raises :class:`Interrupted` at once (also one received before)."""
        if self.signame is not None:
            raise Interrupted(self.signame)
        self._immediate = True
        try:
            yield
        finally:
            self._immediate = False

    def check(self) -> str | None:
        """``"interrupted by SIGINT"`` once a signal was received, else None."""
        return f"interrupted by {self.signame}" if self.signame else None


def terminate_as_interrupt() -> None:
    """Make SIGTERM raise KeyboardInterrupt like SIGINT (until a StopRequest takes over)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_interrupt)


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signal.Signals(signum).name)
