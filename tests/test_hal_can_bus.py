"""Bus specs, opening, faults and reopening (hal.can_bus), and the CAN log (hal.can_log).

Real python-can buses throughout; the one stand-in is a bus whose transmit queue is always full
(what a SocketCAN interface does when the kernel queue is full), which this machine cannot give.
"""

from __future__ import annotations

import errno
import itertools

import can
import pytest
from can.interfaces.virtual import VirtualBus

from hal.can_bus import (
    CAN_ERR_BUSOFF,
    MULTICAST_SPEC,
    BusSpec,
    BusSpecError,
    BusState,
    BusUnavailableError,
    CanLink,
    open_bus,
    parse_bus_spec,
    resolve_auto,
    socketcan_interface_exists,
)
from hal.can_log import CanLog, CanLogError, attach_log
from hal.dronecan_codec import Decoder, Encoder, EscStatus

_channels = itertools.count()


def _channel() -> str:
    return f"bus-test-{next(_channels)}"


@pytest.mark.parametrize(("spec", "expected"), [
    ("socketcan:vcan0", BusSpec("socketcan", "vcan0", {})),
    ("socketcan:can0", BusSpec("socketcan", "can0", {})),
    ("udp_multicast:239.74.163.2", BusSpec("udp_multicast", "239.74.163.2", {})),
    ("virtual:ukwial", BusSpec("virtual", "ukwial", {})),
    ("udp_multicast:239.74.163.2,port=43114,fd=false,hop_limit=1",
     BusSpec("udp_multicast", "239.74.163.2", {"port": 43114, "fd": False, "hop_limit": 1})),
    ("pcan:PCAN_USBBUS1,bitrate=1000000", BusSpec("pcan", "PCAN_USBBUS1", {"bitrate": 1000000})),
    ("slcan:/dev/ttyACM0,bitrate=1000000", BusSpec("slcan", "/dev/ttyACM0", {"bitrate": 1000000})),
    ("udp_multicast:ff15:7079:7468:6f6e:6465:6d6f:6d63:6173",
     BusSpec("udp_multicast", "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173", {})),
    ("", BusSpec(None, None)),
    (None, BusSpec(None, None)),
])
def test_spec_strings_name_buses(spec, expected):
    assert parse_bus_spec(spec) == expected


def test_auto_is_vcan0_where_it_exists_else_the_multicast_bus():
    expected = "socketcan:vcan0" if socketcan_interface_exists("vcan0") else MULTICAST_SPEC
    assert resolve_auto() == expected
    assert str(parse_bus_spec("auto")) == expected


@pytest.mark.parametrize("spec", ["vcan0", ":vcan0", "virtual:x,bitrate", "virtual:x,=3"])
def test_bad_specs_are_refused_with_the_expected_form(spec):
    with pytest.raises(BusSpecError, match="INTERFACE:CHANNEL|key=value"):
        parse_bus_spec(spec)


def test_socketcan_without_kernel_can_fails_naming_the_alternatives():
    channel = "vcan0" if not socketcan_interface_exists("vcan0") else "ukwialnone0"
    with pytest.raises(BusUnavailableError) as error:
        open_bus(f"socketcan:{channel}")
    message = str(error.value)
    assert f"socketcan:{channel}" in message
    assert "udp_multicast:239.74.163.2" in message and "virtual:NAME" in message


def test_unknown_interface_fails_with_a_clear_message():
    with pytest.raises(BusUnavailableError, match="no-such-interface"):
        open_bus("no-such-interface:x")


def test_no_spec_uses_python_cans_own_configuration(monkeypatch):
    channel = _channel()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    with CanLink(None) as link, can.Bus(interface="virtual", channel=channel) as peer:
        peer.send(can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=True))
        msg = link.recv(2.0)
    assert msg is not None and msg.arbitration_id == 0x10


def test_a_send_that_fails_is_counted_and_the_bus_is_reopened(caplog):
    channel = _channel()
    with CanLink(f"virtual:{channel}", reopen_delay_s=0.0) as link, \
            can.Bus(interface="virtual", channel=channel) as peer:
        link.bus.shutdown()  # the interface goes away under the link
        assert not link.send(can.Message(arbitration_id=1, data=b"a", is_extended_id=True))
        assert link.wait_ready(5.0)
        assert link.send(can.Message(arbitration_id=2, data=b"b", is_extended_id=True))
        received = peer.recv(2.0)
        health = link.health()
    assert received is not None and received.arbitration_id == 2
    assert (health.send_failures, health.reopens, health.frames_sent) == (1, 1, 1)
    assert health.state is BusState.OK and "closed bus" in health.last_error
    warnings = [r.getMessage() for r in caplog.records if r.name == "hal.can_bus"]
    assert any("reopening" in w for w in warnings) and any("reopened" in w for w in warnings)


