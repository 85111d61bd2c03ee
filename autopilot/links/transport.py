"""Byte transports of the ground-station links, named by pymavlink's URL syntax; never blocking.

Imports the standard library, ``hal.timing`` and ``hal.mavlink_memory`` only. A transport moves
whole datagrams (UDP, in memory) or byte chunks (TCP) and never blocks the loop: every socket is
non-blocking, a full send buffer drops the packet and counts it, a TCP client may connect, drop
and reconnect at any time.

============================ =================================================================
URL                          meaning (as MAVProxy and pymavlink's ``mavlink_connection`` read it)
============================ =================================================================
``udpout:HOST:PORT``         send to HOST:PORT (where QGC/MAVProxy listen); replies come back to
                             our ephemeral port
``udpin:HOST:PORT``          listen on HOST:PORT (``udp:`` is the same); reply to every client
                             heard in the last ``client_timeout_s``
``tcpin:HOST:PORT``          TCP server; any number of clients, each may drop and reconnect
``tcp:HOST:PORT``            TCP client; reconnects in the background of :meth:`receive` calls
``memory:NAME``              in-memory link to a ground station in this process
                             (``hal.mavlink_memory``: a one-process scenario run's)
============================ =================================================================

Addresses bind to what the URL says; the defaults elsewhere are 127.0.0.1 (wider binding is the
user's explicit choice in the URL). Client liveness and reconnect pacing read the clock they are
given (the loop's), like every other timer of the vehicle process.
"""

from __future__ import annotations

import errno
import socket
from dataclasses import dataclass
from typing import Protocol

from hal.mavlink_memory import MemoryLink, is_memory_url
from hal.timing import Clock

UDP_MAX_DATAGRAM = 65535
TCP_CLIENT_LIMIT = 8
"""Clients one ``tcpin`` endpoint serves at once; further connections are refused (closed)."""

_WOULD_BLOCK = (errno.EAGAIN, errno.EWOULDBLOCK)


Source = object
"""Where a chunk came from: a UDP peer address or one TCP connection (hashable)."""


class LinkUrlError(ValueError):
    """A link URL that cannot be parsed or opened; the message names the URL and the reason."""


@dataclass
class TransportCounters:
    """What a transport did: packets (datagrams or TCP chunks) in and out, drops, connections."""

    packets_in: int = 0
    packets_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    send_drops: int = 0
    connections: int = 0
    disconnects: int = 0

    def received(self, data: bytes) -> None:
        """One packet of ``data`` in."""
        self.packets_in += 1
        self.bytes_in += len(data)

    def sent(self, data: bytes) -> None:
        """One packet of ``data`` out."""
        self.packets_out += 1
        self.bytes_out += len(data)


class Transport(Protocol):
    """A non-blocking byte link: :meth:`receive` what has arrived, :meth:`send` to the peer(s)."""

    url: str
    counters: TransportCounters
    datagrams: bool
    """True for UDP: each chunk is one datagram holding whole frames (a partial frame at its end
    is refused, never joined to the next datagram); False for TCP's byte stream."""

    def receive(self) -> list[tuple[Source, bytes]]:
        """Every chunk that has arrived since the last call, with where it came from (a UDP
        address or a TCP connection: one MAVLink parser each); never blocks."""
        ...

    def send(self, data: bytes) -> None:
        """Send ``data`` to the peer(s); a full buffer or an absent peer drops it (counted)."""
        ...

    def close(self) -> None:
        """Release the sockets."""
        ...


def parse_link_url(url: str) -> tuple[str, str, int]:
    """(kind, host, port) of a pymavlink link URL; raises :class:`LinkUrlError`."""
    kind, sep, rest = url.partition(":")
    host, sep2, port_text = rest.rpartition(":")
    kinds = ("udpout", "udpin", "udp", "tcpin", "tcp")
    if not sep or not sep2 or kind not in kinds or not host:
        forms = ", ".join(f"{k}:HOST:PORT" for k in kinds)
        raise LinkUrlError(f"link {url!r}: expected one of {forms} "
                           "(e.g. udpout:127.0.0.1:14550, tcpin:127.0.0.1:5760)")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkUrlError(f"link {url!r}: port {port_text!r} is not a number") from None
    if not 0 < port < 65536:
        raise LinkUrlError(f"link {url!r}: port {port} must be 1..65535")
    return ("udpin" if kind == "udp" else kind), host, port


