"""Shared test fixtures: a network namespace for multi-process CAN tests, and virtual link pairs.

Multicast traffic of the tests stays inside a namespace the test run creates and removes:
``lo`` up with multicast on and the route ``224.0.0.0/4 dev lo``, so python-can's
``udp_multicast`` bus on the IPv4 group 239.74.163.2 works there and nowhere else.

Use::

    def test_something(netns_command):
        subprocess.run(netns_command(sys.executable, "-c", "..."))

``can_netns`` yields the namespace name; ``netns_command(*argv)`` builds the argv that runs a
command inside it. Without root (or without ``ip``/netns support) the tests using them are
skipped with the reason; with ``UKWIAL_REQUIRE_NETNS=1`` in the environment (for CI) that is a
failure instead.

With ``UKWIAL_HIL_EARLY=1`` (``make test``) the session starts the SocketCAN HIL test's qemu
guest in the background first thing (``tests/hil/boot_job.py``; ``UKWIAL_HIL_JOB`` names its
folder for the workers), so its minutes under emulation overlap the rest of the suite.
"""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import uuid
from collections.abc import Callable, Iterator

import pytest

from hal.can_bus import CanLink
from tests.hil.qemu_guest import unavailable_reason as hil_unavailable

_HIL_JOB = pytest.StashKey[subprocess.Popen[bytes]]()
_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_SETUP = (
    ("ip", "link", "set", "lo", "up"),
    ("ip", "link", "set", "lo", "multicast", "on"),
    ("ip", "route", "add", "224.0.0.0/4", "dev", "lo"),
)


def _run(argv: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, timeout=20, check=False)


def _unavailable(reason: str) -> None:
    if os.environ.get("UKWIAL_REQUIRE_NETNS") == "1":
        pytest.fail(f"UKWIAL_REQUIRE_NETNS=1 but {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def can_netns() -> Iterator[str]:
    """Name of a fresh network namespace with multicast on ``lo`` (removed after the session)."""
    if os.geteuid() != 0:
        _unavailable("multi-process CAN tests need root to create a network namespace "
                     "(ip netns add); run as root, as CI does")
    if shutil.which("ip") is None:
        _unavailable("multi-process CAN tests need the 'ip' tool (iproute2) to create a "
                     "network namespace")
    name = f"ukwial-test-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    created = _run(["ip", "netns", "add", name])
    if created.returncode != 0:
        _unavailable(f"cannot create a network namespace: {created.stderr.strip()}")
    try:
        for step in _SETUP:
            result = _run(["ip", "netns", "exec", name, *step])
            if result.returncode != 0:
                _unavailable(f"cannot set up network namespace {name} ({' '.join(step)}): "
                             f"{result.stderr.strip()}")
        yield name
    finally:
        _run(["ip", "netns", "delete", name])


@pytest.fixture(scope="session")
def netns_command(can_netns: str) -> Callable[..., list[str]]:
    """A function turning a command's argv into the argv that runs it inside ``can_netns``."""

    def command(*argv: str) -> list[str]:
        return ["ip", "netns", "exec", can_netns, *argv]

    return command


@pytest.fixture(autouse=True)
def _normal_scheduling_after_each_test() -> Iterator[None]:
    """A test that ran a program's entry point in this process without ``--priority 0`` would
    leave the test run under SCHED_FIFO (``hal.realtime``), starving the machine: fail it."""
    yield
    if hasattr(os, "sched_getscheduler"):
        assert os.sched_getscheduler(0) == os.SCHED_OTHER, (
            "this test left the test process under real-time scheduling: call main() with "
            "--priority 0 in-process")


_virtual_channels = itertools.count()


@pytest.fixture
def virtual_link_pair() -> Iterator[tuple[CanLink, CanLink]]:
    """Two links on one fresh python-can ``virtual`` bus: (autopilot side, ESC side)."""
    channel = f"virtual:pair-{next(_virtual_channels)}"
    autopilot, escs = CanLink(channel), CanLink(channel)
    yield autopilot, escs
    autopilot.close()
    escs.close()


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session: pytest.Session) -> None:
    """Start the HIL guest's boot in the background (``UKWIAL_HIL_EARLY=1``, not in a worker,
    where a guest can be had): before pytest-xdist starts its workers, which inherit
    ``UKWIAL_HIL_JOB``."""
    if (os.environ.get("UKWIAL_HIL_EARLY") != "1" or hasattr(session.config, "workerinput")
            or "UKWIAL_HIL_JOB" in os.environ or hil_unavailable() is not None):
        return
    folder = tempfile.mkdtemp(prefix="ukwial-hil-")
    with open(os.path.join(folder, "job.log"), "wb") as log:
        session.config.stash[_HIL_JOB] = subprocess.Popen(
            [sys.executable, "-m", "tests.hil.boot_job", folder], cwd=_REPO, stdout=log,
            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    os.environ["UKWIAL_HIL_JOB"] = folder


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Stop a background HIL boot the session did not wait for (a run cut short: its qemu
    too, one process group) and remove its folder (the test kept a copy, ``runs/hil/``)."""
    job = session.config.stash.get(_HIL_JOB, None)
    if job is None:
        return
    if job.poll() is None:
        os.killpg(job.pid, signal.SIGTERM)
        job.wait(timeout=30)
    shutil.rmtree(os.environ.pop("UKWIAL_HIL_JOB"), ignore_errors=True)


@pytest.fixture
def listener() -> Iterator[socket.socket]:
    """A non-blocking UDP socket on a free 127.0.0.1 port: a link's far end (the autopilot's
    sensor link) or a place nothing should reach."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        yield sock
