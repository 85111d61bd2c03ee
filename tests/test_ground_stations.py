"""Real ground stations fly the vehicle (issue 13, item 7): MAVProxy driven through its stdin, and a
script on pymavlink's own mission loader (``pymavlink.mavwp``).

The whole stack runs as processes (``tests/stack.py``: simulator and autopilot in lockstep, and
an observing pymavlink link of the test's own). The autopilot's defaults are
``udpout:127.0.0.1:14550`` (where MAVProxy listens with ``--master=udpin:127.0.0.1:14550``) and
``tcpin:127.0.0.1:5760``; the tests use the same two kinds of endpoint on free ports, so runs side
by side never meet: MAVProxy over UDP, the script over TCP. Each ground station loads a WPL file,
reads the mission back (MAVProxy's ``wp list`` and ``wp save``, mavwp's download and ``save``)
and finds it identical, sets WPNAV_SPEED, sets AUTO, arms, and the vehicle flies the mission to
its end (MISSION_CURRENT, MISSION_ITEM_REACHED, "Mission complete"; the simulator's truth).

The missions are WPL 110 files in MAV_FRAME_GLOBAL_RELATIVE_ALT, as ArduSub users write them:
MAVProxy sends every positioned item of a file as latitude/longitude × 10⁷ in MISSION_ITEM_INT,
whatever the frame, so a MAV_FRAME_LOCAL_NED file (whose x, y MAVLink puts in metres × 10⁴) would
arrive 1000 times too far away; ArduSub refuses local frames in missions altogether. In
``make test``: the first 15 m of the paper's first leg by MAVProxy, the next 15 m by the script;
``make reliability`` also has MAVProxy fly the paper's whole track from the shipped file.
"""

from __future__ import annotations

import importlib
import math
import re
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hal.mavlink import mavlink2, mavutil
from mission.files import load_mission_file, save_wpl, shipped_mission_path
from mission.geodesy import DEFAULT_ORIGIN, local_ned_of_item, mission_in_frame
from mission.items import Mission, MissionItem
from mission.tools.runner import free_port
from tests.mavproxy import MavProxy
from tests.stack import Stack

mavwp = importlib.import_module("pymavlink.mavwp")  # after hal.mavlink, which selects MAVLink 2

GLOBAL = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT
START = "10,10,5,90"
"""The paper's start (north 10 m, east 10 m), 5 m down, facing along its first leg (east).
WPNAV_SPEED is set by each ground station (150 and 120 cm/s; the default is 100)."""
WP_LIST_LINE = re.compile(
    r"^(?P<command>\d+) (?P<frame>\d+) (?P<x>-?[\d.]+) (?P<y>-?[\d.]+) (?P<z>-?[\d.]+) "
    r"p1=(?P<p1>-?[\d.]+) p2=(?P<p2>-?[\d.]+) p3=(?P<p3>-?[\d.]+) p4=(?P<p4>-?[\d.]+) ")
"""One item of MAVProxy's ``wp list`` (mavwp's view_list format)."""


def _waypoint(north: float, east: float, heading_deg: float) -> MissionItem:
    return MissionItem(command=mavlink2.MAV_CMD_NAV_WAYPOINT,
                       frame=mavlink2.MAV_FRAME_LOCAL_NED, param2=1.0, param4=heading_deg,
                       x=north, y=east, z=5.0)


def leg(folder: Path, name: str, east_from_m: float, east_to_m: float) -> Path:
    """A piece of the paper's first leg (north 10 m, heading 90°) from ``east_from_m`` to
    ``east_to_m``, as a global-frame WPL file (item 0 home at the origin)."""
    local = Mission((_waypoint(0, 0, 0), _waypoint(10, east_from_m, 90),
                     _waypoint(10, east_to_m, 90)))
    path = folder / f"{name}.waypoints"
    save_wpl(path, mission_in_frame(local, GLOBAL, DEFAULT_ORIGIN))
    return path


def _close_enough(a: MissionItem, b: MissionItem, degrees: float) -> bool:
    """Same item, positions within ``degrees`` (latitude, longitude) and 1 cm (altitude)."""
    return (a.command, a.frame) == (b.command, b.frame) and all(
        math.isclose(getattr(a, f), getattr(b, f), abs_tol=1e-6)
        for f in ("param1", "param2", "param3", "param4")) and \
        abs(a.x - b.x) <= degrees and abs(a.y - b.y) <= degrees and abs(a.z - b.z) <= 0.01


def _same_items(got: Mission, sent: Mission, degrees: float) -> None:
    """Items 1… alike (item 0 is home, which the vehicle reports as its own)."""
    assert len(got.items) == len(sent.items)
    for a, b in zip(got.items[1:], sent.items[1:], strict=True):
        assert _close_enough(a, b, degrees), (a, b)


def _listed(lines: list[str]) -> Mission:
    items = []
    for line in lines:
        m = WP_LIST_LINE.search(line)
        if m:
            items.append(MissionItem(command=int(m["command"]), frame=int(m["frame"]),
                                     param1=float(m["p1"]), param2=float(m["p2"]),
                                     param3=float(m["p3"]), param4=float(m["p4"]),
                                     x=float(m["x"]), y=float(m["y"]), z=float(m["z"])))
    return Mission(tuple(items))


