"""python-can's ``udp_multicast`` bus made host-local: the default multi-process CAN bus.

python-can's own ``udp_multicast`` bus joins its group on the interface of the default route and
sends with a TTL of 1, so outside a network namespace a simulated thruster bus goes out on the
LAN (IGMP reports and every CAN frame), and it binds its port on every address, so any host on
the LAN can inject frames by unicast. A vehicle bus must not appear on a network unless the user
asks for it. :class:`HostLocalUdpMulticastBus` is the same bus (python-can's wire format, its
receive path, its timestamps) on a socket that cannot leave the machine:

- the group is joined on the loopback interface (127.0.0.1), so no IGMP goes out on another;
- multicast is sent through loopback (``IP_MULTICAST_IF``) with TTL 0, which Linux never puts
  on a wire, and looped back to local members (``IP_MULTICAST_LOOP``);
- the receiving socket is bound to the group address, not to every address, so unicast
  datagrams to the port from elsewhere are not taken for frames; frames are sent from a socket
  of their own on 127.0.0.1, so a bus never receives its own frames, looped back (a socket
  filter drops them in the kernel, or the receive skips them by address): a SocketCAN socket
  does not receive its own frames either.

It needs no multicast route: the loopback interface carries it as it is, inside a namespace or
not. IPv4 only (the group is :data:`hal.can_bus.DEFAULT_MULTICAST_GROUP` by default).

python-can offers no option for the interface a group is joined on, so this module replaces the
method that makes the socket (``GeneralPurposeUdpMulticastBus._create_socket``), wraps its send
and receive for the second socket, and builds the bus around it (python-can 4.6's layout, hence
the pin ``python-can>=4.6,<5``). ``tests/test_hal_host_local_multicast.py`` pins it: round trips,
separate ports, own frames skipped, and nothing on a non-loopback interface that carries the
default route.

Imports third-party packages only (python-can), nothing of ours.
"""

from __future__ import annotations

import ctypes
import errno
import select
import socket
import struct
import time
from typing import Any

import can
import msgpack  # noqa: F401  (python-can's udp_multicast frames are msgpack)
from can import CanProtocol
from can.interfaces.udp_multicast.bus import (
    SO_TIMESTAMPNS,
    GeneralPurposeUdpMulticastBus,
    UdpMulticastBus,
)

LOOPBACK_ADDRESS = "127.0.0.1"
"""The interface address the group is joined on and sent through."""

DEFAULT_PORT = 43113
"""UDP port of python-can's ``udp_multicast`` bus (the same default, so the two interoperate)."""


def _configure_sending(sock: socket.socket) -> None:
    """Multicast from ``sock`` through loopback only, with TTL 0, looped back to local members."""
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", 0))
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(LOOPBACK_ADDRESS))
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)


_SO_ATTACH_FILTER = 26
"""Linux's ``SO_ATTACH_FILTER`` (asm-generic/socket.h; Python's socket module has no name
for it)."""


def _drop_from_port(sock: socket.socket, port: int) -> ctypes.Array[ctypes.c_char]:
    """Attach a classic BPF socket filter to the UDP socket ``sock`` that drops every datagram
    whose UDP source port is ``port`` (a UDP socket's filter sees the datagram from its UDP
    header on: the source port is the half-word at offset 0). Returns the program's buffer,
    which must live as long as the filter is attached. Raises OSError where the kernel refuses.
    """
    # opcodes: BPF_LD|BPF_H|BPF_ABS, BPF_JMP|BPF_JEQ|BPF_K, BPF_RET|BPF_K (linux/filter.h)
    ld_h_abs, jeq_k, ret_k = 0x28, 0x15, 0x06
    program = ((ld_h_abs, 0, 0, 0),            # A = source port
               (jeq_k, 0, 1, port),            # A == port ? next : skip one
               (ret_k, 0, 0, 0),               # drop
               (ret_k, 0, 0, 0xFFFFFFFF))      # keep all of it
    code = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *i) for i in program))
    sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER,
                    struct.pack("HL", len(program), ctypes.addressof(code)))
    return code


class _HostLocalGroup(GeneralPurposeUdpMulticastBus):
    """python-can's multicast socket handler on sockets that stay on this host.

    It receives on python-can's socket (bound to the group) and sends from one of its own, bound
    to an ephemeral port on 127.0.0.1. The kernel loops a datagram back to every member of the
    group, the sender included; with its own source port a bus tells its own datagrams from the
    others', as a SocketCAN socket never receives its own frames: a socket filter drops them in
    the kernel (``kernel_filter``), or, where the kernel refuses one, :meth:`recv` skips them
    before they are unpacked (counted in ``own_datagrams``). Taking one through python-can's
    receive path costs more than the whole lockstep codec work of a frame, and the simulator and
    the autopilot each send 800 or more frames a second.
    """

    def __init__(self, group: str, port: int, hop_limit: int) -> None:
        super().__init__(group, port, hop_limit)
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            _configure_sending(sender)
            sender.bind((LOOPBACK_ADDRESS, 0))
            sender.setblocking(False)
        except OSError as exc:
            sender.close()
            self._socket.close()
            raise can.CanInitializationError(
                f"cannot open a sending socket on {LOOPBACK_ADDRESS}: {exc}") from exc
        self._sender = sender
        self._own_address = sender.getsockname()
        self.own_datagrams = 0
        try:
            self._filter_code: ctypes.Array[ctypes.c_char] | None = _drop_from_port(
                self._socket, self._own_address[1])
        except OSError:
            self._filter_code = None

    @property
    def kernel_filter(self) -> bool:
        """True if the kernel drops this bus's own datagrams (a socket filter is attached)."""
        return self._filter_code is not None

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        if address_family != socket.AF_INET:
            raise OSError(errno.EAFNOSUPPORT, "the host-local multicast bus is IPv4 only")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        loopback = socket.inet_aton(LOOPBACK_ADDRESS)
        try:
            _configure_sending(sock)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.timestamp_nanosecond = True
            sock.bind((self.group, self.port))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                            socket.inet_aton(self.group) + loopback)
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(
                f"cannot open the host-local multicast group {self.group}:{self.port} on "
                f"{LOOPBACK_ADDRESS}: {exc}") from exc
        return sock

    def send(self, data: bytes, timeout: float | None = None) -> None:
        """python-can's send (same timeout and errors) from this bus's sending socket.

        The socket is non-blocking, so a datagram that fits goes out in one system call: a
        socket timeout, as python-can sets one, costs an ioctl whenever the timeout changes and
        a poll before every send. Only a full send buffer waits, ``timeout`` at most (None:
        as long as it takes; 0: not at all)."""
        sender = self._sender
        try:
            try:
                sent = sender.sendto(data, self._send_destination)
            except BlockingIOError:
                if timeout is not None and timeout <= 0.0:
                    raise
                if not select.select([], [sender], [], timeout)[1]:
                    raise TimeoutError from None
                sent = sender.sendto(data, self._send_destination)
            if sent < len(data):
                raise TimeoutError
        except TimeoutError:
            raise can.CanTimeoutError from None
        except OSError as error:
            raise can.CanOperationError("failed to send via socket") from error

    def recv(self, timeout: float | None = None) -> tuple[bytes, Any, float] | None:
        """python-can's receive, skipping the datagrams this bus sent (within ``timeout``) where
        the kernel does not drop them already."""
        if self._filter_code is not None:
            return super().recv(timeout)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            received = super().recv(left)
            if received is None or received[1] != self._own_address:
                return received
            self.own_datagrams += 1

    def shutdown(self) -> None:
        """Close both sockets."""
        super().shutdown()
        self._sender.close()


class HostLocalUdpMulticastBus(UdpMulticastBus):
    """python-can's ``udp_multicast`` bus whose traffic never leaves this host (see module doc).

    ``channel`` is the IPv4 group, ``port`` the UDP port; frames are python-can's (msgpack), so
    it interoperates with a python-can ``udp_multicast`` bus on the same host and group.
    """

    def __init__(self, channel: str, port: int = DEFAULT_PORT, fd: bool = True,
                 **kwargs: Any) -> None:
        if not 0 < port < 65536:
            raise ValueError(f"udp_multicast port {port}: must be 1..65535")
        can.BusABC.__init__(self, channel, **kwargs)
        self._multicast = _HostLocalGroup(channel, port, 0)
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