def open_transport(url: str, clock: Clock, *, client_timeout_s: float = 10.0) -> Transport:
    """Open the transport a pymavlink URL names (see the module doc); raises LinkUrlError."""
    if is_memory_url(url):
        return MemoryTransport(url)
    kind, host, port = parse_link_url(url)
    try:
        if kind == "udpout":
            return UdpOut(url, (host, port))
        if kind == "udpin":
            return UdpIn(url, (host, port), clock, client_timeout_s)
        if kind == "tcpin":
            return TcpIn(url, (host, port))
        return TcpOut(url, (host, port), clock)
    except OSError as exc:
        raise LinkUrlError(f"link {url!r}: cannot open: {exc.strerror or exc}") from exc


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    return sock


class _Datagrams:
    """Shared receive loop of the UDP transports."""

    sock: socket.socket
    counters: TransportCounters
    datagrams = True

    def _drain(self) -> list[tuple[bytes, tuple[str, int]]]:
        got: list[tuple[bytes, tuple[str, int]]] = []
        while True:
            try:
                data, address = self.sock.recvfrom(UDP_MAX_DATAGRAM)
            except OSError as exc:
                if exc.errno in _WOULD_BLOCK:
                    return got
                if exc.errno == errno.ECONNREFUSED:  # an ICMP from a peer not listening yet
                    continue
                raise
            self.counters.received(data)
            got.append((data, address))

    def _send_to(self, data: bytes, address: tuple[str, int]) -> None:
        try:
            self.sock.sendto(data, address)
        except OSError:
            self.counters.send_drops += 1
            return
        self.counters.sent(data)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


class UdpOut(_Datagrams):
    """``udpout:HOST:PORT``: datagrams to one fixed peer, replies from it received."""

    def __init__(self, url: str, peer: tuple[str, int]) -> None:
        self.url = url
        self.peer = (socket.gethostbyname(peer[0]), peer[1])
        self.sock = _udp_socket()
        self.sock.bind(("127.0.0.1" if self.peer[0].startswith("127.") else "0.0.0.0", 0))
        self.counters = TransportCounters()

    def receive(self) -> list[tuple[Source, bytes]]:
        """Datagrams that arrived (from anyone replying to our port)."""
        return [(address, data) for data, address in self._drain()]

    def send(self, data: bytes) -> None:
        """One datagram to the peer."""
        self._send_to(data, self.peer)


class UdpIn(_Datagrams):
    """``udpin:HOST:PORT``: listens; replies to every client heard within ``client_timeout_s``."""

    def __init__(self, url: str, address: tuple[str, int], clock: Clock,
                 client_timeout_s: float) -> None:
        self.url = url
        self.clock = clock
        self.sock = _udp_socket()
        self.sock.bind(address)
        self.client_timeout_s = client_timeout_s
        self._clients: dict[tuple[str, int], float] = {}
        self.counters = TransportCounters()

    def receive(self) -> list[tuple[Source, bytes]]:
        """Datagrams that arrived; their senders become (or stay) clients."""
        got = self._drain()
        now = self.clock.now_s()
        for _, address in got:
            if address not in self._clients:
                self.counters.connections += 1
            self._clients[address] = now
        return [(address, data) for data, address in got]

    def send(self, data: bytes) -> None:
        """One datagram to each live client (none yet: dropped, counted)."""
        now = self.clock.now_s()
        for address, seen in list(self._clients.items()):
            if now - seen > self.client_timeout_s and len(self._clients) > 1:
                del self._clients[address]
                self.counters.disconnects += 1
        if not self._clients:
            self.counters.send_drops += 1
        for address in self._clients:
            self._send_to(data, address)


class _Stream:
    """One TCP connection, non-blocking; ``alive`` turns False when the peer goes away."""

    def __init__(self, sock: socket.socket) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        self.alive = True

    def read(self, counters: TransportCounters) -> list[bytes]:
        chunks: list[bytes] = []
        while self.alive:
            try:
                data = self.sock.recv(UDP_MAX_DATAGRAM)
            except OSError as exc:
                if exc.errno in _WOULD_BLOCK:
                    break
                self.alive = False
                break
            if not data:
                self.alive = False
                break
            counters.received(data)
            chunks.append(data)
        return chunks

    def write(self, data: bytes, counters: TransportCounters) -> None:
        """Send all of ``data`` or none of it (a partial packet would corrupt the stream)."""
        try:
            sent = self.sock.send(data, socket.MSG_DONTWAIT)
        except OSError as exc:
            counters.send_drops += 1
            if exc.errno not in _WOULD_BLOCK:
                self.alive = False
            return
        if sent != len(data):  # the kernel buffer filled mid-packet: the stream is unusable
            counters.send_drops += 1
            self.alive = False
            return
        counters.sent(data)