def _assert_run(stack: Stack, mission: Mission) -> None:
    """The last run of ``mission`` reached every item in order (MISSION_ITEM_REACHED) and had
    each item after the start as MISSION_CURRENT while flying to it."""
    last = len(mission.items) - 1
    reached = [m.seq for m in stack.of("MISSION_ITEM_REACHED")]
    # AUTO entered before arming reaches item 1 (the start) once more: the run restarts at arming
    assert reached[-last:] == list(range(1, last + 1)), reached
    current = {m.seq for m in stack.of("MISSION_CURRENT")}
    assert set(range(2, last + 1)) <= current, current


def _assert_track(stack: Stack, missions: list[Mission]) -> None:
    """The simulator's truth (written when it stopped) passed within the acceptance radius of
    every waypoint and ended at the last one."""
    eta = np.load(stack.folder / "truth.npz")["eta"]
    for mission in missions:
        for item in mission.items[1:]:
            north, east, down = local_ned_of_item(item, DEFAULT_ORIGIN)
            assert np.hypot(eta[:, 0] - north, eta[:, 1] - east).min() < 1.5 * item.param2
    north, east, down = local_ned_of_item(missions[-1].items[-1], DEFAULT_ORIGIN)
    assert math.hypot(eta[-1, 0] - north, eta[-1, 1] - east) < 1.5 * item.param2
    assert abs(eta[-1, 2] - down) < 0.5


def _params_file_has(stack: Stack, name: str, value: float) -> None:
    text = (stack.folder / "state" / "params.parm").read_text()
    assert re.search(rf"^{name}[ ,\t]+{value:g}\b", text, re.M), text


# ------------------------------------------------------------------ MAVProxy


def mavproxy_flies(stack: Stack, port: int, mission_path: Path, speed_cm_s: float,
                   timeout_s: float) -> Mission:
    """MAVProxy on ``udpin:127.0.0.1:port`` loads ``mission_path``, lists and saves it back
    (identical), sets WPNAV_SPEED, AUTO, arms; the vehicle flies the mission to its end."""
    mission = load_mission_file(mission_path)
    count = len(mission.items)
    # the observing link is pumped whenever MAVProxy is waited for: a UDP socket's buffer holds
    # only a few hundred datagrams, a second or two of the vehicle's streams
    mavproxy = MavProxy(f"udpin:127.0.0.1:{port}", stack.folder / "mavproxy",
                        idle=stack.gcs.pump)
    try:
        mavproxy.expect(r"Detected vehicle 1:1")
        mavproxy.expect(r"Received \d+ parameters")
        mavproxy.send(f"wp load {mission_path}")
        mavproxy.expect(rf"Sent all {count} waypoints")
        mavproxy.expect(r"MISSION_ACK: TYPE_MISSION: ACCEPTED")

        mavproxy.send("wp list")
        mavproxy.expect(rf"Requesting {count} waypoints")
        for _ in range(count):
            mavproxy.expect(WP_LIST_LINE.pattern.lstrip("^"))
        listed = _listed(mavproxy.lines_after(f"Requesting {count} waypoints"))
        _same_items(listed, mission, degrees=1.5e-7)  # MISSION_ITEM_INT: 1e-7 degrees
        saved = stack.folder / f"mavproxy-saved-{mission_path.name}"
        mavproxy.send(f"wp save {saved}")
        mavproxy.expect(rf"Saved {count} waypoints to {re.escape(str(saved))}")
        _same_items(load_mission_file(saved), mission, degrees=1.5e-6)  # MAVProxy writes %f

        mavproxy.send(f"param set WPNAV_SPEED {speed_cm_s:g}")
        shown = math.nan
        for _ in range(50):  # MAVProxy shows the value the vehicle answered once it has come
            mavproxy.send("param show WPNAV_SPEED")
            shown = float(mavproxy.expect(r"WPNAV_SPEED\s+(-?[\d.]+)")[1])
            if shown == speed_cm_s:
                break
            stack.gcs.pump(0.1)
        assert shown == speed_cm_s
        stack.gcs.wait_estimate(60.0)  # AUTO needs a position, as ArduSub's does
        mavproxy.send("mode AUTO")
        mavproxy.expect(r"DO_SET_MODE: ACCEPTED")
        mavproxy.send("arm throttle")
        mavproxy.expect(r"COMPONENT_ARM_DISARM: ACCEPTED")
        mavproxy.expect(r"ARMED")
        mavproxy.expect(r"AP: Mission complete", timeout_s)
        stack.gcs.pump(0.3)
        mavproxy.send("disarm")
        mavproxy.expect(r"COMPONENT_ARM_DISARM: ACCEPTED")
    finally:
        mavproxy.close()
    _assert_run(stack, mission)
    return mission


# ------------------------------------------------------------------ pymavlink mavwp


