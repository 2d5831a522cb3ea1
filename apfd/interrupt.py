"""Ctrl-C at a command line: one line on stderr and exit status 130 (128 + SIGINT), never a
traceback. Every command-line entry point's ``main`` is wrapped in :func:`interruptible`;
what a command must save or stop on the way out (flight logs, results files, child
processes) it does in its own ``finally`` blocks, before this."""

from __future__ import annotations

import functools
import signal
import sys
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
        return run  # type: ignore[return-value]
    return wrap


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def sigterm_as_interrupt() -> None:
    """SIGTERM (a service manager's or a test's stop) unwinds as Ctrl-C does, through every
    ``finally`` on the way out (the main thread only: handlers can be set there alone)."""
    signal.signal(signal.SIGTERM, _raise_interrupt)
