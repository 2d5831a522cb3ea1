"""The machine, the targets, the printed table and the generated docs/performance.md."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

from apfd.bench import airtime

REPO = Path(__file__).resolve().parents[2]


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    model = "unknown"
    mhz = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and model == "unknown":
                model = value.strip()
            elif key.strip() == "cpu MHz" and mhz is None:
                mhz = float(value)
    except OSError:
        pass
    mem_mib = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                mem_mib = int(line.split()[1]) // 1024
    except OSError:
        pass
    try:
        mavsdk = metadata.version("mavsdk")
    except metadata.PackageNotFoundError:
        mavsdk = None
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                                text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {
        "damon": _damon(),
        "cpu_model": model, "cpu_mhz": mhz, "cores": os.cpu_count(), "memory_mib": mem_mib,
        "python": platform.python_version(), "implementation": platform.python_implementation(),
        "kernel": platform.release(), "mavsdk": mavsdk, "commit": commit,
        "date_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "load_average_start": os.getloadavg(),
    }


def _damon() -> list[dict] | None:
    """Kernel DAMON monitors, if any run (their periodic page scans stall processes)."""
    root = Path("/sys/kernel/mm/damon/admin/kdamonds")
    out = []
    try:
        for k in sorted(root.iterdir()):
            if not k.name.isdigit():
                continue
            entry = {"state": (k / "state").read_text().strip()}
            ctx = k / "contexts" / "0"
            if ctx.exists():
                entry["operations"] = (ctx / "operations").read_text().strip()
                iv = ctx / "monitoring_attrs" / "intervals"
                entry["sample_us"] = int((iv / "sample_us").read_text())
                entry["aggr_us"] = int((iv / "aggr_us").read_text())
                entry["schemes"] = [(d / "action").read_text().strip() for d in sorted((ctx / "schemes").iterdir())
                                    if d.name.isdigit()]
            out.append(entry)
    except (OSError, ValueError):
        pass
    return out or None


def machine_stalls(duration_s: float) -> dict:
    """How often this machine does not run an idle process (see apfd.bench.traffic stalls)."""
    import json
    import sys

    proc = subprocess.run([sys.executable, "-m", "apfd.bench.traffic", "stalls", "--duration-s", str(duration_s)],
                          capture_output=True, text=True, timeout=duration_s + 30, cwd=REPO)
    try:
        res = json.loads(proc.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return {}
    res.pop("intervals", None)
    return res


# --- targets ---------------------------------------------------------------------------------

def _row(rows: list[dict], **match: Any) -> dict | None:
    return next((r for r in rows if all(r.get(k) == v for k, v in match.items())), None)


def targets(parts: dict[str, Any]) -> list[dict]:
    """Each target of issue 8 with the measured value and met / missed (None: not measured)."""
    out = []

    def add(name: str, target: str, value: str | None, met: bool | None) -> None:
        out.append({"target": name, "wanted": target, "measured": value, "met": met})

    c = parts.get("controller")
    if c:
        for preset in ("paper", "safe"):
            r = _row(c["rows"], preset=preset, neighbors=100)
            if r:
                add(f"(1) controller, 100 neighbours, {preset}", "< 1 ms per tick",
                    f"{r['median_us']:.0f} us ({r['tick_share']:.2%} of the tick)", r["median_us"] < 1000)
    b = parts.get("beacons")
    if b:
        for op in ("encode+sign (HMAC-SHA256)", "decode+verify (HMAC-SHA256)"):
            r = _row(b["rows"], op=op)
            if r:
                add(f"(2) {op}", ">= 50 000 /s on one core", f"{r['per_s']:,.0f} /s", r["per_s"] >= 50_000)
    tw = (c or {}).get("tick_work", {}).get("rows", [])
    r = _row(tw, neighbors=100)
    if r:
        if "median_us_msgpack" in r:
            add("(4b) per-tick work, 100 neighbours (msgpack record, the default)", "< 1 % of the period",
                f"{r['median_us_msgpack']:.0f} us ({r['tick_share_msgpack']:.2%})", r["tick_share_msgpack"] < 0.01)
        # The JSON record is an option now (log.flight_format: jsonl): its figure, not a target.
        add("(4b) per-tick work, 100 neighbours (JSON record, log.flight_format: jsonl)", "(for comparison)",
            f"{r['median_us']:.0f} us ({r['tick_share']:.2%})", None)
    d = parts.get("daemon")
    if d:
        for ph in d["phases"]:
            if ph["neighbors"] >= 100 or "flood" in ph["phase"]:
                lat = ph["lateness"]
                add(f"(3) tick lateness p99, {ph['phase']}", "< 5 % of the period",
                    f"{lat.get('p99_share', float('nan')):.1%}" if lat.get("ticks") else None,
                    lat.get("p99_share", 1.0) < 0.05 if lat.get("ticks") else None)
        ph = next((p for p in d["phases"] if p["phase"] == "n10"), None)
        if ph:
            add("(4) daemon CPU, 10 neighbours", "< 3 % of one core",
                f"{ph['cpu_core_share']:.1%}{_window_range(ph, d.get('window_s'))}", ph["cpu_core_share"] < 0.03)
            add("(4) daemon memory, 10 neighbours", "< 60 MB resident", f"{ph['rss_mib'] * 1.048576:.0f} MB",
                ph["rss_mib"] * 1.048576 < 60)
    f = parts.get("fast")
    if f:
        r = max(f["rows"], key=lambda x: x["vehicles"])
        # Issue 13 moved the 10x target to a vectorised engine (5b); the scalar engine is its reference.
        add(f"(5) fast engine (scalar reference), {r['vehicles']} vehicles", "none: the 10x target is (5b)'s",
            f"{r['real_time_factor']:.1f}x", None)
    s = parts.get("stack")
    if s:
        extra = s.get("largest_passing_or_machine_bound", 0)
        add("(6) stack engine, largest real-time swarm", ">= 32 vehicles", f"{s['largest_passing']} vehicles"
            + (f" ({extra} if the machine-bound sizes count)" if extra > s["largest_passing"] else ""),
            s["largest_passing"] >= 32)
    if parts.get("batch"):
        from apfd.bench import batch
        for name, wanted, value, met in batch.targets(parts["batch"]):
            add(name, wanted, value, met)
    if parts.get("mc"):
        from apfd.bench import mc
        for name, wanted, value, met in mc.targets(parts["mc"]):
            add(name, wanted, value, met)
    a = parts.get("airtime")
    if a:
        add("(7) vehicles per 6 Mb/s channel at 5 Hz", "(computed)", ", ".join(
            f"{v} at {k}" for k, v in a["vehicles"].items()), None)
    return out


# --- the printed table -----------------------------------------------------------------------

def _window_range(ph: dict, window_s: float | None = None) -> str:
    """A phase's window CPU figures when it had several: ' (lo-hi)', or with ``window_s``
    (a target's cell) ' (median of N windows of W s: lo-hi)'."""
    ws = [w["cpu_core_share"] for w in ph.get("windows", []) if w.get("cpu_core_share") is not None]
    if len(ws) < 2:
        return ""
    spread = f"{min(ws):.1%}-{max(ws):.1%}"
    return f" (median of {len(ws)} windows of {window_s:g} s: {spread})" if window_s else f" ({spread})"


def _pct(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x * 100:.{nd}f} %"


def _stalls(st: dict) -> str:
    """Machine stalls seen by the monitor: how many over 10 ms per minute, and the longest."""
    if not st or not st.get("duration_s"):
        return "-"
    return f"{st['gaps_over_10ms'] / st['duration_s'] * 60:.0f}/min, max {st['max_gap_s'] * 1000:.0f} ms"


def _phase(p: dict | None) -> str:
    """Late ticks inside the machine's periodic stall window, against chance."""
    if not p or p.get("share") is None:
        return "-" if not p else f"0 of {p.get('late_ticks', 0)}"
    return f"{p['in_phase']} of {p['late_ticks']} (chance {p['chance']:.0%})"


def tables(parts: dict[str, Any]) -> list[tuple[str, list[str], list[list[str]]]]:
    """(title, header, rows) for every part that ran: the same content for text and markdown."""
    out = []
    c = parts.get("controller")
    if c:
        out.append(("1. Controller cost per tick (tick.step, 100 ms tick)",
                    ["preset", "neighbours", "gated in", "median us", "best us", "share of tick"],
                    [[r["preset"], str(r["neighbors"]), str(r["gated_in"]), f"{r['median_us']:.1f}",
                      f"{r['best_us']:.1f}", _pct(r["tick_share"], 3)] for r in c["rows"]]))
        tw = c.get("tick_work")
        if tw:
            out.append(("1b. The daemon's whole tick work besides MAVSDK (safe preset)",
                        ["neighbours", "JSON record: us", "share of tick", "table", "WGS84->NED", "tick.step",
                         "log record", "record bytes", "msgpack record (default): us", "share of tick", "bytes"],
                        [[str(r["neighbors"]), f"{r['median_us']:.0f}", _pct(r["tick_share"], 2),
                          *(_pct(r["parts_share"][k], 0) for k in ("table", "to_ned", "step", "record")),
                          str(r["record_bytes"]),
                          f"{r['median_us_msgpack']:.0f}" if "median_us_msgpack" in r else "-",
                          _pct(r.get("tick_share_msgpack"), 2), str(r.get("record_bytes_msgpack", "-"))]
                         for r in tw["rows"]]))
    b = parts.get("beacons")
    if b:
        out.append(("2. Beacon codec and receive path (one core)",
                    ["operation", "median us", "best us", "per second"],
                    [[r["op"], f"{r['median_us']:.2f}", f"{r['best_us']:.2f}", f"{r['per_s']:,.0f}"]
                     for r in b["rows"]]))
    d = parts.get("daemon")
    if d:
        rows = []
        for ph in d["phases"]:
            lat = ph["lateness"]
            att = ph.get("lateness_attributed", {})
            st = ph.get("stalls", {})
            rows.append([ph["phase"], str(ph["neighbors_seen"]), f"{lat.get('ticks', 0)}/{ph['ticks_expected']}",
                         _pct(lat.get("p50_share")), _pct(lat.get("p99_share")), _pct(lat.get("max_share")),
                         _pct(att.get("own", {}).get("p99_share")), str(att.get("machine_late_ticks", "-")),
                         _phase(ph.get("late_in_stall_phase")), _stalls(st),
                         _pct(ph["cpu_core_share"]) + _window_range(ph), f"{ph['rss_mib']:.1f}",
                         f"{ph.get('machine_busy_cores', 0):.2f}"])
        out.append(("3-4. Daemon under load (lateness as share of the 100 ms period)",
                    ["phase", "neighbours seen", "ticks", "p50", "p99", "max", "p99 w/o machine stalls",
                     "ticks late by stalls", "late (>5 %) in stall window", "machine stalls", "CPU (one core)", "RSS MiB", "machine busy (cores)"],
                    rows))
        fl = d.get("flood", {})
        if fl:
            out.append(("3b. The flood", ["target /s", "achieved /s", "sent", "read by daemon", "dropped by kernel"],
                        [[f"{d['flood_rate_target']:,.0f}", f"{fl.get('rate_per_s', 0):,.0f}", f"{fl.get('sent', 0):,}",
                          f"{fl.get('received_by_daemon', 0):,}", f"{fl.get('dropped_by_kernel', 0):,}"]]))
        if any(ph.get("thread_core_share") for ph in d["phases"]):
            out.append(("3c. Daemon CPU by thread (share of one core)",
                        ["phase", "threads (busiest first)", "loop thread wake-ups / s"],
                        [[ph["phase"], ", ".join(f"{k} {v:.1%}" for k, v in list(ph.get("thread_core_share", {}).items())[:6]),
                          "-" if ph.get("loop_wakeups_per_s") is None else f"{ph['loop_wakeups_per_s']:.0f}"]
                         for ph in d["phases"]]))
    f = parts.get("fast")
    if f:
        out.append(("5. Fast engine, circle swap (avoidance on, preset safe)",
                    ["vehicles", "radius m", "simulated s", "wall s", "sim s / wall s", "neighbours / tick",
                     "wall us / tick", "min sep m", "note"],
                    [[str(r["vehicles"]), f"{r['radius_m']:.0f}", f"{r['sim_time_s']:.0f}", f"{r['wall_time_s']:.1f}",
                      f"{r['real_time_factor']:.1f}x", f"{r['neighbors_per_tick']:.1f}", f"{r['wall_us_per_tick']:.0f}",
                      "-" if r["min_separation_m"] is None else f"{r['min_separation_m']:.1f}",
                      f"limited to {r['time_limit_s']:g} s" if r["time_limit_s"] else
                      ("timed out" if r["timed_out"] else "complete")] for r in f["rows"]]))
    prof = (d or {}).get("profile")
    if prof:
        out.append(("3d. Where the daemon's loop thread goes (cProfile on its CPU clock: takeoff, idle, 10 neighbours)",
                    ["part", "calls / s", "us per call", "share of a core"],
                    [[r["part"], f"{r['calls_per_s']:.1f}", "-" if r["us_per_call"] is None else f"{r['us_per_call']:.0f}",
                      _pct(r["core_share"], 2)] for r in prof["rows"]]
                    + [["loop thread busy (all of the above and the event loop itself)",
                        f"{prof['loop_wakeups_per_s']:.0f} loop turns", "-", _pct(prof["busy_share"], 2)]]))
    if parts.get("batch"):
        from apfd.bench import batch
        out += batch.tables(parts["batch"])
    s = parts.get("stack")
    if s:
        out.append((f"6. Stack engine ({s['scenario']})",
                    ["vehicles", "result", "p99", "worst daemon p99", "p99 w/o machine stalls",
                     "late (>10 %) in stall window", "machine stalls",
                     "min sep m", "fast-engine min sep m", "CPU (cores)", "machine busy", "late starts", "why"],
                    [[str(r["vehicles"]), "pass" if r["passed"] else ("machine-bound" if r.get("machine_bound")
                                                                      else "FAIL"),
                      _pct(r["lateness"].get("p99_share")), _pct(r["worst_daemon_p99_share"]),
                      _pct(r.get("lateness_without_machine_stalls", {}).get("p99_share")),
                      _phase(r.get("late_in_stall_phase")), _stalls(r.get("stalls", {})),
                      "-" if r["min_separation_m"] is None else f"{r['min_separation_m']:.1f}",
                      "-" if r["fast_engine_min_separation_m"] is None else f"{r['fast_engine_min_separation_m']:.1f}",
                      f"{r['cpu'].get('cpu_cores', float('nan')):.2f}",
                      f"{r['cpu'].get('machine_busy_cores', float('nan')):.2f}", str(len(r["late_starters"])),
                      "; ".join(r["reasons"]) or "-"] for r in s["trials"]]))
    a = parts.get("airtime")
    if a:
        out.append(("7. The beacon on the air (802.11a, 6 Mb/s broadcast)",
                    ["MPDU B", "frame us", "channel us / beacon", "share per vehicle at 5 Hz", "vehicles"],
                    [[str(a["mpdu_b"]), f"{a['ppdu_us']:g}", f"{a['channel_time_per_frame_us']:g}",
                      _pct(a["per_vehicle_channel_share"], 3),
                      ", ".join(f"{v} at {k}" for k, v in a["vehicles"].items())]]))
    if parts.get("mc"):
        from apfd.bench import mc
        out.append(mc.table(parts["mc"]))
    return out


def text(result: dict) -> str:
    lines = []
    for title, header, rows in tables(result["parts"]):
        widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
        lines += ["", title, "  ".join(h.rjust(w) for h, w in zip(header, widths))]
        lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    t = result.get("targets", [])
    if t:
        lines += ["", "Targets"]
        for x in t:
            verdict = {True: "met", False: "MISSED", None: "-"}[x["met"]]
            lines.append(f"  {verdict:>6}  {x['target']}: {x['measured']} (wanted {x['wanted']})")
    return "\n".join(lines)


# --- docs/performance.md ---------------------------------------------------------------------

def run_of(result: dict) -> dict[str, Any]:
    """Which run a part's figures come from (for reports merged from several runs)."""
    m = result.get("machine", {})
    return {"date_utc": m.get("date_utc"), "commit": m.get("commit"), "load_average_start": m.get("load_average_start"),
            "quick": bool(result.get("quick"))}


def _runs_lines(result: dict) -> list[str]:
    runs = result.get("part_runs") or {}
    distinct = {(r.get("date_utc"), r.get("commit")) for r in runs.values()}
    if len(distinct) <= 1:
        return []
    lines = ["", "Merged from several runs (`tools/bench --only ... --merge OLD.json`): each part's figures come "
             "from one run:", ""]
    lines += _md_table(["part", "run (UTC)", "commit", "load average at its start", "its wall time"],
                       [[name, r.get("date_utc") or "?", f"`{r.get('commit') or '?'}`",
                         ", ".join(f"{x:.2f}" for x in r["load_average_start"]) if r.get("load_average_start") else "-",
                         f"{r['wall_s'] / 60:.1f} min" if r.get("wall_s") else "-"]
                        for name, r in runs.items()])
    return lines


def _machine_lines(m: dict) -> list[str]:
    lines = []
    st = m.get("stalls")
    if st and st.get("duration_s"):
        lines += ["", f"Scheduler check before the run: an idle process sleeping 2 ms at a time was not run for more "
                  f"than 6 ms {st['gaps']} times in {st['duration_s']:.0f} s ({_stalls(st)}, "
                  f"{st['stalled_share']:.1%} of the time stalled"
                  + (f"; {st['half_second_phase_peak_share']:.0%} of the stalls in one 0.1 s window of every half "
                     f"second, i.e. periodic at 2 Hz" if st.get("half_second_phase_peak_share", 0) > 0.5 else "")
                  + ")."]
    for d in m.get("damon") or []:
        if d.get("state") == "on":
            lines += [f"The kernel's DAMON monitor is on ({d.get('operations')}, sampling every "
                      f"{d.get('sample_us', 0) / 1e6:g} s, schemes {', '.join(d.get('schemes', [])) or 'none'}): "
                      f"its periodic physical-page scans are a likely source of periodic stalls."]
    return lines


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|",
            *("| " + " | ".join(r) + " |" for r in rows)]


