"""CPU time and memory of processes from /proc (Linux), and lateness statistics."""

from __future__ import annotations

import os
from pathlib import Path

CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of ``pid`` (all its threads), or None if it is gone."""
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # The command name (field 2) may hold spaces; fields after its closing paren are fixed.
    fields = raw[raw.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime (fields 14, 15)


def memory_kib(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM (peak resident) in KiB, and the thread count."""
    out: dict[str, int] = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(value.split()[0])
            elif key == "Threads":
                out[key] = int(value)
    except OSError:
        pass
    return out


def pids_matching(text: str) -> list[int]:
    """Processes whose command line contains ``text`` (e.g. a run directory)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd:
            found.append(int(entry.name))
    return found


def machine_busy_s() -> tuple[float, float]:
    """(busy, total) CPU seconds of the whole machine since boot, from /proc/stat."""
    parts = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    vals = [int(x) / CLK_TCK for x in parts]
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0.0)  # idle + iowait
    return sum(vals) - idle, sum(vals)


def quantile(sorted_values: list[float], q: float) -> float:
    """Nearest-rank quantile of an already sorted list (as the daemon's stop summary)."""
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


def lateness_stats(values: list[float], period_s: float) -> dict[str, float | int]:
    """p50, p99 and max of tick lateness, in seconds and as a share of the period."""
    if not values:
        return {"ticks": 0}
    s = sorted(values)
    out: dict[str, float | int] = {"ticks": len(s)}
    for name, v in (("p50", quantile(s, 0.5)), ("p99", quantile(s, 0.99)), ("max", s[-1])):
        out[f"{name}_s"] = v
        out[f"{name}_share"] = v / period_s
    return out


def attribute_to_stalls(ticks: list[tuple[float, float]], stalls: list[list[float]], period_s: float,
                        sleep_s: float = 0.002, late_s: float = 0.005) -> dict:
    """Split late ticks into the machine's and the process's own.

    ``ticks``: (scheduled time, lateness) on the monotonic clock; ``stalls``: ``[start, end]``
    gaps of a stall monitor (:mod:`apfd.bench.traffic` ``stalls``) run at the same time in its
    own process. A tick later than ``late_s`` whose late interval is at least half covered by
    one stall of the monitor was late because the machine ran nobody: it is counted as the
    machine's. The rest make the "own" distribution.
    """
    ivs = sorted((a + sleep_s, b) for a, b in stalls)
    starts = [a for a, _ in ivs]
    import bisect

    own: list[float] = []
    machine = 0
    for s, late in ticks:
        if late > late_s:
            w = s + late
            i = bisect.bisect_right(starts, w)
            covered = 0.0
            for a, b in ivs[max(0, i - 8):i]:  # stalls are short: the last few starting before w
                covered = max(covered, min(b, w) - max(a, s))
            if covered >= 0.5 * late:
                machine += 1
                continue
        own.append(late)
    return {"machine_late_ticks": machine, "own": lateness_stats(own, period_s)}


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds per thread name of ``pid`` (threads of the same name summed)."""
    out: dict[str, float] = {}
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for task in tasks:
        try:
            raw = (task / "stat").read_text()
        except OSError:
            continue
        name = raw[raw.index("(") + 1:raw.rindex(")")]
        if task.name == str(pid):
            name = "main"
        fields = raw[raw.rindex(")") + 2:].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / CLK_TCK
    return out


def thread_wakeups(pid: int) -> int | None:
    """Voluntary context switches of ``pid``'s main thread so far: how often it slept and woke."""
    try:
        for line in Path(f"/proc/{pid}/task/{pid}/status").read_text().splitlines():
            if line.startswith("voluntary_ctxt_switches:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def stall_phase(stalls: list[list[float]], cycle_s: float = 0.5, width_s: float = 0.1) -> tuple[float | None, float]:
    """Where periodic stalls fall: the start (mod ``cycle_s``) of the ``width_s`` window that
    holds most stall starts, and the share of stalls in it (0.2 would be no periodicity)."""
    if not stalls:
        return None, 0.0
    bins = 50
    hist = [0] * bins
    for a, _ in stalls:
        hist[int((a % cycle_s) / cycle_s * bins) % bins] += 1
    w = max(1, round(width_s / cycle_s * bins))
    best, best_i = -1, 0
    for i in range(bins):
        c = sum(hist[(i + j) % bins] for j in range(w))
        if c > best:
            best, best_i = c, i
    return best_i * cycle_s / bins, best / len(stalls)


def late_in_stall_phase(ticks: list[tuple[float, float]], stalls: list[list[float]], late_s: float,
                        cycle_s: float = 0.5, width_s: float = 0.1, after_s: float = 0.1) -> dict:
    """How many ticks later than ``late_s`` were late across the machine's periodic stall window
    (``width_s`` from :func:`stall_phase`, plus ``after_s``: a big process stays stalled longer
    than the small monitor), against the share such a window would catch by chance."""
    start, periodic = stall_phase(stalls, cycle_s, width_s)
    late = [(s, x) for s, x in ticks if x > late_s]
    if start is None or not late:
        return {"late_ticks": len(late), "in_phase": 0, "share": None, "chance": None, "stall_periodicity": periodic}
    span = width_s + after_s
    hit = 0
    for s, x in late:
        # The late interval [s, s + x] meets [start + k*cycle, start + k*cycle + span] for some k.
        off = (s - start) % cycle_s
        if off <= span or off + x >= cycle_s:
            hit += 1
    mean_late = sum(x for _, x in late) / len(late)
    return {"late_ticks": len(late), "in_phase": hit, "share": hit / len(late),
            "chance": min(1.0, (span + mean_late) / cycle_s), "stall_periodicity": periodic}
