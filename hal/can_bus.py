"""CAN bus access: one spec string names a python-can bus; :class:`CanLink` keeps it healthy.

The rest of the system never touches python-can directly: it asks for a bus by spec and sends and
receives :class:`can.Message` frames through a :class:`CanLink`, which counts what goes wrong
(failed or timed-out sends, receive errors, error frames, bus-off), reopens the bus in the
background and carries on.

Imports third-party packages only (python-can), nothing of ours except ``hal`` itself.

Spec strings (the model is ``can.Bus(interface=…, channel=…)``)::

    socketcan:vcan0                     kernel SocketCAN (Linux with CAN support)
    udp_multicast:239.74.163.2          python-can's multi-process virtual bus (IPv4 group), kept
                                        on this host (hal.host_local_multicast); add
                                        ",leave_host=true" to put it on the network
    virtual:NAME                        python-can's in-process virtual bus
    INTERFACE:CHANNEL[,key=value...]    any python-can interface with its options
    auto                                socketcan:vcan0 if vcan0 exists, else the multicast bus
    None or ""                          python-can's own configuration (file / environment)

Timing bound: :meth:`CanLink.send` returns within ``send_timeout_s`` plus one system call
(python-can passes the timeout to the interface: ``select`` for SocketCAN, a socket timeout for
``udp_multicast``; ``virtual`` never blocks); :meth:`CanLink.send_all` within its ``timeout_s``
for all frames together. A reopen never runs on the caller's thread: while the bus is being
reopened, sends fail at once (counted) and receives wait at most their timeout.
"""

from __future__ import annotations

import enum
import errno
import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can

from hal.host_local_multicast import DEFAULT_PORT as DEFAULT_MULTICAST_PORT
from hal.host_local_multicast import HostLocalUdpMulticastBus

DEFAULT_MULTICAST_GROUP = "239.74.163.2"
"""IPv4 multicast group of the ``udp_multicast`` bus (python-can's default IPv6 group is unused)."""

MULTICAST_SPEC = f"udp_multicast:{DEFAULT_MULTICAST_GROUP}"
"""Spec of the multi-process virtual bus, the ``auto`` fallback where the kernel has no CAN."""

SOCKETCAN_DEFAULT_CHANNEL = "vcan0"
"""SocketCAN interface ``auto`` picks when it exists."""

CAN_ERR_BUSOFF = 0x40
"""SocketCAN error-frame class bit for bus-off (``linux/can/error.h``), in the arbitration id."""

_log = logging.getLogger(__name__)

_ALTERNATIVES = (f"use '{MULTICAST_SPEC}' (multi-process, on this host) or "
                 "'virtual:NAME' (single process)")


class CanBusError(Exception):
    """Base class of the errors this module raises."""


class BusSpecError(CanBusError, ValueError):
    """A bus spec string cannot be parsed."""


class BusUnavailableError(CanBusError):
    """The bus a spec names cannot be opened on this machine; the message says what to use."""


