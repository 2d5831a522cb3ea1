"""Client for the fake autopilot's control socket (fault injection and truth).

The protocol is documented in :mod:`apfd.sim.fakeap`: one JSON object per UDP datagram to
``127.0.0.1:PORT``, one JSON reply. Every call blocks for at most ``timeout_s`` and raises
:class:`FakeApControlError` on a timeout or an ``{"ok": false}`` reply. From asyncio code,
run calls in a thread (``await asyncio.to_thread(ctl.truth)``); they take about a
millisecond on loopback.
"""

from __future__ import annotations

import itertools
import json
import socket
import time
from typing import Any

__all__ = ["FakeApControl", "FakeApControlError"]


class FakeApControlError(RuntimeError):
    """The fake autopilot refused a request, or did not answer in time."""


class FakeApControl:
    """Blocking client: ``FakeApControl(port).truth()``. Not thread-safe; one per thread."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout_s: float = 2.0) -> None:
        self.addr = (host, port)
        self.timeout_s = timeout_s
        self._ids = itertools.count(1)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> FakeApControl:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(self, cmd: str, **fields: Any) -> dict[str, Any]:
        """Send one command and wait for its reply (matched by id; stale replies skipped)."""
        req_id = next(self._ids)
        payload = json.dumps({"cmd": cmd, "id": req_id, **fields}).encode()
        deadline = time.monotonic() + self.timeout_s
        self._sock.sendto(payload, self.addr)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise FakeApControlError(f"no reply to {cmd!r} from {self.addr} in {self.timeout_s} s")
            self._sock.settimeout(remaining)
            try:
                data, _ = self._sock.recvfrom(65535)
            except TimeoutError:
                continue
            except ConnectionRefusedError:
                raise FakeApControlError(f"nothing listening on {self.addr}") from None
            try:
                reply = json.loads(data)
            except json.JSONDecodeError:
                continue
            if not isinstance(reply, dict) or reply.get("id") != req_id:
                continue
            if not reply.get("ok"):
                raise FakeApControlError(f"{cmd}: {reply.get('error', 'refused')}")
            return reply

    # --- one method per command -----------------------------------------------------------

    def set_mode(self, mode: int | str) -> int:
        """A pilot (RC) mode change; returns the new mode number."""
        return int(self.request("set_mode", mode=mode)["mode"])

    def link_silence(self, seconds: float) -> None:
        """Send nothing and ignore all input for ``seconds``."""
        self.request("link_silence", seconds=seconds)

    def gps_loss(self, seconds: float) -> None:
        """Lose the GPS fix for ``seconds`` (0 restores it now)."""
        self.request("gps_loss", seconds=seconds)

    def gps_degrade(self, error_m: float) -> None:
        """Set the GPS error radius in metres (0 = perfect)."""
        self.request("gps_degrade", error_m=error_m)

    def reboot(self) -> None:
        """Restart the autopilot process (2 s silent; streams must be re-requested)."""
        self.request("reboot")

    def adsb(
        self,
        icao: int,
        north_m: float,
        east_m: float,
        alt_m: float,
        vn_m_s: float = 0.0,
        ve_m_s: float = 0.0,
        vd_m_s: float = 0.0,
        **extra: Any,
    ) -> None:
        """Add or update a non-cooperative ADS-B vehicle (``alt_m`` AMSL, constant velocity)."""
        self.request(
            "adsb", icao=icao, north_m=north_m, east_m=east_m, alt_m=alt_m,
            vn_m_s=vn_m_s, ve_m_s=ve_m_s, vd_m_s=vd_m_s, **extra,
        )

    def adsb_remove(self, icao: int | str) -> None:
        """Remove one ADS-B vehicle, or ``"all"``."""
        self.request("adsb_remove", icao=icao)

    def truth(self) -> dict[str, Any]:
        """The true state now (the truth-file line format)."""
        return dict(self.request("truth")["truth"])

    def status(self) -> dict[str, Any]:
        """Mode, armed, landed, position_ok, gps state, streams, ADS-B, counters."""
        reply = self.request("status")
        reply.pop("ok", None)
        reply.pop("id", None)
        return reply

    def shutdown(self) -> None:
        """Ask the fake autopilot to exit cleanly."""
        self.request("shutdown")