def markdown(result: dict) -> str:
    m = result["machine"]
    parts = result["parts"]
    la = m.get("load_average_start")
    lines = [
        "# Performance",
        "",
        "<!-- GENERATED by tools/bench (make bench) from one run: do not edit by hand; re-run it. -->",
        "",
        f"**Generated by `tools/bench`{' --quick' if result.get('quick') else ''}** on {m['date_utc']}, "
        f"commit `{m.get('commit') or '?'}`, in {result.get('wall_s', 0) / 60:.1f} min.",
        f"Machine: {m['cpu_model']}, {m['cores']} cores"
        + (f" at {m['cpu_mhz']:.0f} MHz" if m.get("cpu_mhz") else "")
        + (f", {m['memory_mib'] / 1024:.1f} GiB" if m.get("memory_mib") else "")
        + f"; Linux {m['kernel']}; {m['implementation']} {m['python']}; mavsdk {m.get('mavsdk') or '?'}."
        + (f" Load average at the start: {la[0]:.2f}, {la[1]:.2f}, {la[2]:.2f}." if la else ""),
        *_machine_lines(m),
        *_runs_lines(result),
        "",
        "Ratios throughout: share of the 100 ms tick period, share of one core, simulated seconds",
        "per wall second. Micro-benchmarks give the median of several timed batches and the best",
        "batch (the cost with nothing else competing for the core).",
    ]
    t = result.get("targets", [])
    if t:
        lines += ["", "## Targets (issues 8 and 13)", ""]
        lines += _md_table(["target", "wanted", "measured", "verdict"],
                           [[x["target"], x["wanted"], x["measured"] or "-",
                             {True: "met", False: "**missed**", None: "-"}[x["met"]]] for x in t])
    for title, header, rows in tables(parts):
        lines += ["", f"## {title}", ""]
        lines += _md_table(header, rows)
        key = title.split(".")[0]
        if key not in NOTES and parts.get("batch"):
            from apfd.bench import batch
            NOTES.update(batch.NOTES)
        lines += ["", *NOTES.get(key, [])]
        if title.startswith("7.") and parts.get("airtime"):
            lines += [f"- {s}" for s in airtime.explain(parts["airtime"])]
            a12 = airtime.beacon_airtime(12.0, parts["airtime"]["beacon_hz"])
            lines += ["", *AIRTIME_NOTES,
                      f"A 12 Mb/s basic rate ({a12['ofdm_symbols']} symbols, a {a12['ppdu_us']:g} us frame, "
                      f"{a12['channel_time_per_frame_us']:g} us of channel per beacon) would carry "
                      + ", ".join(f"{v} at {k}" for k, v in a12["vehicles"].items()) + ", at a cost in range."]
    bounds = result.get("bounds")
    if bounds:
        lines += ["", "## What bounds the missed targets", ""] + [f"- {b}" for b in bounds]
    lines += ["", "## How to reproduce", "",
              "`make bench` (about 25 minutes; `tools/bench --quick` in a minute or two; `--only NAME` runs",
              "one part: controller, beacons, daemon, fast, batch, stack, airtime, mc). The JSON with every figure",
              "is written to `out/bench/bench.json`. Run it on a quiet machine: the lateness figures",
              "measure the scheduler as much as the daemon.", ""]
    return "\n".join(lines)


