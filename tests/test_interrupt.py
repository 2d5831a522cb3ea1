"""Ctrl-C at the command line: every long-running command stops with one line and exit 130,
no traceback, and leaves no process behind (apfd-mc's own case is in test_mc_dask, the
daemon's in its signal tests)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from apfd.interrupt import EXIT_INTERRUPTED, interruptible
from apfd.sim import children
from tests.test_mc_dask import _group_alive, _kill_group

REPO = Path(__file__).resolve().parents[1]


def test_interruptible_says_one_line_and_returns_130(capsys):
    @interruptible("prog")
    def main(argv: list[str] | None = None) -> int:
        raise KeyboardInterrupt

    assert main([]) == EXIT_INTERRUPTED == 130
    assert capsys.readouterr().err == "prog: interrupted\n"
    assert interruptible("prog")(lambda argv: 7)([]) == 7
    # Called with an argv (a test, in pytest's process): Ctrl-C is still Ctrl-C afterwards.
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


# A program whose exit takes a while after main() returned (as apfd-mc's Dask teardown does).
SLOW_EXIT = '''
import atexit, signal, sys, time
from apfd.interrupt import interruptible

@interruptible("prog")
def main(argv=None):
    atexit.register(time.sleep, 3.0)
    print("done", flush=True)
    return 0

sys.exit(main())
'''


def test_a_ctrl_c_while_a_program_exits_changes_nothing():
    """Its work done and its status decided, a program's Ctrl-C during the interpreter's exit
    is ignored: no KeyboardInterrupt from the exit's own code, no death by SIGINT (-2)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as from a terminal
    try:
        proc = children.popen([sys.executable, "-c", SLOW_EXIT], cwd=REPO, start_new_session=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        assert proc.stdout.readline() == "done\n"  # main() has returned: the exit has begun
        time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, (proc.returncode, err)
        assert "KeyboardInterrupt" not in err and "interrupted" not in err, err
    finally:
        _kill_group(proc)


# A program whose Ctrl-C lands while a finaliser runs (as matplotlib's weakref callbacks do in
# tools/paper): raised inside it, Python swallows it ("Exception ignored in ...").
SWALLOWED = '''
import signal, sys, time
from apfd.interrupt import interruptible

class Finalised:
    def __del__(self):
        signal.raise_signal(signal.SIGINT)  # handled at once: inside this finaliser

@interruptible("prog")
def main(argv=None):
    Finalised()  # dropped at once, its finaliser runs here
    for _ in range(200):  # 2 s: ample for the Ctrl-C to come again
        time.sleep(0.01)
    print("ran to the end")
    return 0

sys.exit(main())
'''


def test_a_ctrl_c_a_finaliser_swallowed_still_stops_the_program():
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as from a terminal
    try:
        proc = subprocess.run([sys.executable, "-c", SWALLOWED], cwd=REPO, capture_output=True, text=True,
                              timeout=30)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert proc.returncode == EXIT_INTERRUPTED, (proc.returncode, proc.stdout, proc.stderr)
    assert proc.stderr == "prog: interrupted\n" and "ran to the end" not in proc.stdout


COMMANDS = {  # prog -> argv (long enough that the Ctrl-C comes in the middle)
    "apfd-sim": [sys.executable, "-m", "apfd.sim.cli", "configs/scenarios/suite/circle.yaml", "--set", "circle.n=64"],
    "paper": [sys.executable, "tools/paper", "--out", "{tmp}"],
    "suite": [sys.executable, "tools/suite", "--out", "{tmp}"],
    "demo": [sys.executable, "tools/demo.py", "--out", "{tmp}/demo"],  # the stack engine: daemons, autopilots
}


@pytest.mark.slow
@pytest.mark.parametrize("prog", COMMANDS)
def test_ctrl_c_stops_a_command_with_one_line(prog, tmp_path):
    argv = [a.format(tmp=tmp_path) for a in COMMANDS[prog]]
    # As from a terminal: its own process group, Ctrl-C at its default (an ignored signal would
    # stay ignored in the child, as under a background `make test &`).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = children.popen(argv, cwd=REPO, start_new_session=True, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        first = proc.stdout.readline()  # it has started its work (each says what it will do)
        assert first, f"{prog} said nothing and ended: {proc.wait(timeout=10)}"
        time.sleep(2.0)
        os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: the whole process group
        err, _ = proc.communicate(timeout=60)  # stdout and stderr
        assert proc.returncode == EXIT_INTERRUPTED, (proc.returncode, err[-3000:])
        assert "Traceback" not in err, err[-3000:]
        assert err.strip().splitlines()[-1] == f"{prog}: interrupted"
        deadline = time.monotonic() + 20
        while _group_alive(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _group_alive(proc.pid), f"processes outlived {prog}"
    finally:
        _kill_group(proc)
