"""COMMAND_LONG / COMMAND_INT (and SET_MODE) → the vehicle's API → COMMAND_ACK with the right
MAV_RESULT, as ArduSub answers them.

Imports ``hal``, ``autopilot.result`` and ``autopilot.links`` only; the vehicle is reached
through two protocols, :class:`FlightCommands` (the commander,
``autopilot.vehicle_commands``) and :class:`FaceCommands` (the MAVLink face,
``autopilot.links.vehicle_face``), so these handlers are pure functions of a message, the
vehicle and the link the command came from.

Results: ACCEPTED when done; FAILED when the vehicle refused (the reason goes out as a STATUSTEXT
too, e.g. "PreArm: no position estimate"); DENIED for a command not allowed now (motor test while
armed); DENIED for a parameter without meaning (a NaN latitude, an unknown mode; a command whose
parameters are NaN or infinite where it reads them is denied, never converted); UNSUPPORTED for
anything we do not implement (the global origin is set by the SET_GPS_GLOBAL_ORIGIN message: this
dialect has no command for it); a command addressed to another system or component is ignored
(``target_component`` 0 is a broadcast, as pymavlink and MAVProxy send it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

from autopilot.links.outgoing import Outgoing, statustext
from autopilot.result import Result
from hal.mavlink import mavlink2

FORCE_ARM_MAGIC = 21196
"""COMPONENT_ARM_DISARM param2 that forces arming/disarming past the checks (ArduPilot's)."""

MAX_MESSAGE_ID = 65535
"""The largest message id MESSAGE_INTERVAL carries (uint16)."""


class FlightCommands(Protocol):
    """The flight calls a ground station's commands make (headings in deg, speeds in m/s;
    thrusters from 0)."""

    def disarm(self, force: bool = False) -> Result: ...

    def set_mode(self, mode: int) -> Result: ...

    def start_mission(self, first_item: int = 0) -> Result: ...

    def change_speed(self, speed_m_s: float) -> Result: ...

    def condition_yaw(self, heading_deg: float, rate_deg_s: float, direction: int,
                      relative: bool) -> Result: ...

    def motor_test(self, thruster: int, throttle: float, duration_s: float) -> Result: ...


class FaceCommands(Protocol):
    """The calls about MAVLink rather than flight (home and origin: latitude/longitude deg,
    depth and altitude m), and arming, which sets home the first time."""

    def arm(self, force: bool = False) -> Result: ...

    def set_home(self, lat_deg: float | None, lon_deg: float | None,
                 depth_m: float | None) -> Result: ...

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> Result: ...

    def reboot(self) -> Result: ...


class CommandHandler:
    """Answers commands for system ``system_id``, component ``component_id``.

    ``messages`` answers REQUEST_MESSAGE for a message id: the message, or None if we cannot
    send it; ``intervals`` is the stream scheduler of the requesting link (set/get interval).
    """

    def __init__(self, flight: FlightCommands, face: FaceCommands, *, system_id: int = 1,
                 component_id: int = 1, messages: Callable[[int], Any | None],
                 set_interval: Callable[[object, int, float], bool],
                 get_interval: Callable[[object, int], int]) -> None:
        self.flight = flight
        self.face = face
        self.system_id = system_id
        self.component_id = component_id
        self._messages = messages
        self._set_interval = set_interval
        self._get_interval = get_interval
        self.unsupported = 0
        self._handlers: dict[int, Callable[[_Command, object], list[Outgoing]]] = {
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mavlink2.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            mavlink2.MAV_CMD_MISSION_START: self._mission_start,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
            mavlink2.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
            mavlink2.MAV_CMD_GET_HOME_POSITION: self._home_position,
            mavlink2.MAV_CMD_DO_SET_HOME: self._set_home,
            mavlink2.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            mavlink2.MAV_CMD_CONDITION_YAW: self._condition_yaw,
            mavlink2.MAV_CMD_NAV_LOITER_UNLIM: self._mode_command(16),
            mavlink2.MAV_CMD_NAV_LAND: self._mode_command(9),
            mavlink2.MAV_CMD_DO_MOTOR_TEST: self._motor_test,
            mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._reboot,
        }

    def for_us(self, msg: Any) -> bool:
        """True if ``msg`` targets this vehicle (system ours or 0, component ours or 0)."""
        return (getattr(msg, "target_system", 0) in (0, self.system_id)
                and getattr(msg, "target_component", 0) in (0, self.component_id))

    def handle(self, msg: Any, link: object) -> list[Outgoing]:
        """Answer a COMMAND_LONG, COMMAND_INT or SET_MODE from ``link`` (others: nothing)."""
        kind = msg.get_type()
        if kind == "SET_MODE":
            if msg.target_system != self.system_id:
                return []
            command = _Command(mavlink2.MAV_CMD_DO_SET_MODE,
                               (float(msg.base_mode), float(msg.custom_mode), 0, 0, 0, 0, 0))
        elif kind == "COMMAND_LONG":
            command = _Command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4,
                                             msg.param5, msg.param6, msg.param7))
        elif kind == "COMMAND_INT":
            scale = 1e-7 if msg.frame in _GLOBAL_FRAMES else 1.0
            command = _Command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4,
                                             msg.x * scale, msg.y * scale, msg.z))
        else:
            return []
        if kind != "SET_MODE" and not self.for_us(msg):
            return []
        handler = self._handlers.get(command.id)
        if handler is None:
            self.unsupported += 1
            return [self._ack(command.id, mavlink2.MAV_RESULT_UNSUPPORTED, link)]
        return handler(command, link)

    # --- helpers
    def _ack(self, command_id: int, result: int, link: object) -> Outgoing:
        return Outgoing(mavlink2.MAVLink_command_ack_message(command_id, result), link)

    def _answer(self, command: _Command, result: Result, link: object,
                prefix: str = "") -> list[Outgoing]:
        if result.accepted:
            return [self._ack(command.id, mavlink2.MAV_RESULT_ACCEPTED, link)]
        return [self._ack(command.id, mavlink2.MAV_RESULT_FAILED, link),
                Outgoing(statustext(mavlink2.MAV_SEVERITY_WARNING, prefix + result.reason),
                         link)]

    def _denied(self, command: _Command, link: object, why: str) -> list[Outgoing]:
        return [self._ack(command.id, mavlink2.MAV_RESULT_DENIED, link),
                Outgoing(statustext(mavlink2.MAV_SEVERITY_WARNING, why), link)]

    # --- handlers
    def _arm_disarm(self, c: _Command, link: object) -> list[Outgoing]:
        force = c.p[1] == FORCE_ARM_MAGIC
        if c.p[0] == 1:
            return self._answer(c, self.face.arm(force=force), link, "PreArm: ")
        if c.p[0] == 0:
            return self._answer(c, self.flight.disarm(force=force), link, "Disarm: ")
        return self._denied(c, link, f"Arm: param1 {c.p[0]} must be 0 or 1")

    def _do_set_mode(self, c: _Command, link: object) -> list[Outgoing]:
        if not (math.isfinite(c.p[0]) and math.isfinite(c.p[1])):
            return self._denied(c, link, "Mode: base and custom mode must be numbers")
        if not int(c.p[0]) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._denied(c, link, "Mode: only custom modes (ArduSub numbers)")
        return self._answer(c, self.flight.set_mode(int(c.p[1])), link, "Mode change: ")

    def _mode_command(self, mode: int) -> Callable[[_Command, object], list[Outgoing]]:
        def handler(c: _Command, link: object) -> list[Outgoing]:
            return self._answer(c, self.flight.set_mode(mode), link, "Mode change: ")
        return handler

    def _mission_start(self, c: _Command, link: object) -> list[Outgoing]:
        first = int(c.p[0]) if math.isfinite(c.p[0]) and c.p[0] > 0 else 0
        return self._answer(c, self.flight.start_mission(first), link, "Mission: ")

    def _set_message_interval(self, c: _Command, link: object) -> list[Outgoing]:
        if not math.isfinite(c.p[0]) or not self._set_interval(link, int(c.p[0]), c.p[1]):
            return self._denied(c, link, f"Interval: message {c.p[0]:.0f} is not streamed")
        return [self._ack(c.id, mavlink2.MAV_RESULT_ACCEPTED, link)]

    def _get_message_interval(self, c: _Command, link: object) -> list[Outgoing]:
        if not (math.isfinite(c.p[0]) and 0 <= c.p[0] <= MAX_MESSAGE_ID):
            return self._denied(c, link, f"Interval: no message {c.p[0]}")
        msg_id = int(c.p[0])
        interval = self._get_interval(link, msg_id)
        return [self._ack(c.id, mavlink2.MAV_RESULT_ACCEPTED, link),
                Outgoing(mavlink2.MAVLink_message_interval_message(msg_id, interval), link)]

    def _request_message(self, c: _Command, link: object) -> list[Outgoing]:
        msg_id = int(c.p[0]) if math.isfinite(c.p[0]) else -1
        message = self._messages(msg_id)
        if message is None:
            return self._denied(c, link, f"Request: message {msg_id} not available")
        return [self._ack(c.id, mavlink2.MAV_RESULT_ACCEPTED, link), Outgoing(message, link)]

    def _capabilities(self, c: _Command, link: object) -> list[Outgoing]:
        message = self._messages(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        return [self._ack(c.id, mavlink2.MAV_RESULT_ACCEPTED, link), Outgoing(message, link)]

    def _home_position(self, c: _Command, link: object) -> list[Outgoing]:
        message = self._messages(mavlink2.MAVLINK_MSG_ID_HOME_POSITION)
        if message is None:
            # not yet set (it is at arming): FAILED and no STATUSTEXT, as ArduPilot answers, so
            # a ground station asking every few seconds (MAVProxy does) spams no pilot's console
            return [self._ack(c.id, mavlink2.MAV_RESULT_FAILED, link)]
        return [self._ack(c.id, mavlink2.MAV_RESULT_ACCEPTED, link), Outgoing(message, link)]

    def _set_home(self, c: _Command, link: object) -> list[Outgoing]:
        if c.p[0] == 1:
            return self._answer(c, self.face.set_home(None, None, None), link, "Home: ")
        lat, lon, alt = c.p[4], c.p[5], c.p[6]
        if not _valid_lat_lon(lat, lon) or not math.isfinite(alt):
            return self._denied(c, link, "Home: latitude/longitude/altitude out of range")
        return self._answer(c, self.face.set_home(lat, lon, max(0.0, -alt)), link, "Home: ")

    def _change_speed(self, c: _Command, link: object) -> list[Outgoing]:
        speed = c.p[1]
        if not math.isfinite(speed) or speed <= 0:
            return self._denied(c, link, f"Speed: {speed} m/s must be > 0")
        return self._answer(c, self.flight.change_speed(speed), link, "Speed: ")

    def _condition_yaw(self, c: _Command, link: object) -> list[Outgoing]:
        heading, rate, direction, relative = c.p[0], c.p[1], c.p[2], c.p[3] == 1
        if not (math.isfinite(heading) and math.isfinite(rate)) or direction not in (-1, 0, 1):
            return self._denied(c, link, "Yaw: heading/rate/direction out of range")
        return self._answer(c, self.flight.condition_yaw(heading, rate, int(direction),
                                                         relative), link, "Yaw: ")

    def _motor_test(self, c: _Command, link: object) -> list[Outgoing]:
        if not (math.isfinite(c.p[0]) and math.isfinite(c.p[1])):
            return self._denied(c, link, "Motor test: thruster and throttle type must be numbers")
        thruster, throttle_type, throttle, duration = int(c.p[0]), int(c.p[1]), c.p[2], c.p[3]
        if throttle_type == mavlink2.MOTOR_TEST_THROTTLE_PERCENT:
            fraction = throttle / 100.0
        elif throttle_type == mavlink2.MOTOR_TEST_THROTTLE_PWM:
            fraction = (throttle - 1500.0) / 400.0
        else:
            return self._denied(c, link, f"Motor test: throttle type {throttle_type} unsupported")
        if not (math.isfinite(fraction) and -1.0 <= fraction <= 1.0
                and math.isfinite(duration) and 0 < duration <= 30):
            return self._denied(c, link, "Motor test: throttle or duration out of range")
        return self._answer(c, self.flight.motor_test(thruster - 1, fraction, duration), link,
                            "Motor test: ")

    def _reboot(self, c: _Command, link: object) -> list[Outgoing]:
        if c.p[0] != 1:
            return self._denied(c, link, "Reboot: only param1 = 1 (reboot) is supported")
        return self._answer(c, self.face.reboot(), link, "Reboot: ")


class _Command:
    """A command's id and its seven parameters (COMMAND_INT's x, y as degrees)."""

    __slots__ = ("id", "p")

    def __init__(self, command_id: int, params: tuple[float, ...]) -> None:
        self.id = command_id
        self.p = tuple(float(v) for v in params)


_GLOBAL_FRAMES = frozenset({mavlink2.MAV_FRAME_GLOBAL, mavlink2.MAV_FRAME_GLOBAL_INT,
                            mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                            mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                            mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                            mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})


def _valid_lat_lon(lat: float, lon: float) -> bool:
    return math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180