@dataclass(frozen=True)
class BusSpec:
    """A parsed bus spec: python-can interface, channel and extra keyword options."""

    interface: str | None
    channel: str | None
    options: Mapping[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        if self.interface is None:
            return "(python-can configuration)"
        extra = "".join(f",{k}={v}" for k, v in self.options.items())
        return f"{self.interface}:{self.channel or ''}{extra}"


def _option_value(text: str) -> Any:
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def socketcan_interface_exists(channel: str = SOCKETCAN_DEFAULT_CHANNEL) -> bool:
    """True if the kernel has a network interface ``channel`` (e.g. ``vcan0``)."""
    return os.path.exists(f"/sys/class/net/{channel}")


def resolve_auto() -> str:
    """What ``auto`` means here: ``socketcan:vcan0`` if it exists, else the multicast bus."""
    if socketcan_interface_exists(SOCKETCAN_DEFAULT_CHANNEL):
        return f"socketcan:{SOCKETCAN_DEFAULT_CHANNEL}"
    return MULTICAST_SPEC


def parse_bus_spec(spec: str | None) -> BusSpec:
    """Parse a spec string (see the module docstring) into a :class:`BusSpec`.

    Raises :class:`BusSpecError` for a spec without ``INTERFACE:`` or with a bad option.
    """
    if spec is None or not spec.strip():
        return BusSpec(None, None)
    spec = spec.strip()
    if spec == "auto":
        spec = resolve_auto()
    head, *rest = spec.split(",")
    interface, sep, channel = head.partition(":")
    if not sep or not interface:
        raise BusSpecError(
            f"bus spec {spec!r}: expected INTERFACE:CHANNEL[,key=value...] "
            f"(e.g. socketcan:vcan0, {MULTICAST_SPEC}, virtual:ukwial) or 'auto'")
    options: dict[str, Any] = {}
    for item in rest:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise BusSpecError(f"bus spec {spec!r}: option {item!r} is not key=value")
        options[key.strip()] = _option_value(value.strip())
    return BusSpec(interface.strip(), channel.strip() or None, options)


def _unavailable_message(spec: BusSpec, exc: BaseException) -> str:
    reason = f"{type(exc).__name__}: {exc}"
    if spec.interface == "socketcan":
        if not hasattr(socket, "AF_CAN"):
            why = "this Python/OS has no SocketCAN (no AF_CAN)"
        elif isinstance(exc, OSError) and exc.errno == errno.EAFNOSUPPORT:
            why = "this kernel has no CAN support (address family not supported)"
        elif spec.channel and not socketcan_interface_exists(spec.channel):
            why = (f"there is no interface {spec.channel} (create one with "
                   f"'ip link add dev {spec.channel} type vcan && ip link set up {spec.channel}')")
        else:
            why = "SocketCAN refused the interface"
        return f"cannot open CAN bus '{spec}': {why} ({reason}); {_ALTERNATIVES}"
    if spec.interface == "udp_multicast":
        return (f"cannot open CAN bus '{spec}': no IPv4 multicast on this host's loopback "
                f"({reason}); check that 'lo' is up ('ip link set lo up'), or use "
                "'virtual:NAME' (single process)")
    return f"cannot open CAN bus '{spec}' ({reason}); {_ALTERNATIVES}"


def open_bus(spec: str | BusSpec | None) -> can.BusABC:
    """Open the python-can bus a spec names.

    Raises :class:`BusSpecError` for a bad spec and :class:`BusUnavailableError`, naming the
    alternatives, when the interface cannot be opened here (e.g. SocketCAN without kernel CAN).
    """
    parsed = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    try:
        if parsed.interface is None:
            return can.Bus()
        if parsed.interface == "udp_multicast":
            return _open_multicast(parsed)
        return can.Bus(interface=parsed.interface, channel=parsed.channel, **parsed.options)
    except BusSpecError:
        raise
    except (OSError, can.CanError, ImportError, ValueError, TypeError) as exc:
        raise BusUnavailableError(_unavailable_message(parsed, exc)) from exc


def _open_multicast(spec: BusSpec) -> can.BusABC:
    """The ``udp_multicast`` bus: host-local unless the spec says ``leave_host=true``."""
    options = dict(spec.options)
    leave_host = options.pop("leave_host", False)
    if leave_host is not True and leave_host is not False:
        raise BusSpecError(f"bus spec '{spec}': leave_host must be true or false")
    channel = spec.channel or DEFAULT_MULTICAST_GROUP
    if leave_host:
        _log.warning("CAN bus %s leaves this host: its frames go out on the network of the "
                     "default route (TTL %s)", spec, options.get("hop_limit", 1))
        return can.Bus(interface="udp_multicast", channel=channel, **options)
    port = options.get("port", DEFAULT_MULTICAST_PORT)
    if not isinstance(port, int) or not 0 < port < 65536:
        raise BusSpecError(f"bus spec '{spec}': port {port!r} must be an integer 1..65535")
    if "hop_limit" in options:
        raise BusSpecError(f"bus spec '{spec}': hop_limit applies only with leave_host=true "
                           "(the default bus stays on this host)")
    return HostLocalUdpMulticastBus(channel, **options)


RECEIVE_BUFFER_BYTES = 1 << 20
"""Kernel receive buffer asked for on socket-based buses (SocketCAN, udp_multicast), so a reader
descheduled for tens of milliseconds loses no frames (Linux's default holds a few hundred)."""


def enlarge_receive_buffer(bus: can.BusABC, size_bytes: int = RECEIVE_BUFFER_BYTES) -> int:
    """Ask the kernel for a ``size_bytes`` receive buffer on ``bus``'s socket, if it has one.

    Returns the size the kernel reports (bytes; Linux doubles the request and caps it by
    ``net.core.rmem_max``), 0 for a bus without a socket (e.g. virtual).
    """
    try:
        fd = bus.fileno()
    except NotImplementedError:
        return 0
    if fd < 0:
        return 0
    with socket.socket(fileno=os.dup(fd)) as sock:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size_bytes)
        except OSError:
            pass
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))


