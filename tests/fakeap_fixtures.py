"""Helpers to run fake autopilots in tests: free ports, a subprocess with its ready line.

Import from tests (``from fakeap_fixtures import running_fakeap, free_udp_port``); pytest
puts ``tests/`` on ``sys.path`` (rootdir-relative imports of test modules).
"""

from __future__ import annotations

import json
import os
import selectors
import subprocess
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from apfd.sim import children
from apfd.sim.control import FakeApControl
from apfd.sim.stack import free_udp_port

REPO = Path(__file__).resolve().parent.parent


@dataclass
class FakeAp:
    """A running ``apfd-fakeap``: ``gcs_port`` is where it sends (listen there)."""

    proc: subprocess.Popen[bytes]
    gcs_port: int
    ready: dict
    ctl: FakeApControl

    @property
    def sysid(self) -> int:
        return int(self.ready["sysid"])


def start_fakeap(
    args: Sequence[str] = (), gcs_port: int | None = None, ready_timeout_s: float = 10.0
) -> FakeAp:
    """Start a fake autopilot sending to 127.0.0.1:gcs_port, with a control socket."""
    port = gcs_port if gcs_port is not None else free_udp_port()
    cmd = [sys.executable, "-m", "apfd.sim.fakeap", "--out", f"127.0.0.1:{port}", "--control", "0"]
    proc = children.popen(
        [*cmd, *args], stdout=subprocess.PIPE, cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    assert proc.stdout is not None
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(ready_timeout_s):
            proc.kill()
            proc.wait(5)
            raise RuntimeError(f"fake autopilot gave no ready line in {ready_timeout_s} s")
    line = proc.stdout.readline()
    if not line:
        proc.wait(5)
        raise RuntimeError(f"fake autopilot exited with {proc.returncode} before it was ready")
    ready = json.loads(line)
    return FakeAp(proc, port, ready, FakeApControl(int(ready["control_port"])))


def stop_fakeap(ap: FakeAp, timeout_s: float = 5.0) -> int:
    """SIGTERM, wait, SIGKILL if needed; returns the exit status."""
    ap.ctl.close()
    if ap.proc.poll() is None:
        ap.proc.terminate()
        try:
            ap.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            ap.proc.kill()
            ap.proc.wait(timeout_s)
    if ap.proc.stdout is not None:
        ap.proc.stdout.close()
    return int(ap.proc.returncode)


@contextmanager
def running_fakeap(args: Sequence[str] = (), gcs_port: int | None = None) -> Iterator[FakeAp]:
    """``with running_fakeap(["--ekf-delay-s", "3"]) as ap: ...`` (stopped on exit)."""
    ap = start_fakeap(args, gcs_port)
    try:
        yield ap
    finally:
        stop_fakeap(ap)
