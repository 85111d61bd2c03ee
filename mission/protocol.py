"""The vehicle side of the MAVLink mission protocol, as a pure state machine (no sockets).

:meth:`MissionProtocol.handle` takes one received MISSION_* message and the time and returns the
messages to send back to the link it came from; :meth:`MissionProtocol.tick` (every loop
iteration) returns the retransmissions and timeouts of an upload in progress. The messages are
pymavlink message objects (``hal.mavlink.mavlink2``); the caller packs them with its link's own
system and component id. Targets: every reply is addressed (``target_system``,
``target_component``) to the ground station that sent the request, and what :meth:`tick` returns
to the ground station that is uploading, so a link layer may send tick's messages on every link
(the others ignore what is not addressed to them). Incoming messages addressed to another system
or component are ignored (0 is a broadcast, as pymavlink and MAVProxy send).

As ArduPilot's ``GCS_MAVLink/MissionItemProtocol.cpp`` does it:

- **Upload**: MISSION_COUNT → MISSION_REQUEST_INT for each seq → MISSION_ITEM_INT (or the float
  MISSION_ITEM of older ground stations) → MISSION_ACK. A request not answered within
  :data:`REQUEST_RETRY_S` is sent again; an upload with no item for :data:`UPLOAD_TIMEOUT_S` is
  abandoned with MISSION_ACK OPERATION_CANCELLED. Requests are MISSION_REQUEST_INT; a ground
  station that answers with MISSION_ITEM gets MISSION_REQUEST for the rest of its upload, and
  until the first item arrives the retries alternate the two (an old ground station that ignores
  MISSION_REQUEST_INT is served within a second). A duplicate of an item already received is
  ignored when it comes right after our request (a link that doubled it), and answered with the
  request again when it comes :data:`DUPLICATE_RESEND_S` or more after it (the ground station is
  sending its last item again because our request was lost: it need not wait for our retry);
  an item ahead of the one expected gets the expected one requested again. One upload
  at a time: MISSION_COUNT (and items) from another ground station are refused with
  MAV_MISSION_DENIED, a new MISSION_COUNT from the uploader restarts its upload, and a
  MISSION_ACK from the uploader with anything but ACCEPTED (OPERATION_CANCELLED, an error)
  cancels it; an ACCEPTED one is the end of a download (a link that reorders may deliver it
  after the next upload's MISSION_COUNT) and leaves the upload alone. Every item is checked with
  :func:`mission.items.validate_item`; a bad one ends the upload with its own MAV_MISSION_RESULT
  (and a STATUSTEXT saying why), the stored mission unchanged. The new mission replaces the
  stored one (saved through the store first) only when the last item arrived; then the
  ``on_mission`` callback gets it and MISSION_ACK ACCEPTED goes out. If that ACK is lost the
  ground station sends its last item again and gets the ACK again.
- **Download**: MISSION_REQUEST_LIST → MISSION_COUNT, then MISSION_ITEM_INT (MISSION_ITEM) for
  each MISSION_REQUEST_INT (MISSION_REQUEST); item 0 is the vehicle's home when the ``home``
  callback gives one, else the stored item 0; a sequence past the end gets MISSION_ACK
  INVALID_SEQUENCE. Refused with DENIED while an upload is in progress.
- **MISSION_CLEAR_ALL** → the empty mission stored, MISSION_ACK ACCEPTED (DENIED during someone
  else's upload). **MISSION_SET_CURRENT** → the ``set_current`` callback, answered with
  MISSION_CURRENT (the unchanged current item and a STATUSTEXT when refused).
- Only MAV_MISSION_TYPE_MISSION: fence and rally transfers are answered MAV_MISSION_UNSUPPORTED,
  and so are MISSION_WRITE_PARTIAL_LIST / MISSION_REQUEST_PARTIAL_LIST (MAVProxy's ``wp move``;
  upload the whole mission instead).

Coordinates on the wire: MISSION_ITEM_INT x, y are degrees × 1e7 in the global frames and metres
× 1e4 in MAV_FRAME_LOCAL_NED (the MAVLink definition), unscaled in other frames; a NaN x or y of
a command without a position goes out as 0 (an int32 has no NaN).

Imports ``hal`` (pymavlink) and :mod:`mission.items` only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from hal.mavlink import mavlink2 as mav
from mission.items import (
    ACCEPTED,
    GLOBAL_FRAMES,
    MAX_ITEMS,
    Mission,
    MissionError,
    MissionItem,
    validate_item,
)

UPLOAD_TIMEOUT_S = 8.0
"""An upload with no item for this long is abandoned (ArduPilot's ``upload_timeout_ms``)."""

REQUEST_RETRY_S = 1.0
"""An item request not answered for this long is sent again (ArduPilot's 1000 ms)."""

DUPLICATE_RESEND_S = 0.25
"""A duplicate item this long after our last request means the request was lost: send it again
(a duplicate sooner is the link doubling a datagram, and answering it would double the rest)."""

MISSION_TYPE = mav.MAV_MISSION_TYPE_MISSION
UINT16_MAX = 65535
_INT32_MAX = 2**31 - 1


class MissionStorage(Protocol):
    """Where the mission is kept (``mission.store.MissionStore`` or a test's stand-in)."""

    def load(self) -> Mission: ...

    def save(self, mission: Mission) -> None: ...


# ---------------------------------------------------------------- item ↔ message


def _xy_scale(frame: int) -> float:
    if frame in GLOBAL_FRAMES:
        return 1e7
    if frame == mav.MAV_FRAME_LOCAL_NED:
        return 1e4
    return 1.0


def _to_int32(value: float) -> int:
    if math.isnan(value):
        return 0
    return max(-_INT32_MAX - 1, min(_INT32_MAX, round(value)))


def item_from_message(msg: Any) -> MissionItem:
    """The :class:`MissionItem` a MISSION_ITEM_INT or MISSION_ITEM message carries."""
    if msg.get_type() == "MISSION_ITEM_INT":
        scale = _xy_scale(msg.frame)
        x, y = msg.x / scale, msg.y / scale
    else:
        x, y = msg.x, msg.y
    return MissionItem(command=msg.command, frame=msg.frame, param1=msg.param1,
                       param2=msg.param2, param3=msg.param3, param4=msg.param4, x=x, y=y,
                       z=msg.z, autocontinue=bool(msg.autocontinue))


def item_int_message(item: MissionItem, seq: int, target_system: int, target_component: int,
                     *, current: bool = False) -> Any:
    """A MISSION_ITEM_INT carrying ``item`` as item ``seq`` (x, y scaled to int32)."""
    scale = _xy_scale(item.frame)
    return mav.MAVLink_mission_item_int_message(
        target_system, target_component, seq, item.frame, item.command, int(current),
        int(item.autocontinue), item.param1, item.param2, item.param3, item.param4,
        _to_int32(item.x * scale), _to_int32(item.y * scale), item.z, MISSION_TYPE)


def item_float_message(item: MissionItem, seq: int, target_system: int, target_component: int,
                       *, current: bool = False) -> Any:
    """A MISSION_ITEM (float x, y: about 0.5 m of latitude resolution) carrying ``item``."""
    return mav.MAVLink_mission_item_message(
        target_system, target_component, seq, item.frame, item.command, int(current),
        int(item.autocontinue), item.param1, item.param2, item.param3, item.param4,
        item.x, item.y, item.z, MISSION_TYPE)


def mission_current_message(seq: int, total: int | None,
                            state: int = mav.MISSION_STATE_UNKNOWN) -> Any:
    """MISSION_CURRENT: item ``seq`` being run of ``total`` items after home (None: no mission,
    sent as UINT16_MAX); the one builder of this message, for the protocol and the streams."""
    return mav.MAVLink_mission_current_message(seq, UINT16_MAX if total is None else total,
                                               state, 0)


def items_after_home(mission: Mission) -> int | None:
    """How many items follow home (None for a mission without even a home)."""
    return len(mission.items) - 1 if mission.items else None


def _ack(target: tuple[int, int], result: int, mission_type: int = MISSION_TYPE) -> Any:
    return mav.MAVLink_mission_ack_message(target[0], target[1], result, mission_type)


def _statustext(severity: int, text: str) -> Any:
    return mav.MAVLink_statustext_message(severity, text[:50].encode())


# ---------------------------------------------------------------- the state machine


@dataclass
class ProtocolCounters:
    """What the protocol has done since it started (for the log and the tests)."""

    uploads_completed: int = 0
    uploads_refused: int = 0        # a bad item, no space, or the store refused
    uploads_timed_out: int = 0
    uploads_cancelled: int = 0      # by the uploader (MISSION_ACK, CLEAR_ALL)
    requests_resent: int = 0
    duplicates_ignored: int = 0
    out_of_order: int = 0
    denied: int = 0                 # another ground station while an upload is in progress
    ignored: int = 0                # not for us, or nothing to do


@dataclass
class _Upload:
    """An upload in progress."""

    source: tuple[int, int]         # the uploader's (system id, component id)
    count: int
    started_s: float
    items: list[MissionItem] = field(default_factory=list)
    last_receive_s: float = 0.0
    last_request_s: float = 0.0
    request_int: bool = True        # MISSION_REQUEST_INT (True) or MISSION_REQUEST

    def __post_init__(self) -> None:
        self.last_receive_s = self.last_request_s = self.started_s


class MissionProtocol:
    """The vehicle side of the mission protocol (see the module docstring).

    ``store`` keeps the mission (loaded here, so a bad stored file raises
    ``mission.store.MissionStoreError`` at construction). Callbacks, all optional:
    ``on_mission(mission)`` after a new mission was stored (upload complete, clear all);
    ``set_current(seq) -> bool`` for MISSION_SET_CURRENT (True: accepted; without it the
    protocol only remembers the number); ``current_seq() -> int`` the item being run (marked
    ``current`` on download and reported in MISSION_CURRENT); ``home() -> MissionItem | None``
    the vehicle's home, downloaded as item 0; ``check(mission) -> (MAV_MISSION_RESULT, reason,
    item index) | None`` the vehicle's own refusal of a whole uploaded mission (its fence),
    asked when the last item arrived: a refusal ends the upload with that result and a
    STATUSTEXT "Item N: reason", the stored mission unchanged. ``system_id``/``component_id``
    are this vehicle's, for telling which messages are addressed to it.
    """

    def __init__(self, store: MissionStorage, *, system_id: int = 1, component_id: int = 1,
                 on_mission: Callable[[Mission], object] | None = None,
                 set_current: Callable[[int], bool] | None = None,
                 current_seq: Callable[[], int] | None = None,
                 home: Callable[[], MissionItem | None] | None = None,
                 check: Callable[[Mission], tuple[int, str, int] | None] | None = None,
                 upload_timeout_s: float = UPLOAD_TIMEOUT_S,
                 request_retry_s: float = REQUEST_RETRY_S) -> None:
        self.store = store
        self.mission = store.load()
        self.system_id = system_id
        self.component_id = component_id
        self._on_mission = on_mission
        self._set_current = set_current
        self._current_seq = current_seq
        self._home = home
        self._check = check
        self.upload_timeout_s = upload_timeout_s
        self.request_retry_s = request_retry_s
        self.counters = ProtocolCounters()
        self._upload: _Upload | None = None
        self._completed: tuple[tuple[int, int], int] | None = None   # (uploader, count)
        self._current = 0
        self._handlers: dict[str, Callable[[Any, tuple[int, int], float], list[Any]]] = {
            "MISSION_COUNT": self._count,
            "MISSION_ITEM_INT": self._item,
            "MISSION_ITEM": self._item,
            "MISSION_REQUEST_LIST": self._request_list,
            "MISSION_REQUEST_INT": self._request,
            "MISSION_REQUEST": self._request,
            "MISSION_CLEAR_ALL": self._clear_all,
            "MISSION_SET_CURRENT": self._set_current_msg,
            "MISSION_ACK": self._ack_in,
            "MISSION_WRITE_PARTIAL_LIST": self._partial,
            "MISSION_REQUEST_PARTIAL_LIST": self._partial,
        }

    @property
    def uploading(self) -> bool:
        """True while an upload is in progress."""
        return self._upload is not None

    def current(self) -> int:
        """The current item: ``current_seq()`` when given, else the last one set."""
        return self._current_seq() if self._current_seq is not None else self._current

    # --- the caller's entry points
    def handle(self, msg: Any, now_s: float) -> list[Any]:
        """Answer one received message (any type; non-mission ones are ignored).

        Returns the messages to send to the link ``msg`` came from.
        """
        handler = self._handlers.get(msg.get_type())
        if handler is None or not self._for_us(msg):
            self.counters.ignored += 1
            return []
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_type() != "MISSION_SET_CURRENT":
            mission_type = getattr(msg, "mission_type", MISSION_TYPE)
            allowed = (MISSION_TYPE, mav.MAV_MISSION_TYPE_ALL) \
                if msg.get_type() == "MISSION_CLEAR_ALL" else (MISSION_TYPE,)
            if mission_type not in allowed:
                if msg.get_type() == "MISSION_ACK":
                    return []
                return [_ack(source, mav.MAV_MISSION_UNSUPPORTED, mission_type),
                        _statustext(mav.MAV_SEVERITY_WARNING,
                                    f"Mission type {mission_type} not supported")]
        return handler(msg, source, now_s)

    def tick(self, now_s: float) -> list[Any]:
        """Retransmit an unanswered request or abandon a stale upload; call every iteration.

        Returns messages addressed to the uploading ground station.
        """
        up = self._upload
        if up is None:
            return []
        if now_s - up.last_receive_s > self.upload_timeout_s:
            self._upload = None
            self.counters.uploads_timed_out += 1
            return [_ack(up.source, mav.MAV_MISSION_OPERATION_CANCELLED),
                    _statustext(mav.MAV_SEVERITY_WARNING,
                                f"Mission upload timed out at item {len(up.items)}")]
        if now_s - up.last_request_s > self.request_retry_s:
            self.counters.requests_resent += 1
            if not up.items:
                up.request_int = not up.request_int
            return [self._request_next(up, now_s)]
        return []

    # --- helpers
    def _for_us(self, msg: Any) -> bool:
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return system in (0, self.system_id) and component in (0, self.component_id)

    def _request_next(self, up: _Upload, now_s: float) -> Any:
        up.last_request_s = now_s
        seq = len(up.items)
        if up.request_int:
            return mav.MAVLink_mission_request_int_message(*up.source, seq, MISSION_TYPE)
        return mav.MAVLink_mission_request_message(*up.source, seq, MISSION_TYPE)

    def _busy(self, source: tuple[int, int]) -> bool:
        return self._upload is not None and self._upload.source != source

    def _deny(self, source: tuple[int, int], what: str) -> list[Any]:
        self.counters.denied += 1
        assert self._upload is not None
        other = self._upload.source[0]
        return [_ack(source, mav.MAV_MISSION_DENIED),
                _statustext(mav.MAV_SEVERITY_WARNING, f"{what} denied: upload from {other} busy")]

    def _replace(self, mission: Mission, source: tuple[int, int]) -> list[Any]:
        """Store ``mission`` and make it the vehicle's; the ACK for ``source``."""
        try:
            self.store.save(mission)
        except MissionError as exc:
            self.counters.uploads_refused += 1
            return [_ack(source, mav.MAV_MISSION_ERROR),
                    _statustext(mav.MAV_SEVERITY_ERROR, f"Mission not stored: {exc}")]
        self.mission = mission
        self._current = 0
        if self._on_mission is not None:
            self._on_mission(mission)
        return [_ack(source, ACCEPTED)]

    # --- upload
    def _count(self, msg: Any, source: tuple[int, int], now_s: float) -> list[Any]:
        if self._busy(source):
            return self._deny(source, "Mission upload")
        self._upload = None
        self._completed = None
        if msg.count > MAX_ITEMS:
            self.counters.uploads_refused += 1
            return [_ack(source, mav.MAV_MISSION_NO_SPACE),
                    _statustext(mav.MAV_SEVERITY_WARNING,
                                f"Only {MAX_ITEMS} mission items are supported")]
        if msg.count == 0:
            out = self._replace(Mission(), source)
            if out[0].type == ACCEPTED:
                self.counters.uploads_completed += 1
            return out
        up = _Upload(source, msg.count, now_s)
        self._upload = up
        return [self._request_next(up, now_s)]

    def _item(self, msg: Any, source: tuple[int, int], now_s: float) -> list[Any]:
        up = self._upload
        if up is None:
            if self._completed is not None and self._completed[0] == source \
                    and msg.seq < self._completed[1]:
                if msg.seq == self._completed[1] - 1:
                    return [_ack(source, ACCEPTED)]   # our ACK was lost: the last item again
                self.counters.duplicates_ignored += 1
                return []
            self.counters.ignored += 1
            return [_ack(source, mav.MAV_MISSION_ERROR),
                    _statustext(mav.MAV_SEVERITY_WARNING, "Mission item without an upload")]
        if up.source != source:
            return self._deny(source, "Mission item")
        expected = len(up.items)
        if msg.seq < expected:
            if now_s - up.last_request_s >= DUPLICATE_RESEND_S:
                self.counters.requests_resent += 1
                return [self._request_next(up, now_s)]
            self.counters.duplicates_ignored += 1
            return []
        if msg.seq > expected:
            self.counters.out_of_order += 1
            return [self._request_next(up, now_s)]
        up.request_int = msg.get_type() == "MISSION_ITEM_INT"
        item = item_from_message(msg)
        code, reason = validate_item(item, seq=msg.seq, count=up.count)
        if code != ACCEPTED:
            self._upload = None
            self.counters.uploads_refused += 1
            return [_ack(source, code),
                    _statustext(mav.MAV_SEVERITY_WARNING, f"Item {msg.seq}: {reason}")]
        up.items.append(item)
        up.last_receive_s = now_s
        if len(up.items) < up.count:
            return [self._request_next(up, now_s)]
        self._upload = None
        mission = Mission(tuple(up.items))
        refusal = self._check(mission) if self._check is not None else None
        if refusal is not None:
            code, reason, index = refusal
            self.counters.uploads_refused += 1
            return [_ack(source, code),
                    _statustext(mav.MAV_SEVERITY_WARNING, f"Item {index}: {reason}")]
        out = self._replace(mission, source)
        if out[0].type == ACCEPTED:
            self.counters.uploads_completed += 1
            self._completed = (source, up.count)
        return out

    def _ack_in(self, msg: Any, source: tuple[int, int], now_s: float) -> list[Any]:
        if self._upload is not None and self._upload.source == source \
                and msg.type != ACCEPTED:
            self._upload = None
            self.counters.uploads_cancelled += 1
        return []

    def _partial(self, msg: Any, source: tuple[int, int], now_s: float) -> list[Any]:
        return [_ack(source, mav.MAV_MISSION_UNSUPPORTED),
                _statustext(mav.MAV_SEVERITY_WARNING,
                            "Partial mission lists unsupported: send it all")]

    # --- download
    def _request_list(self, msg: Any, source: tuple[int, int], now_s: float) -> list[Any]:
        if self._upload is not None:
            return self._deny(source, "Mission download")
        return [mav.MAVLink_mission_count_message(*source, len(self.mission.items),
                                                  MISSION_TYPE)]

    def _request(self, msg: Any, source: tuple[int, int], now_s: float) -> list[Any]:
        if self._upload is not None:
            return self._deny(source, "Mission download")
        items = self.mission.items
        if not 0 <= msg.seq < len(items):
            return [_ack(source, mav.MAV_MISSION_INVALID_SEQUENCE)]
        item = items[msg.seq]
        home = self._home() if msg.seq == 0 and self._home is not None else None
        if home is not None:
            item = home
        build = item_int_message if msg.get_type() == "MISSION_REQUEST_INT" else \
            item_float_message
        return [build(item, msg.seq, *source, current=msg.seq == self.current())]

    # --- clear, set current
    def _clear_all(self, msg: Any, source: tuple[int, int], now_s: float) -> list[Any]:
        if self._busy(source):
            return self._deny(source, "Mission clear")
        if self._upload is not None:
            self._upload = None
            self.counters.uploads_cancelled += 1
        self._completed = None
        return self._replace(Mission(), source)

    def _set_current_msg(self, msg: Any, source: tuple[int, int], now_s: float) -> list[Any]:
        seq = msg.seq
        accepted = 0 <= seq < len(self.mission.items)
        if accepted and self._set_current is not None:
            accepted = self._set_current(seq)
        if not accepted:
            return [mission_current_message(self.current(), items_after_home(self.mission)),
                    _statustext(mav.MAV_SEVERITY_WARNING, f"Mission item {seq} not set current")]
        self._current = seq
        return [mission_current_message(self.current(), items_after_home(self.mission))]
