"""The ground station's side of MAVLink, for scripts and the scenario runner (pymavlink).

Imports ``hal`` (pymavlink via ``hal.mavlink``) and ``mission`` only. :class:`VehicleLink` connects
to a vehicle by a pymavlink URL (``udpin:127.0.0.1:14550`` by default, where ArduSub and our
autopilot send) and does what a ground station does, each step answered or failed with a
:class:`GroundStationError` that says what went wrong: wait for the heartbeat, upload / download /
clear a mission (the MISSION_COUNT → MISSION_REQUEST_INT → MISSION_ITEM_INT → MISSION_ACK
exchange, with the vehicle's requests answered as they come and the count re-sent when the
vehicle is silent), set the mode by name (pymavlink's mode mapping for a submarine), arm and
disarm (the vehicle's STATUSTEXT reason in the error), start the mission, get, set and list
parameters.

Items go on the wire as the vehicle side reads them (``mission.protocol``'s converters: x, y
degrees × 10⁷ in global frames, metres × 10⁴ in LOCAL_NED).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from typing import Any

from hal.mavlink import mavlink2, mavutil
from mission.items import Mission, MissionItem, result_name
from mission.protocol import item_from_message, item_int_message

DEFAULT_MASTER = "udpin:127.0.0.1:14550"
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER
RETRIES = 5
RETRY_S = 1.0


class GroundStationError(RuntimeError):
    """A ground-station step that failed; the message says which and why."""


class VehicleLink:
    """One vehicle reached over MAVLink (see the module doc).

    ``timeout_s`` bounds the wait for the heartbeat and for each answer. ``on_message`` sees
    every message received while waiting (e.g. a progress display).
    """

    def __init__(self, url: str = DEFAULT_MASTER, *, timeout_s: float = 10.0,
                 source_system: int = GCS_SYSTEM_ID,
                 on_message: Callable[[Any], None] | None = None) -> None:
        self.url = url
        self.timeout_s = timeout_s
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                                   source_component=GCS_COMPONENT_ID)
        except (OSError, ValueError) as exc:
            raise GroundStationError(f"cannot open {url!r}: {exc}") from exc
        self.on_message = on_message
        self.target_system = 1
        self.target_component = 1
        self.statustexts: list[str] = []
        self.heartbeat: Any = None

    # --- receiving
    def _receive(self, timeout_s: float) -> Any:
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if msg is None:
            return None
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.type == mavlink2.MAV_TYPE_SUBMARINE:
            self.heartbeat = msg
            self.target_system = msg.get_srcSystem()
            self.target_component = msg.get_srcComponent()
        elif kind == "STATUSTEXT":
            self.statustexts.append(msg.text)
        if self.on_message is not None:
            self.on_message(msg)
        return msg

    def wait(self, kinds: Iterable[str], timeout_s: float | None = None,
             condition: Callable[[Any], bool] = lambda m: True) -> Any | None:
        """The next message of one of ``kinds`` meeting ``condition``; None after the timeout."""
        wanted = set(kinds)
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while (left := deadline - time.monotonic()) > 0:
            msg = self._receive(min(left, 0.1))
            if msg is not None and msg.get_type() in wanted and condition(msg):
                return msg
        return None

    def pump(self, seconds: float) -> None:
        """Receive (and hand to ``on_message``) for ``seconds``."""
        self.wait((), seconds)

    def connect(self) -> Any:
        """Wait for the vehicle's heartbeat; :class:`GroundStationError` if none comes."""
        self.conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID,
                                     0, 0, 0)
        beat = self.wait(("HEARTBEAT",),
                         condition=lambda m: m.type == mavlink2.MAV_TYPE_SUBMARINE)
        if beat is None:
            raise GroundStationError(f"no heartbeat from a vehicle on {self.url} within "
                                     f"{self.timeout_s:g} s")
        return beat

    def wait_estimate(self, timeout_s: float) -> None:
        """Wait until the vehicle's EKF_STATUS_REPORT says attitude, horizontal position and
        depth are good (what AUTO and POSHOLD need); :class:`GroundStationError` if not in time."""
        needed = (mavlink2.EKF_ATTITUDE | mavlink2.EKF_POS_HORIZ_ABS | mavlink2.EKF_POS_VERT_ABS)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send_heartbeat()
            report = self.wait(("EKF_STATUS_REPORT",), min(1.0, deadline - time.monotonic()))
            if report is not None and report.flags & needed == needed:
                return
        raise GroundStationError(f"the vehicle's estimate was not ready within {timeout_s:g} s "
                                 "(no position, depth or heading yet)")

    def send_heartbeat(self) -> None:
        """Our GCS heartbeat (the vehicle's GCS failsafe listens for it)."""
        self.conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID,
                                     0, 0, 0)

    # --- missions
    def upload(self, mission: Mission) -> None:
        """Send ``mission`` (item 0 home); :class:`GroundStationError` naming the refused item."""
        count = len(mission.items)
        mav = self.conn.mav
        for _ in range(RETRIES):
            mav.mission_count_send(self.target_system, self.target_component, count,
                                   mavlink2.MAV_MISSION_TYPE_MISSION)
            msg = self.wait(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), RETRY_S)
            if msg is not None:
                break
        else:
            raise GroundStationError(f"the vehicle did not answer MISSION_COUNT ({RETRIES} tries)")
        while True:
            if msg is None:
                raise GroundStationError("the vehicle stopped requesting items mid-upload")
            if msg.get_type() == "MISSION_ACK":
                if msg.type != mavlink2.MAV_MISSION_ACCEPTED:
                    reason = self.statustexts[-1] if self.statustexts else ""
                    raise GroundStationError(f"mission refused: {result_name(msg.type)}"
                                             f"{' (' + reason + ')' if reason else ''}")
                return
            seq = msg.seq
            if not 0 <= seq < count:
                raise GroundStationError(f"the vehicle asked for item {seq} of {count}")
            item = mission.items[seq]
            mav.send(item_int_message(item, seq, self.target_system, self.target_component))
            msg = self.wait(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                            self.timeout_s)

    def download(self) -> Mission:
        """The vehicle's mission, item 0 its home."""
        mav = self.conn.mav
        count_msg = None
        for _ in range(RETRIES):
            mav.mission_request_list_send(self.target_system, self.target_component,
                                          mavlink2.MAV_MISSION_TYPE_MISSION)
            count_msg = self.wait(("MISSION_COUNT",), RETRY_S)
            if count_msg is not None:
                break
        if count_msg is None:
            raise GroundStationError(f"no MISSION_COUNT after {RETRIES} requests")
        items: list[MissionItem] = []
        for seq in range(count_msg.count):
            for _ in range(RETRIES):
                mav.mission_request_int_send(self.target_system, self.target_component, seq,
                                             mavlink2.MAV_MISSION_TYPE_MISSION)
                got = self.wait(("MISSION_ITEM_INT", "MISSION_ITEM"), RETRY_S,
                                _has_seq(seq))
                if got is not None:
                    items.append(item_from_message(got))
                    break
            else:
                raise GroundStationError(f"item {seq} of {count_msg.count} never came")
        mav.mission_ack_send(self.target_system, self.target_component,
                             mavlink2.MAV_MISSION_ACCEPTED, mavlink2.MAV_MISSION_TYPE_MISSION)
        return Mission(tuple(items))

    def clear(self) -> None:
        """Clear the vehicle's mission (home stays)."""
        self.conn.mav.mission_clear_all_send(self.target_system, self.target_component,
                                             mavlink2.MAV_MISSION_TYPE_MISSION)
        ack = self.wait(("MISSION_ACK",))
        if ack is None or ack.type != mavlink2.MAV_MISSION_ACCEPTED:
            raise GroundStationError("mission clear not acknowledged"
                                     if ack is None else f"clear refused: {result_name(ack.type)}")

    # --- commands
    def command(self, command: int, *params: float) -> None:
        """COMMAND_LONG ``command`` with up to seven params; waits for its ACCEPTED ack."""
        values = [*params, *([0.0] * (7 - len(params)))]
        self.conn.mav.command_long_send(self.target_system, self.target_component, command, 0,
                                        *values)
        ack = self.wait(("COMMAND_ACK",), condition=lambda m: m.command == command)
        if ack is None:
            raise GroundStationError(f"no COMMAND_ACK for command {command}")
        if ack.result != mavlink2.MAV_RESULT_ACCEPTED:
            self.pump(0.05)
            reason = self.statustexts[-1] if self.statustexts else ""
            name = mavlink2.enums["MAV_RESULT"][ack.result].name
            raise GroundStationError(f"{_command_name(command)} refused: {name}"
                                     f"{' (' + reason + ')' if reason else ''}")

    def set_mode(self, name: str) -> None:
        """Switch to mode ``name`` (MANUAL, STABILIZE, ALT_HOLD, POSHOLD, GUIDED, AUTO, …)."""
        mapping = mavutil.mode_mapping_sub
        numbers = {v: k for k, v in mapping.items()}
        if name.upper() not in numbers:
            raise GroundStationError(f"unknown mode {name!r}; ArduSub modes: "
                                     f"{', '.join(sorted(numbers))}")
        self.command(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     numbers[name.upper()])

    def arm(self, force: bool = False) -> None:
        """Arm (``force``: past the pre-arm checks, param2 21196)."""
        self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0)

    def disarm(self, force: bool = False) -> None:
        """Disarm."""
        self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0)

    def start(self) -> None:
        """MISSION_START: AUTO from the first item."""
        self.command(mavlink2.MAV_CMD_MISSION_START, 0, 0)

    # --- parameters
    def param_get(self, name: str) -> float:
        """The value of parameter ``name``."""
        self.conn.mav.param_request_read_send(self.target_system, self.target_component,
                                              name.encode(), -1)
        value = self.wait(("PARAM_VALUE",), condition=lambda m: m.param_id == name)
        if value is None:
            raise GroundStationError(f"no value for parameter {name} (unknown name?)")
        return float(value.param_value)

    def param_set(self, name: str, value: float) -> float:
        """Set ``name`` to ``value``; :class:`GroundStationError` with the reason if refused."""
        self.statustexts.clear()
        self.conn.mav.param_set_send(self.target_system, self.target_component, name.encode(),
                                     float(value), mavlink2.MAV_PARAM_TYPE_REAL32)
        answer = self.wait(("PARAM_VALUE",), condition=lambda m: m.param_id == name)
        if answer is None:
            raise GroundStationError(f"parameter {name} not answered (unknown name?)"
                                     + (f": {self.statustexts[-1]}" if self.statustexts else ""))
        if not math.isclose(answer.param_value, value, rel_tol=1e-6, abs_tol=1e-6):
            self.pump(0.05)
            reason = self.statustexts[-1] if self.statustexts else "value not taken"
            raise GroundStationError(f"{name} = {value:g} refused: {reason}")
        return float(answer.param_value)

    def param_list(self) -> dict[str, float]:
        """Every parameter by name (the list request, with re-reads of any missing index)."""
        self.conn.mav.param_request_list_send(self.target_system, self.target_component)
        values: dict[int, tuple[str, float]] = {}
        total: int | None = None
        while total is None or len(values) < total:
            msg = self.wait(("PARAM_VALUE",), 2.0)
            if msg is None:
                missing = [i for i in range(total or 0) if i not in values]
                if total is None or not missing:
                    raise GroundStationError("no parameter list from the vehicle")
                for index in missing:
                    self.conn.mav.param_request_read_send(self.target_system,
                                                          self.target_component, b"", index)
                continue
            total = msg.param_count
            values[msg.param_index] = (msg.param_id, float(msg.param_value))
        return dict(sorted(values.values()))

    def close(self) -> None:
        """Close the connection."""
        self.conn.close()


def _has_seq(seq: int) -> Callable[[Any], bool]:
    return lambda msg: bool(msg.seq == seq)


def _command_name(command: int) -> str:
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(command)