NOTES: dict[str, list[str]] = {
    "1": ["Neighbours are uniform in a 500 m disc around the vehicle, flying 0-10 m/s in random",
          "directions, 0-0.2 s old; the controller memory is carried from tick to tick. 'Gated in'",
          "counts the neighbours that repel (eq. 2); the rest cost a distance and a gate test."],
    "1b": ["What the daemon's control task does every tick apart from MAVSDK calls: expire and",
           "snapshot the neighbour table, convert every neighbour from WGS84 to the local NED frame,",
           "run tick.step, and build and serialise the flight-log record (every input and output).",
           "The first columns encode the record as JSON (`log.flight_format: jsonl`, json.dumps: a",
           "float's repr is most of it, and every neighbour is in the record twice, input and",
           "diagnostics); the last three as MessagePack, the daemon's default (the same dicts",
           "packed: the same values, NaN and every float bit for bit; `apfd-replay --export jsonl`",
           "gives the JSON back)."],
    "2": ["Encode includes the range checks and HMAC-SHA256 (keyed state precomputed, copied per",
          "packet); decode verifies the tag before reading values. The receive path is",
          "BeaconReceiver.handle: decode, verify, replay check, neighbour table. 'Spoofed' packets",
          "have the right shape and key id and a random tag, the costliest packet to reject."],
    "3-4": ["One real daemon (preset safe) flying a 20 km leg against the fake autopilot, beacons",
            "authenticated. Neighbours are a separate process sending 5 Hz beacons per simulated",
            "vehicle (a loose swarm 50-600 m around a centre flying north with the daemon) to",
            "127.255.255.255. Lateness comes from the daemon's own flight log (tick records); CPU is",
            "utime+stime of the daemon process (all its threads, MAVSDK's included) from /proc, over",
            "each of the phase's back-to-back windows: the figure is the median window's, the range",
            "of all its windows beside it (the same daemon's CPU over one window varies on this VM,",
            "from run to run, by more than the target's margin); 3c shows the median window. RSS is VmRSS",
            "at the end of the phase. The flood phase (one window) adds spoofed packets",
            "(see 3b) on top of the 100 neighbours. A stall monitor runs beside the daemon in its own",
            "process (sleeping 2 ms at a time, recording every wake-up more than 6 ms late): 'machine",
            "stalls' are the moments it was not run, 'ticks late by stalls' the daemon's late ticks",
            "(over 5 ms) at least half covered by one of them (the whole machine stood still, not the",
            "daemon), and 'p99 w/o machine stalls' the daemon's lateness without those ticks. The",
            "stalls on this kind of VM are periodic (2 Hz): 'late in stall window' counts the late ticks",
            "whose lateness spans the 0.1 s of each half second where most stalls begin (plus 0.1 s:",
            "the daemon, a bigger process than the monitor, stays stalled longer), against the share",
            "that window would catch by chance."],
    "3c": ["Per thread from /proc/PID/task: 'main' is the asyncio loop thread (ticks, beacons in and",
           "out, flight-log records, applying MAVSDK's telemetry); the other threads keep the process's",
           "name ('python'): MAVSDK's native threads (its telemetry callbacks park their values there),",
           "the flight log's fsync thread and the loop watchdog, summed. Resolution: one clock tick",
           "(10 ms) over the window. Wake-ups: the loop thread's voluntary context switches per second",
           "(each sleep and wake-up costs more on this VM than a tick's Python work, so the daemon",
           "wakes once per tick: the beacon sender and link watch share the tick's instants, beacons",
           "are read by the tick with the kernel's arrival stamps, MAVSDK's telemetry is applied by it)."],
    "3d": ["One more flight of the same daemon under cProfile timed by its asyncio thread's CPU clock",
           "(apfd.bench.cpuprofile; MAVSDK's native threads are not seen, see 3c), over the process's",
           "life: CPU time per part over the life's wall time, so shares read as shares of one core,",
           "all inflated alike by the profiler's own cost per call. Indented rows are inside the",
           "control tick. The rest of 'busy' is the event loop itself; 'loop turns' counts its",
           "iterations (a turn with callbacks ready does not sleep)."],
    "3b": ["Sent from one process with sendto in 1 ms batches; 'read by daemon' is the daemon's",
           "bad-tag drop counter (only the flood sends bad tags); the difference was dropped by the",
           "kernel (socket buffer full) before the daemon could read it."],
    "5": ["`configs/scenarios/suite/circle.yaml --set circle.n=N`: N vehicles on a circle (radius",
          "grows so that neighbours start 40 m apart) swapping to the opposite point, all meeting at",
          "the centre. The fast engine runs the daemon's very tick, the fake autopilot's model at",
          "50 Hz and a neighbour table per vehicle, on one core. A time limit keeps the largest run",
          "bounded; it still covers the crowded middle, the costliest part."],
    "6": ["A size passes when every daemon exits 0 having landed with its mission done, no pair",
          "comes closer than 15 m (true positions from the fake autopilots), and the pooled tick",
          "lateness p99 of all daemons while flying is under 10 % of the period. Every daemon hears",
          "every beacon (loopback has no range) and passes all N-1 neighbours to its controller.",
          "'Machine-bound': only the lateness missed, and it would not have without the ticks a",
          "machine-wide stall explains (see 3-4: the same stall monitor runs beside the swarm), or",
          "90 % of the late ticks fell in the machine's periodic stall window (which chance fills at",
          "most half); and the swarm's processes left a quarter of the cores idle, so the stalls were",
          "not its own load. Such a size counts as coping for the search, not as a pass.",
          "'CPU' is the summed CPU of the run's processes (autopilots and daemons) mid-flight, in",
          "cores; 'machine busy' is the whole machine (other work included). Sizes double, then",
          "bisect, within a wall-time budget. The fast-engine column is the same scenario on the",
          "fast engine: a loss of separation there too would be the controller's, not the machine's."],
    "8": ["apfd-mc on configs/mc/default.yaml: every encounter flown with off, paper and safe on the",
          "fast engine. 'Per core-s' counts this process's CPU time, so other load does not count;",
          "the Dask rows are wall time (1 and 2 worker processes on the same encounters), so their",
          "ratio, the scaling efficiency, is only as good as the machine's free cores (load average",
          "beside it). 'Workers busy': run time inside the workers over workers x wall time. 'All CPU'",
          "counts apfd-mc and its worker processes (start-up and shutdown included): runs per CPU-second",
          "with 2 workers over 1 is the scaling free cores would give; 'in the engine' is the share of it",
          "spent flying encounters, the rest is Dask, cluster start-up and the rows' round trips.",
          "The batch-engine row is one task of `apfd-mc --engine batch` in this process (every off run",
          "at once, then every other run at once); its rows of the encounters the serial row flew are",
          "compared with those, timing fields aside."],
}

