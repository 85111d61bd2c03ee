"""Free loopback ports for tests that run beside other test runs on the same machine: the one
finder the scenario runner uses (``mission.tools.runner.free_port``), for UDP and TCP; and what the
kernel dropped for a UDP socket on one of them."""

from __future__ import annotations

import socket
from pathlib import Path

from mission.tools.runner import free_port


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    return free_port(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing is bound to right now."""
    return free_port(socket.SOCK_STREAM)


def udp_drops(port: int) -> int:
    """Datagrams the kernel dropped for the socket bound to 127.0.0.1:``port`` (its receive
    buffer full: the process did not read for a while), from ``/proc/net/udp``."""
    local = f"0100007F:{port:04X}"
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[1] == local:
            return int(fields[-1])
    raise AssertionError(f"no UDP socket on 127.0.0.1:{port}")
