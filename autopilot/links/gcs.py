"""The ground-station service: every endpoint read, every message routed, every answer sent.

Imports ``hal``, ``autopilot.params``, ``autopilot.events`` and ``autopilot.links`` only. The loop
calls :meth:`GroundStations.receive` and :meth:`GroundStations.send_due` (or both at once,
:meth:`GroundStations.service`) each iteration with the time and a status snapshot; nothing
blocks (the endpoints are non-blocking) and nothing costs when nothing arrived.

Routing (replies go to the link a request came from, announcements to every link):

=========================================== ===============================================
PARAM_REQUEST_LIST / _READ, PARAM_SET        :class:`~autopilot.links.param_protocol.ParamProtocol`
COMMAND_LONG, COMMAND_INT, SET_MODE          :class:`~autopilot.links.commands.CommandHandler`
MISSION_*                                    the mission protocol (``mission.protocol``)
REQUEST_DATA_STREAM, SET/GET_MESSAGE_INTERVAL per-link :class:`~autopilot.links.streams.LinkStreams`
MANUAL_CONTROL, RC_CHANNELS_OVERRIDE         the vehicle's pilot input (from ``MAV_GCS_SYSID`` only)
SET_POSITION_TARGET_*, SET_ATTITUDE_TARGET   the vehicle's GUIDED targets
HEARTBEAT (of a GCS)                         the vehicle's GCS failsafe (``MAV_GCS_SYSID`` only)
SETUP_SIGNING                                the signing key (from a trusted link only)
TIMESYNC, PING                               answered at once
FILE_TRANSFER_PROTOCOL                       a NAK (MAVProxy then reads parameters the old way)
=========================================== ===============================================
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from typing import Any, Protocol

from autopilot.events import EventQueue
from autopilot.links.commands import CommandHandler, FaceCommands, FlightCommands
from autopilot.links.endpoint import GcsEndpoint
from autopilot.links.outgoing import Outgoing, statustext
from autopilot.links.param_protocol import ParamProtocol
from autopilot.links.signing import SigningKeyStore
from autopilot.links.streams import LinkStreams
from autopilot.links.telemetry import LinkErrors, VehicleStatus, heartbeat
from autopilot.params import ParamDef, ParamRegistry
from hal.mavlink import mavlink2
from hal.timing import Periodic

DEFAULT_GCS_URLS = ("udpout:127.0.0.1:14550", "tcpin:127.0.0.1:5760")
"""Where QGroundControl, MAVProxy and MAVSDK look for a vehicle, as ArduSub SITL serves them."""

RC_NO_CHANGE = (0, 65535)
"""RC_CHANNELS_OVERRIDE values that leave a channel as it was."""

EXTENSION_PITCH, EXTENSION_ROLL = 1, 2
"""MANUAL_CONTROL ``enabled_extensions`` bits: ``s`` (pitch) and ``t`` (roll) are valid."""

FTP_OPCODE_NAK = 129
FTP_ERROR_UNKNOWN_COMMAND = 7

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("MAV_GCS_SYSID", 255, 1, 255, "", "system id of the ground station whose "
             "heartbeats and pilot input count (ArduPilot's SYSID_MYGCS)", integer=True),
    ParamDef("SYSID_THISMAV", 1, 1, 255, "", "this vehicle's MAVLink system id (used at start)",
             integer=True),
)


class MissionService(Protocol):
    """The vehicle side of the mission protocol (``mission.protocol``)."""

    def handle(self, msg: Any, now_s: float) -> list[Any]: ...

    def tick(self, now_s: float) -> list[Any]: ...


class GcsFlight(FlightCommands, Protocol):
    """The flight calls of the ground-station service besides commands (the commander's):
    pilot input in MANUAL_CONTROL units, the pilot's heartbeat (s), GUIDED targets (m NED
    about the origin or latitude/longitude deg, depth m, heading rad)."""

    def pilot_input(self, x: int, y: int, z: int, r: int, buttons: int, pitch: int = 0,
                    roll: int = 0) -> None: ...

    def gcs_heartbeat(self, now_s: float) -> None: ...

    def set_position_target(self, north_m: float | None, east_m: float | None,
                            depth_m: float | None, yaw_rad: float | None) -> bool: ...

    def set_global_target(self, lat_deg: float, lon_deg: float, depth_m: float | None,
                          yaw_rad: float | None) -> bool: ...


class GcsFace(FaceCommands, Protocol):
    """The MAVLink face's calls of the service besides commands (the messages REQUEST_MESSAGE
    asks for)."""

    def message(self, msg_id: int) -> Any | None: ...


class GroundStations:
    """All ground-station endpoints of the vehicle and the protocols behind them."""

    def __init__(self, endpoints: Sequence[GcsEndpoint], flight: GcsFlight, face: GcsFace,
                 params: ParamRegistry, events: EventQueue, *,
                 missions: MissionService | None = None,
                 signing_store: SigningKeyStore | None = None,
                 unix_time_s: Callable[[], float]) -> None:
        """``unix_time_s``: calendar time (s) for the signing time stamps (wall time, also in
        lockstep: signatures are checked against real time by the ground station)."""
        self.endpoints = list(endpoints)
        self.flight = flight
        self.face = face
        self.params = params
        self.events = events
        self.missions = missions
        self.signing_store = signing_store
        self._unix_time_s = unix_time_s
        self.param_protocol = ParamProtocol(params)
        self.streams = {id(ep): LinkStreams(n, params) for n, ep in enumerate(self.endpoints)}
        self.commands = CommandHandler(flight, face, messages=face.message,
                                       set_interval=self._set_interval,
                                       get_interval=self._get_interval)
        self._heartbeat = Periodic(1.0)
        self._now_s = 0.0
        self._rc = [1500] * 8
        self.ignored = 0
        self._signing = False
        verify = mavlink2.MAVLinkSigning()  # one replay table for every link (endpoint.py)
        for endpoint in self.endpoints:
            endpoint.share_verification(verify)
        params.on_change(self._param_changed)
        if signing_store is not None:
            key = signing_store.load()
            if key is not None:
                self._apply_key(key)

    # --- the loop's call
    def service(self, now_s: float, status: Callable[[], VehicleStatus]) -> None:
        """Read every endpoint, answer what arrived, send what is due (events, heartbeat,
        streams). ``status`` makes the snapshot; it is called only when a message is due (at
        most once per call), so an iteration with nothing to send costs no snapshot."""
        self.receive(now_s)
        self.send_due(now_s, status)

    def send_due(self, now_s: float, status: Callable[[], VehicleStatus]) -> None:
        """Send what is due at ``now_s`` (s): the protocols' retries, the events, the heartbeat
        and the streams, built from ``status()`` (see :meth:`service`); reads nothing."""
        self._send(self.param_protocol.tick(now_s), None)
        if self.missions is not None:
            self._send([Outgoing(m) for m in self.missions.tick(now_s)], None)
        for event in self.events.drain():
            self._broadcast(statustext(event.severity, event.text))
        snapshot: list[VehicleStatus] = []

        def current() -> VehicleStatus:
            if not snapshot:
                snapshot.append(replace(status(), links=self.link_errors()))
            return snapshot[0]

        if self._heartbeat.due(now_s):
            if self._signing:
                unix_now = self._unix_time_s()
                for endpoint in self.endpoints:
                    endpoint.keep_time(unix_now)
            self._broadcast(heartbeat(current()))
        for endpoint in self.endpoints:
            for msg in self.streams[id(endpoint)].due(now_s, current):
                endpoint.send(msg)

    def receive(self, now_s: float) -> None:
        """Read every endpoint and answer what arrived (the loop calls this before its mode
        and control stages too, so pilot input and commands act in the same iteration)."""
        self._now_s = now_s
        for endpoint in self.endpoints:
            for msg in endpoint.receive():
                self._send(self._route(msg, endpoint, now_s), endpoint)

    def link_errors(self) -> LinkErrors:
        """What every endpoint refused and dropped since start (SYS_STATUS's error counts)."""
        eps = self.endpoints
        return LinkErrors(bad=sum(ep.counters.parse_errors for ep in eps),
                          signature=sum(ep.counters.signature_rejects for ep in eps),
                          unknown=sum(ep.counters.unknown_messages for ep in eps),
                          send_drops=sum(ep.transport_counters.send_drops for ep in eps),
                          received=sum(ep.counters.messages_in for ep in eps))

    def broadcast(self, msg: Any) -> None:
        """Send ``msg`` on every link (e.g. MISSION_ITEM_REACHED)."""
        self._broadcast(msg)

    def close(self) -> None:
        """Close every endpoint."""
        for endpoint in self.endpoints:
            endpoint.close()

    # --- sending
    def _send(self, out: Iterable[Outgoing], requester: GcsEndpoint | None) -> None:
        for item in out:
            if item.link is None:
                self._broadcast(item.msg)
            elif isinstance(item.link, GcsEndpoint):
                item.link.send(item.msg)
            elif requester is not None:
                requester.send(item.msg)

    def _broadcast(self, msg: Any) -> None:
        for endpoint in self.endpoints:
            endpoint.send(msg)

    # --- routing
    def _route(self, msg: Any, link: GcsEndpoint, now_s: float) -> list[Outgoing]:
        kind = msg.get_type()
        if kind.startswith("PARAM_"):
            return self.param_protocol.handle(msg, link) if self._for_us(msg) else []
        if kind in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE"):
            return self.commands.handle(msg, link)
        if kind.startswith("MISSION_") and self.missions is not None:
            return [Outgoing(m, link) for m in self.missions.handle(msg, now_s)]
        handler = _HANDLERS.get(kind)
        if handler is None:
            self.ignored += 1
            return []
        return handler(self, msg, link)

    def _for_us(self, msg: Any) -> bool:
        return self.commands.for_us(msg)

    def _from_pilot(self, msg: Any) -> bool:
        return bool(msg.get_srcSystem() == int(self.params.get("MAV_GCS_SYSID", 255)))

    def _heartbeat_in(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if msg.type == mavlink2.MAV_TYPE_GCS and self._from_pilot(msg):
            self.flight.gcs_heartbeat(self._now_s)
        return []

    def _manual_control(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if msg.target in (0, self.commands.system_id) and self._from_pilot(msg):
            # the extensions (0 from a sender without them): buttons 16…31, and the pitch and
            # roll axes s and t where enabled_extensions says they are valid
            buttons = msg.buttons | msg.buttons2 << 16
            pitch = msg.s if msg.enabled_extensions & EXTENSION_PITCH else 0
            roll = msg.t if msg.enabled_extensions & EXTENSION_ROLL else 0
            self.flight.pilot_input(msg.x, msg.y, msg.z, msg.r, buttons, pitch, roll)
        return []

    def _rc_override(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if not (self._for_us(msg) and self._from_pilot(msg)):
            return []
        for i in range(8):
            value = getattr(msg, f"chan{i + 1}_raw")
            if value not in RC_NO_CHANGE:
                self._rc[i] = max(1100, min(1900, value))
        forward, lateral, throttle, yaw = self._rc[4], self._rc[5], self._rc[2], self._rc[3]
        self.flight.pilot_input(_stick(forward), _stick(lateral),
                                round((throttle - 1100) * 1000 / 800), _stick(yaw), 0)
        return []

    def _position_target_local(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if not self._for_us(msg):
            return []
        mask = msg.type_mask
        position = None if mask & 0b111 == 0b111 else (msg.x, msg.y, msg.z)
        yaw = None if mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE else msg.yaw
        if msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED or position is None:
            return [Outgoing(statustext(mavlink2.MAV_SEVERITY_WARNING,
                                        "Guided: only LOCAL_NED position targets"), link)]
        if not self.flight.set_position_target(*position, yaw):
            return [Outgoing(statustext(mavlink2.MAV_SEVERITY_WARNING,
                                        "Guided: target refused (not in GUIDED?)"), link)]
        return []

    def _position_target_global(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if not self._for_us(msg):
            return []
        yaw = None if msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE else msg.yaw
        depth = None if msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE \
            else max(0.0, -float(msg.alt))
        if not self.flight.set_global_target(msg.lat_int * 1e-7, msg.lon_int * 1e-7, depth, yaw):
            return [Outgoing(statustext(mavlink2.MAV_SEVERITY_WARNING,
                                        "Guided: target refused (not in GUIDED?)"), link)]
        return []

    def _attitude_target(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        ignore_attitude = msg.type_mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        if not self._for_us(msg) or ignore_attitude:
            return []
        w, x, y, z = msg.q
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        self.flight.set_position_target(None, None, None, yaw)
        return []

    def _request_data_stream(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if self._for_us(msg):
            rate = float(msg.req_message_rate) if msg.start_stop else 0.0
            self.streams[id(link)].set_group_rate(msg.req_stream_id, rate, self._now_s)
        return []

    def _timesync(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if msg.tc1 != 0:
            return []
        now_ns = int(self._now_s * 1e9)
        return [Outgoing(mavlink2.MAVLink_timesync_message(now_ns, msg.ts1), link)]

    def _ping(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if msg.target_system != 0:
            return []
        return [Outgoing(mavlink2.MAVLink_ping_message(msg.time_usec, msg.seq,
                                                       msg.get_srcSystem(),
                                                       msg.get_srcComponent()), link)]

    def _ftp(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if not self._for_us(msg):
            return []
        request = bytes(msg.payload)
        seq = int.from_bytes(request[0:2], "little")
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        reply[2] = request[2]
        reply[3] = FTP_OPCODE_NAK
        reply[4] = 1
        reply[5] = request[3]
        reply[12] = FTP_ERROR_UNKNOWN_COMMAND
        return [Outgoing(mavlink2.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)), link)]

    def _gps_origin(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if msg.target_system in (0, self.commands.system_id):
            result = self.face.set_origin(msg.latitude * 1e-7, msg.longitude * 1e-7,
                                          msg.altitude * 1e-3)
            if not result.accepted:
                return [Outgoing(statustext(mavlink2.MAV_SEVERITY_WARNING,
                                            "Origin: " + result.reason), link)]
        return []

    def _setup_signing(self, msg: Any, link: GcsEndpoint) -> list[Outgoing]:
        if not self._for_us(msg) or self.signing_store is None:
            return []
        # Trusted: no key yet (anyone may set the first), or the packet was signed with the
        # current key (unsigned ones never get here while a key is set).
        key = bytes(msg.secret_key)
        self.signing_store.save(key)
        self._apply_key(key if any(key) else None)
        text = "Signing on" if any(key) else "Signing off"
        return [Outgoing(statustext(mavlink2.MAV_SEVERITY_INFO, text), link)]

    def _apply_key(self, key: bytes | None) -> None:
        now = self._unix_time_s()
        self._signing = key is not None
        for endpoint in self.endpoints:
            endpoint.set_signing_key(key, now)

    # --- streams
    def _link_streams(self, link: object) -> LinkStreams | None:
        return self.streams.get(id(link))

    def _set_interval(self, link: object, msg_id: int, interval_us: float) -> bool:
        streams = self._link_streams(link)
        return streams is not None and streams.set_interval(msg_id, interval_us, self._now_s)

    def _get_interval(self, link: object, msg_id: int) -> int:
        streams = self._link_streams(link)
        return 0 if streams is None else streams.interval_us(msg_id)

    def _param_changed(self, name: str, value: float) -> None:
        if name.startswith("SR"):
            for streams in self.streams.values():
                streams.refresh(self._now_s)


def _stick(pwm: int) -> int:
    """An RC channel (1100 … 1500 … 1900 µs) as a MANUAL_CONTROL axis (−1000 … 1000)."""
    return round((pwm - 1500) * 1000 / 400)


_HANDLERS = {
    "HEARTBEAT": GroundStations._heartbeat_in,
    "MANUAL_CONTROL": GroundStations._manual_control,
    "RC_CHANNELS_OVERRIDE": GroundStations._rc_override,
    "SET_POSITION_TARGET_LOCAL_NED": GroundStations._position_target_local,
    "SET_POSITION_TARGET_GLOBAL_INT": GroundStations._position_target_global,
    "SET_ATTITUDE_TARGET": GroundStations._attitude_target,
    "REQUEST_DATA_STREAM": GroundStations._request_data_stream,
    "TIMESYNC": GroundStations._timesync,
    "PING": GroundStations._ping,
    "FILE_TRANSFER_PROTOCOL": GroundStations._ftp,
    "SET_GPS_GLOBAL_ORIGIN": GroundStations._gps_origin,
    "SETUP_SIGNING": GroundStations._setup_signing,
}
