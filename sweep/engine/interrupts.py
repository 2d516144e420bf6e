"""SIGTERM and SIGHUP behave like Ctrl-C: one line, the chunks committed so far kept.

A batch system ends a job with SIGTERM (SLURM at its time limit, ``scancel``), a closed
terminal sends SIGHUP. ``signals_as_interrupts`` turns both into ``Interrupted`` (a
KeyboardInterrupt, so every ``except KeyboardInterrupt`` path of the engine treats them as a
Ctrl-C); the CLI exits 128 + signal number (130 SIGINT, 143 SIGTERM, 129 SIGHUP).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

#: the signals handled like Ctrl-C (SIGINT is Python's KeyboardInterrupt already)
SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal; ``message`` is the line to print (may be empty)."""

    def __init__(self, signum: int = signal.SIGINT, message: str = ""):
        super().__init__(message or signal.Signals(signum).name)
        self.signum = int(signum)
        self.message = message


def signal_number(err: BaseException) -> int:
    """The signal behind a KeyboardInterrupt (SIGINT for a plain one)."""
    return int(getattr(err, "signum", signal.SIGINT))


def exit_code(err: BaseException) -> int:
    """128 + the signal number, as a shell reports a process ended by that signal."""
    return 128 + signal_number(err)


def _raise(signum, frame):
    raise Interrupted(signum)


@contextmanager
def signals_as_interrupts() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise Interrupted in the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _raise) for s in SIGNALS}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


@contextmanager
def ignoring_signals() -> Iterator[None]:
    """Within the block, SIGINT, SIGTERM and SIGHUP are ignored (a clean shutdown that a
    second Ctrl-C must not turn into tracebacks)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = (signal.SIGINT, *SIGNALS)
    old = {s: signal.signal(s, signal.SIG_IGN) for s in sigs}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


@contextmanager
def blocked_signals() -> Iterator[None]:
    """Within the block, SIGINT, SIGTERM and SIGHUP are blocked in this thread (held, not
    lost: delivered when the block ends). Threads started meanwhile, and processes they
    spawn, inherit the mask (sweep.worker unblocks it in a worker once it ignores them)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = {signal.SIGINT, *SIGNALS}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
