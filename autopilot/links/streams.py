"""Telemetry streams: which message goes to which link how often (SRn_*, REQUEST_DATA_STREAM,
SET_MESSAGE_INTERVAL), on the loop's clock.

Imports ``hal``, ``autopilot.params`` and ``autopilot.links`` only. As ArduPilot: messages come in
groups whose rate (Hz) is a parameter per link, ``SRn_<GROUP>`` for the n-th ground-station link
(0-based, in the order of ``--gcs``); REQUEST_DATA_STREAM sets a group's rate on the link it came
from until the next restart (ArduPilot does the same, without saving); SET_MESSAGE_INTERVAL sets
one message's interval on that link (−1 off, 0 back to its group's rate), and
GET_MESSAGE_INTERVAL reports it. HEARTBEAT is not a stream: it goes out at 1 Hz always.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from autopilot.links import telemetry
from autopilot.links.telemetry import VehicleStatus
from autopilot.params import ParamDef
from hal.mavlink import mavlink2
from hal.timing import Periodic

MAX_LINKS = 4
"""Links with their own ``SRn_*`` parameters (SR0 … SR3); further links use SR3's rates."""

Builder = Callable[[VehicleStatus], Any]


def _one(build: Callable[[VehicleStatus], Any]) -> Callable[[VehicleStatus], list[Any]]:
    return lambda s: [build(s)]


@dataclass(frozen=True)
class Stream:
    """One streamed message: its MAVLink id, group, and builder (→ list of messages)."""

    msg_id: int
    group: str
    build: Callable[[VehicleStatus], list[Any]]


STREAMS: tuple[Stream, ...] = (
    Stream(mavlink2.MAVLINK_MSG_ID_SYS_STATUS, "EXT_STAT", _one(telemetry.sys_status)),
    Stream(mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT, "EXT_STAT", _one(telemetry.mission_current)),
    Stream(mavlink2.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT, "EXT_STAT",
           _one(telemetry.nav_controller_output)),
    Stream(mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "POSITION",
           _one(telemetry.global_position_int)),
    Stream(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "POSITION",
           _one(telemetry.local_position_ned)),
    Stream(mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, "RC_CHAN", _one(telemetry.servo_output_raw)),
    Stream(mavlink2.MAVLINK_MSG_ID_ATTITUDE, "EXTRA1", _one(telemetry.attitude)),
    Stream(mavlink2.MAVLINK_MSG_ID_VFR_HUD, "EXTRA2", _one(telemetry.vfr_hud)),
    Stream(mavlink2.MAVLINK_MSG_ID_EKF_STATUS_REPORT, "EXTRA3",
           _one(telemetry.ekf_status_report)),
    Stream(mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS, "EXTRA3", _one(telemetry.battery_status)),
    Stream(mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR, "EXTRA3", telemetry.distance_sensor),
    Stream(mavlink2.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4, "EXTRA3", telemetry.esc_telemetry),
    Stream(mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, "EXTRA3", telemetry.allocation_values),
)
"""Every streamed message (ESC_TELEMETRY_1_TO_4 stands for all blocks the vehicle has)."""

GROUP_DEFAULT_HZ = {"EXT_STAT": 2.0, "POSITION": 3.0, "RC_CHAN": 2.0, "EXTRA1": 10.0,
                    "EXTRA2": 10.0, "EXTRA3": 3.0}
"""ArduSub's default stream rates (Hz) per group."""

DATA_STREAM_GROUPS = {
    mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: ("EXT_STAT",),
    mavlink2.MAV_DATA_STREAM_POSITION: ("POSITION",),
    mavlink2.MAV_DATA_STREAM_RC_CHANNELS: ("RC_CHAN",),
    mavlink2.MAV_DATA_STREAM_EXTRA1: ("EXTRA1",),
    mavlink2.MAV_DATA_STREAM_EXTRA2: ("EXTRA2",),
    mavlink2.MAV_DATA_STREAM_EXTRA3: ("EXTRA3",),
    mavlink2.MAV_DATA_STREAM_ALL: tuple(GROUP_DEFAULT_HZ),
}
"""REQUEST_DATA_STREAM's stream ids → our groups."""