def test_error_frames_are_counted_and_bus_off_reopens_the_bus():
    channel = _channel()
    with CanLink(f"virtual:{channel}", reopen_delay_s=0.0) as link, \
            can.Bus(interface="virtual", channel=channel) as peer:
        peer.send(can.Message(arbitration_id=0x004, is_error_frame=True, dlc=8))  # controller
        peer.send(can.Message(arbitration_id=0x100, data=b"\x07", is_extended_id=True))
        first = link.recv(2.0)
        peer.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8))
        assert link.recv(0.5) is None
        assert link.wait_ready(5.0)
        peer.send(can.Message(arbitration_id=0x101, data=b"\x08", is_extended_id=True))
        after = link.recv(2.0)
        health = link.health()
    assert first is not None and first.arbitration_id == 0x100
    assert after is not None and after.arbitration_id == 0x101
    assert (health.error_frames, health.bus_off_events, health.reopens) == (2, 1, 1)


def test_a_failing_listener_never_escapes_send_or_recv_and_is_counted(caplog):
    """A CAN log on a full disk: the frame still goes out and comes in, the other listeners
    still hear it, and the failures are counted and logged once."""
    channel = _channel()
    heard: list[tuple[int, bool]] = []

    def full_disk(msg: can.Message, is_rx: bool) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    with CanLink(f"virtual:{channel}") as link, CanLink(f"virtual:{channel}") as peer:
        link.add_listener(full_disk)
        link.add_listener(lambda msg, is_rx: heard.append((msg.arbitration_id, is_rx)))
        assert link.send(can.Message(arbitration_id=0x10, data=b"a", is_extended_id=True))
        assert peer.send(can.Message(arbitration_id=0x20, data=b"b", is_extended_id=True))
        received = link.recv(2.0)
        health = link.health()
    assert received is not None and received.arbitration_id == 0x20
    assert heard == [(0x10, False), (0x20, True)]
    assert (health.frames_sent, health.frames_received, health.listener_errors) == (1, 1, 2)
    assert "No space left on device" in health.last_error
    warnings = [r for r in caplog.records if r.name == "hal.can_bus" and "listener" in r.message]
    assert len(warnings) == 1


class _FullTxQueueBus(can.BusABC):
    """Stands in for an interface whose kernel transmit queue stays full; it reports that the
    ways python-can's interfaces do."""

    def __init__(self, channel: str | None = None, **kwargs: object) -> None:
        super().__init__(channel=channel)
        self.channel_info = "full transmit queue"
        self.reports = itertools.cycle([
            can.CanTimeoutError("transmit queue full"),           # generic
            can.CanOperationError("Transmit buffer full"),        # socketcan
            _operation_error_from(BlockingIOError(errno.EAGAIN, "would block")),  # udp_multicast
        ])

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise next(self.reports)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def _operation_error_from(cause: OSError) -> can.CanOperationError:
    try:
        raise can.CanOperationError("failed to send via socket") from cause
    except can.CanOperationError as exc:
        return exc


def test_a_send_that_would_block_is_counted_and_reopens_only_after_repeats():
    opened: list[_FullTxQueueBus] = []

    def factory(spec: BusSpec) -> can.BusABC:
        opened.append(_FullTxQueueBus(spec.channel))
        return opened[-1]

    with CanLink("stand_in:full", failures_before_reopen=3, reopen_delay_s=0.0,
                 bus_factory=factory) as link:
        frames = Encoder(10).raw_command([100] * 8)
        assert link.send_all(frames) == 0  # stops at the first frame
        assert not link.send(frames[0])
        assert link.health().reopens == 0
        assert not link.send(frames[0])  # third in a row
        assert link.wait_ready(5.0)
        health = link.health()
    assert (health.send_timeouts, health.send_failures, health.reopens, len(opened)) == (
        3, 0, 1, 2)


def test_closed_link_fails_sends_and_returns_nothing():
    link = CanLink(f"virtual:{_channel()}")
    link.close()
    assert not link.send(can.Message(arbitration_id=1, data=b"", is_extended_id=True))
    assert link.recv(0.0) is None
    assert link.health().state is BusState.CLOSED


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log", ".trc"])
def test_can_log_holds_every_frame_sent_and_received_readable_by_logreader(tmp_path, suffix):
    channel = _channel()
    path = tmp_path / f"bus{suffix}"
    with CanLink(f"virtual:{channel}") as link, CanLink(f"virtual:{channel}") as esc:
        log = attach_log(link, path)
        sent = Encoder(10).raw_command([1000, -1000, 5, 6, 7, 8, 9, 10])
        assert link.send_all(sent) == 3
        status = Encoder(20).esc_status(EscStatus(esc_index=0, rpm=321))
        esc.send_all(status)
        received = [link.recv(2.0) for _ in status]
        log.close()
    assert all(m is not None for m in received)
    logged = list(can.LogReader(path))
    assert [(m.arbitration_id, bytes(m.data)) for m in logged] == [
        (m.arbitration_id, bytes(m.data)) for m in [*sent, *status]]
    assert all(m.is_extended_id for m in logged)
    if suffix in (".asc", ".blf", ".trc"):
        assert [m.is_rx for m in logged] == [False] * 3 + [True] * 3
    decoder = Decoder()
    decoded = [r for r in map(decoder.feed, logged) if r is not None]
    assert [r.value for r in decoded][-1] == EscStatus(esc_index=0, rpm=321)


