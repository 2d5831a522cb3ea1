"""apfd-monitor: the ground view of the swarm (passive beacon listener, terminal and web views,
recording). See :mod:`apfd.monitor.cli` and docs/operator.md."""