class TcpIn:
    """``tcpin:HOST:PORT``: a TCP server; clients come and go, each gets every packet."""

    datagrams = False

    def __init__(self, url: str, address: tuple[str, int]) -> None:
        self.url = url
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(address)
        self.listener.listen(TCP_CLIENT_LIMIT)
        self.listener.setblocking(False)
        self._clients: list[_Stream] = []
        self.counters = TransportCounters()

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self.listener.accept()
            except OSError:
                return
            if len(self._clients) >= TCP_CLIENT_LIMIT:
                sock.close()
                continue
            self._clients.append(_Stream(sock))
            self.counters.connections += 1

    def _prune(self) -> None:
        for client in [c for c in self._clients if not c.alive]:
            client.sock.close()
            self._clients.remove(client)
            self.counters.disconnects += 1

    def receive(self) -> list[tuple[Source, bytes]]:
        """Chunks from every client (new connections accepted, closed ones dropped)."""
        self._accept()
        chunks: list[tuple[Source, bytes]] = [(client, chunk) for client in self._clients
                                              for chunk in client.read(self.counters)]
        self._prune()
        return chunks

    def send(self, data: bytes) -> None:
        """``data`` to every connected client."""
        for client in self._clients:
            client.write(data, self.counters)
        self._prune()

    def close(self) -> None:
        """Close every client and the listener."""
        for client in self._clients:
            client.sock.close()
        self._clients.clear()
        self.listener.close()


class TcpOut:
    """``tcp:HOST:PORT``: a TCP client that reconnects (at most every ``retry_s``) when dropped."""

    datagrams = False

    def __init__(self, url: str, peer: tuple[str, int], clock: Clock, retry_s: float = 1.0) -> None:
        self.url = url
        self.clock = clock
        self.peer = peer
        self.retry_s = retry_s
        self._stream: _Stream | None = None
        self._connecting: socket.socket | None = None
        self._next_try = 0.0
        self.counters = TransportCounters()

    def _connect(self) -> None:
        now = self.clock.now_s()
        if self._connecting is None:
            if now < self._next_try:
                return
            self._next_try = now + self.retry_s
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setblocking(False)
            sock.connect_ex(self.peer)
            self._connecting = sock
        error = self._connecting.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if error == 0:
            try:
                self._connecting.getpeername()
            except OSError:
                return  # still connecting
            self._stream = _Stream(self._connecting)
            self._connecting = None
            self.counters.connections += 1
        elif error not in (errno.EINPROGRESS, errno.EALREADY):
            self._connecting.close()
            self._connecting = None

    def receive(self) -> list[tuple[Source, bytes]]:
        """Chunks from the server (connecting or reconnecting first if needed)."""
        if self._stream is None:
            self._connect()
            return []
        stream = self._stream
        chunks: list[tuple[Source, bytes]] = [(stream, chunk)
                                              for chunk in stream.read(self.counters)]
        if not self._stream.alive:
            self._stream.sock.close()
            self._stream = None
            self.counters.disconnects += 1
        return chunks

    def send(self, data: bytes) -> None:
        """``data`` to the server; dropped (counted) while not connected."""
        if self._stream is None:
            self.counters.send_drops += 1
            return
        self._stream.write(data, self.counters)

    def close(self) -> None:
        """Close the connection."""
        for sock in (self._stream.sock if self._stream else None, self._connecting):
            if sock is not None:
                sock.close()


class MemoryTransport:
    """``memory:NAME``: what the other ends of the in-memory channel write, as datagrams of
    whole frames; what we send goes to each of them (none there: dropped, counted)."""

    datagrams = True

    def __init__(self, url: str) -> None:
        self.url = url
        self.end = MemoryLink(url.partition(":")[2].strip())
        self.counters = TransportCounters()

    def receive(self) -> list[tuple[Source, bytes]]:
        """Everything written to us since the last call, as one chunk from the channel."""
        data = self.end.recv()
        if not data:
            return []
        self.counters.received(data)
        return [(self.end.name, data)]

    def send(self, data: bytes) -> None:
        """``data`` to the other ends."""
        dropped = self.end.dropped
        self.end.write(data)
        if self.end.dropped != dropped:
            self.counters.send_drops += 1
            return
        self.counters.sent(data)

    def close(self) -> None:
        """Leave the channel."""
        self.end.close()
