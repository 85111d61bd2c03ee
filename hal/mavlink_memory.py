"""An in-memory MAVLink link (``memory:NAME``): python-can's ``virtual`` bus, for MAVLink.

Imports ``hal.mavlink`` (pymavlink, MAVLink 2) only. Every :class:`MemoryLink` opened on one
channel NAME in a process is an end of the same link: what one end writes, every other end reads,
in order, whole (each write is one chunk, as a UDP datagram is). It is a pymavlink ``mavfile``,
so a sender's ``link.mav.hil_sensor_send(...)`` and a receiver's ``recv_msg()`` / ``select()``
work as on a UDP link, byte for byte the same packets, without a socket or a system call: the
simulator and the autopilot in one process (the scenario runner's one-process runs, as
ArduPilot's SITL runs its physics inside the vehicle binary) talk over it.

Thread-safe: :meth:`MemoryLink.select` waits (bounded) for another thread's write, or, given a
:attr:`MemoryLink.waiter`, lets it do the waiting (a one-process run's ground station: the run
advances while it waits). An end that is closed leaves its channel; what is written while no
other end is open is dropped (counted in :attr:`MemoryLink.dropped`), as a UDP datagram to a
port nobody listens on.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Any

from hal.mavlink import mavutil

MEMORY_SCHEME = "memory"
"""The URL scheme of an in-memory link: ``memory:NAME``."""

_channels: dict[str, list[MemoryLink]] = {}
_channels_lock = threading.Lock()


def is_memory_url(url: str) -> bool:
    """True if ``url`` names an in-memory link (``memory:NAME``, NAME not empty)."""
    scheme, sep, name = url.partition(":")
    return bool(sep) and scheme.lower() == MEMORY_SCHEME and bool(name.strip())


class MemoryLink(mavutil.mavfile):  # type: ignore[misc]  # pymavlink ships no types
    """One end of the in-memory channel ``name`` (see the module doc); ``source_system`` and
    ``source_component`` are what the packets it sends carry."""

    def __init__(self, name: str, *, source_system: int = 255, source_component: int = 0,
                 **_ignored: Any) -> None:
        self.name = name
        self._inbox: deque[bytes] = deque()
        self._arrived = threading.Condition()
        self.dropped = 0
        self.waiter: Callable[[Callable[[], bool], float], bool] | None = None
        """How :meth:`select` waits, when given: called with "has a packet come?" and the
        timeout (s), it returns whether one has (None: on this end's own condition)."""
        super().__init__(None, f"{MEMORY_SCHEME}:{name}", source_system=source_system,
                         source_component=source_component)
        with _channels_lock:
            _channels.setdefault(name, []).append(self)

    def write(self, buf: bytes) -> None:
        """``buf`` (one packet) to every other end of the channel."""
        with _channels_lock:
            peers = [end for end in _channels.get(self.name, ()) if end is not self]
        if not peers:
            self.dropped += 1
        data = bytes(buf)
        for peer in peers:
            with peer._arrived:
                peer._inbox.append(data)
                peer._arrived.notify_all()

    def recv(self, n: int | None = None) -> bytes:
        """Everything written to this end since the last call (b"" if nothing); never waits."""
        inbox = self._inbox
        if not inbox:
            return b""
        with self._arrived:
            chunks = list(inbox)
            inbox.clear()
        return b"".join(chunks)

    def select(self, timeout: float) -> bool:
        """Wait at most ``timeout`` s (wall clock) for a write to this end (through
        :attr:`waiter` if set); True if one is waiting."""
        if self.waiter is not None:
            return self.waiter(lambda: bool(self._inbox), max(timeout, 0.0))
        with self._arrived:
            return self._arrived.wait_for(lambda: bool(self._inbox), max(timeout, 0.0))

    def close(self) -> None:
        """Leave the channel (the other ends stop hearing from and writing to this one)."""
        with _channels_lock:
            ends = _channels.get(self.name, [])
            if self in ends:
                ends.remove(self)
            if not ends:
                _channels.pop(self.name, None)
