"""Ctrl-C at a command line: one line on stderr and exit status 130 (128 + SIGINT), never a
traceback. Every command-line entry point's ``main`` is wrapped in :func:`interruptible`;
what a command must save or stop on the way out (flight logs, results files, child
processes) it does in its own ``finally`` blocks, before this.

Once a program's ``main`` has returned, its status is decided: a Ctrl-C during the
interpreter's exit that follows (thread and Dask teardown, then module cleanup, after which
Python's own SIGINT handler is gone) would end the process by the signal, status -2 and no
message, with its work complete (apfd-mc, a Ctrl-C 0-0.2 s after its summary: 16 of 25 such
Ctrl-Cs). So a program's run ignores Ctrl-C from then on; SIGTERM and SIGKILL still stop it."""

from __future__ import annotations

import functools
import signal
import sys
import threading
from typing import Callable, TypeVar

__all__ = ["interruptible", "sigterm_as_interrupt", "EXIT_INTERRUPTED"]

EXIT_INTERRUPTED = 130  # what a shell reports for a command ended by Ctrl-C

Main = TypeVar("Main", bound=Callable[..., int])


def interruptible(prog: str) -> Callable[[Main], Main]:
    """``main`` returns EXIT_INTERRUPTED, saying ``prog: interrupted``, on a KeyboardInterrupt."""
    def wrap(main: Main) -> Main:
        @functools.wraps(main)
        def run(*args: object, **kwargs: object) -> int:
            try:
                return main(*args, **kwargs)
            except KeyboardInterrupt:
                print(f"{prog}: interrupted", file=sys.stderr)
                return EXIT_INTERRUPTED
            finally:
                # main() without arguments is a program's run (console script, python -m);
                # with an argv it is a caller's (a test in pytest's process keeps its Ctrl-C).
                if not args and not kwargs and threading.current_thread() is threading.main_thread():
                    signal.signal(signal.SIGINT, signal.SIG_IGN)
        return run  # type: ignore[return-value]
    return wrap


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def sigterm_as_interrupt() -> None:
    """SIGTERM (a service manager's or a test's stop) unwinds as Ctrl-C does, through every
    ``finally`` on the way out (the main thread only: handlers can be set there alone)."""
    signal.signal(signal.SIGTERM, _raise_interrupt)
