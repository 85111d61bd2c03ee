"""What a pilot must hear: events with a MAVLink severity, queued for the ground station and logged.

Imports nothing of ours. Producers (modes, failsafes, the thruster monitor through the loop)
post :class:`Event` s; the MAVLink layer drains the queue into STATUSTEXT; every event is also a
log line (``autopilot.events`` logger) and a row of the loop log.
"""

from __future__ import annotations

import enum
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger("autopilot.events")

TEXT_MAX_CHARS = 50
"""One STATUSTEXT carries 50 characters."""


class Severity(enum.IntEnum):
    """MAV_SEVERITY (RFC 5424): lower is more severe."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


_LOG_LEVEL = {Severity.EMERGENCY: logging.CRITICAL, Severity.ALERT: logging.CRITICAL,
              Severity.CRITICAL: logging.CRITICAL, Severity.ERROR: logging.ERROR,
              Severity.WARNING: logging.WARNING, Severity.NOTICE: logging.INFO,
              Severity.INFO: logging.INFO, Severity.DEBUG: logging.DEBUG}


@dataclass(frozen=True)
class Event:
    """Something the pilot must see: loop time (s), MAV_SEVERITY, text (≤ 50 characters)."""

    time_s: float
    severity: int
    text: str

    def __post_init__(self) -> None:
        if not 0 <= int(self.severity) <= 7:
            raise ValueError(f"event severity {self.severity!r}: must be a MAV_SEVERITY 0..7")
        if not self.text or len(self.text) > TEXT_MAX_CHARS:
            raise ValueError(f"event text {self.text!r}: must be 1..{TEXT_MAX_CHARS} characters "
                             "(one STATUSTEXT)")


class EventQueue:
    """A bounded queue of events: :meth:`post` logs and keeps each, :meth:`drain` hands them over.

    When more than ``maxlen`` events wait, the oldest are dropped and counted (``dropped``);
    listeners (:meth:`subscribe`, e.g. the loop log) see every event as it is posted.
    """

    def __init__(self, maxlen: int = 256) -> None:
        self._queue: deque[Event] = deque(maxlen=maxlen)
        self._listeners: list[Callable[[Event], None]] = []
        self.dropped = 0
        self.posted = 0

    def post(self, time_s: float, severity: int, text: str) -> Event:
        """Make, log and queue an event; returns it. The log line has the whole ``text``, the
        event (one STATUSTEXT) its first ``TEXT_MAX_CHARS``: the one place it is cut."""
        event = Event(time_s, int(severity), text[:TEXT_MAX_CHARS])
        log.log(_LOG_LEVEL[Severity(event.severity)], "t=%.3f s %s: %s", time_s,
                Severity(event.severity).name, text)
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1
        self._queue.append(event)
        self.posted += 1
        for listener in self._listeners:
            listener(event)
        return event

    def subscribe(self, listener: Callable[[Event], None]) -> None:
        """Call ``listener(event)`` for every event posted from now on."""
        self._listeners.append(listener)

    def drain(self) -> list[Event]:
        """Every waiting event, oldest first; the queue is empty afterwards."""
        events = list(self._queue)
        self._queue.clear()
        return events

    def __len__(self) -> int:
        return len(self._queue)