_WOULD_BLOCK_ERRNOS = frozenset({errno.EAGAIN, errno.EWOULDBLOCK, errno.ENOBUFS})


def send_would_block(exc: BaseException) -> bool:
    """True if a failed send means "the transmit queue is full" rather than "the bus is broken".

    python-can reports it in several ways: ``CanTimeoutError``; SocketCAN's
    ``CanOperationError("Transmit buffer full")``; an ``OSError`` EAGAIN / ENOBUFS, possibly as
    the cause of a ``CanOperationError`` (udp_multicast with a zero timeout).
    """
    if isinstance(exc, (can.CanTimeoutError, BlockingIOError, TimeoutError)):
        return True
    if "Transmit buffer full" in str(exc):
        return True
    for candidate in (exc, exc.__cause__):
        if isinstance(candidate, (BlockingIOError, TimeoutError)):
            return True
        if isinstance(candidate, OSError) and candidate.errno in _WOULD_BLOCK_ERRNOS:
            return True
    return False


def network_is_down(exc: BaseException) -> bool:
    """True if a failed send or receive means "the interface is down" (``ip link set … down``):
    ENETDOWN, as SocketCAN reports it (``CanOperationError`` with ``error_code`` 100, caused by
    an ``OSError``). The socket stays bound and works again once the interface is up."""
    if getattr(exc, "error_code", None) == errno.ENETDOWN:
        return True
    return any(isinstance(c, OSError) and c.errno == errno.ENETDOWN
               for c in (exc, exc.__cause__))


class BusState(enum.StrEnum):
    """Where a :class:`CanLink` is: open, open on an interface that is down, waiting to reopen
    after a fault, or closed for good."""

    OK = "ok"
    NETWORK_DOWN = "network down"
    REOPENING = "reopening"
    CLOSED = "closed"


@dataclass(frozen=True)
class BusHealth:
    """Counters of a :class:`CanLink` at one moment (frames are CAN frames, not transfers)."""

    spec: str
    state: BusState
    frames_sent: int
    frames_received: int
    send_failures: int
    send_timeouts: int
    receive_errors: int
    error_frames: int
    bus_off_events: int
    reopens: int
    reopen_failures: int
    listener_errors: int
    network_down_events: int
    last_error: str


FrameListener = Callable[[can.Message, bool], None]
"""Called with every frame sent (``is_rx`` False) or received (``is_rx`` True)."""


