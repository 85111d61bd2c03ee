"""A lossy UDP link between a ground station and a vehicle on 127.0.0.1, for the reliability
tests: each datagram, each way, is dropped, sent twice or held back behind the next one (20 %
each by default, seeded), and the link can be cut and restored.

Not a test module: the tests import it. Imports the standard library and ``hal.mavlink`` only.
The vehicle sends to :attr:`LossyProxy.port` (its ``--gcs udpout:127.0.0.1:PORT``); the proxy
sends on to the ground station's port and the ground station's replies back to wherever the
vehicle's datagrams come from. A held datagram goes out right after the next one that way, or
after ``hold_s`` if none comes (so a reordered one is late, never lost). :meth:`cut_after` cuts
the link (both ways, or only the vehicle's way) right after the n-th ground-to-vehicle datagram
holding a given message, e.g. the third MISSION_ITEM_INT of an upload, or the first holding item 6;
:meth:`restore` mends it.
"""

from __future__ import annotations

import random
import select
import socket
import threading
import time
from dataclasses import dataclass

from hal.mavlink import mavlink2


@dataclass
class Direction:
    """What happened to the datagrams one way."""

    received: int = 0
    forwarded: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    cut: int = 0


class LossyProxy:
    """The link (see the module doc), run by a thread from construction to :meth:`close`."""

    def __init__(self, ground_port: int, *, seed: int, drop: float = 0.2,
                 duplicate: float = 0.2, reorder: float = 0.2, hold_s: float = 0.05) -> None:
        self.ground = ("127.0.0.1", ground_port)
        self.rng = random.Random(seed)
        self.drop, self.duplicate, self.reorder, self.hold_s = drop, duplicate, reorder, hold_s
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.port = self.vehicle_side.getsockname()[1]
        self.ground_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ground_side.bind(("127.0.0.1", 0))
        self.vehicle: tuple[str, int] | None = None
        self.up, self.down = Direction(), Direction()   # up: ground → vehicle
        self._held: dict[str, tuple[bytes, float] | None] = {"up": None, "down": None}
        self._lock = threading.Lock()
        self._cut = False
        self._cut_ways: tuple[str, ...] = ("up", "down")
        self._cut_rule: tuple[str, int, int | None] | None = None
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.cut_event = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # --- the test's controls
    def cut_after(self, message: str, count: int, *, seq: int | None = None,
                  both_ways: bool = True) -> None:
        """Cut the link right after the ``count``-th ground-to-vehicle datagram holding a
        ``message`` (with that ``seq``, when given; counted from now) has gone through;
        :attr:`cut_event` is set then.
        ``both_ways`` False cuts only what the vehicle sends (the ground station still reaches
        the vehicle, impaired as before, e.g. with its cancel)."""
        with self._lock:
            self.cut_event.clear()
            self._cut_rule = (message, count, seq)
            self._cut_ways = ("up", "down") if both_ways else ("down",)

    def restore(self) -> None:
        """Mend a cut link (impairments as before)."""
        with self._lock:
            self._cut = False
            self._cut_rule = None
            self._held = {"up": None, "down": None}

    def set_impairments(self, drop: float, duplicate: float, reorder: float) -> None:
        """Change the shares of dropped, doubled and held-back datagrams (each way)."""
        with self._lock:
            self.drop, self.duplicate, self.reorder = drop, duplicate, reorder

    def close(self) -> None:
        """Stop the thread, close the sockets."""
        self._stop.set()
        self._thread.join(timeout=5)
        self.vehicle_side.close()
        self.ground_side.close()

    # --- the thread
    def _run(self) -> None:
        sockets = [self.vehicle_side, self.ground_side]
        while not self._stop.is_set():
            readable, _, _ = select.select(sockets, [], [], self.hold_s / 2)
            with self._lock:
                for sock in readable:
                    data, address = sock.recvfrom(65535)
                    if sock is self.vehicle_side:
                        self.vehicle = address
                        self._pass("down", data)
                    else:
                        self._pass("up", data)
                self._release_stale()

    def _send(self, way: str, data: bytes) -> None:
        if way == "down":
            self.ground_side.sendto(data, self.ground)
        elif self.vehicle is not None:
            self.vehicle_side.sendto(data, self.vehicle)
        (self.down if way == "down" else self.up).forwarded += 1

    def _pass(self, way: str, data: bytes) -> None:
        counts = self.down if way == "down" else self.up
        counts.received += 1
        if self._cut and way in self._cut_ways:
            counts.cut += 1
            return
        if way == "up" and self._cut_rule is not None and self._cuts_here(data):
            self._send(way, data)
            self._cut = True
            self._cut_rule = None
            self._held = {"up": None, "down": None}
            self.cut_event.set()
            return
        held = self._held[way]
        roll = self.rng.random()
        if roll < self.drop:
            counts.dropped += 1
        elif roll < self.drop + self.duplicate:
            counts.duplicated += 1
            self._send(way, data)
            self._send(way, data)
        elif roll < self.drop + self.duplicate + self.reorder and held is None:
            counts.reordered += 1
            self._held[way] = (data, time.monotonic())
            return
        else:
            self._send(way, data)
        if held is not None:
            self._held[way] = None
            self._send(way, held[0])

    def _cuts_here(self, data: bytes) -> bool:
        assert self._cut_rule is not None
        message, count, seq = self._cut_rule
        found = sum(1 for m in self._parser.parse_buffer(data) or ()
                    if m.get_type() == message and (seq is None or m.seq == seq))
        if found == 0:
            return False
        if count <= found:
            return True
        self._cut_rule = (message, count - found, seq)
        return False

    def _release_stale(self) -> None:
        now = time.monotonic()
        for way, held in self._held.items():
            if held is not None and now - held[1] >= self.hold_s:
                self._held[way] = None
                self._send(way, held[0])
