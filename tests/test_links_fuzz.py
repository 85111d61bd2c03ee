"""MAVLink fuzz into the real vehicle loop's ground-station endpoint (one process, lockstep with
the real simulator, real UDP): the vehicle armed in POSHOLD with a stored mission takes thousands
of broken and invalid datagrams (tests/mavlink_fuzz.py) and changes nothing — mode, arming,
mission (in memory and on disk), parameters (in memory and on disk) — keeps its position,
raises nothing, and counts every refused datagram in SYS_STATUS as pymavlink's own parser says
it must. The two-process wall-clock version with the loop rate is test_reliability_fuzz.py."""

from __future__ import annotations

import math
import socket
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from autopilot.links.stage import MISSION_FILE, build_links
from hal.geodesy import DEFAULT_ORIGIN
from hal.mavlink import mavlink2
from mission.files import load_mission_file, shipped_mission_path
from mission.store import MissionStore
from tests.closed_loop import ClosedLoop
from tests.mavlink_fuzz import BROKEN_KINDS, KINDS, Datagram, Fuzzer, refusals
from tests.ports import free_udp_port

PAPER = shipped_mission_path("paper-track-local.waypoints")


class FuzzRig:
    """The closed loop with its links on a udpin endpoint, a fuzzer's socket sending to it."""

    def __init__(self, tmp_path: Path) -> None:
        self.loop = ClosedLoop(tmp_path, loop_rate_hz=50.0)
        self.port = free_udp_port()
        self.state = tmp_path / "state"
        vehicle = self.loop.vehicle
        vehicle.links = self.stage = build_links(
            vehicle, [f"udpin:127.0.0.1:{self.port}"], self.loop.clock,
            origin=DEFAULT_ORIGIN, state_dir=self.state, log_dir=None,
            unix_time_s=time.time)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.replies = mavlink2.MAVLink(None)
        self.replies.robust_parsing = True
        self.sys_status: list[Any] = []

    def send(self, datagram: Datagram) -> None:
        self.sock.sendto(datagram.data, ("127.0.0.1", self.port))

    def read_replies(self) -> None:
        """Keep the SYS_STATUS the vehicle sends back to the fuzzer (it is a client too)."""
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            for msg in self.replies.parse_buffer(data) or ():
                if msg.get_type() == "SYS_STATUS":
                    self.sys_status.append(msg)

    def close(self) -> None:
        self.sock.close()
        self.loop.close()


@pytest.fixture
def rig(tmp_path: Path) -> Any:
    r = FuzzRig(tmp_path)
    yield r
    r.close()


def _hold(rig: FuzzRig) -> tuple[float, float, float]:
    v = rig.loop.vehicle
    v.params.set("WPNAV_SPEED", 40.0)  # a parameter file to watch
    rig.loop.settle()
    mission = load_mission_file(PAPER)
    MissionStore(rig.state / MISSION_FILE).save(mission)
    rig.stage.stations.missions.mission = mission  # as a completed upload leaves it
    assert v.commands.load_mission(mission).accepted
    assert v.commands.set_mode("POSHOLD").accepted and v.commands.arm().accepted
    rig.loop.run_until(rig.loop.clock.now_s() + 2.0)
    e = v.snapshot.estimate
    return e.north_m, e.east_m, e.depth_m


def test_fuzz_changes_nothing_raises_nothing_and_is_counted(rig: FuzzRig) -> None:
    v = rig.loop.vehicle
    north, east, depth = _hold(rig)
    mission_file = (rig.state / MISSION_FILE).read_bytes()
    params_file = Path(v.params.path).read_bytes()
    params = {name: v.params[name] for name in v.params.names()}
    mission = v.commands.auto.mission
    before = rig.stage.stations.link_errors()
    fuzz = list(Fuzzer(1, param_names=tuple(params)).datagrams(4000))
    expected = [refusals(d.data) for d in fuzz]
    worst = 0.0
    for start in range(0, len(fuzz), 10):
        for datagram in fuzz[start:start + 10]:
            rig.send(datagram)
        time.sleep(0.0005)
        assert v.step()
        c = v.commands
        assert (c.mode.name, c.armed, c.auto.mission) == ("POSHOLD", True, mission)
        e = v.snapshot.estimate
        worst = max(worst, math.dist((e.north_m, e.east_m, e.depth_m), (north, east, depth)))
        rig.read_replies()
    rig.loop.run_until(rig.loop.clock.now_s() + 1.0, lambda _: rig.read_replies())

    assert worst < 1.0
    assert {name: v.params[name] for name in v.params.names()} == params
    assert Path(v.params.path).read_bytes() == params_file
    assert (rig.state / MISSION_FILE).read_bytes() == mission_file
    assert not (rig.state / "signing.key").exists()
    after = rig.stage.stations.link_errors()
    bad, unknown = (sum(e[i] for e in expected) for i in (0, 1))
    assert (after.bad - before.bad, after.unknown - before.unknown) == (bad, unknown)
    assert after.signature == 0
    assert bad > len(fuzz) * len(BROKEN_KINDS) / len(KINDS) * 0.6   # most broken ones are bad
    status = rig.sys_status[-1]
    assert status.errors_comm == after.refused and status.errors_count1 == after.bad
    assert status.errors_count3 == after.unknown
    assert status.drop_rate_comm == round(10000 * after.refused / (after.refused
                                                                   + after.received))
    kinds = Counter(d.kind for d in fuzz)
    print(f"fuzz in process: {len(fuzz)} datagrams ({dict(kinds)}); refused {bad} bad + "
          f"{unknown} unknown, as pymavlink's parser says (SYS_STATUS errors_comm "
          f"{status.errors_comm}, drop_rate_comm {status.drop_rate_comm / 100:.1f} %); "
          f"position within {worst:.2f} m; mode, arming, mission, parameters unchanged")