def _mavwp_upload(conn: Any, loader: Any, timeout_s: float = 10.0) -> None:
    """The mission protocol as a pymavlink script does it: MISSION_COUNT, then each requested
    item from the loader, until MISSION_ACK."""
    conn.waypoint_count_send(loader.count())
    while True:
        msg = conn.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                              blocking=True, timeout=timeout_s)
        assert msg is not None, "the vehicle stopped asking for items"
        if msg.get_type() == "MISSION_ACK":
            assert msg.type == mavlink2.MAV_MISSION_ACCEPTED, msg
            return
        item = loader.wp(msg.seq)
        item.target_system, item.target_component = conn.target_system, conn.target_component
        conn.mav.send(item)


def _mavwp_download(conn: Any, timeout_s: float = 10.0) -> Any:
    loader = mavwp.MAVWPLoader(conn.target_system, conn.target_component)
    conn.waypoint_request_list_send()
    count = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=timeout_s)
    assert count is not None
    for seq in range(count.count):
        conn.waypoint_request_send(seq)
        item = conn.recv_match(type="MISSION_ITEM", blocking=True, timeout=timeout_s)
        assert item is not None and item.seq == seq
        loader.add(item)
    conn.mav.mission_ack_send(conn.target_system, conn.target_component,
                              mavlink2.MAV_MISSION_ACCEPTED)
    return loader


def _script_wait(conn: Any, stack: Stack, kind: str, condition: str | None,
                 timeout_s: float) -> Any:
    """The script's next ``kind`` message meeting ``condition`` (pymavlink's condition syntax),
    pumping the observing link meanwhile; fails after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=kind, condition=condition, blocking=True, timeout=0.1)
        if msg is not None:
            return msg
        stack.gcs.pump(0.02)
    raise AssertionError(f"no {kind} ({condition}) within {timeout_s:g} s")


def mavwp_script_flies(stack: Stack, port: int, mission_path: Path, speed_cm_s: float,
                       timeout_s: float) -> Mission:
    """A pymavlink script on ``tcp:127.0.0.1:port`` does what MAVProxy did: the mission from
    ``mission_path`` through ``mavwp`` up and back down (identical), WPNAV_SPEED, AUTO, arm;
    the vehicle flies it to its end."""
    mission = load_mission_file(mission_path)
    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
    try:
        assert conn.wait_heartbeat(timeout=30) is not None
        loader = mavwp.MAVWPLoader(conn.target_system, conn.target_component)
        assert loader.load(str(mission_path)) == len(mission.items)
        _mavwp_upload(conn, loader)
        saved = stack.folder / f"mavwp-saved-{mission_path.name}"
        _mavwp_download(conn).save(str(saved))
        _same_items(load_mission_file(saved), mission, degrees=1.5e-6)  # mavwp writes %f

        conn.param_set_send("WPNAV_SPEED", speed_cm_s)
        value = _script_wait(conn, stack, "PARAM_VALUE", "PARAM_VALUE.param_id=='WPNAV_SPEED'",
                             10.0)
        assert value.param_value == speed_cm_s
        conn.set_mode("AUTO")
        conn.arducopter_arm()
        armed = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        beat = _script_wait(conn, stack, "HEARTBEAT", f"HEARTBEAT.base_mode & {armed}", 30.0)
        assert beat.custom_mode == conn.mode_mapping()["AUTO"]
        _script_wait(conn, stack, "STATUSTEXT", "'Mission complete' in STATUSTEXT.text",
                     timeout_s)
        stack.gcs.pump(0.3)
    finally:
        conn.close()
    _assert_run(stack, mission)
    return mission


# ------------------------------------------------------------------ the tests


def test_mavproxy_then_a_mavwp_script_each_load_list_set_arm_and_fly(tmp_path: Path) -> None:
    """One vehicle, two ground stations in turn (one stack start for both): MAVProxy over UDP
    flies the first 15 m of the paper's first leg, then the script over TCP the next 15 m."""
    udp, tcp = free_port(), free_port(socket.SOCK_STREAM)
    stack = Stack(tmp_path, start=START, autopilot_args=[
        "--gcs", f"udpout:127.0.0.1:{udp}", "--gcs", f"tcpin:127.0.0.1:{tcp}"])
    try:
        first = mavproxy_flies(stack, udp, leg(tmp_path, "first", 10, 25), 150.0, 90.0)
        stack.received.clear()
        second = mavwp_script_flies(stack, tcp, leg(tmp_path, "second", 25, 40), 120.0, 90.0)
    finally:
        stack.close()
    _params_file_has(stack, "WPNAV_SPEED", 120.0)
    _assert_track(stack, [first, second])


@pytest.mark.long
def test_mavproxy_flies_the_papers_whole_track(tmp_path: Path) -> None:
    udp = free_port()
    stack = Stack(tmp_path, start=START, autopilot_args=["--gcs", f"udpout:127.0.0.1:{udp}"])
    try:
        track = mavproxy_flies(stack, udp, shipped_mission_path("paper-track-global.waypoints"),
                               150.0, 600.0)
    finally:
        stack.close()
    _params_file_has(stack, "WPNAV_SPEED", 150.0)
    _assert_track(stack, [track])