def test_can_log_refuses_a_format_logreader_cannot_read(tmp_path):
    with pytest.raises(CanLogError, match=".asc"):
        CanLog(tmp_path / "bus.txt")


def test_reopen_retries_until_the_bus_can_be_opened_again():
    channel = _channel()
    attempts: list[str] = []

    def factory(spec: BusSpec) -> can.BusABC:
        attempts.append(str(spec))
        if 2 <= len(attempts) <= 3:  # the first two reopen attempts fail
            raise BusUnavailableError("interface is down")
        return open_bus(spec)

    with CanLink(f"virtual:{channel}", reopen_delay_s=0.0, bus_factory=factory) as link:
        link.bus.shutdown()
        assert not link.send(can.Message(arbitration_id=1, data=b"", is_extended_id=True))
        assert link.wait_ready(5.0)
        health = link.health()
    assert (len(attempts), health.reopen_failures, health.reopens) == (4, 2, 1)


def test_can_log_marks_direction_by_who_sent_not_by_the_interfaces_flag(tmp_path):
    path = tmp_path / "bus.log"
    log = CanLog(path)
    # SocketCAN reports frames from another socket on this host (all of vcan0) as is_rx=False
    local_origin = can.Message(timestamp=100.0, arbitration_id=0x10, data=b"\x01",
                               is_extended_id=True, is_rx=False)
    log(local_origin, True)
    log(can.Message(arbitration_id=0x11, data=b"\x02", is_extended_id=True), False)
    log.close()
    logged = list(can.LogReader(path))
    assert [(m.arbitration_id, m.is_rx) for m in logged] == [(0x10, True), (0x11, False)]
    # stamped on the log's one clock (wall, s since the epoch), not the interface's 100.0
    assert 1e9 < logged[0].timestamp <= logged[1].timestamp


class _InterfaceDownBus(VirtualBus):
    """A virtual bus that reports an interface going down as python-can's SocketCAN does
    (recorded on vcan0 in the qemu guest, ``ip link set vcan0 down``): every send fails with
    ``CanOperationError('Failed to transmit: Network is down', error_code=100)`` caused by
    ``OSError(ENETDOWN)``; the first receive after it went down fails the same way, then
    receives wait as usual; once up, the same socket sends and receives again."""

    def __init__(self, channel: str, **kwargs: object) -> None:
        super().__init__(channel=channel, **kwargs)
        self.down = False
        self._receive_error_due = False

    def set_down(self, down: bool) -> None:
        self.down = down
        self._receive_error_due = down

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.down:
            try:
                raise OSError(errno.ENETDOWN, "Network is down")
            except OSError as error:
                raise can.CanOperationError(f"Failed to transmit: {error.strerror}",
                                            error.errno) from error
        super().send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._receive_error_due:
            self._receive_error_due = False
            raise can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN)
        return super()._recv_internal(timeout)


def test_an_interface_going_down_and_up_keeps_the_bus_and_says_so_once(caplog):
    """ENETDOWN on send and receive (``ip link set vcan0 down``): no reopen churn (the socket
    stays good), sends fail and are counted, the state says so (a frame queued before the down
    does not end it), one warning each way; frames flow again on the same socket once the
    interface is up."""
    channel = _channel()
    opened: list[_InterfaceDownBus] = []

    def factory(spec: BusSpec) -> can.BusABC:
        opened.append(_InterfaceDownBus(spec.channel or channel))
        return opened[-1]

    frame = can.Message(arbitration_id=7, data=b"x", is_extended_id=True)
    with CanLink(f"stand_in:{channel}", reopen_delay_s=0.0, bus_factory=factory) as link, \
            can.Bus(interface="virtual", channel=channel) as peer:
        assert link.send(frame) and peer.recv(1.0) is not None
        peer.send(can.Message(arbitration_id=9, data=b"q", is_extended_id=True))  # queued
        opened[0].set_down(True)
        assert [link.send(frame) for _ in range(5)] == [False] * 5
        queued = link.recv(0.5)   # the one receive error absorbed, then the frame from before
        assert link.recv(0.05) is None
        down = link.health()
        opened[0].set_down(False)
        peer.send(can.Message(arbitration_id=8, data=b"y", is_extended_id=True))
        received = link.recv(1.0)
        assert link.send(frame) and peer.recv(1.0) is not None
        up = link.health()
    assert queued is not None and queued.arbitration_id == 9
    assert received is not None and received.arbitration_id == 8
    assert down.state is BusState.NETWORK_DOWN and up.state is BusState.OK
    assert (down.send_failures, down.receive_errors, down.network_down_events) == (5, 1, 1)
    assert (up.reopens, up.frames_sent, len(opened)) == (0, 2, 1)
    warnings = [r.getMessage() for r in caplog.records if r.name == "hal.can_bus"]
    assert len(warnings) == 2, warnings
    assert "is down" in warnings[0] and "up again" in warnings[1]
