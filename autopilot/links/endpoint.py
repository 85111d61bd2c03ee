"""One ground-station endpoint: a transport plus pymavlink's packer and parsers, signing and tlog.

Imports ``hal`` (pymavlink via ``hal.mavlink``, the clock) and ``autopilot.links`` only. pymavlink
does all packing, parsing, CRC and signing (ardupilotmega dialect; MAVLink 2 out, MAVLink 1 and 2
in). One parser per source (UDP peer, TCP connection), so interleaved streams never corrupt each
other; parse errors (bad CRC, bad signature, garbage) are counted, never raised.

Signing (MAVLink 2): with a key set, our packets go out signed and incoming packets must carry a
valid signature with a fresh timestamp (pymavlink's replay check per link id, system, component);
unsigned or wrongly signed packets are rejected and counted, RADIO_STATUS excepted, as ArduPilot
does (a radio modem cannot sign). As ArduPilot keeps them, and unlike a bare pymavlink parser:

- one replay table for every parser of every endpoint of the vehicle (``verify``, shared), so a
  packet replayed from another address, or on another link, is as old as it was on its own;
- a packet whose signature is wrong leaves the table as it was (pymavlink records the time stamp
  before it checks the signature, which would let anyone without the key lock a ground station
  out with one far-future time stamp);
- our time stamp follows the calendar (:meth:`GcsEndpoint.keep_time`), so new streams older than
  a minute are refused and a ground station that connects later accepts ours.

Errors, counted in :class:`EndpointCounters`: a UDP datagram holds whole frames, so a datagram
with anything else in it (bad CRC, wrong length, garbage, a frame cut short: the partial frame is
dropped, never joined to the next datagram) counts once in ``parse_errors``, and the valid frames
in it are still taken; on TCP every stretch of bytes that is not a frame counts once.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from autopilot.links.tlog import Tlog
from autopilot.links.transport import Source, Transport, TransportCounters, open_transport
from hal.mavlink import mavlink2
from hal.timing import Clock

MAX_PARSERS = 32
"""Sources one endpoint keeps a parser for; the least recently heard is forgotten beyond it."""

UNSIGNED_ALLOWED = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})
"""Messages accepted unsigned while signing is on (ArduPilot's exception)."""

SIGNING_EPOCH_UNIX_S = 1420070400
"""MAVLink signing time stamps count 10 µs units since 2015-01-01 00:00 UTC."""


@dataclass
class EndpointCounters:
    """Messages in and out of one endpoint and what went wrong (besides the transport's): bad
    data (see the module doc), frames refused for their signature, whole frames of message ids
    the dialect does not know."""

    messages_in: int = 0
    messages_out: int = 0
    parse_errors: int = 0
    signature_rejects: int = 0
    unknown_messages: int = 0


def signing_timestamp(unix_time_s: float) -> int:
    """MAVLink 2 signing time stamp (10 µs units since 2015-01-01) for a Unix time (s)."""
    return max(0, int((unix_time_s - SIGNING_EPOCH_UNIX_S) * 100_000))


class _Parser(mavlink2.MAVLink):  # type: ignore[misc]  # pymavlink's classes are untyped
    """pymavlink's parser, with a signature check that leaves the replay table alone when the
    signature is wrong, and a way to drop a partial frame at the end of a datagram."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        streams = self.signing.stream_timestamps
        stream = (msgbuf[-13], srcSystem, srcComponent)
        before = streams.get(stream)
        if super().check_signature(msgbuf, srcSystem, srcComponent):
            return True
        if before is None:
            streams.pop(stream, None)
        else:
            streams[stream] = before
        return False

    def drop_partial(self) -> bool:
        """Forget the bytes of an unfinished frame (as pymavlink's state after a whole one);
        True if there were any."""
        if self.buf_len() == 0:
            return False
        self.buf = bytearray()
        self.buf_index = 0
        self.expected_length = mavlink2.HEADER_LEN_V1 + 2
        return True


class _Writer:
    """File-like sink pymavlink's packer writes to: the transport and the tlog."""

    def __init__(self, transport: Transport, tlog: Tlog | None) -> None:
        self.transport = transport
        self.tlog = tlog

    def write(self, data: bytes) -> None:
        self.transport.send(bytes(data))
        if self.tlog is not None:
            self.tlog.write(bytes(data))


class GcsEndpoint:
    """A ground-station link named by a pymavlink URL (``udpout:127.0.0.1:14550``, ``tcpin:…``).

    :meth:`receive` returns the valid messages that arrived; :meth:`send` packs one of ours as
    system ``system_id``, component ``component_id``.
    """

    def __init__(self, url: str, clock: Clock, *, system_id: int = 1, component_id: int = 1,
                 tlog: Tlog | None = None) -> None:
        self.url = url
        self.transport = open_transport(url, clock)
        self.tlog = tlog
        self.counters = EndpointCounters()
        self._writer = _Writer(self.transport, tlog)
        self._packer = mavlink2.MAVLink(self._writer, srcSystem=system_id,
                                        srcComponent=component_id)
        self._parsers: OrderedDict[Source, _Parser] = OrderedDict()
        self._secret_key: bytes | None = None
        self.verify: Any = mavlink2.MAVLinkSigning()
        """The incoming signing state (key, replay table): see :meth:`share_verification`."""

    @property
    def transport_counters(self) -> TransportCounters:
        """The transport's packet, byte, drop and connection counts."""
        return self.transport.counters

    def set_signing_key(self, key: bytes | None, unix_time_s: float, link_id: int = 0) -> None:
        """Sign our packets with ``key`` (32 bytes) and require signed ones; None turns it off."""
        if key is not None and len(key) != 32:
            raise ValueError(f"MAVLink 2 signing key must be 32 bytes, got {len(key)}")
        self._secret_key = key
        self._packer.signing.secret_key = key
        self._packer.signing.sign_outgoing = key is not None
        self._packer.signing.link_id = link_id
        self.verify.secret_key = key
        self.verify.allow_unsigned_callback = None if key is None else _allow_unsigned
        self._packer.signing.timestamp = 0
        self.keep_time(unix_time_s)

    def share_verification(self, verify: Any) -> None:
        """Check incoming signatures against ``verify`` (a pymavlink ``MAVLinkSigning``: key,
        replay table), the one every endpoint of the vehicle shares (see the module doc)."""
        verify.secret_key = self.verify.secret_key
        verify.allow_unsigned_callback = self.verify.allow_unsigned_callback
        self.verify = verify
        for parser in self._parsers.values():
            parser.signing = verify

    def keep_time(self, unix_time_s: float) -> None:
        """Bring the signing time stamps (ours, and the one new incoming streams are held to)
        up to the calendar time ``unix_time_s``; they never go back."""
        stamp = signing_timestamp(unix_time_s)
        for signing in (self._packer.signing, self.verify):
            signing.timestamp = max(signing.timestamp, stamp)

    def _parser(self, source: Source) -> _Parser:
        parser = self._parsers.get(source)
        if parser is None:
            parser = _Parser(None, srcSystem=self._packer.srcSystem,
                             srcComponent=self._packer.srcComponent)
            parser.robust_parsing = True
            parser.signing = self.verify
            self._parsers[source] = parser
            if len(self._parsers) > MAX_PARSERS:
                self._parsers.popitem(last=False)
        else:
            self._parsers.move_to_end(source)
        return parser

    def receive(self) -> list[Any]:
        """The valid messages that arrived since the last call (every packet goes to the tlog)."""
        messages: list[Any] = []
        counters, datagrams = self.counters, self.transport.datagrams
        for source, data in self.transport.receive():
            parser = self._parser(source)
            bad = 0
            for msg in parser.parse_buffer(data) or ():
                kind = msg.get_type()
                if kind == "BAD_DATA":
                    if msg.reason == "Invalid signature":
                        counters.signature_rejects += 1
                    else:
                        bad += 1
                    continue
                if kind.startswith("UNKNOWN_"):  # a valid frame of a message id we do not know
                    counters.unknown_messages += 1
                    continue
                if self.tlog is not None:
                    self.tlog.write(bytes(msg.get_msgbuf()))
                counters.messages_in += 1
                messages.append(msg)
            if datagrams:
                partial = parser.drop_partial()
                bad = int(bad > 0 or partial)
            counters.parse_errors += bad
        return messages

    def send(self, msg: Any) -> None:
        """Pack and send one message (signed when a key is set); never blocks."""
        self._packer.send(msg)
        self.counters.messages_out += 1

    def close(self) -> None:
        """Close the transport."""
        self.transport.close()


def _allow_unsigned(_mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED
