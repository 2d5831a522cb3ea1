"""structlog, configured in one place: JSON lines when stderr is not a terminal, colour when it is.

The daemon and the fake autopilot both log through it; ``configure(..., vehicle_id=3)`` puts
the fields given on every event of the process, threads (the loop watchdog) included.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

import structlog

LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}


def configure(fmt: str = "auto", level: str = "info", stream=None, **process_fields: Any) -> None:
    """Set up structlog for the process. ``fmt``: auto, json or console; ``process_fields``
    (e.g. ``vehicle_id``) go on every event."""
    stream = stream or sys.stderr
    if fmt == "auto":
        fmt = "console" if getattr(stream, "isatty", lambda: False)() else "json"
    renderer = (structlog.dev.ConsoleRenderer(colors=True) if fmt == "console"
                else structlog.processors.JSONRenderer())

    def add_process_fields(logger: Any, method: str, event: dict[str, Any]) -> dict[str, Any]:
        for key, value in process_fields.items():
            event.setdefault(key, value)
        return event

    structlog.configure(
        processors=[
            add_process_fields,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(LEVELS[level]),
        logger_factory=structlog.PrintLoggerFactory(file=stream),
        cache_logger_on_first_use=False,
    )


def get(name: str = "apfd"):
    return structlog.get_logger(name)
