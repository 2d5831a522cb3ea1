"""The imperative shell: the daemon, its I/O edges (MAVSDK, UDP, files, systemd) and the `apfd` CLI."""
