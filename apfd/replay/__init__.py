"""Replay: flight logs and .tlog files re-run through the same pure core."""
