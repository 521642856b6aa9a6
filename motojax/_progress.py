"""Progress on stderr where a user waits: an elapsed-time line and a bar over passes.

    with progress("compiling the docking program", verbose=verbose):
        compiled = jitted.lower(*args).compile()
    for batch in passes(batches, "solve_batch", verbose=verbose):
        ...

On a terminal the line is redrawn every ``interval`` seconds (``message... 12 s``) and ends as
``message... done (31.20 s)``; elsewhere (a log file, a pipe, a notebook) it is one start line
and one end line. Only the innermost active line is redrawn: a nested line or bar first ends
the outer one's line, and the outer one carries on below it when the inner one ends.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from typing import Any, TextIO, TypeVar

T = TypeVar("T")

_ACTIVE: list[Any] = []  # open lines and bars, innermost last
_LOCK = threading.Lock()


def _is_tty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


class Progress:
    """The elapsed-time line of :func:`progress` (a context manager; see there)."""

    def __init__(
        self, message: str, verbose: bool = True, stream: TextIO | None = None, interval=1.0
    ):
        self.message = message
        self.verbose = verbose
        self.stream = stream if stream is not None else sys.stderr
        self.interval = interval
        self.tty = _is_tty(self.stream)
        self.seconds = 0.0
        self._t0 = 0.0
        self._open = False  # a redrawn line without its newline yet
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> Progress:
        self._t0 = time.perf_counter()
        if not self.verbose:
            return self
        with _LOCK:
            _end_outer_line()
            _ACTIVE.append(self)
            self._write(f"{self.message}..." if self.tty else f"{self.message}...\n")
            self._open = self.tty
        if self.tty:
            self._thread = threading.Thread(target=self._tick, daemon=True)
            self._thread.start()
        return self

    def elapsed(self) -> float:
        """Seconds since the line started."""
        return time.perf_counter() - self._t0

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()

    def _tick(self) -> None:
        while not self._stop.wait(self.interval):
            with _LOCK:
                if _ACTIVE and _ACTIVE[-1] is self:
                    self._write(f"\r{self.message}... {self.elapsed():.0f} s")
                    self._open = True

    def __exit__(self, kind, value, tb) -> None:
        self.seconds = self.elapsed()
        if not self.verbose:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        outcome = "done" if kind is None else "failed"
        with _LOCK:
            if self in _ACTIVE:
                _ACTIVE.remove(self)
            if self.tty:
                self._write(f"\r{self.message}... {outcome} ({self.seconds:.2f} s)\n")
            else:
                self._write(f"{self.message}: {outcome} ({self.seconds:.2f} s)\n")
            self._open = False


def _end_outer_line() -> None:
    """End the innermost open line with a newline (called under _LOCK)."""
    if _ACTIVE and getattr(_ACTIVE[-1], "_open", False):
        _ACTIVE[-1]._write("\n")
        _ACTIVE[-1]._open = False


def progress(
    message: str, verbose: bool = True, *, stream: TextIO | None = None, interval: float = 1.0
) -> Progress:
    """A context manager that shows ``message`` and the elapsed seconds on ``stream`` (stderr)
    while its block runs; nothing when ``verbose`` is False. ``.seconds`` holds the time taken
    after the block; ``.elapsed()`` the time so far."""
    return Progress(message, verbose, stream, interval)


class _Pause:
    """Stands on the active stack while a bar draws, so no outer line is redrawn over it."""

    _open = False


def passes(
    iterable: Iterable[T],
    desc: str,
    verbose: bool = True,
    *,
    total: int | None = None,
    unit: str = "pass",
    stream: TextIO | None = None,
) -> Iterator[T]:
    """The items of ``iterable``, with a tqdm bar ``desc`` on ``stream`` (stderr) while they are
    consumed; the bare items when ``verbose`` is False."""
    if not verbose:
        yield from iterable
        return
    from tqdm import tqdm

    pause = _Pause()
    with _LOCK:
        _end_outer_line()
        _ACTIVE.append(pause)
    try:
        bar = tqdm(
            iterable,
            desc=desc,
            total=total,
            unit=unit,
            file=stream if stream is not None else sys.stderr,
            dynamic_ncols=True,
        )
        with contextlib.closing(bar):
            yield from bar
    finally:
        with _LOCK:
            if pause in _ACTIVE:
                _ACTIVE.remove(pause)
