"""Fault injection in the fake autopilot: reboots, link silence, GPS loss and degradation.

:class:`FaultsMixin` holds what the control socket (:mod:`apfd.sim.fakeap.control`) asks for
and what the faults do as time passes (the EKF failsafe, the end of a reboot).
"""

from __future__ import annotations

import math
from dataclasses import replace

from apfd.sim import model
from apfd.sim.fakeap.protocol import M
from apfd.sim.model import Mode

GPS_LOSS_DRIFT_M_S = 0.5  # how fast the estimate wanders while the GPS is lost


class FaultsMixin:
    """The injected faults and their effects over time."""

    def _update_faults(self, now_s: float) -> None:
        if self._reboot_end != -math.inf and now_s >= self._reboot_end:
            self._reboot_end = -math.inf
            self._boot(now_s, ekf_instant=self.state.in_air)
            self._pending.append(self._text(M.MAV_SEVERITY_INFO, "ArduCopter V4.6.0 (apfd fakeap)"))
        if not self.gps_lost(now_s) and (self._drift_n or self._drift_e):
            self._drift_n = self._drift_e = 0.0  # GPS back: the EKF snaps to it again
        fs = self.config.ekf_failsafe_s
        if (
            fs > 0.0
            and self.gps_lost(now_s)
            and now_s - self._gps_loss_start >= fs
            and self.state.in_air
            and self.state.mode in model.POSITION_MODES
        ):
            self.state = model.set_mode(self.state, Mode.LAND).state
            self._pending.append(self._text(M.MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND Mode"))

    def reboot(self, now_s: float) -> None:
        """Simulate the autopilot process restarting (see the module doc of fakeap)."""
        self._silent_until = now_s + self.config.reboot_silence_s
        self._reboot_end = self._silent_until
        self._streams = {}
        if self.state.in_air:
            # The vehicle keeps flying; the restarted autopilot holds position, still armed.
            self.state = model.set_mode(self.state, Mode.BRAKE).state
        else:
            self.state = replace(
                model.set_mode(self.state, self.config.initial_mode).state, armed=False
            )
            self._home_set = False
            self._was_ready = False
        self._boot_s = now_s  # time_boot_ms restarts; the EKF delay counts again on the ground

    def link_silence(self, seconds: float, now_s: float) -> None:
        self._silent_until = max(self._silent_until, now_s + seconds)

    def gps_loss(self, seconds: float, now_s: float) -> None:
        if seconds <= 0:
            self._gps_loss_until = -math.inf
            return
        if not self.gps_lost(now_s):
            self._gps_loss_start = now_s
            angle = self._rng.uniform(0.0, 2.0 * math.pi)
            self._drift_dir = (math.cos(angle), math.sin(angle))
        self._gps_loss_until = now_s + seconds

    def gps_degrade(self, error_m: float) -> None:
        old = self.gps_err
        if old.radius_m > 0 and error_m > 0:
            k = error_m / old.radius_m
            self.gps_err = replace(
                old,
                radius_m=error_m,
                north_m=old.north_m * k,
                east_m=old.east_m * k,
                drive_n_m=old.drive_n_m * k,
                drive_e_m=old.drive_e_m * k,
            )
        else:
            self.gps_err = model.gps_error(error_m, self.config.seed)
