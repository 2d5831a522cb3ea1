"""One logging setup: every event carries the fields bound once (the vehicle id), in threads too."""

from __future__ import annotations

import io
import json
import threading

from apfd.shell import logsetup


def test_the_vehicle_id_is_on_every_event_also_from_a_thread() -> None:
    out = io.StringIO()
    logsetup.configure("json", "info", stream=out, vehicle_id=7)
    log = logsetup.get("apfd.test")
    log.info("from_the_loop", x=1)
    t = threading.Thread(target=lambda: log.warning("from_a_thread"))
    t.start()
    t.join()
    log.debug("filtered_out")
    events = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [e["event"] for e in events] == ["from_the_loop", "from_a_thread"]
    assert all(e["vehicle_id"] == 7 for e in events)
    assert events[0]["x"] == 1 and events[1]["level"] == "warning"