MAX_RATE_HZ = 50.0

PARAMETERS: tuple[ParamDef, ...] = tuple(
    ParamDef(f"SR{n}_{group}", rate, 0.0, MAX_RATE_HZ, "Hz",
             f"stream rate of the {group} messages on ground-station link {n}")
    for n in range(MAX_LINKS) for group, rate in GROUP_DEFAULT_HZ.items())


def group_rate_param(link_index: int, group: str) -> str:
    """The ``SRn_<GROUP>`` parameter of a link (links past SR3 share SR3's)."""
    return f"SR{min(link_index, MAX_LINKS - 1)}_{group}"


class LinkStreams:
    """The stream schedule of one link: group rates from the parameters, per-message overrides.

    :meth:`due` returns the messages to send at ``now_s``; each message keeps its own grid.
    """

    def __init__(self, link_index: int, params: Mapping[str, float]) -> None:
        self.link_index = link_index
        self._params = params
        self._group_override: dict[str, float] = {}
        self._interval_override: dict[int, float] = {}
        self._timers: dict[int, Periodic | None] = {}
        self._start_s = 0.0
        self.refresh(0.0)

    def rate_hz(self, msg_id: int) -> float:
        """The rate (Hz) message ``msg_id`` goes out at on this link now (0: off)."""
        if msg_id in self._interval_override:
            return self._interval_override[msg_id]
        stream = _BY_ID.get(msg_id)
        if stream is None:
            return 0.0
        if stream.group in self._group_override:
            return self._group_override[stream.group]
        return float(self._params.get(group_rate_param(self.link_index, stream.group),
                                      GROUP_DEFAULT_HZ[stream.group]))

    def refresh(self, now_s: float) -> None:
        """Rebuild the timers (after a parameter or an override changed), starting at ``now_s``."""
        self._timers = {}
        for stream in STREAMS:
            rate = self.rate_hz(stream.msg_id)
            self._timers[stream.msg_id] = Periodic(rate, now_s) if rate > 0 else None

    def set_group_rate(self, stream_id: int, rate_hz: float, now_s: float) -> bool:
        """REQUEST_DATA_STREAM: the groups of ``stream_id`` at ``rate_hz`` (0 stops); False for an
        unknown stream id."""
        groups = DATA_STREAM_GROUPS.get(stream_id)
        if groups is None or not math.isfinite(rate_hz) or rate_hz < 0:
            return False
        for group in groups:
            self._group_override[group] = min(rate_hz, MAX_RATE_HZ)
        self.refresh(now_s)
        return True

    def set_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool:
        """SET_MESSAGE_INTERVAL: −1 off, 0 the group's rate, else every ``interval_us``; False
        for a message we do not stream or an interval without meaning."""
        if msg_id not in _BY_ID or not math.isfinite(interval_us):
            return False
        if interval_us == 0:
            self._interval_override.pop(msg_id, None)
        elif interval_us == -1:
            self._interval_override[msg_id] = 0.0
        elif interval_us > 0:
            self._interval_override[msg_id] = min(1e6 / interval_us, MAX_RATE_HZ)
        else:
            return False
        self.refresh(now_s)
        return True

    def interval_us(self, msg_id: int) -> int:
        """GET_MESSAGE_INTERVAL's answer: µs between messages, −1 off, 0 not available."""
        if msg_id not in _BY_ID and msg_id != mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            return 0
        if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            return 1_000_000
        rate = self.rate_hz(msg_id)
        return -1 if rate <= 0 else int(round(1e6 / rate))

    def due(self, now_s: float, status: Callable[[], VehicleStatus]) -> list[Any]:
        """The messages whose time has come at ``now_s``, built from the snapshot ``status()``
        (asked for only when one is due)."""
        out: list[Any] = []
        for stream in STREAMS:
            timer = self._timers.get(stream.msg_id)
            if timer is not None and timer.due(now_s):
                out += stream.build(status())
        return out


_BY_ID = {stream.msg_id: stream for stream in STREAMS}
