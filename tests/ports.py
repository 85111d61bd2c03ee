"""Free loopback ports for tests that run beside other test runs on the same machine: the one
finder the scenario runner uses (``mission.runner.free_port``), for UDP and TCP."""

from __future__ import annotations

import socket

from mission.runner import free_port


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    return free_port(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing is bound to right now."""
    return free_port(socket.SOCK_STREAM)