AIRTIME_NOTES = [
    "Assumptions: one 20 MHz 802.11a (or 802.11p-like OFDM) channel at the 6 Mb/s base rate, every",
    "vehicle in range of every other (no spatial reuse, no hidden terminals), nothing else on the",
    "channel, the mean backoff counted in full per frame (several stations counting down together",
    "share idle slots, so this is slightly pessimistic). 100 % is the theoretical ceiling; broadcast",
    "frames are neither acknowledged nor retried, and their collision rate grows with the load, so",
    "50 % is a more sensible planning figure.",
]


# --- what bounds a missed target (from the figures of the same run) -------------------------

def bounds(parts: dict[str, Any]) -> list[str]:
    """Plain sentences, one per missed (or nearly missed) target, computed from the run."""
    out: list[str] = []
    c = parts.get("controller")
    if c:
        for preset in ("paper", "safe"):
            rows = sorted((r for r in c["rows"] if r["preset"] == preset), key=lambda r: r["neighbors"])
            if len(rows) >= 2 and rows[-1]["neighbors"] > rows[0]["neighbors"]:
                per = (rows[-1]["median_us"] - rows[0]["median_us"]) / (rows[-1]["neighbors"] - rows[0]["neighbors"])
                r100 = _row(rows, neighbors=100)
                if r100 and r100["median_us"] >= 1000:
                    out.append(f"(1) {preset}: {per:.1f} us per neighbour in CPython; 100 neighbours cost "
                               f"{r100['median_us']:.0f} us.")
    d = parts.get("daemon")
    if d:
        for ph in d["phases"]:
            lat = ph["lateness"]
            att = ph.get("lateness_attributed", {})
            own = att.get("own", {})
            st = ph.get("stalls", {})
            if lat.get("ticks") and lat["p99_share"] >= 0.05:
                msg = (f"(3) {ph['phase']}: tick lateness p99 {lat['p99_share']:.1%} of the period; "
                       f"{att.get('machine_late_ticks', 0)} of {lat['ticks']} ticks were late during a machine-wide "
                       f"stall (a monitor process saw {_stalls(st)}, with the machine "
                       f"{ph.get('machine_busy_cores', float('nan')):.2f} of {os.cpu_count()} cores busy); without "
                       f"them p99 is {own.get('p99_share', float('nan')):.1%}")
                ph_st = ph.get("late_in_stall_phase") or {}
                if ph_st.get("share") is not None:
                    msg += (f"; {ph_st['in_phase']} of the {ph_st['late_ticks']} ticks late by over 5 % fell in the "
                            f"machine's periodic stall window (chance {ph_st['chance']:.0%})")
                if own.get("p99_share", 1.0) < 0.05 or (ph_st.get("share") or 0) >= 0.9:
                    msg += ": the missed target is the machine's, not the daemon's"
                if st.get("half_second_phase_peak_share", 0) > 0.5:
                    msg += (f". The stalls are periodic: {st['half_second_phase_peak_share']:.0%} of them fall in one "
                            f"0.1 s window of every half second")
                out.append(msg + ".")
        idle = next((p for p in d["phases"] if p["phase"] == "idle"), None)
        n10 = next((p for p in d["phases"] if p["phase"] == "n10"), None)
        if idle and n10 and n10["cpu_core_share"] >= 0.03:
            tw = (c or {}).get("tick_work", {}).get("rows", [])
            t10 = _row(tw, neighbors=10)
            msg = (f"(4) CPU at 10 neighbours {n10['cpu_core_share']:.1%} of a core; with no neighbours at all the "
                   f"daemon used {idle['cpu_core_share']:.1%} (MAVSDK's telemetry and setpoints, the 10 Hz loop, "
                   f"5 Hz beacons, the flight log: see 3c)")
            if idle["cpu_core_share"] >= 0.03:
                msg += ", so the baseline, not the neighbours, misses the target"
            else:
                msg += f", under the target: the {n10['cpu_core_share'] - idle['cpu_core_share']:.1%} more with neighbours miss it"
                a, b = idle.get("thread_core_share") or {}, n10.get("thread_core_share") or {}
                if a and b:
                    msg += " (by thread, against the idle phase: " + ", ".join(
                        f"{k} {b.get(k, 0.0) - a.get(k, 0.0):+.1%}" for k in b) + ")"
            if t10:
                msg += (f"; the per-tick work at 10 neighbours is {t10['median_us']:.0f} us "
                        f"({t10['tick_share']:.2%} of a core at 10 Hz), {t10['parts_share']['record']:.0%} of it the "
                        f"flight-log record")
            out.append(msg + ".")
    f = parts.get("fast")
    if f and f["rows"]:
        r = max(f["rows"], key=lambda x: x["vehicles"])
        if r["vehicles"] >= 256 and r["real_time_factor"] < 10:
            ms = f.get("model_step", {}).get("median_us")
            n = r["vehicles"]
            msg = (f"(5) {n} vehicles: {r['real_time_factor']:.1f}x. Per simulated second the engine runs {10 * n} "
                   f"control ticks with {r['neighbors_per_tick']:.0f} neighbours each on average (the circle "
                   f"converges: everyone is within everyone's reach near the centre) at "
                   f"{r['wall_us_per_tick']:.0f} us of wall time per tick, all costs included")
            cr = sorted((x for x in (c or {}).get("rows", []) if x["preset"] == "safe"), key=lambda x: x["neighbors"])
            if len(cr) >= 2:
                per = (cr[-1]["median_us"] - cr[0]["median_us"]) / (cr[-1]["neighbors"] - cr[0]["neighbors"])
                ctl = 10 * n * (cr[0]["median_us"] + per * r["neighbors_per_tick"]) * 1e-6
                msg += (f"; the controller alone needs about {ctl:.2f} s per simulated second "
                        f"({10 * n} x ({cr[0]['median_us']:.0f} + {per:.1f} x {r['neighbors_per_tick']:.0f}) us), "
                        f"a ceiling of {1 / ctl:.1f}x")
            if ms:
                phys = 50 * n * ms * 1e-6
                msg += (f"; the 50 Hz vehicle model {50 * n} x {ms:.1f} us = {phys:.3f} s (ceiling {1 / phys:.0f}x). "
                        f"One CPython core cannot reach 10x with the scalar engine: see 5b, the batch engine")
            out.append(msg + ".")
    s = parts.get("stack")
    if s and s["trials"]:
        best = s["largest_passing"]
        coping = [t for t in s["trials"] if t["passed"] or t.get("machine_bound")]
        fails = [t for t in s["trials"] if not (t["passed"] or t.get("machine_bound"))]
        if best < 32:
            msg = f"(6) largest real-time swarm {best} vehicles by the strict criterion"
            if coping:
                big = max(coping, key=lambda t: t["vehicles"])
                msg += (f", {big['vehicles']} counting the machine-bound sizes (every late tick but a few fell in "
                        f"the machine's periodic stall window, with the swarm's own processes using "
                        f"{big['cpu'].get('cpu_cores', float('nan')):.2f} of {os.cpu_count()} cores)")
            ref = max(coping, key=lambda t: t["vehicles"]) if coping else min(fails, key=lambda t: t["vehicles"])
            cpu = ref["cpu"].get("cpu_cores")
            if cpu:
                per = cpu / ref["vehicles"]
                msg += (f"; at {ref['vehicles']} vehicles the run's processes used {cpu:.2f} cores, "
                        f"{per:.1%} of a core per vehicle (daemon + fake autopilot), so {os.cpu_count()} cores "
                        f"hold at most about {os.cpu_count() / per:.0f} such vehicles, fewer as each daemon's "
                        f"work grows with the number of neighbours it hears")
            if fails:
                first = min(fails, key=lambda t: t["vehicles"])
                ph = first.get("late_in_stall_phase") or {}
                msg += f"; {first['vehicles']} failed: {'; '.join(first['reasons'])}"
                if ph.get("share") is not None:
                    msg += (f" ({ph['in_phase']} of its {ph['late_ticks']} late ticks in the stall window, chance "
                            f"{ph['chance']:.0%}; without the monitor-matched stalls p99 "
                            f"{first.get('lateness_without_machine_stalls', {}).get('p99_share', float('nan')):.1%}; "
                            f"the machine was {first['cpu'].get('machine_busy_cores', float('nan')):.2f} cores busy)")
            out.append(msg + ".")
    if parts.get("batch"):
        from apfd.bench import batch
        out += batch.bounds(parts["batch"])
    return out
