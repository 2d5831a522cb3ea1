"""``python -m apfd.bench.cpuprofile -o OUT -m MODULE [ARGS...]``: run a module under cProfile
timed by the main thread's CPU clock (``time.thread_time``), not the wall clock.

A wall-clock profile of a daemon on a shared machine charges every preemption to whatever
call was running (a setpoint's native call showed 941 us "per call" at load 9); CPU time is
what the thread itself spent. The stats go to OUT at exit (also on SIGTERM, which the daemon
handles itself), and the run's wall time to OUT.wall, so shares can be taken of the life.
"""

from __future__ import annotations

import atexit
import cProfile
import runpy
import sys
import time
from pathlib import Path


def main(argv: list[str]) -> None:
    if len(argv) < 4 or argv[0] != "-o" or argv[2] != "-m":
        sys.exit("usage: python -m apfd.bench.cpuprofile -o OUT -m MODULE [ARGS...]")
    out, module = Path(argv[1]), argv[3]
    sys.argv = [module, *argv[4:]]
    prof = cProfile.Profile(time.thread_time)
    start_s = time.monotonic()

    def dump() -> None:
        prof.disable()
        prof.dump_stats(str(out))
        out.with_name(out.name + ".wall").write_text(f"{time.monotonic() - start_s}\n")

    atexit.register(dump)
    prof.enable()
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main(sys.argv[1:])
