"""The fake ArduCopter: its sans-I/O core directly, then the process through real MAVSDK 4.x."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest
from fakeap_fixtures import free_udp_port, running_fakeap, start_fakeap, stop_fakeap
from pymavlink.dialects.v20 import ardupilotmega as M

from apfd.sim.fakeap import main as fakeap
from apfd.sim.control import FakeApControl, FakeApControlError
from apfd.sim.fakeap import FakeApConfig, FakeAutopilot
from apfd.sim.model import Mode

# ============================================================================================
# Sans-I/O core: bytes in, bytes out, time as an argument.
# ============================================================================================

GCS_SYS, GCS_COMP = 245, 190


class Gcs:
    """A pymavlink GCS talking to a FakeAutopilot object."""

    def __init__(self, ap: FakeAutopilot) -> None:
        self.ap = ap
        self.tx = M.MAVLink(None, srcSystem=GCS_SYS, srcComponent=GCS_COMP)
        self.rx = M.MAVLink(None)

    def parse(self, packets: list[bytes]) -> list[Any]:
        out = []
        for p in packets:
            out.extend(self.rx.parse_buffer(p) or [])
        return out

    def send(self, msg: Any, now: float) -> list[Any]:
        return self.parse(self.ap.receive(msg.pack(self.tx), now))

    def command(self, now: float, command: int, *params: float, target: int = 1) -> list[Any]:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        return self.send(self.tx.command_long_encode(target, 1, command, 0, *p), now)

    def ack(self, now: float, command: int, *params: float) -> int:
        acks = [m for m in self.command(now, command, *params) if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == command
        assert (acks[0].target_system, acks[0].target_component) == (GCS_SYS, GCS_COMP)
        return int(acks[0].result)

    def tick(self, now: float) -> list[Any]:
        return self.parse(self.ap.tick(now))

    def run(self, t0: float, t1: float, dt: float = 0.02) -> list[Any]:
        msgs = []
        t = t0
        while t < t1 - 1e-9:
            t += dt
            msgs.extend(self.tick(t))
        return msgs


def new_ap(**cfg: Any) -> tuple[FakeAutopilot, Gcs]:
    ap = FakeAutopilot(FakeApConfig(**{"ekf_delay_s": 2.0, **cfg}), now_s=0.0)
    return ap, Gcs(ap)


def types(msgs: list[Any]) -> set[str]:
    return {m.get_type() for m in msgs}


def flying_ap(alt_m: float = 10.0, **cfg: Any) -> tuple[FakeAutopilot, Gcs, float]:
    ap, g = new_ap(**cfg)
    g.run(0.0, 2.5)
    assert g.ack(2.5, M.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED) == M.MAV_RESULT_ACCEPTED
    assert g.ack(2.5, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.ack(2.5, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == M.MAV_RESULT_ACCEPTED
    g.run(2.5, 20.0)
    return ap, g, 20.0


def test_only_heartbeat_until_streams_are_requested():
    ap, g = new_ap()
    msgs = g.run(0.0, 3.0)
    # Besides heartbeats, only the one-off events: "EKF3 IMU0 is using GPS" and the new home.
    assert types(msgs) == {"HEARTBEAT", "STATUSTEXT", "HOME_POSITION"}
    assert sum(m.get_type() != "HEARTBEAT" for m in msgs) == 2
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert 3 <= len(hb) <= 4
    assert (hb[0].type, hb[0].autopilot, hb[0].custom_mode) == (2, 3, Mode.STABILIZE)
    assert hb[0].base_mode & 1 and not hb[0].base_mode & 128
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in msgs)


def test_set_message_interval_streams_at_the_rate_and_minus_one_stops():
    ap, g = new_ap()
    assert g.ack(0.0, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000) == M.MAV_RESULT_ACCEPTED  # GLOBAL_POSITION_INT at 10 Hz
    msgs = g.run(0.0, 2.0)
    n = sum(m.get_type() == "GLOBAL_POSITION_INT" for m in msgs)
    assert 19 <= n <= 21
    assert g.ack(2.0, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1) == M.MAV_RESULT_ACCEPTED
    assert "GLOBAL_POSITION_INT" not in types(g.run(2.0, 3.0))
    assert g.ack(3.0, M.MAV_CMD_SET_MESSAGE_INTERVAL, 999, 100_000) == M.MAV_RESULT_FAILED  # no such message


def test_request_message_once_and_home_only_when_known():
    ap, g = new_ap(ekf_delay_s=1.0)
    msgs = g.command(0.0, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert [m.get_type() for m in msgs] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    assert msgs[0].result == M.MAV_RESULT_ACCEPTED and msgs[1].capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert g.ack(0.0, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_FAILED  # no home before the position estimate
    home_pushed = [m for m in g.run(0.0, 1.5) if m.get_type() == "HOME_POSITION"]
    assert len(home_pushed) == 1  # sent by itself once home is set
    msgs = g.command(1.5, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert types(msgs) == {"COMMAND_ACK", "HOME_POSITION"}
    home = [m for m in msgs if m.get_type() == "HOME_POSITION"][0]
    assert home.latitude == round(-35.363261 * 1e7) and home.altitude == 584_000


def test_unknown_command_unsupported_and_other_targets_ignored():
    ap, g = new_ap()
    assert g.ack(0.0, 31000, 1) == M.MAV_RESULT_UNSUPPORTED
    assert g.command(0.0, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=7) == []  # for another vehicle: silence


def test_arming_refused_with_statustext_until_position_estimate():
    ap, g = new_ap(ekf_delay_s=2.0)
    msgs = g.command(0.5, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert msgs[0].get_type() == "COMMAND_ACK" and msgs[0].result == M.MAV_RESULT_FAILED
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert texts == ["PreArm: Need Position Estimate"]
    g.run(0.5, 2.1)
    assert g.ack(2.1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    hb = [m for m in g.run(2.1, 3.2) if m.get_type() == "HEARTBEAT"]
    assert hb and hb[-1].base_mode & 128


def test_force_arm_skips_prearm_and_disarm_in_flight_refused():
    ap, g = new_ap(ekf_delay_s=100.0)
    assert g.ack(0.0, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == M.MAV_RESULT_ACCEPTED
    ap2, g2, t = flying_ap()
    assert g2.ack(t, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED
    assert ap2.state.armed


def test_sys_status_prearm_bit_only_when_ready():
    ap, g = new_ap(ekf_delay_s=1.0)
    g.ack(0.0, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYS_STATUS, 200_000)
    early = [m for m in g.run(0.0, 0.5) if m.get_type() == "SYS_STATUS"]
    late = [m for m in g.run(0.5, 1.5) if m.get_type() == "SYS_STATUS"]
    assert not early[-1].onboard_control_sensors_health & 0x10000000
    assert late[-1].onboard_control_sensors_health & 0x10000000
    assert late[-1].onboard_control_sensors_present & 0x20  # GPS present


def test_guided_mode_needs_position_and_takeoff_needs_guided():
    ap, g = new_ap(ekf_delay_s=5.0)
    assert g.ack(0.0, M.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED) == M.MAV_RESULT_FAILED
    assert g.ack(0.0, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == M.MAV_RESULT_ACCEPTED
    assert g.ack(0.0, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED  # still STABILIZE


def test_takeoff_velocity_setpoint_and_timeout():
    ap, g, t = flying_ap(10.0)
    assert ap.state.altitude_m == pytest.approx(10.0, abs=0.1)
    sp = g.tx.set_position_target_local_ned_encode(0, 1, 1, 1, 0x09C7, 0, 0, 0, 4.0, 0, 0, 0, 0, 0, 0, 0)
    for _ in range(100):  # 20 Hz for 5 s
        g.send(sp, t)
        g.run(t, t + 0.05)
        t += 0.05
    assert ap.state.vn_m_s == pytest.approx(4.0, abs=0.01)
    g.run(t, t + 8.0)  # no refresh: dropped after GUID_TIMEOUT, the vehicle stops
    assert ap.state.speed_m_s < 0.01 and ap.state.armed


def test_position_targets_and_wrong_frames_are_ignored_and_counted():
    ap, g, t = flying_ap(10.0)
    pos = g.tx.set_position_target_local_ned_encode(0, 1, 1, 1, 0x0DF8, 50, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0)
    g.send(pos, t)
    assert ap.counters["setpoints_ignored"] == 1
    g.run(t, t + 2.0)
    assert ap.state.speed_m_s < 0.01


def test_body_frame_velocity_is_rotated_by_yaw():
    ap, g, t = flying_ap(10.0)
    yaw = ap.state.yaw_deg  # the SITL start yaw, 353°
    sp = g.tx.set_position_target_local_ned_encode(0, 1, 1, 8, 0x0DC7, 0, 0, 0, 5.0, 0, 0, 0, 0, 0, 0, 0)
    for _ in range(60):
        g.send(sp, t)
        g.run(t, t + 0.05)
        t += 0.05
    heading = math.degrees(math.atan2(ap.state.ve_m_s, ap.state.vn_m_s)) % 360
    assert heading == pytest.approx(yaw, abs=0.5)


def test_garbage_is_counted_not_fatal():
    ap, g = new_ap()
    for junk in (b"", b"\xfd\x09garbage", bytes(range(256)), b"\xfe" * 300):
        assert ap.receive(junk, 0.0) == []
    assert ap.counters["rx_bad"] >= 1
    assert g.ack(0.0, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED  # still answering


def test_link_silence_drops_input_and_output_but_flies_on():
    ap, g, t = flying_ap(10.0)
    ap.control({"cmd": "link_silence", "seconds": 2.0}, t)
    assert g.command(t, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == []
    assert g.run(t, t + 1.9) == []
    assert "HEARTBEAT" in types(g.run(t + 1.9, t + 3.5))
    assert ap.state.in_air


def test_gps_loss_reports_no_fix_and_drift_then_recovers():
    ap, g, t = flying_ap(10.0)
    g.ack(t, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GPS_RAW_INT, 200_000)
    ap.control({"cmd": "gps_loss", "seconds": 4.0}, t)
    msgs = g.run(t, t + 3.0)
    gps = [m for m in msgs if m.get_type() == "GPS_RAW_INT"]
    assert gps and all(m.fix_type <= 1 and m.satellites_visible == 0 for m in gps)
    n, e, _ = ap.reported_ned(t + 3.0)
    drift = math.hypot(n - ap.state.north_m, e - ap.state.east_m)
    assert drift == pytest.approx(0.5 * 3.0, abs=0.1)
    assert g.ack(t + 3.0, M.MAV_CMD_DO_SET_MODE, 1, Mode.LOITER) == M.MAV_RESULT_FAILED  # needs position
    gps = [m for m in g.run(t + 3.0, t + 5.0) if m.get_type() == "GPS_RAW_INT"]
    assert gps[-1].fix_type == 3
    n, e, _ = ap.reported_ned(t + 5.0)
    assert (n, e) == (ap.state.north_m, ap.state.east_m)


def test_gps_error_offsets_reported_position_not_truth():
    ap, g, t = flying_ap(10.0, gps_error_m=5.0, seed=3)
    n, e, _ = ap.reported_ned(t)
    off = math.hypot(n - ap.state.north_m, e - ap.state.east_m)
    assert 0.0 < off <= 5.0
    truth = ap.truth(t)
    assert (truth["north_m"], truth["east_m"]) == pytest.approx((ap.state.north_m, ap.state.east_m), abs=1e-3)


def test_reboot_in_air_goes_silent_resets_streams_and_holds():
    ap, g, t = flying_ap(10.0)
    g.ack(t, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000)
    assert ap.control({"cmd": "reboot"}, t)["ok"]
    assert g.run(t, t + 1.9) == []
    after = g.run(t + 1.9, t + 5.0)
    assert "HEARTBEAT" in types(after) and "GLOBAL_POSITION_INT" not in types(after)
    hb = [m for m in after if m.get_type() == "HEARTBEAT"][-1]
    assert hb.custom_mode == Mode.BRAKE and hb.base_mode & 128
    assert ap.state.in_air and ap.position_ok(t + 5.0)


def test_reboot_on_ground_disarmed_redoes_ekf_delay():
    ap, g = new_ap(ekf_delay_s=2.0)
    g.run(0.0, 3.0)
    assert ap.position_ok(3.0)
    ap.control({"cmd": "reboot"}, 3.0)
    g.run(3.0, 5.5)
    assert not ap.position_ok(5.5)
    g.run(5.5, 7.5)
    assert ap.position_ok(7.5)


def test_adsb_vehicle_sent_only_when_requested_and_moves():
    ap, g = new_ap()
    r = ap.control({"cmd": "adsb", "icao": 0xABCDE, "north_m": 100.0, "east_m": 0.0,
                    "alt_m": 600.0, "vn_m_s": -10.0, "ve_m_s": 0.0}, 0.0)  # fmt: skip
    assert r["ok"]
    assert "ADSB_VEHICLE" not in types(g.run(0.0, 2.0))
    g.ack(2.0, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ADSB_VEHICLE, 500_000)
    adsb = [m for m in g.run(2.0, 4.0) if m.get_type() == "ADSB_VEHICLE"]
    assert 3 <= len(adsb) <= 5
    first, last = adsb[0], adsb[-1]
    assert first.ICAO_address == 0xABCDE and first.altitude == pytest.approx(600_000, abs=2)
    assert first.hor_velocity == 1000 and first.heading == 18000
    assert last.lat < first.lat  # flying south
    assert ap.control({"cmd": "adsb_remove", "icao": 0xABCDE}, 4.0)["ok"]
    assert "ADSB_VEHICLE" not in types(g.run(4.0, 5.0))


@pytest.mark.parametrize(
    "req, error",
    [
        ({"cmd": "nope"}, "unknown cmd"),
        ([1, 2], "JSON object"),
        ({"cmd": "link_silence"}, "missing 'seconds'"),
        ({"cmd": "link_silence", "seconds": "x"}, "finite number"),
        ({"cmd": "gps_degrade", "error_m": -1}, ">= 0"),
        ({"cmd": "set_mode", "mode": 99}, "Unknown mode"),
        ({"cmd": "set_mode", "mode": "FLYAWAY"}, "unknown mode"),
        ({"cmd": "adsb", "icao": -1, "north_m": 0, "east_m": 0, "alt_m": 0}, "icao"),
    ],
)
def test_control_errors_are_replies_not_crashes(req, error):
    ap, g = new_ap()
    reply = ap.control(req, 0.0)
    assert reply["ok"] is False and error in reply["error"]
    assert ap.counters["control_errors"] == 1


def test_control_pilot_mode_change_shows_in_heartbeat_and_echoes_id():
    ap, g, t = flying_ap(10.0)
    reply = ap.control({"cmd": "set_mode", "mode": "LOITER", "id": 7}, t)
    assert reply == {"ok": True, "mode": Mode.LOITER, "id": 7}
    hb = [m for m in g.run(t, t + 1.5) if m.get_type() == "HEARTBEAT"]
    assert hb[-1].custom_mode == Mode.LOITER


def test_sitl_personality_defaults():
    args = fakeap.build_parser().parse_args(["--sitl", "--instance", "2"])
    cfg, out = fakeap.config_from_args(args)
    assert out == ("127.0.0.1", 14570) and cfg.sysid == 3
    assert cfg.ekf_delay_s == 35.0 and cfg.gps_fix_delay_s > 0 and cfg.initial_mode == Mode.STABILIZE
    args = fakeap.build_parser().parse_args(["--sitl", "--sysid", "9", "--ekf-delay-s", "1"])
    cfg, out = fakeap.config_from_args(args)
    assert (cfg.sysid, cfg.ekf_delay_s, out) == (9, 1.0, ("127.0.0.1", 14550))


def test_sitl_gps_fix_delay_reports_zero_lat_lon():
    ap, g = new_ap(gps_fix_delay_s=3.0, ekf_delay_s=10.0)
    g.ack(0.0, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000)
    early = [m for m in g.run(0.0, 2.5) if m.get_type() == "GLOBAL_POSITION_INT"]
    later = [m for m in g.run(2.5, 4.0) if m.get_type() == "GLOBAL_POSITION_INT"]
    assert early[-1].lat == 0 and early[-1].lon == 0
    assert later[-1].lat == round(-35.363261 * 1e7)
    arm = g.command(1.0, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert [m.text for m in arm if m.get_type() == "STATUSTEXT"] == ["PreArm: Need 3D Fix"]


@pytest.mark.parametrize("value", ["nohost", "1.2.3.4:99999", "host:port"])
def test_out_address_must_be_host_port(value):
    with pytest.raises(SystemExit) as exc:
        fakeap.build_parser().parse_args(["--out", value])
    assert exc.value.code == 2


def test_out_address_accepts_mavproxy_style():
    assert fakeap.parse_hostport("udpout:127.0.0.1:14550", "--out") == ("127.0.0.1", 14550)
    assert fakeap.parse_hostport("udp://10.0.0.2:5", "--out") == ("10.0.0.2", 5)


# ============================================================================================
# The process, through real MAVSDK 4.x over UDP loopback.
# ============================================================================================

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

# MAVSDK gives up on a command after about 2 s; our waits are longer, so that a call always
# ends by itself before Mavsdk is destroyed (destroying it under a pending call hangs).
CALL_TIMEOUT_S = 5.0


@contextlib.asynccontextmanager
async def gcs(port: int) -> AsyncIterator[Any]:
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
        await asyncio.wait_for(m.add_any_connection(f"udpin://0.0.0.0:{port}"), CALL_TIMEOUT_S)
        system = await asyncio.wait_for(m.first_autopilot(timeout_s=10.0), 12.0)
        assert system is not None, "no autopilot seen"
        yield system


async def first(gen: Any, predicate: Any = lambda x: True, timeout_s: float = 10.0) -> Any:
    """The first item of an async generator that satisfies ``predicate`` (bounded wait)."""

    async def scan() -> Any:
        async with contextlib.aclosing(gen) as g:
            async for item in g:
                if predicate(item):
                    return item

    return await asyncio.wait_for(scan(), timeout_s)


async def set_rates(tel: TelemetryAsync) -> None:
    await asyncio.wait_for(tel.set_rate_position(10.0), CALL_TIMEOUT_S)
    for call in (tel.set_rate_gps_info, tel.set_rate_health, tel.set_rate_in_air, tel.set_rate_home):
        await asyncio.wait_for(call(2.0), CALL_TIMEOUT_S)


async def truth(ctl: FakeApControl) -> dict[str, Any]:
    return await asyncio.to_thread(ctl.truth)


@pytest.mark.slow
async def test_mavsdk_connect_arm_takeoff_offboard_and_pilot_override():
    with running_fakeap(["--ekf-delay-s", "4", "--gps-error-m", "0"]) as ap:
        t_start = time.monotonic()
        async with gcs(ap.gcs_port) as system:
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            await set_rates(tel)
            pos = await first(tel.subscribe_position())
            assert pos.latitude_deg == pytest.approx(-35.363261, abs=1e-6)
            assert pos.absolute_altitude_m == pytest.approx(584.0, abs=0.1)
            assert (await first(tel.subscribe_gps_info())).fix_type.value == 3

            # Arming: refused with a reason until the position estimate is ready, then accepted.
            texts: list[str] = []

            async def collect_texts() -> None:
                async with contextlib.aclosing(tel.subscribe_status_text()) as g:
                    async for st in g:
                        texts.append(st.text)

            collector = asyncio.create_task(collect_texts())
            refusals = 0
            while True:
                try:
                    await asyncio.wait_for(action.arm(), CALL_TIMEOUT_S)
                    break
                except ActionError:
                    refusals += 1
                    assert time.monotonic() - t_start < 15.0, "never armed"
                    await asyncio.sleep(0.5)
            await asyncio.sleep(0.3)
            collector.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await collector
            assert refusals >= 1
            assert "PreArm: Need Position Estimate" in texts
            assert await first(tel.subscribe_armed(), lambda a: a)

            # Takeoff to 5 m.
            await asyncio.wait_for(action.set_takeoff_altitude(5.0), CALL_TIMEOUT_S)
            await asyncio.wait_for(action.takeoff(), CALL_TIMEOUT_S)
            await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 4.8, 15.0)
            assert await first(tel.subscribe_in_air(), lambda x: x)
            t = await truth(ap.ctl)
            assert -t["down_m"] == pytest.approx(5.0, abs=0.3) and t["armed"] and not t["landed"]

            # Offboard (GUIDED) velocity: the TRUE position moves the commanded way.
            heading = (await first(tel.subscribe_heading())).heading_deg
            start = await truth(ap.ctl)
            await asyncio.wait_for(offboard.set_velocity_ned(VelocityNedYaw(3.0, -2.0, 0.0, heading)), CALL_TIMEOUT_S)
            await asyncio.wait_for(offboard.start(), CALL_TIMEOUT_S)
            assert (await first(tel.subscribe_flight_mode(), lambda fm: fm.name == "OFFBOARD")).name == "OFFBOARD"
            await asyncio.sleep(4.0)
            end = await truth(ap.ctl)
            dn, de = end["north_m"] - start["north_m"], end["east_m"] - start["east_m"]
            assert math.hypot(dn, de) > 6.0
            assert math.degrees(math.atan2(de, dn)) == pytest.approx(math.degrees(math.atan2(-2.0, 3.0)), abs=5.0)
            assert (end["vn_m_s"], end["ve_m_s"]) == pytest.approx((3.0, -2.0), abs=0.1)
            assert -end["down_m"] == pytest.approx(5.0, abs=0.3)
            vel = await first(tel.subscribe_velocity_ned())
            assert (vel.north_m_s, vel.east_m_s) == pytest.approx((3.0, -2.0), abs=0.15)

            # A pilot switches to LOITER: MAVSDK sees HOLD, offboard goes inactive, vehicle stops.
            await asyncio.to_thread(ap.ctl.set_mode, "LOITER")
            assert (await first(tel.subscribe_flight_mode(), lambda fm: fm.name == "HOLD", 5.0)).name == "HOLD"
            deadline = time.monotonic() + 5.0
            while await asyncio.wait_for(offboard.is_active(), CALL_TIMEOUT_S):
                assert time.monotonic() < deadline, "offboard still active after a pilot override"
                await asyncio.sleep(0.2)
            await asyncio.sleep(4.0)
            stopped = await truth(ap.ctl)
            assert math.hypot(stopped["vn_m_s"], stopped["ve_m_s"]) < 0.1 and stopped["mode"] == Mode.LOITER

            await asyncio.wait_for(action.land(), CALL_TIMEOUT_S)
            assert (await first(tel.subscribe_flight_mode(), lambda fm: fm.name == "LAND", 5.0)).name == "LAND"
        assert stop_fakeap(ap) == 0  # SIGTERM: clean exit


@pytest.mark.slow
async def test_mavsdk_link_silence_disconnects_and_recovers():
    with running_fakeap() as ap:
        async with gcs(ap.gcs_port) as system:
            assert await system.is_connected()
            await asyncio.to_thread(ap.ctl.link_silence, 5.0)
            t0 = time.monotonic()
            await first(system.is_connected_state(), lambda c: not c, 8.0)
            assert time.monotonic() - t0 < 5.0  # lost before the silence ended
            await first(system.is_connected_state(), lambda c: c, 8.0)
            assert await system.is_connected()


@pytest.mark.slow
async def test_mavsdk_gps_loss_shows_in_gps_info_and_health():
    with running_fakeap(["--ekf-delay-s", "0.5"]) as ap:
        async with gcs(ap.gcs_port) as system:
            tel = TelemetryAsync(system)
            await set_rates(tel)
            await first(tel.subscribe_gps_info(), lambda g: g.fix_type.value == 3)
            await first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_armable)
            await asyncio.to_thread(ap.ctl.gps_loss, 4.0)
            lost = await first(tel.subscribe_gps_info(), lambda g: g.fix_type.value < 3, 5.0)
            assert lost.num_satellites == 0
            health = await first(tel.subscribe_health(), lambda h: not h.is_global_position_ok, 5.0)
            assert not health.is_armable
            await first(tel.subscribe_gps_info(), lambda g: g.fix_type.value == 3, 8.0)


@pytest.mark.slow
async def test_two_fake_autopilots_side_by_side_on_one_gcs_port():
    port = free_udp_port()
    a = start_fakeap(["--sysid", "1"], gcs_port=port)
    b = start_fakeap(["--sysid", "2", "--start-north", "30"], gcs_port=port)
    try:
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
            await asyncio.wait_for(m.add_any_connection(f"udpin://0.0.0.0:{port}"), CALL_TIMEOUT_S)
            deadline = time.monotonic() + 10.0
            while True:
                ids = sorted([await s.get_system_id() for s in await m.get_systems()])
                if ids == [1, 2]:
                    break
                assert time.monotonic() < deadline, f"saw systems {ids}"
                await asyncio.sleep(0.2)
        ta, tb = a.ctl.truth(), b.ctl.truth()
        assert (ta["sysid"], tb["sysid"]) == (1, 2)
        assert tb["north_m"] - ta["north_m"] == pytest.approx(30.0)
        assert tb["lat"] > ta["lat"]
    finally:
        assert stop_fakeap(a) == 0
        assert stop_fakeap(b) == 0


@pytest.mark.slow
def test_truth_file_is_jsonl_at_10hz(tmp_path):
    path = tmp_path / "truth.jsonl"
    with running_fakeap(["--truth", str(path), "--sysid", "4", "--start-east", "-12"]) as ap:
        time.sleep(1.2)
        ap.ctl.gps_degrade(3.0)
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert 9 <= len(lines) <= 16
    keys = {"t_s", "sysid", "north_m", "east_m", "down_m", "lat", "lon", "alt_m",
            "vn_m_s", "ve_m_s", "vd_m_s", "mode", "armed", "landed"}  # fmt: skip
    assert all(set(line) == keys for line in lines)
    assert all(line["sysid"] == 4 and line["east_m"] == -12.0 and line["landed"] for line in lines)
    stamps = [line["t_s"] for line in lines]
    assert stamps == sorted(stamps) and abs(stamps[0] - time.time()) < 60


def test_control_client_times_out_and_reports_errors():
    with running_fakeap() as ap:
        with pytest.raises(FakeApControlError, match="unknown mode"):
            ap.ctl.set_mode("FLYAWAY")
        status = ap.ctl.status()
        assert status["mode_name"] == "STABILIZE" and status["streams"] == {}
        # Garbage on the control port is answered, not fatal.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(2.0)
            s.sendto(b"{not json", ("127.0.0.1", ap.ready["control_port"]))
            assert json.loads(s.recvfrom(4096)[0])["ok"] is False
        assert ap.ctl.status()["counters"]["control_errors"] == 2
    silent = FakeApControl(free_udp_port(), timeout_s=0.3)
    with pytest.raises(FakeApControlError):
        silent.truth()
    silent.close()


def test_bad_arguments_exit_2():
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "apfd.sim.fakeap", "--home", "100,0,0"],
        capture_output=True, timeout=30, cwd=fakeap_fixtures_repo(),
    )  # fmt: skip
    assert r.returncode == 2 and b"--home" in r.stderr


def fakeap_fixtures_repo() -> str:
    from fakeap_fixtures import REPO

    return str(REPO)


def test_ekf_failsafe_lands_after_gps_loss_when_configured():
    ap, g, t = flying_ap(10.0, ekf_failsafe_s=2.0)
    g.ack(t, M.MAV_CMD_DO_SET_MODE, 1, Mode.GUIDED)
    ap.control({"cmd": "gps_loss", "seconds": 30.0}, t)
    texts = [m.text for m in g.run(t, t + 3.0) if m.get_type() == "STATUSTEXT"]
    assert ap.state.mode == Mode.LAND and "EKF Failsafe: changed to LAND Mode" in texts


def test_set_mode_message_is_honoured_and_acked():
    ap, g = new_ap()
    g.run(0.0, 2.5)
    msgs = g.send(g.tx.set_mode_encode(1, 1, Mode.GUIDED), 2.5)
    assert [(m.get_type(), m.command, m.result) for m in msgs] == [("COMMAND_ACK", M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_ACCEPTED)]
    assert ap.state.mode == Mode.GUIDED
