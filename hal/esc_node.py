"""Simulated DroneCAN ESC nodes: the ESC end of the thruster bus, for the simulator and the bench.

Imports third-party packages only, nothing of ours except ``hal`` itself.

One :class:`EscNodeHost` hosts any number of :class:`SimulatedEsc` nodes on ONE bus, with one
receive path that hands every RawCommand to every node. Each node takes the entry of the
RawCommand at its ESC index, sends ``uavcan.equipment.esc.Status`` at ``status_rate_hz`` (default
50 Hz) and ``uavcan.protocol.NodeStatus`` at 1 Hz, and stops its motor (command 0) when commands
stop for longer than ``timeout_s``.

API (times are seconds on the host's clock; commands are RawCommand values −8191…8191)::

    link = CanLink("udp_multicast:239.74.163.2")          # or "virtual:NAME", "socketcan:vcan0"
    host = EscNodeHost.from_vehicle(load_vehicle("ukwial"), link, timeout_s=0.5)
    esc = host.esc(2)                                      # node by ESC index (host.nodes: all)
    esc.set_telemetry(rpm=900, current_a=3.2, voltage_v=300.0, temperature_k=305.0,
                      error_count=0, power_rating_pct=40)
    esc.online = False               # ESC offline: cut off the bus, sends nothing, hears nothing;
                                     # its motor stops when its last command times out
    esc.telemetry_enabled = False    # telemetry lost: obeys commands, sends no Status
    esc.health, esc.mode = Health.WARNING, NodeMode.OPERATIONAL   # what its NodeStatus says
    esc.command, esc.timed_out, esc.last_command_s, esc.commands_received   # read by the owner

  Lockstep (a caller-supplied clock; nothing runs on its own)::

    n = host.raw_commands_received
    host.service(t)                          # process frames received, apply timeouts,
                                             # send Status / NodeStatus due at t
    host.wait_for_command(n, timeout_s=1.0)  # True once a RawCommand after the n-th arrived
                                             # (bounded wall-clock wait; reads the bus itself)

  Real time (a thread on a ``hal.timing.Clock``, the wall clock unless given one)::

    host.start(); ...; host.stop()          # wait_for_command then waits for the thread

As a bench ESC emulator (real time, prints the commands once a second, and on stderr, once per
node id, a NodeStatus of one of its node ids that it did not send: another node has the id)::

    python -m hal.esc_node --bus socketcan:can0 --vehicle bluerov2_heavy [--log bus.asc]

Commands received are stamped with the host's current time: the last ``service(now_s)`` in
lockstep, the wall clock in real time. A node that has never had a command, or whose last one is
older than ``timeout_s``, is timed out and holds command 0. RawCommands are obeyed from any
source node (as DroneCAN ESCs do); frames from the hosted nodes themselves (looped back by
``udp_multicast``) are dropped.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import can

from hal.can_bus import CanBusError, CanLink
from hal.can_log import LOG_SUFFIXES, CanLogError, attach_log, check_log_path
from hal.cli import OneLineParser, number, stop_on_signals, usage_error
from hal.dronecan_codec import (
    RAW_COMMAND_ID,
    Decoder,
    Encoder,
    EscStatus,
    Health,
    NodeMode,
    NodeStatus,
)
from hal.loop_thread import LoopThread
from hal.node_conflict import FOREIGN_NODE_TEXT, ForeignFrameWatch
from hal.timing import Clock, Periodic, WallClock
from hal.vehicle import VehicleDescription, VehicleDescriptionError, load_vehicle

DEFAULT_STATUS_RATE_HZ = 50.0
"""Rate (Hz) at which each ESC sends ``esc.Status``."""
DEFAULT_NODE_STATUS_RATE_HZ = 1.0
"""Rate (Hz) at which each node sends ``NodeStatus`` (DroneCAN's recommended 1 Hz)."""
DEFAULT_COMMAND_TIMEOUT_S = 0.5
"""Commands older than this (s) stop the motor."""

_TELEMETRY_FIELDS = ("rpm", "current_a", "voltage_v", "temperature_k", "error_count",
                     "power_rating_pct")
"""The fields of :class:`EscStatus` an owner sets (``esc_index`` is the node's own)."""


_WALL_CLOCK = WallClock()


class EscNodeError(ValueError):
    """A host was given nodes that clash (same node id or ESC index) or a bad rate, or was
    stepped while its real-time thread runs."""


class SimulatedEsc:
    """One simulated DroneCAN ESC node: its command in, its telemetry out, its fault switches.

    The owner sets the telemetry, an :class:`EscStatus` (``rpm`` signed rev/min, ``current_a``
    A, ``voltage_v`` V, ``temperature_k`` K, ``error_count``, ``power_rating_pct`` 0…127): whole
    as :attr:`telemetry` (e.g. the simulator's thruster model builds one) or field by field with
    :meth:`set_telemetry`; it sets the switches ``online`` and ``telemetry_enabled``, and
    ``health`` / ``mode`` / ``vendor_specific_status_code`` for NodeStatus; it reads
    ``command``, ``timed_out``, ``last_command_s`` and ``commands_received``.

    An owner whose telemetry changes every step but goes out at the Status rate (the simulator:
    400 Hz steps, 50 Hz Status) sets :attr:`telemetry_source` instead, a function called for the
    Status at the moment one is due, so it is built only when it is sent. In real time that call
    comes from the host's thread.
    """

    def __init__(self, node_id: int, esc_index: int,
                 timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S) -> None:
        """``node_id``: DroneCAN node id (1…127); ``esc_index``: its RawCommand entry (0…19);
        ``timeout_s``: command age (s) at which the motor stops."""
        self.node_id = node_id
        self.esc_index = esc_index
        self.timeout_s = timeout_s
        self.encoder = Encoder(node_id)
        self._telemetry = EscStatus(esc_index)
        self.telemetry_source: Callable[[], EscStatus] | None = None
        self.online = True
        self.telemetry_enabled = True
        self.health: int = Health.OK
        self.mode: int = NodeMode.OPERATIONAL
        self.vendor_specific_status_code = 0
        self.command = 0
        self.timed_out = True
        self.last_command_s: float | None = None
        self.commands_received = 0
        self.status_sent = 0
        self.node_status_sent = 0

    @property
    def telemetry(self) -> EscStatus:
        """The ``esc.Status`` this node sends when one is due."""
        return self._telemetry

    @telemetry.setter
    def telemetry(self, status: EscStatus) -> None:
        if status.esc_index != self.esc_index:
            raise ValueError(f"telemetry for ESC index {status.esc_index} given to the node of "
                             f"ESC index {self.esc_index}")
        self._telemetry = status

    def status_to_send(self) -> EscStatus:
        """The ``esc.Status`` to send now: :attr:`telemetry_source`'s if set, else
        :attr:`telemetry`."""
        if self.telemetry_source is None:
            return self._telemetry
        status = self.telemetry_source()
        if status.esc_index != self.esc_index:
            raise ValueError(f"telemetry source of the node of ESC index {self.esc_index} gave "
                             f"a Status for ESC index {status.esc_index}")
        return status

    def set_telemetry(self, **values: float) -> None:
        """Set any of rpm (rounded), current_a, voltage_v, temperature_k, error_count,
        power_rating_pct; the others keep their values."""
        for name in values:
            if name not in _TELEMETRY_FIELDS:
                raise TypeError(f"unknown telemetry field {name!r}; known: "
                                f"{', '.join(_TELEMETRY_FIELDS)}")
        t = self._telemetry
        self._telemetry = EscStatus(
            self.esc_index, round(values.get("rpm", t.rpm)),
            float(values.get("current_a", t.current_a)),
            float(values.get("voltage_v", t.voltage_v)),
            float(values.get("temperature_k", t.temperature_k)),
            int(values.get("error_count", t.error_count)),
            int(values.get("power_rating_pct", t.power_rating_pct)))

    def _take_command(self, commands: tuple[int, ...], now_s: float) -> None:
        if not self.online or self.esc_index >= len(commands):
            return
        self.command = commands[self.esc_index]
        self.last_command_s = now_s
        self.timed_out = False
        self.commands_received += 1

    def _check_timeout(self, now_s: float) -> None:
        if self.last_command_s is None or now_s - self.last_command_s > self.timeout_s:
            self.timed_out = True
            self.command = 0


class EscNodeHost:
    """Hosts simulated ESC nodes on one bus: one receive path, stepped or real-time sending.

    Thread-safe: the owner may change node attributes and call :meth:`wait_for_command` while
    the real-time thread runs. See the module docstring for the API.
    """

    def __init__(self, link: CanLink, escs: Iterable[SimulatedEsc], *,
                 status_rate_hz: float = DEFAULT_STATUS_RATE_HZ,
                 node_status_rate_hz: float = DEFAULT_NODE_STATUS_RATE_HZ,
                 max_frames_per_service: int = 2000,
                 on_foreign_node: Callable[[int], None] | None = None) -> None:
        """``link``: the bus; ``escs``: the nodes (distinct node ids and ESC indices);
        ``max_frames_per_service``: most frames one :meth:`service` call reads (a flood bound);
        ``on_foreign_node``: called with a hosted node's id, once, when a NodeStatus with that
        id arrives that this host did not send (another node has the id: see
        :class:`~hal.node_conflict.ForeignFrameWatch`); in real time from the host's thread."""
        self.link = link
        self.nodes = tuple(escs)
        if status_rate_hz <= 0 or node_status_rate_hz <= 0:
            raise EscNodeError("status rates must be > 0 Hz")
        for attribute in ("node_id", "esc_index"):
            values = [getattr(n, attribute) for n in self.nodes]
            if len(set(values)) != len(values):
                raise EscNodeError(f"two hosted nodes share a {attribute}: {values}")
        self.status_rate_hz = status_rate_hz
        self.node_status_rate_hz = node_status_rate_hz
        self.max_frames_per_service = max_frames_per_service
        self._by_index = {n.esc_index: n for n in self.nodes}
        self._decoder = Decoder(wanted=(RAW_COMMAND_ID,),
                                own_node_ids=[n.node_id for n in self.nodes])
        self._foreign = ForeignFrameWatch(n.node_id for n in self.nodes)
        self.on_foreign_node = on_foreign_node
        self._lock = threading.RLock()
        self._command_arrived = threading.Condition(self._lock)
        self._now_s: float | None = None
        self._started_s: float | None = None
        self._schedules: dict[int, tuple[Periodic, Periodic]] = {}
        self._next_send_s = -math.inf  # the earliest time a Status or NodeStatus is due
        self._clock: Clock = _WALL_CLOCK
        self._real_time = LoopThread("esc-nodes", self._real_time_step)
        self.raw_commands_received = 0
        self.last_raw_command: tuple[int, ...] = ()
        self.frames_sent = 0
        self.send_failures = 0

    @classmethod
    def from_vehicle(cls, vehicle: VehicleDescription, link: CanLink, *,
                     timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S, **options: Any) -> EscNodeHost:
        """One node per thruster of ``vehicle`` (its node id and ESC index); ``options`` go to
        the constructor."""
        escs = [SimulatedEsc(t.node_id, t.esc_index, timeout_s) for t in vehicle.thrusters]
        return cls(link, escs, **options)

    def esc(self, esc_index: int) -> SimulatedEsc:
        """The hosted node with ESC index ``esc_index`` (KeyError if none)."""
        try:
            return self._by_index[esc_index]
        except KeyError:
            raise KeyError(f"no hosted ESC with index {esc_index}; hosted: "
                           f"{sorted(self._by_index)}") from None

    def _first_time(self, now_s: float) -> None:
        """Start the node clocks; spread the nodes' send phases over one status period."""
        self._started_s = now_s
        count = max(len(self.nodes), 1)
        for i, node in enumerate(self.nodes):
            first_s = now_s + (1.0 / self.status_rate_hz) * i / count
            self._schedules[node.node_id] = (Periodic(self.status_rate_hz, first_s),
                                             Periodic(self.node_status_rate_hz, first_s))

    def _handle(self, msg: can.Message) -> None:
        now_s = self._now_s if self._now_s is not None else 0.0
        foreign = self._foreign.check(msg, now_s)
        if foreign is not None and self.on_foreign_node is not None:
            self.on_foreign_node(foreign)
        received = self._decoder.feed(msg)
        if received is None:
            return
        for node in self.nodes:
            node._take_command(received.value, now_s)
        self.raw_commands_received += 1
        self.last_raw_command = received.value
        self._command_arrived.notify_all()

    def _send(self, frames: list[can.Message], now_s: float) -> bool:
        self._foreign.sent(frames, now_s)
        sent = self.link.send_all(frames)
        self.frames_sent += sent
        if sent < len(frames):
            self.send_failures += 1
            return False
        return True

    def _send_due(self, now_s: float) -> None:
        if self._started_s is None:
            self._first_time(now_s)
        assert self._started_s is not None
        for node in self.nodes:
            node._check_timeout(now_s)
        if now_s < self._next_send_s:  # most 400 Hz steps: nothing is due
            return
        uptime_s = int(now_s - self._started_s)
        for node in self.nodes:
            status_due, node_status_due = self._schedules[node.node_id]
            if status_due.due(now_s) and node.online and node.telemetry_enabled:
                if self._send(node.encoder.esc_status(node.status_to_send()), now_s):
                    node.status_sent += 1
            if node_status_due.due(now_s) and node.online:
                status = NodeStatus(uptime_s=uptime_s, health=node.health, mode=node.mode,
                                    vendor_specific_status_code=node.vendor_specific_status_code)
                if self._send(node.encoder.node_status(status), now_s):
                    node.node_status_sent += 1
        self._next_send_s = min((s.fires_from_s for pair in self._schedules.values()
                                 for s in pair), default=math.inf)

    def service(self, now_s: float) -> None:
        """Lockstep step at ``now_s`` (s, caller's clock): read the frames waiting (without
        blocking), apply command timeouts, send the Status and NodeStatus due.

        Raises :class:`EscNodeError` while the real-time thread runs (one clock at a time).
        """
        if self._real_time.running:
            raise EscNodeError("service() steps the nodes in lockstep; the real-time thread "
                               "is running (stop() it first)")
        with self._lock:
            self._now_s = now_s
            for _ in range(self.max_frames_per_service):
                msg = self.link.recv(0.0)
                if msg is None:
                    break
                self._handle(msg)
            self._send_due(now_s)

    def wait_for_command(self, after_count: int, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` (wall clock) until more than ``after_count`` RawCommand
        transfers have arrived (compare :attr:`raw_commands_received`); True if they have."""
        deadline = time.monotonic() + timeout_s
        if self._real_time.running:
            with self._command_arrived:
                return self._command_arrived.wait_for(
                    lambda: self.raw_commands_received > after_count, timeout_s)
        while True:
            with self._lock:
                if self.raw_commands_received > after_count:
                    return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            msg = self.link.recv(remaining)
            if msg is not None:
                with self._lock:
                    self._handle(msg)

    def start(self, clock: Clock = _WALL_CLOCK) -> None:
        """Run the nodes in real time on ``clock`` (default: the wall clock) in a daemon thread
        until :meth:`stop` (nothing if it runs)."""
        if self._real_time.running:
            return
        self._clock = clock
        self._real_time.start()

    def _real_time_step(self) -> None:
        """Send what is due now, then receive until the next send is due (10 ms at most)."""
        clock = self._clock
        now_s = clock.now_s()
        with self._lock:
            self._now_s = now_s
            self._send_due(now_s)
            next_due = self._next_send_s
        msg = self.link.recv(min(max(next_due - clock.now_s(), 0.0), 0.01))
        if msg is not None:
            with self._lock:
                self._now_s = clock.now_s()
                self._handle(msg)

    def stop(self) -> None:
        """Stop the real-time thread (returns once it has ended)."""
        self._real_time.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """Bench ESC emulator: host one node per thruster of a vehicle on a bus, in real time.

    Exit status: 0 after ``--seconds``, or on Ctrl-C / SIGTERM when no ``--seconds`` was given;
    2 a bad option (one line naming it, nothing opened); 128 + N when signal N cut a
    ``--seconds`` run short (130 Ctrl-C, 143 SIGTERM). The CAN log is closed properly on every
    way out (``.asc`` with its end block, ``.blf`` with its header and objects).
    """
    prog = "python -m hal.esc_node"
    parser = OneLineParser(prog=prog, description=main.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bus", default="auto", help="bus spec (default: auto)")
    parser.add_argument("--vehicle", default="ukwial", help="frame name or TOML path")
    parser.add_argument("--timeout", type=number("s", above=0.0),
                        default=DEFAULT_COMMAND_TIMEOUT_S, help="command timeout (s)")
    parser.add_argument("--log", help=f"CAN log file ({', '.join(LOG_SUFFIXES)})")
    parser.add_argument("--seconds", type=number("s", above=0.0),
                        help="stop after this long (default: never)")
    args = parser.parse_args(argv)
    try:
        vehicle = load_vehicle(args.vehicle)
        if args.log is not None:
            check_log_path(args.log)
    except (VehicleDescriptionError, CanLogError) as exc:
        return usage_error(prog, str(exc))
    with contextlib.ExitStack() as stack:
        try:
            link = stack.enter_context(CanLink(args.bus))
        except CanBusError as exc:
            return usage_error(prog, str(exc))
        if args.log is not None:
            try:
                stack.callback(attach_log(link, args.log).close)
            except OSError as exc:
                return usage_error(prog, f"CAN log {args.log}: {exc.strerror or exc}")
        stop, signals = stop_on_signals(stack)
        host = EscNodeHost.from_vehicle(
            vehicle, link, timeout_s=args.timeout, on_foreign_node=lambda node_id: print(
                f"{prog}: {FOREIGN_NODE_TEXT.format(node_id=node_id)}", file=sys.stderr,
                flush=True))
        host.start()
        stack.callback(host.stop)
        end_s = math.inf if args.seconds is None else time.monotonic() + args.seconds
        while not stop.wait(max(min(1.0, end_s - time.monotonic()), 0.0)):
            commands = " ".join(f"{n.esc_index}:{'--' if n.timed_out else n.command}"
                                for n in host.nodes)
            print(f"{link.spec} RawCommands {host.raw_commands_received:7d}  {commands}",
                  flush=True)
            if time.monotonic() >= end_s:
                return 0
    return 128 + signals[0] if args.seconds is not None else 0


if __name__ == "__main__":
    raise SystemExit(main())
