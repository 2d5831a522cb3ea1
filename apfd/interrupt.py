"""Ctrl-C at a command line: one line on stderr and exit status 130 (128 + SIGINT), never a
traceback. Every command-line entry point's ``main`` is wrapped in :func:`interruptible`;
what a command must save or stop on the way out (flight logs, results files, child
processes) it does in its own ``finally`` blocks, before this.

Once a program's ``main`` has returned, its status is decided: a Ctrl-C during the
interpreter's exit that follows (thread and Dask teardown, then module cleanup, after which
Python's own SIGINT handler is gone) would end the process by the signal, status -2 and no
message, with its work complete (apfd-mc, a Ctrl-C 0-0.2 s after its summary: 16 of 25 such
Ctrl-Cs). So a program's run ignores Ctrl-C from then on; SIGTERM and SIGKILL still stop it.

A Ctrl-C that lands while a finaliser runs (``__del__``, a weakref callback: matplotlib's
transforms have many, and the collector runs them anywhere) raises inside it, where Python
swallows it ("Exception ignored in ..."), and the command ran on to the end (tools/paper,
once in 39 runs of the Ctrl-C tests). A program's run delivers such a Ctrl-C again, outside."""

from __future__ import annotations

import _thread
import functools
import signal
import sys
import threading
from typing import Any, Callable, TypeVar

__all__ = ["interruptible", "sigterm_as_interrupt", "EXIT_INTERRUPTED"]

EXIT_INTERRUPTED = 130  # what a shell reports for a command ended by Ctrl-C

Main = TypeVar("Main", bound=Callable[..., int])


def interruptible(prog: str) -> Callable[[Main], Main]:
    """``main`` returns EXIT_INTERRUPTED, saying ``prog: interrupted``, on a KeyboardInterrupt."""
    def wrap(main: Main) -> Main:
        @functools.wraps(main)
        def run(*args: object, **kwargs: object) -> int:
            # main() without arguments is a program's run (console script, python -m); with an
            # argv it is a caller's (a test: pytest's process keeps its own hooks and Ctrl-C).
            program = not args and not kwargs and threading.current_thread() is threading.main_thread()
            if program:
                sys.unraisablehook = _redeliver_interrupts(sys.unraisablehook)
            try:
                return main(*args, **kwargs)
            except KeyboardInterrupt:
                print(f"{prog}: interrupted", file=sys.stderr)
                return EXIT_INTERRUPTED
            finally:
                if program:
                    signal.signal(signal.SIGINT, signal.SIG_IGN)
        return run  # type: ignore[return-value]
    return wrap


REDELIVER_S = 0.01  # a swallowed Ctrl-C comes again this much later: out of the finaliser


def _redeliver_interrupts(previous: Callable[[Any], object]) -> Callable[[Any], None]:
    """An unraisable-exception hook: a KeyboardInterrupt a finaliser swallowed is delivered to
    the main thread again, as a fresh SIGINT, from a timer thread (made here, in the hook, it
    would be raised in the hook and swallowed again); the rest goes to ``previous``. If that
    one lands in a finaliser too, the hook sends it once more."""
    def hook(unraisable: Any) -> None:
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            # interrupt_main does nothing once SIGINT is ignored (main() has returned).
            threading.Timer(REDELIVER_S, _thread.interrupt_main).start()
        else:
            previous(unraisable)
    return hook


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def sigterm_as_interrupt() -> None:
    """SIGTERM (a service manager's or a test's stop) unwinds as Ctrl-C does, through every
    ``finally`` on the way out. Handlers can be set in the main thread alone: called from
    another (a caller's thread), it does nothing."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_interrupt)
