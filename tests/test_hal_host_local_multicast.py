"""The default multi-process CAN bus stays on this host: nothing goes out on another interface.

A namespace stands in for a machine on a LAN: ``lo`` up (no multicast route, no multicast flag,
as on a normal host) and a veth pair whose other end is in a second namespace, with the default
route through it, so python-can's own ``udp_multicast`` would leave by the veth. The veth's
transmit counter tells whether anything left.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
import uuid
from collections.abc import Iterator

import can
import pytest

from hal.can_bus import BusSpecError, CanLink
from hal.host_local_multicast import HostLocalUdpMulticastBus
from tests.ports import free_udp_port

SO_DETACH_FILTER = 27
"""Linux's SO_DETACH_FILTER (asm-generic/socket.h)."""


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=30, check=False)


def _unavailable(reason: str) -> None:
    if os.environ.get("UKWIAL_REQUIRE_NETNS") == "1":
        pytest.fail(f"UKWIAL_REQUIRE_NETNS=1 but {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def lan_host() -> Iterator[str]:
    """A namespace like a host on a LAN (default route out of veth ``lan0``); yields its name."""
    if os.geteuid() != 0:
        _unavailable("the LAN test needs root to create network namespaces")
    tag = uuid.uuid4().hex[:6]
    host, peer = f"ukwial-lan-{tag}", f"ukwial-peer-{tag}"
    steps = [
        ("ip", "netns", "add", host), ("ip", "netns", "add", peer),
        ("ip", "link", "add", f"lan{tag}", "type", "veth", "peer", "name", f"peer{tag}"),
        ("ip", "link", "set", f"lan{tag}", "netns", host, "name", "lan0"),
        ("ip", "link", "set", f"peer{tag}", "netns", peer, "name", "peer0"),
        ("ip", "netns", "exec", host, "sysctl", "-qw", "net.ipv6.conf.all.disable_ipv6=1"),
        ("ip", "netns", "exec", host, "sysctl", "-qw", "net.ipv6.conf.default.disable_ipv6=1"),
        ("ip", "-n", host, "link", "set", "lo", "up"),
        ("ip", "-n", host, "addr", "add", "10.77.0.1/24", "dev", "lan0"),
        ("ip", "-n", host, "link", "set", "lan0", "up"),
        ("ip", "-n", host, "route", "add", "default", "via", "10.77.0.2"),
        ("ip", "-n", peer, "link", "set", "peer0", "up"),
    ]
    try:
        for step in steps:
            result = _run(*step)
            if result.returncode != 0:
                _unavailable(f"cannot set up the LAN namespace ({' '.join(step)}): "
                             f"{result.stderr.strip()}")
        yield host
    finally:
        _run("ip", "netns", "delete", host)
        _run("ip", "netns", "delete", peer)


def _lan_tx_packets(host: str) -> int:
    shown = _run("ip", "-n", host, "-s", "-j", "link", "show", "lan0")
    return int(json.loads(shown.stdout)[0]["stats64"]["tx"]["packets"])


_EXCHANGE = textwrap.dedent("""
    import sys, can
    from hal.can_bus import CanLink
    sender, receiver = CanLink(sys.argv[1]), CanLink(sys.argv[1])
    got = 0
    for i in range(50):
        sender.send(can.Message(arbitration_id=0x1000 + i, data=bytes([i]), is_extended_id=True))
        got += receiver.recv(1.0) is not None
    print(sender.spec, type(sender.bus).__name__, got)
""")


def _exchange_in(host: str, spec: str) -> tuple[str, int]:
    """Send 50 frames on ``spec`` inside ``host``; (what the process printed, packets on lan0)."""
    before = _lan_tx_packets(host)
    result = _run("ip", "netns", "exec", host, sys.executable, "-c", _EXCHANGE, spec)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip(), _lan_tx_packets(host) - before


def test_default_bus_sends_nothing_on_the_lan(lan_host: str) -> None:
    printed, left = _exchange_in(lan_host, "auto")
    assert printed == "udp_multicast:239.74.163.2 HostLocalUdpMulticastBus 50"
    assert left == 0


def test_leaving_the_host_is_explicit_and_then_visible_on_the_lan(lan_host: str) -> None:
    printed, left = _exchange_in(lan_host, "udp_multicast:239.74.163.2,leave_host=true")
    assert printed.startswith("udp_multicast:239.74.163.2,leave_host=True UdpMulticastBus")
    assert left >= 50


def test_host_local_bus_round_trip_without_a_multicast_route() -> None:
    spec = f"udp_multicast:239.74.163.2,port={free_udp_port()}"
    with CanLink(spec) as a, CanLink(spec) as b:
        assert isinstance(a.bus, HostLocalUdpMulticastBus)
        a.send(can.Message(arbitration_id=0x155, data=b"\x01\x02", is_extended_id=True))
        msg = b.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x155 and bytes(msg.data) == b"\x01\x02"


def _frame(can_id: int) -> can.Message:
    return can.Message(arbitration_id=can_id, data=can_id.to_bytes(2, "big"), is_extended_id=True)


@pytest.mark.parametrize("kernel_filter", [True, False])
def test_a_bus_never_hears_its_own_frames_and_hears_everyone_else(kernel_filter: bool) -> None:
    spec = f"udp_multicast:239.74.163.2,port={free_udp_port()}"
    with CanLink(spec) as a, CanLink(spec) as b:
        group = a.bus._multicast
        assert group.kernel_filter  # the kernel drops a bus's own datagrams (a socket filter)
        if not kernel_filter:  # as where the kernel refuses the filter: the receive skips them
            group._socket.setsockopt(socket.SOL_SOCKET, SO_DETACH_FILTER, 0)
            group._filter_code = None
        for can_id in range(0x100, 0x105):
            assert a.send(_frame(can_id))
        assert b.send(_frame(0x200))
        # a's five frames, looped back to a, come before b's: one non-blocking receive passes
        # over them and returns b's
        first = a.recv(0.0)
        assert first is not None and first.arbitration_id == 0x200
        assert a.recv(0.0) is None
        heard_by_b = [m.arbitration_id for m in iter(lambda: b.recv(0.0), None)]
        assert heard_by_b == list(range(0x100, 0x105))
        assert group.own_datagrams == (0 if kernel_filter else 5)
        assert a.health().frames_received == 1 and a.health().receive_errors == 0


def test_runs_on_different_ports_do_not_hear_each_other() -> None:
    with CanLink(f"udp_multicast:239.74.163.2,port={free_udp_port()}") as a, \
            CanLink(f"udp_multicast:239.74.163.2,port={free_udp_port()}") as b:
        a.send(can.Message(arbitration_id=0x155, data=b"\x01", is_extended_id=True))
        assert b.recv(0.2) is None


@pytest.mark.parametrize(("spec", "message"), [
    ("udp_multicast:239.74.163.2,hop_limit=1", "hop_limit applies only with leave_host=true"),
    ("udp_multicast:239.74.163.2,leave_host=maybe", "leave_host must be true or false"),
    ("udp_multicast:239.74.163.2,port=99999", "port 99999 must be an integer 1..65535"),
])
def test_bad_multicast_options_are_refused_with_the_reason(spec: str, message: str) -> None:
    with pytest.raises(BusSpecError, match=message):
        CanLink(spec)
