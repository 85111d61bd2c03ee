"""The real autopilot process and the real simulator (lockstep, two processes, their own CAN
bus) with pymavlink ground stations over real UDP: modes and arming, missions in both frames
through restarts, bad items, abandoned uploads, parameters through restarts, signing, streams,
a failed thruster on ESC_TELEMETRY and STATUSTEXT, the GCS failsafe, the tlog read back."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hal.mavlink import mavlink2, mavutil
from mission.files import load_mission_file, shipped_mission_path
from mission.items import Mission, MissionItem
from mission.protocol import item_int_message
from mission.tools.ground import GroundStationError
from tests.stack import Stack, sent_while

LOCAL = shipped_mission_path("paper-track-local.waypoints")
GLOBAL = shipped_mission_path("paper-track-global.waypoints")


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    s = Stack(tmp_path)
    yield s
    s.close()


def _same(a: MissionItem, b: MissionItem) -> bool:
    fields_a = (a.param1, a.param2, a.param3, a.param4, a.x, a.y, a.z)
    fields_b = (b.param1, b.param2, b.param3, b.param4, b.x, b.y, b.z)
    return (a.command, a.frame) == (b.command, b.frame) and all(
        (math.isnan(x) and math.isnan(y)) or math.isclose(x, y, abs_tol=2e-7)
        for x, y in zip(fields_a, fields_b, strict=True))


def _missions_equal(a: Mission, b: Mission) -> bool:
    return len(a.items) == len(b.items) and all(
        _same(x, y) for x, y in zip(a.items[1:], b.items[1:], strict=True))


def test_modes_arming_and_a_refused_mode_with_its_reason(stack: Stack) -> None:
    conn = stack.gcs.conn
    assert conn.mode_mapping()["MANUAL"] == 19 and conn.mode_mapping()["ALT_HOLD"] == 2
    with pytest.raises(GroundStationError, match="AUTO needs a mission"):
        stack.gcs.set_mode("AUTO")
    stack.gcs.set_mode("ALT_HOLD")
    stack.gcs.arm()
    assert _heartbeat_says_armed(stack, True)  # (1 Hz of simulated time: wait, bounded)
    assert mavutil.mode_string_v10(stack.gcs.heartbeat) == "ALT_HOLD"
    stack.gcs.disarm()
    assert _heartbeat_says_armed(stack, False)


def _heartbeat_says_armed(stack: Stack, armed: bool, timeout_s: float = 30.0) -> bool:
    """Wait for a vehicle heartbeat whose armed flag is ``armed``; True if one came."""
    return stack.gcs.wait(("HEARTBEAT",), timeout_s, lambda m: (
        m.type == mavlink2.MAV_TYPE_SUBMARINE
        and bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED) == armed)) is not None


def test_missions_in_both_frames_survive_a_restart(stack: Stack) -> None:
    for path in (LOCAL, GLOBAL):
        mission = load_mission_file(path)
        stack.gcs.upload(mission)
        assert _missions_equal(stack.gcs.download(), mission)
    stack.restart_autopilot()
    assert _missions_equal(stack.gcs.download(), load_mission_file(GLOBAL))


def test_bad_items_and_an_abandoned_upload_leave_the_old_mission(stack: Stack) -> None:
    good = load_mission_file(LOCAL)
    stack.gcs.upload(good)
    home, first = good.items[0], good.items[1]
    bad_cases = {
        "UNSUPPORTED": MissionItem(command=mavlink2.MAV_CMD_DO_SET_SERVO,
                                   frame=mavlink2.MAV_FRAME_MISSION),
        "UNSUPPORTED_FRAME": MissionItem(command=mavlink2.MAV_CMD_NAV_WAYPOINT,
                                         frame=mavlink2.MAV_FRAME_BODY_FRD, x=1.0),
        "INVALID_PARAM1": MissionItem(command=mavlink2.MAV_CMD_NAV_WAYPOINT,
                                      frame=mavlink2.MAV_FRAME_LOCAL_NED, param1=-5.0, x=1.0),
    }
    for code, item in bad_cases.items():
        with pytest.raises(GroundStationError, match=code):
            stack.gcs.upload(Mission((home, first, item)))
        assert _missions_equal(stack.gcs.download(), good)
    gcs = stack.gcs
    gcs.conn.mav.mission_count_send(gcs.target_system, gcs.target_component, 4,
                                    mavlink2.MAV_MISSION_TYPE_MISSION)
    request = gcs.wait(("MISSION_REQUEST_INT",))
    assert request is not None and request.seq == 0
    gcs.conn.mav.send(item_int_message(home, 0, gcs.target_system, gcs.target_component))
    cancelled = gcs.wait(("MISSION_ACK",), 30.0)  # we go silent: the vehicle gives up
    assert cancelled is not None and cancelled.type == mavlink2.MAV_MISSION_OPERATION_CANCELLED
    assert _missions_equal(stack.gcs.download(), good)


def test_parameters_complete_refused_and_persisted(stack: Stack) -> None:
    values = stack.gcs.param_list()
    assert {"WPNAV_SPEED", "FS_GCS_ENABLE", "SR0_EXTRA1", "SCHED_LOOP_RATE"} <= set(values)
    stack.gcs.param_set("WPNAV_SPEED", 35.0)
    with pytest.raises(GroundStationError, match="outside"):
        stack.gcs.param_set("WPNAV_SPEED", 1e5)
    stack.restart_autopilot()
    assert stack.gcs.param_get("WPNAV_SPEED") == 35.0


def test_signing_refuses_unsigned_wrong_and_replayed_commands(stack: Stack) -> None:
    key = bytes(range(100, 132))
    gcs = stack.gcs
    gcs.conn.mav.setup_signing_send(gcs.target_system, gcs.target_component, list(key),
                                    int((time.time() - 1420070400) * 1e5))
    gcs.pump(0.5)
    with pytest.raises(GroundStationError, match="no COMMAND_ACK"):
        gcs.timeout_s = 2.0
        gcs.set_mode("STABILIZE")
    gcs.conn.setup_signing(bytes(32), sign_outgoing=True)
    with pytest.raises(GroundStationError, match="no COMMAND_ACK"):
        gcs.set_mode("STABILIZE")
    gcs.conn.setup_signing(key, sign_outgoing=True)
    gcs.timeout_s = 10.0
    captured = sent_while(gcs, lambda: (gcs.set_mode("STABILIZE"), gcs.set_mode("MANUAL")))
    set_stabilize = next(p for p in captured if p[7:10] == b"\x4c\x00\x00")  # COMMAND_LONG
    gcs.conn.write(set_stabilize)  # replayed: refused, the vehicle stays in MANUAL
    gcs.pump(1.5)
    assert mavutil.mode_string_v10(gcs.heartbeat) == "MANUAL"
    assert gcs.heartbeat.get_signed()


def test_streams_rates_interval_and_a_failed_thruster(stack: Stack) -> None:
    stack.received.clear()
    stack.gcs.pump(3.0)
    assert stack.of("HEARTBEAT")
    attitude = stack.of("ATTITUDE")
    span_s = (attitude[-1].time_boot_ms - attitude[0].time_boot_ms) / 1000.0
    assert len(attitude) / span_s == pytest.approx(10.0, rel=0.2)
    for kind in ("SYS_STATUS", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "VFR_HUD",
                 "SERVO_OUTPUT_RAW", "ESC_TELEMETRY_1_TO_4", "ESC_TELEMETRY_5_TO_8",
                 "EKF_STATUS_REPORT", "MISSION_CURRENT", "NAMED_VALUE_FLOAT"):
        assert stack.of(kind), kind
    stack.gcs.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE,
                      40_000)
    stack.received.clear()
    stack.gcs.pump(2.0)
    attitude = stack.of("ATTITUDE")
    span_s = (attitude[-1].time_boot_ms - attitude[0].time_boot_ms) / 1000.0
    assert len(attitude) / span_s == pytest.approx(25.0, rel=0.2)
    stack.gcs.set_mode("ALT_HOLD")
    stack.gcs.arm()
    assert stack.fault("3:dead").startswith("ok")
    failed = stack.gcs.wait(("STATUSTEXT",), 20.0, lambda m: m.text.startswith("Thruster 3"))
    assert failed is not None and "failed" in failed.text
    # half stick forward: the horizontal thrusters left (1 ahead of all) carry the surge
    for _ in range(20):
        stack.gcs.conn.mav.manual_control_send(stack.gcs.target_system, 500, 0, 500, 0, 0)
        stack.gcs.pump(0.1)
    escs = stack.of("ESC_TELEMETRY_1_TO_4")[-1]
    assert escs.rpm[2] == 0 and escs.rpm[0] > 0


def test_gcs_failsafe_fires_when_heartbeats_stop(stack: Stack) -> None:
    stack.gcs.param_set("FS_GCS_ENABLE", 2)
    stack.gcs.param_set("FS_GCS_TIMEOUT", 2.0)
    stack.gcs.set_mode("ALT_HOLD")
    stack.gcs.send_heartbeat()
    stack.gcs.arm()
    text = stack.gcs.wait(("STATUSTEXT",), 30.0, lambda m: "GCS" in m.text)
    assert text is not None
    stack.gcs.pump(1.5)
    assert not stack.gcs.heartbeat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


def test_the_tlog_reads_back_message_for_message(stack: Stack) -> None:
    stack.gcs.param_get("WPNAV_SPEED")
    stack.gcs.pump(1.0)
    stack.restart_autopilot()
    logs = sorted((stack.folder / "log").rglob("*.tlog"))
    assert logs
    kinds: dict[str, int] = {}
    log = mavutil.mavlink_connection(str(logs[0]))
    while (msg := log.recv_match()) is not None:
        kinds[msg.get_type()] = kinds.get(msg.get_type(), 0) + 1
    assert kinds.get("HEARTBEAT", 0) >= 1 and kinds.get("PARAM_REQUEST_READ") == 1
    assert kinds.get("PARAM_VALUE", 0) >= 1 and kinds.get("ATTITUDE", 0) >= 5
    assert "BAD_DATA" not in kinds


def test_reboot_refused_armed_and_restarts_the_process_disarmed(stack: Stack) -> None:
    gcs = stack.gcs
    gcs.set_mode("ALT_HOLD")
    gcs.arm()
    with pytest.raises(GroundStationError, match="disarm first"):
        gcs.command(mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    gcs.disarm()
    gcs.param_set("WPNAV_SPEED", 42.0)
    pid = stack.procs.running["autopilot"].pid
    gcs.command(mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    deadline = time.monotonic() + 20.0
    while "restarting" not in stack.procs.tail("autopilot") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert "restarting" in stack.procs.tail("autopilot")
    stack.gcs.connect()
    assert stack.procs.running["autopilot"].pid == pid and stack.procs.crashed() is None
    assert gcs.param_get("WPNAV_SPEED") == 42.0
    assert mavutil.mode_string_v10(gcs.heartbeat) == "MANUAL"


def test_a_thrust_limit_is_said_on_a_saturated_leg_and_not_on_an_unsaturated_one(
        tmp_path: Path) -> None:
    """BlueROV2 Heavy in still water: a leg at 0.4 m/s (well within its thrust) and then one at
    3 m/s (far beyond). STATUSTEXT says "Thrust limit: ..." only on the second; NAMED_VALUE_FLOAT
    carries the shares delivered and the speed that fits."""
    local = mavlink2.MAV_FRAME_LOCAL_NED

    def leg(speed_m_s: float, east_m: float) -> tuple[MissionItem, MissionItem]:
        return (MissionItem(mavlink2.MAV_CMD_DO_CHANGE_SPEED, local, 0.0, speed_m_s),
                MissionItem(mavlink2.MAV_CMD_NAV_WAYPOINT, local, 0.0, 0.5, 0.0, 90.0, 10.0,
                            east_m, 5.0))

    home = MissionItem(mavlink2.MAV_CMD_NAV_WAYPOINT, mavlink2.MAV_FRAME_GLOBAL, 0, 0, 0, 0, 0,
                       0, 0)
    stack = Stack(tmp_path, vehicle="bluerov2_heavy", start="10,10,5,90")
    try:
        stack.gcs.upload(Mission((home, *leg(0.4, 14.0), *leg(3.0, 60.0))))
        stack.gcs.wait_estimate(30.0)
        stack.gcs.arm()
        stack.gcs.start()
        reached = stack.gcs.wait(("MISSION_ITEM_REACHED",), 60.0, lambda m: m.seq == 2)
        assert reached is not None
        slow_leg = [m.text for m in stack.of("STATUSTEXT")]
        fast = stack.gcs.wait(("STATUSTEXT",), 30.0, lambda m: m.text.startswith("Thrust limit"))
        stack.gcs.pump(1.0)
    finally:
        stack.close()
    assert not [t for t in slow_leg if t.startswith("Thrust limit")], slow_leg
    assert fast is not None and fast.severity == mavlink2.MAV_SEVERITY_WARNING
    assert fast.text.endswith(" %") and ("surge" in fast.text or "speed" in fast.text)
    values = {}
    for m in stack.of("NAMED_VALUE_FLOAT"):
        values.setdefault(m.name, []).append(m.value)
    assert {"SHARE_X", "SHARE_Z", "SHARE_N", "SPEED_FIT"} <= values.keys()
    assert min(values["SPEED_FIT"]) < 0.9 and max(values["SHARE_Z"]) <= 1.0
