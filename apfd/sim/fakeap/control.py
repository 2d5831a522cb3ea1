"""The fake autopilot's control requests (the control socket's JSON commands, server side).

:class:`ControlMixin` checks and carries out one decoded request and returns the reply
object; the socket itself is in :mod:`apfd.sim.fakeap.main`, the client is
:class:`apfd.sim.control.FakeApControl`. The commands are listed in :mod:`apfd.sim.fakeap`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from apfd.sim.model import Mode


@dataclass
class AdsbTrack:
    """A non-cooperative vehicle flying a constant velocity (NED about the origin)."""

    icao: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    callsign: str
    emitter_type: int
    squawk: int


class ControlError(ValueError):
    """A control request that cannot be carried out (the reply says why)."""


def _f(req: dict[str, Any], key: str, default: float | None = None) -> float:
    value = req.get(key, default)
    if value is None:
        raise ControlError(f"missing '{key}'")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ControlError(f"'{key}' must be a finite number, got {value!r}")
    return float(value)


class ControlMixin:
    """One control request in, one reply object out."""

    def control(self, req: Any, now_s: float) -> dict[str, Any]:
        """Handle one control request (a decoded JSON object); returns the reply object."""
        self.counters["control_requests"] += 1
        reply: dict[str, Any]
        try:
            if not isinstance(req, dict):
                raise ControlError("request must be a JSON object")
            cmd = req.get("cmd")
            handler = self._control_handlers().get(cmd) if isinstance(cmd, str) else None
            if handler is None:
                raise ControlError(f"unknown cmd {cmd!r}")
            reply = {"ok": True, **handler(req, now_s)}
        except ControlError as exc:
            self.counters["control_errors"] += 1
            reply = {"ok": False, "error": str(exc)}
        if isinstance(req, dict) and "id" in req:
            reply["id"] = req["id"]
        return reply

    def _control_handlers(self) -> dict[str, Callable[[dict[str, Any], float], dict[str, Any]]]:
        return {
            "set_mode": self._c_set_mode,
            "link_silence": self._c_link_silence,
            "gps_loss": self._c_gps_loss,
            "gps_degrade": self._c_gps_degrade,
            "reboot": self._c_reboot,
            "adsb": self._c_adsb,
            "adsb_remove": self._c_adsb_remove,
            "truth": lambda req, now: {"truth": self.truth(now)},
            "status": lambda req, now: self.status(now),
            "shutdown": self._c_shutdown,
        }

    def _c_set_mode(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        mode = req.get("mode")
        if isinstance(mode, str):
            try:
                mode = Mode[mode.upper()].value
            except KeyError:
                raise ControlError(f"unknown mode {mode!r}") from None
        if isinstance(mode, bool) or not isinstance(mode, int):
            raise ControlError("'mode' must be an ArduCopter mode number or name")
        reason = self.set_mode(mode, now_s)
        if reason is not None:
            raise ControlError(reason)
        return {"mode": self.state.mode}

    def _c_link_silence(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        seconds = _f(req, "seconds")
        if seconds < 0:
            raise ControlError("'seconds' must be >= 0")
        self.link_silence(seconds, now_s)
        return {"silent_until_s": round(self._silent_until - now_s, 3)}

    def _c_gps_loss(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        seconds = _f(req, "seconds")
        self.gps_loss(seconds, now_s)
        return {"gps_lost": self.gps_lost(now_s)}

    def _c_gps_degrade(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        error_m = _f(req, "error_m")
        if error_m < 0:
            raise ControlError("'error_m' must be >= 0")
        self.gps_degrade(error_m)
        return {"gps_error_m": error_m}

    def _c_reboot(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        self.reboot(now_s)
        return {"silent_s": self.config.reboot_silence_s, "in_air": self.state.in_air}

    def _c_adsb(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        icao = req.get("icao")
        if isinstance(icao, bool) or not isinstance(icao, int) or not 0 <= icao <= 0xFFFFFF:
            raise ControlError("'icao' must be an integer 0..0xFFFFFF")
        if "down_m" in req:
            down = _f(req, "down_m")
        else:
            down = self.origin.alt_m - _f(req, "alt_m")
        callsign = req.get("callsign", f"FAKE{icao % 10000:04d}")
        if not isinstance(callsign, str) or len(callsign) > 8 or not callsign.isascii():
            raise ControlError("'callsign' must be ASCII, at most 8 characters")
        track = AdsbTrack(
            icao,
            _f(req, "north_m"),
            _f(req, "east_m"),
            down,
            _f(req, "vn_m_s", 0.0),
            _f(req, "ve_m_s", 0.0),
            _f(req, "vd_m_s", 0.0),
            callsign,
            int(_f(req, "emitter_type", 1)),
            int(_f(req, "squawk", 1200)),
        )
        self.adsb[icao] = track
        return {"adsb": len(self.adsb)}

    def _c_adsb_remove(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        icao = req.get("icao")
        if icao == "all":
            self.adsb.clear()
        elif self.adsb.pop(icao, None) is None:  # type: ignore[arg-type]
            raise ControlError(f"no ADS-B vehicle {icao!r}")
        return {"adsb": len(self.adsb)}

    def _c_shutdown(self, req: dict[str, Any], now_s: float) -> dict[str, Any]:
        self.shutdown_requested = True
        return {}
