"""The ground station's side of MAVLink, for scripts and the scenario runner (pymavlink).

Imports ``hal`` (pymavlink via ``hal.mavlink``) and ``mission`` only. :class:`VehicleLink` connects
to a vehicle by a pymavlink URL (``udpin:127.0.0.1:14550`` by default, where ArduSub and our
autopilot send; ``memory:NAME``: a vehicle in this process, ``hal.mavlink_memory``) and does
what a ground station does, each step answered or failed with a :class:`GroundStationError`
that says what went wrong: wait for the heartbeat, upload / download /
clear a mission (the MISSION_COUNT → MISSION_REQUEST_INT → MISSION_ITEM_INT → MISSION_ACK
exchange, with the vehicle's requests answered as they come and the count re-sent when the
vehicle is silent), set the mode by name (pymavlink's mode mapping for a submarine), arm and
disarm (the vehicle's STATUSTEXT reason in the error), start the mission, get, set and list
parameters.

Lossy links: every request that goes unanswered for ``retry_s`` is sent again (commands with
their ``confirmation`` counted up, as MAVLink asks), until ``timeout_s`` passes without an
answer; then the step fails with a :class:`GroundStationError` saying which answer never came.
An upload sends its last item again when the vehicle goes quiet (its MISSION_ACK may have been
lost; the vehicle answers a repeated last item with the ACK again), a download or a clear that
the vehicle refuses as busy (another upload in progress) is asked again until the timeout, an
upload given up is cancelled (MISSION_ACK OPERATION_CANCELLED: the vehicle keeps its old mission
and stops waiting for items, if it hears it), and a parameter list re-reads the indices it lacks
once the list goes quiet. Messages left over from earlier exchanges are read away before an
upload, a download or a clear starts, and an upload takes no MISSION_ACK ACCEPTED before its last
item went out, so a late ACK cannot end it.

``log_to(path)`` keeps a tlog of the link as MAVProxy does: every packet pymavlink parsed (its
message hook) and every packet its packer sent (its send callback), each as pymavlink's own
logfile records it (the packet behind an 8-byte big-endian time stamp, µs since the epoch);
``mavlogdump.py`` and ``mavutil.mavlink_connection(path)`` read it. (pymavlink's
``setup_logfile`` alone would not do: its UDP links never write received packets to it.)

Items go on the wire as the vehicle side reads them (``mission.protocol``'s converters: x, y
degrees × 10⁷ in global frames, metres × 10⁴ in LOCAL_NED).
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Callable, Iterable
from functools import partial
from pathlib import Path
from typing import Any, BinaryIO

from hal.mavlink import ARDUSUB_MODE_NUMBERS, mavlink2, open_connection
from mission.items import Mission, MissionItem, result_name
from mission.protocol import item_from_message, item_int_message

DEFAULT_MASTER = "udpin:127.0.0.1:14550"
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER
RETRY_S = 1.0
"""Seconds without an answer before a request is sent again (QGC and MAVProxy: about 1 s)."""


JOYSTICK_PERIOD_S = 0.04
"""Seconds between the MANUAL_CONTROLs of :meth:`VehicleLink.hold_sticks`
(QGroundControl sends its joystick's MANUAL_CONTROL at 25 Hz), on the wall clock or on the
vehicle's, whichever runs faster."""
NEUTRAL_STICKS = (0, 0, 500, 0)
"""MANUAL_CONTROL x, y, z, r with the sticks centred (ArduSub's z: 0…1000, 500 neutral)."""

REASON_WAIT_S = 1.0
"""Longest wait (s) for the STATUSTEXT that gives a refusal's reason."""

RECEIVE_BUFFER_BYTES = 1 << 21
"""Receive buffer asked of a UDP link's socket (bytes; Linux grants up to net.core.rmem_max):
some 15 s of the vehicle's streams, where the usual 208 KiB hold 256 small messages, a second
or two. A script busy elsewhere (a test waiting on MAVProxy, a user's loop) then loses nothing
it reads later: a busy machine once dropped a MISSION_ITEM_REACHED the vehicle sent once."""


class GroundStationError(RuntimeError):
    """A ground-station step that failed; the message says which and why."""


class VehicleLink:
    """One vehicle reached over MAVLink (see the module doc).

    ``timeout_s`` bounds the wait for the heartbeat and for each answer; ``retry_s`` is the
    silence after which a request goes out again. ``on_message`` sees every message received
    while waiting (e.g. a progress display).
    """

    def __init__(self, url: str = DEFAULT_MASTER, *, timeout_s: float = 10.0,
                 retry_s: float = RETRY_S, source_system: int = GCS_SYSTEM_ID,
                 on_message: Callable[[Any], None] | None = None) -> None:
        self.url = url
        self.timeout_s = timeout_s
        self.retry_s = retry_s
        try:
            self.conn = open_connection(url, source_system=source_system,
                                        source_component=GCS_COMPONENT_ID)
        except (OSError, ValueError, OverflowError) as exc:
            # OverflowError: a port beyond 65535 ("bind(): port must be 0-65535")
            raise GroundStationError(f"cannot open {url!r}: {exc}") from exc
        sock = getattr(self.conn, "port", None)
        if isinstance(sock, socket.socket) and sock.type == socket.SOCK_DGRAM:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self.on_message = on_message
        self.target_system = 1
        self.target_component = 1
        self.statustexts: list[str] = []
        self.heartbeat: Any = None
        self._sticks_sent_s: float | None = None
        self._sticks = NEUTRAL_STICKS
        self._sticks_sent_vehicle_s = -math.inf
        self.vehicle_time_s: float | None = None
        """The vehicle's time (s since its boot: the latest ``time_boot_ms`` it sent; simulated
        time in lockstep), None before the first."""
        self._tlog: BinaryIO | None = None

    def log_to(self, path: Path) -> None:
        """From now on keep every packet received and sent in the tlog at ``path`` (created or
        emptied; closed by :meth:`close`)."""
        self._tlog = open(path, "wb")  # open until close()
        self.conn.message_hooks.append(lambda _conn, msg: self._log(msg))
        self.conn.mav.set_send_callback(self._log)

    def _log(self, msg: Any) -> None:
        """``msg`` (just parsed or packed) into the tlog, stamped as pymavlink's logfile stamps
        what it receives (µs since the epoch, the low two bits the link: 0)."""
        if self._tlog is not None and msg.get_type() != "BAD_DATA":
            usec = int(time.time() * 1.0e6) & ~3
            self._tlog.write(struct.pack(">Q", usec) + msg.get_msgbuf())

    def hold_sticks_neutral(self) -> None:
        """:meth:`hold_sticks` centred: the pilot is there, hands off, so the vehicle's
        pilot-input failsafe (``FS_PILOT_INPUT``) stays quiet in AUTO and still guards a pilot
        that goes away."""
        self.hold_sticks(NEUTRAL_STICKS)

    def hold_sticks(self, sticks: tuple[int, int, int, int]) -> None:
        """From now on, while this link waits for anything, send MANUAL_CONTROL with ``sticks``
        (x, y, z, r as ArduSub reads them) every :data:`JOYSTICK_PERIOD_S`, as QGroundControl
        does with a joystick attached.

        The period is kept on the vehicle's clock too (:attr:`vehicle_time_s`): a lockstep
        vehicle's failsafe counts simulated seconds, and one running more than
        FS_PILOT_TIMEOUT / JOYSTICK_PERIOD_S (75) times faster than real time had gone past its
        3 s between two sticks sent on the wall clock alone."""
        self._sticks, self._sticks_sent_s = sticks, -math.inf
        self._keep_sticks()

    def _keep_sticks(self) -> None:
        if self._sticks_sent_s is None:
            return
        now, vehicle_s = time.monotonic(), self.vehicle_time_s
        vehicle_due = (vehicle_s is not None  # abs: a vehicle restarted (its time back) too
                       and abs(vehicle_s - self._sticks_sent_vehicle_s) >= JOYSTICK_PERIOD_S)
        if now - self._sticks_sent_s < JOYSTICK_PERIOD_S and not vehicle_due:
            return
        self._sticks_sent_s = now
        self._sticks_sent_vehicle_s = vehicle_s if vehicle_s is not None else -math.inf
        self.conn.mav.manual_control_send(self.target_system, *self._sticks, 0)

    # --- receiving
    def _receive(self, timeout_s: float) -> Any:
        """The next message within ``timeout_s`` (0: only one already here; pymavlink's
        blocking read with a zero timeout gives up before it reads anything)."""
        self._keep_sticks()
        msg = (self.conn.recv_match(blocking=True, timeout=timeout_s) if timeout_s > 0
               else self.conn.recv_match(blocking=False))
        if msg is None:
            return None
        kind = msg.get_type()
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None and msg.get_srcSystem() == self.target_system:
            self.vehicle_time_s = boot_ms / 1000.0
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

    def drain(self) -> None:
        """Read away (to ``on_message``) every message that has already arrived."""
        while self._receive(0.0) is not None:
            pass

    def refusal_reason(self, asked: int, refused: int) -> str:
        """The reason a vehicle gave for a refusal, from the STATUSTEXTs counted when the request
        went out (``asked``) and when the refusing answer came (``refused``): ours sends the
        reason right behind the answer, ArduPilot's arming checks just before it. The last one
        after the answer, waited for up to :data:`REASON_WAIT_S` (a lockstep vehicle on a loaded
        machine may send it a loop iteration later); else the last one between request and
        answer; "" if there is none."""
        if len(self.statustexts) <= refused:
            self.wait(("STATUSTEXT",), REASON_WAIT_S)
        return self.statustexts[-1] if len(self.statustexts) > asked else ""

    def ask(self, send: Callable[[], None], kinds: Iterable[str],
            condition: Callable[[Any], bool] = lambda m: True) -> Any | None:
        """``send()`` a request, again after every ``retry_s`` without an answer, until one of
        ``kinds`` meeting ``condition`` comes (returned) or ``timeout_s`` passes (None)."""
        deadline = time.monotonic() + self.timeout_s
        while (left := deadline - time.monotonic()) > 0:
            send()
            answer = self.wait(kinds, min(self.retry_s, left), condition)
            if answer is not None:
                return answer
        return None

    def connect(self, alive: Callable[[], bool] = lambda: True) -> Any:
        """Wait for the vehicle's heartbeat, while ``alive()`` says it may still come (a
        vehicle process that exited will not send one); :class:`GroundStationError` if none
        comes."""
        self.conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID,
                                     0, 0, 0)
        deadline = time.monotonic() + self.timeout_s
        beat = None
        while beat is None and alive() and (left := deadline - time.monotonic()) > 0:
            beat = self.wait(("HEARTBEAT",), min(left, 0.5),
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
        """Send ``mission`` (item 0 home); :class:`GroundStationError` naming the refused item,
        or the answer that never came."""
        count = len(mission.items)
        mav = self.conn.mav
        answers = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        last_sent = count == 0

        def ours(msg: Any) -> bool:
            """Not an ACCEPTED before our last item went out: that one ended an earlier
            exchange (a late or repeated ACK), not this upload."""
            return _mission_type_ok(msg) and (last_sent or msg.get_type() != "MISSION_ACK"
                                              or msg.type != mavlink2.MAV_MISSION_ACCEPTED)
        self.drain()
        asked = len(self.statustexts)
        msg = self.ask(lambda: mav.mission_count_send(
            self.target_system, self.target_component, count,
            mavlink2.MAV_MISSION_TYPE_MISSION), answers, ours)
        if msg is None:
            raise GroundStationError(f"the vehicle did not answer MISSION_COUNT within "
                                     f"{self.timeout_s:g} s")
        while msg.get_type() != "MISSION_ACK":
            seq = msg.seq
            if not 0 <= seq < count:
                raise GroundStationError(f"the vehicle asked for item {seq} of {count}")
            item = item_int_message(mission.items[seq], seq, self.target_system,
                                    self.target_component)
            last_sent = last_sent or seq == count - 1
            msg = self.ask(partial(mav.send, item), answers, ours)
            if msg is None:
                mav.mission_ack_send(self.target_system, self.target_component,
                                     mavlink2.MAV_MISSION_OPERATION_CANCELLED,
                                     mavlink2.MAV_MISSION_TYPE_MISSION)
                raise GroundStationError(f"the vehicle stopped answering after item {seq} of "
                                         f"{count} ({self.timeout_s:g} s); upload cancelled")
        if msg.type != mavlink2.MAV_MISSION_ACCEPTED:
            reason = self.refusal_reason(asked, len(self.statustexts))
            raise GroundStationError(f"mission refused: {result_name(msg.type)}"
                                     f"{' (' + reason + ')' if reason else ''}")

    def download(self) -> Mission:
        """The vehicle's mission, item 0 its home."""
        mav = self.conn.mav
        count_msg = self._until_not_busy(
            lambda: mav.mission_request_list_send(self.target_system, self.target_component,
                                                  mavlink2.MAV_MISSION_TYPE_MISSION),
            "MISSION_COUNT", "mission download")
        items: list[MissionItem] = []
        for seq in range(count_msg.count):
            got = self.ask(partial(mav.mission_request_int_send, self.target_system,
                                   self.target_component, seq,
                                   mavlink2.MAV_MISSION_TYPE_MISSION),
                           ("MISSION_ITEM_INT", "MISSION_ITEM"), _has_seq(seq))
            if got is None:
                raise GroundStationError(f"item {seq} of {count_msg.count} never came "
                                         f"({self.timeout_s:g} s)")
            items.append(item_from_message(got))
        mav.mission_ack_send(self.target_system, self.target_component,
                             mavlink2.MAV_MISSION_ACCEPTED, mavlink2.MAV_MISSION_TYPE_MISSION)
        return Mission(tuple(items))

    def _until_not_busy(self, send: Callable[[], None], kind: str, what: str) -> Any:
        """``ask`` for ``kind`` (MISSION_COUNT, or MISSION_ACK ACCEPTED), asking again while
        the vehicle answers MISSION_ACK DENIED (busy with an upload) and passing over the ACKs
        of earlier exchanges (a late ACCEPTED, the OPERATION_CANCELLED that ends an abandoned
        upload); :class:`GroundStationError` with the vehicle's last refusal at the end."""
        self.drain()
        asked = len(self.statustexts)
        deadline = time.monotonic() + self.timeout_s
        refusal, refused = None, 0
        while time.monotonic() < deadline:
            send()
            got = self.wait((kind, "MISSION_ACK"), self.retry_s, _mission_type_ok)
            if got is None:
                continue
            if got.get_type() == kind and (kind != "MISSION_ACK"
                                           or got.type == mavlink2.MAV_MISSION_ACCEPTED):
                return got
            if got.type == mavlink2.MAV_MISSION_DENIED:
                refusal, refused = got.type, len(self.statustexts)
            elif kind == "MISSION_ACK" and got.type != mavlink2.MAV_MISSION_OPERATION_CANCELLED:
                refusal, refused = got.type, len(self.statustexts)
                break
        if refusal is None:
            raise GroundStationError(f"{what}: no answer within {self.timeout_s:g} s")
        reason = self.refusal_reason(asked, refused)
        raise GroundStationError(f"{what} refused: {result_name(refusal)}"
                                 f"{' (' + reason + ')' if reason else ''}")

    def clear(self) -> None:
        """Clear the vehicle's mission (home stays)."""
        self._until_not_busy(
            lambda: self.conn.mav.mission_clear_all_send(self.target_system,
                                                         self.target_component,
                                                         mavlink2.MAV_MISSION_TYPE_MISSION),
            "MISSION_ACK", "mission clear")

    # --- commands
    def command(self, command: int, *params: float) -> None:
        """COMMAND_LONG ``command`` with up to seven params; waits for its ACCEPTED ack."""
        values = [*params, *([0.0] * (7 - len(params)))]
        confirmation = iter(range(256))
        asked = len(self.statustexts)
        ack = self.ask(lambda: self.conn.mav.command_long_send(
            self.target_system, self.target_component, command, next(confirmation, 255),
            *values), ("COMMAND_ACK",), lambda m: m.command == command)
        if ack is None:
            raise GroundStationError(f"no COMMAND_ACK for command {command}")
        if ack.result != mavlink2.MAV_RESULT_ACCEPTED:
            reason = self.refusal_reason(asked, len(self.statustexts))
            name = mavlink2.enums["MAV_RESULT"][ack.result].name
            raise GroundStationError(f"{_command_name(command)} refused: {name}"
                                     f"{' (' + reason + ')' if reason else ''}")

    def set_mode(self, name: str) -> None:
        """Switch to mode ``name`` (MANUAL, STABILIZE, ALT_HOLD, POSHOLD, GUIDED, AUTO, …)."""
        numbers = ARDUSUB_MODE_NUMBERS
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
        value = self.ask(lambda: self.conn.mav.param_request_read_send(
            self.target_system, self.target_component, name.encode(), -1), ("PARAM_VALUE",),
            lambda m: m.param_id == name)
        if value is None:
            raise GroundStationError(f"no value for parameter {name} (unknown name?)")
        return float(value.param_value)

    def param_set(self, name: str, value: float) -> float:
        """Set ``name`` to ``value``; :class:`GroundStationError` with the reason if refused.

        Done when a PARAM_VALUE of ``name`` carries ``value``; refused when the vehicle says so
        ("NAME refused: why", "Unknown parameter NAME"). A PARAM_VALUE with another value and
        no such STATUSTEXT is a late answer to an earlier read: the set is asked again."""
        refusals = (f"{name} refused: ", f"Unknown parameter {name}")

        def answer(msg: Any) -> bool:
            if msg.get_type() == "STATUSTEXT":
                return str(msg.text).startswith(refusals)
            return bool(msg.param_id == name and math.isclose(
                msg.param_value, value, rel_tol=1e-6, abs_tol=1e-6))
        self.drain()
        got = self.ask(lambda: self.conn.mav.param_set_send(
            self.target_system, self.target_component, name.encode(), float(value),
            mavlink2.MAV_PARAM_TYPE_REAL32), ("PARAM_VALUE", "STATUSTEXT"), answer)
        if got is None:
            raise GroundStationError(f"parameter {name} = {value:g} not answered within "
                                     f"{self.timeout_s:g} s")
        if got.get_type() == "STATUSTEXT":
            raise GroundStationError(f"{name} = {value:g} refused: {got.text}")
        return float(got.param_value)

    def param_list(self) -> dict[str, float]:
        """Every parameter by name: the list request (asked again until the first value comes),
        then, whenever the list goes quiet for ``retry_s``, a read of each missing index; fails
        after ``timeout_s`` without a new value."""
        mav = self.conn.mav
        first = self.ask(lambda: mav.param_request_list_send(self.target_system,
                                                             self.target_component),
                         ("PARAM_VALUE",))
        if first is None:
            raise GroundStationError(f"no parameter list from the vehicle within "
                                     f"{self.timeout_s:g} s")
        total = first.param_count
        values = {first.param_index: (first.param_id, float(first.param_value))}
        progress = time.monotonic()
        while len(values) < total:
            msg = self.wait(("PARAM_VALUE",), self.retry_s)
            if msg is not None and msg.param_count == total and 0 <= msg.param_index < total:
                if msg.param_index not in values:
                    progress = time.monotonic()
                values[msg.param_index] = (msg.param_id, float(msg.param_value))
                continue
            if time.monotonic() - progress > self.timeout_s:
                raise GroundStationError(f"parameter list: {total - len(values)} of {total} "
                                         f"never came ({self.timeout_s:g} s)")
            for index in (i for i in range(total) if i not in values):
                mav.param_request_read_send(self.target_system, self.target_component, b"",
                                            index)
        return dict(sorted(values.values()))

    def close(self) -> None:
        """Close the connection and its tlog (if :meth:`log_to` opened one)."""
        self.conn.close()
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None


def _mission_type_ok(msg: Any) -> bool:
    """A mission-protocol answer about the mission (not a fence or rally transfer)."""
    return getattr(msg, "mission_type", mavlink2.MAV_MISSION_TYPE_MISSION) \
        == mavlink2.MAV_MISSION_TYPE_MISSION


def _has_seq(seq: int) -> Callable[[Any], bool]:
    return lambda msg: bool(msg.seq == seq)


def _command_name(command: int) -> str:
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(command)
