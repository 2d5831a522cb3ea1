"""Benchmark pieces behind ``tools/bench`` (``make bench``); see docs/performance.md.

Each part is a function returning a JSON-ready dict, so the tool can run any subset:

- :mod:`apfd.bench.micro`: controller cost per tick, beacon codec and receive path;
- :mod:`apfd.bench.daemon_load`: a real daemon against the fake autopilot, with simulated
  neighbours and a spoofed flood (tick lateness, CPU, memory);
- :mod:`apfd.bench.traffic`: the beacon sender and flood processes it uses;
- :mod:`apfd.bench.engines`: the fast engine's real-time factor and the stack engine's
  largest real-time swarm;
- :mod:`apfd.bench.airtime`: the beacon on the air, and how many fit one 802.11a channel;
- :mod:`apfd.bench.report`: machine description, the printed table, the markdown page.

Nothing here is imported by the daemon; timing lives here and never in a test.
"""
