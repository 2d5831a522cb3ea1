"""Child processes that end with the process that started them.

Tests, the stack engine and the benchmark start fake autopilots and daemons. Their own
cleanup (SIGTERM, wait, SIGKILL) runs when they end normally or are interrupted; when the
parent is itself killed (``kill -9`` of pytest after a CI timeout) nothing of it runs, and
the children would fly on for ever. Linux's ``PR_SET_PDEATHSIG`` makes the kernel send
them SIGTERM (their normal, graceful stop) the moment the parent dies.

The signal follows the *thread* that forked: start children from a long-lived thread (the
main thread or the event loop's), never from a short-lived worker.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
from typing import Any

_PR_SET_PDEATHSIG = 1
_libc = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None
_prctl = _libc.prctl if _libc is not None else None


def _die_with_parent(parent_pid: int) -> None:
    """Runs in the child between fork and exec: no imports, no allocation worth the name."""
    if _prctl is not None:
        _prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before prctl took hold
        os._exit(1)


def popen(cmd: list[str], **kwargs: Any) -> subprocess.Popen:
    """:class:`subprocess.Popen` whose child gets SIGTERM when this process dies."""
    parent_pid = os.getpid()
    return subprocess.Popen(cmd, preexec_fn=lambda: _die_with_parent(parent_pid), **kwargs)