class CanLink:
    """A python-can bus opened from a spec, with health counters and reopen-and-carry-on.

    Thread-safe: one thread may send while another receives. Faults (a send that fails for a
    reason other than a full queue, a bus-off error frame, ``failures_before_reopen`` sends that
    would block or receive errors in a row) close the bus and reopen it from a background
    thread, retrying every ``reopen_delay_s`` seconds. An interface that is down (ENETDOWN on a
    send or a receive, see :func:`network_is_down`) is no fault of the socket's: the bus is
    kept, frames sent meanwhile fail (counted in ``send_failures``), the state says
    ``network down`` and one warning says so; the first frame sent, or received with a later
    time stamp (not one queued before), once the interface is up again ends it (one more line).
    ``receive_buffer_bytes`` is the kernel receive buffer of a socket bus (0 for others).
    """

    def __init__(
        self,
        spec: str | None = "auto",
        *,
        send_timeout_s: float = 0.002,
        reopen_delay_s: float = 0.05,
        failures_before_reopen: int = 3,
        bus_factory: Callable[[BusSpec], can.BusABC] = open_bus,
    ) -> None:
        """Open the bus ``spec`` names (raises :class:`BusUnavailableError` if it cannot).

        ``send_timeout_s`` bounds one frame's send; ``bus_factory`` opens a bus from a parsed
        spec (default :func:`open_bus`; an alternative is for buses python-can cannot name).
        """
        self._spec = parse_bus_spec(spec)
        self._factory = bus_factory
        self.send_timeout_s = send_timeout_s
        self.reopen_delay_s = reopen_delay_s
        self.failures_before_reopen = failures_before_reopen
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._closed = False
        self._listeners: list[FrameListener] = []
        self._counts = dict.fromkeys(
            ("frames_sent", "frames_received", "send_failures", "send_timeouts",
             "receive_errors", "error_frames", "bus_off_events", "reopens", "reopen_failures",
             "listener_errors", "network_down_events"), 0)
        self._network_down = False
        self._down_since = 0.0
        self._down_failures = 0
        self._failures_in_a_row = 0
        self._receive_errors_in_a_row = 0
        self._last_error = ""
        self._bus: can.BusABC | None = self._open()
        self._ready.set()

    def _open(self) -> can.BusABC:
        bus = self._factory(self._spec)
        self.receive_buffer_bytes = enlarge_receive_buffer(bus)
        return bus

    @property
    def spec(self) -> str:
        """The spec this link was opened with, normalised (``auto`` resolved)."""
        return str(self._spec)

    @property
    def bus(self) -> can.BusABC | None:
        """The python-can bus currently open (None while it is being reopened or after close)."""
        return self._bus

    def add_listener(self, listener: FrameListener) -> None:
        """Call ``listener(msg, is_rx)`` for every frame sent and received (e.g. a CAN log).

        A listener that raises (a log on a full disk) is counted in ``listener_errors`` and
        logged once; the frame still counts as sent or received and the others still hear it.
        """
        self._listeners.append(listener)

    def _count(self, name: str, error: str = "") -> None:
        with self._lock:
            self._counts[name] += 1
            if error:
                self._last_error = error

    def _notify(self, msg: can.Message, is_rx: bool) -> None:
        for listener in self._listeners:
            try:
                listener(msg, is_rx)
            except Exception as exc:  # foreign code, and send/recv promise never to raise
                with self._lock:
                    self._counts["listener_errors"] += 1
                    first = self._counts["listener_errors"] == 1
                    self._last_error = f"listener {listener!r} failed: {type(exc).__name__}: {exc}"
                if first:
                    _log.warning("CAN bus %s: a frame listener failed (counted in "
                                 "listener_errors; logged once): %s: %s", self.spec,
                                 type(exc).__name__, exc)

    def send(self, msg: can.Message, timeout_s: float | None = None) -> bool:
        """Send one frame, waiting at most ``timeout_s`` (default ``send_timeout_s``) seconds.

        Returns False (and counts it) if the frame could not be sent; never raises for bus
        trouble. A full transmit queue counts in ``send_timeouts`` and reopens the bus only after
        ``failures_before_reopen`` in a row; any other failure reopens it at once.
        """
        bus = self._bus
        if bus is None:
            self._count("send_failures", "send while the bus is being reopened")
            return False
        try:
            bus.send(msg, timeout=self.send_timeout_s if timeout_s is None else timeout_s)
        except (can.CanError, OSError, ValueError) as exc:
            if network_is_down(exc):
                self._count("send_failures", f"send failed: {type(exc).__name__}: {exc}")
                self._went_down("send")
            elif send_would_block(exc):
                self._count("send_timeouts", f"send would block: {type(exc).__name__}: {exc}")
                self._send_failed(bus, hard=False)
            else:
                self._count("send_failures", f"send failed: {type(exc).__name__}: {exc}")
                self._send_failed(bus, hard=True)
            return False
        with self._lock:
            self._counts["frames_sent"] += 1
            self._failures_in_a_row = 0
        if self._network_down:
            self._came_up()
        if self._listeners:
            self._notify(msg, False)
        return True

    def send_all(self, msgs: Iterable[can.Message], timeout_s: float | None = None) -> int:
        """Send frames in order within ``timeout_s`` in total; returns how many were sent.

        Stops at the first frame that fails (the rest of a multi-frame transfer is useless).
        Default ``timeout_s``: ``send_timeout_s`` per frame.
        """
        frames = list(msgs)
        budget = self.send_timeout_s * len(frames) if timeout_s is None else timeout_s
        deadline = time.monotonic() + budget
        sent = 0
        for msg in frames:
            if not self.send(msg, max(deadline - time.monotonic(), 0.0)):
                break
            sent += 1
        return sent

    def _send_failed(self, bus: can.BusABC, *, hard: bool) -> None:
        with self._lock:
            self._failures_in_a_row += 1
            reopen = hard or self._failures_in_a_row >= self.failures_before_reopen
        if reopen:
            self._fault(bus)

    def recv(self, timeout_s: float = 0.0) -> can.Message | None:
        """Next data frame, waiting at most ``timeout_s`` seconds; None if none arrived.

        Error frames are counted (a bus-off one triggers a reopen) and not returned. A receive
        error (e.g. a datagram that is not a frame) is counted; ``failures_before_reopen`` in a
        row reopen the bus.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = max(deadline - time.monotonic(), 0.0)
            bus = self._bus
            if bus is None:
                if self._closed or not self._ready.wait(remaining) or self._bus is None:
                    return None
                continue
            try:
                msg = bus.recv(timeout=remaining)
            except (can.CanError, OSError, ValueError) as exc:
                error = f"receive failed: {type(exc).__name__}: {exc}"
                if network_is_down(exc):
                    self._count("receive_errors", error)
                    self._went_down("receive")
                elif bus is self._bus:
                    self._receive_failed(bus, error)
                continue
            if self._receive_errors_in_a_row:
                with self._lock:
                    self._receive_errors_in_a_row = 0
            if msg is None:
                return None
            if self._network_down and msg.timestamp > self._down_since:
                self._came_up()  # (a frame queued before the interface went down says nothing)
            if self._listeners:
                self._notify(msg, True)
            if msg.is_error_frame:
                self._count("error_frames", f"error frame 0x{msg.arbitration_id:08x}")
                if msg.arbitration_id & CAN_ERR_BUSOFF:
                    self._count("bus_off_events", "bus-off")
                    self._fault(bus)
                continue
            self._count("frames_received")
            return msg

    def _receive_failed(self, bus: can.BusABC, error: str) -> None:
        with self._lock:
            self._counts["receive_errors"] += 1
            self._last_error = error
            self._receive_errors_in_a_row += 1
            reopen = self._receive_errors_in_a_row >= self.failures_before_reopen
        if reopen:
            self._fault(bus)

    def _went_down(self, where: str) -> None:
        """The interface is down: say so once; the bus stays open (see the class doc)."""
        with self._lock:
            first = not self._network_down
            self._network_down = True
            self._down_failures += 1
            if first:
                self._counts["network_down_events"] += 1
                self._down_since = time.time()
        if first:
            _log.warning("CAN bus %s: the network interface is down (%s: ENETDOWN); frames are "
                         "dropped until it is up again", self.spec, where)

    def _came_up(self) -> None:
        with self._lock:
            if not self._network_down:
                return
            self._network_down = False
            failures, self._down_failures = self._down_failures, 0
        _log.warning("CAN bus %s: the network interface is up again (%d sends and receives "
                     "failed while it was down)", self.spec, failures)

    def _fault(self, bus: can.BusABC) -> None:
        """Take ``bus`` out of service and reopen from a background thread (once per fault)."""
        with self._lock:
            if self._bus is not bus or self._closed:
                return
            self._bus = None
            self._ready.clear()
            reason = self._last_error
        _log.warning("CAN bus %s: %s; reopening", self.spec, reason)
        threading.Thread(target=self._reopen, args=(bus,), name="can-reopen", daemon=True).start()

    def _reopen(self, old: can.BusABC) -> None:
        try:
            old.shutdown()
        except (can.CanError, OSError) as exc:
            self._count("receive_errors", f"shutdown failed: {exc}")
        while not self._closed:
            time.sleep(self.reopen_delay_s)
            try:
                bus = self._open()
            except CanBusError as exc:
                self._count("reopen_failures", str(exc))
                continue
            with self._lock:
                if self._closed:
                    bus.shutdown()
                    return
                self._bus = bus
                self._failures_in_a_row = self._receive_errors_in_a_row = 0
                self._counts["reopens"] += 1
                failures = self._counts["reopen_failures"]
            _log.warning("CAN bus %s reopened (reopen failures so far: %d)", self.spec, failures)
            self._ready.set()
            return

    def health(self) -> BusHealth:
        """Snapshot of the counters and state (``ok``, ``network down``, ``reopening`` or
        ``closed``)."""
        with self._lock:
            state = (BusState.CLOSED if self._closed
                     else BusState.REOPENING if self._bus is None
                     else BusState.NETWORK_DOWN if self._network_down else BusState.OK)
            return BusHealth(spec=self.spec, state=state, last_error=self._last_error,
                             **self._counts)

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` for the bus to be open (after a reopen); True if it is."""
        return self._ready.wait(timeout_s) and self._bus is not None

    def close(self) -> None:
        """Shut the bus down; further sends fail and receives return None."""
        with self._lock:
            self._closed = True
            bus, self._bus = self._bus, None
        self._ready.set()
        if bus is not None:
            bus.shutdown()

    def __enter__(self) -> CanLink:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
