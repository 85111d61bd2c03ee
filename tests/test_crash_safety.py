"""Crash safety (issue 13, item 3): the autopilot killed with SIGKILL at random moments of mission
uploads and parameter saves; every file it keeps still loads and holds the old content or the
new, and the next start is clean.

The vehicle process is the real one (``autopilot.__main__.main`` in a process of its own, forked
from :class:`tests.crash_rig.ForkServer` so a kill costs no interpreter start) on the wall clock
with no simulator: the ground-station protocols and the stores need none. A pymavlink ground
station (``mission.tools.ground.VehicleLink``) on its ``tcpin`` port uploads missions and sets
parameters, one after the other; at a random one of its sends it waits a random 0…15 ms and
kills the vehicle, so the kill falls before, during or after the vehicle's save. The save takes
well under a millisecond and comes just before the vehicle's answer, so half the kills (once an
operation of the kind has been answered) are aimed at it: after the operation's last send, a
random 30…100 % of the time the last one of its kind took to be answered. After each kill:

- ``params.parm`` loads with no problem and holds the values before the operation under way or
  after it, every one (the ground station's own record says which values those are);
- ``mission.json`` loads and is the mission before the upload under way or the uploaded one;
- the killed run's logs still read: its tlog with pymavlink, ``loop.csv`` and ``events.csv``;
- the next start is clean: no temporary file of an interrupted save is left, no warning but the
  one saying it removed one, the ground station downloads the stored mission and reads the
  stored parameters back, and the run gets a log folder of its own.

The last start of each campaign is ``python -m autopilot`` itself, stopped with SIGTERM (exit 0).
``make test`` runs 10 kills; ``make reliability`` 100 (``-m long``), and prints the figures.
"""

from __future__ import annotations

import csv
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import pytest

from autopilot.build import all_parameters
from autopilot.loop_log import read_loop_log
from autopilot.params import ParamRegistry
from hal.mavlink import mavlink2, mavutil
from mission.items import Mission, MissionItem
from mission.store import MissionStore
from mission.tools.ground import VehicleLink
from tests.crash_rig import ROOT, ForkServer
from tests.ports import free_tcp_port, free_udp_port

LOCAL = mavlink2.MAV_FRAME_LOCAL_NED
WAYPOINT = mavlink2.MAV_CMD_NAV_WAYPOINT
NAMES = ("WPNAV_SPEED", "PILOT_SPEED_UP", "WP_RADIUS")
"""The parameters the ground station sets, in turn (values exact in float32)."""
KILL_DELAY_S = 0.015
"""Longest wait after the chosen send before the kill: a loop period, the save and the answer."""
LEFTOVER_NOTICE = "left by a save that was interrupted"


class Killed(Exception):
    """The vehicle was killed in the middle of the ground station's operation."""


def mission_for(k: int) -> Mission:
    """Upload number ``k``: home and 2…6 waypoints that differ from every other upload's."""
    home = MissionItem(WAYPOINT, LOCAL)
    waypoints = tuple(MissionItem(WAYPOINT, LOCAL, param2=1.0, x=float(k % 97 + j),
                                  y=float(2 * j), z=float(1 + j % 3))
                      for j in range(2 + k % 5))
    return Mission((home, *waypoints))


def param_for(k: int) -> tuple[str, float]:
    """Parameter set number ``k``: a name of :data:`NAMES` and a value in its range."""
    name = NAMES[k % len(NAMES)]
    step = k // len(NAMES)
    return name, (0.5 + (step % 70) * 0.25 if name == "WP_RADIUS" else 10.0 + step % 400)


@dataclass
class Stored:
    """What the vehicle's files should hold: the parameters set and the mission uploaded."""

    params: dict[str, float] = field(default_factory=dict)
    mission: Mission = field(default_factory=Mission)

    def changed(self) -> dict[str, float]:
        """The parameter file's content (values that differ from the defaults)."""
        defaults = {p.name: float(p.default) for p in all_parameters()}
        return {n: v for n, v in sorted(self.params.items()) if v != defaults[n]}


@dataclass
class Figures:
    """Where the kills fell: outcome → count (``old``: before the operation took effect,
    ``new``: after, ``mid-save``: a save's temporary file left behind) and kills by operation."""

    outcomes: Counter[str] = field(default_factory=Counter)
    operations: Counter[str] = field(default_factory=Counter)
    starts: int = 0


def _wait_listening(port: int, pid: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as probe:
            if probe.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.01)
    raise AssertionError(f"autopilot {pid} never listened on tcp port {port}")


class Campaign:
    """One state folder, started and killed again and again (see the module doc)."""

    def __init__(self, tmp_path: Path, seed: int) -> None:
        self.folder = tmp_path
        self.state = tmp_path / "state"
        self.logs = tmp_path / "log"
        self.rng = random.Random(seed)
        self.stored = Stored()
        self.k = 0
        self.figures = Figures()
        self.gcs_port = free_tcp_port()
        self.sensor_port = free_udp_port()
        self.answer_s: dict[str, float] = {}
        """Per kind of operation, the time (s) from its last send to its answer, the last time."""

    def argv(self, start: int) -> list[str]:
        return ["--vehicle", "ukwial", "--can", f"virtual:crash-{start}",
                "--sensor-link", f"udpin:127.0.0.1:{self.sensor_port}",
                "--params", str(self.state / "params.parm"), "--log-dir", str(self.logs),
                "--gcs", f"tcpin:127.0.0.1:{self.gcs_port}"]

    # --- one start
    def connect(self, pid: int) -> VehicleLink:
        """A ground station on the vehicle's port once it listens (its first answer, not its
        1 Hz heartbeat, says it is up: the checks of the start begin at once)."""
        _wait_listening(self.gcs_port, pid)
        return VehicleLink(f"tcp:127.0.0.1:{self.gcs_port}", timeout_s=5.0)

    def check_clean_start(self, link: VehicleLink, log: Path, start: int) -> None:
        """No leftover, no warning but the leftover notice, the stored state served back, a
        log folder of its own."""
        leftovers = sorted(p.name for p in self.state.glob(".*.tmp"))
        assert leftovers == [], f"start {start}: leftovers of a save still there: {leftovers}"
        complaints = [line for line in log.read_text().splitlines()
                      if ("WARNING" in line or "ERROR" in line or "Traceback" in line)
                      and LEFTOVER_NOTICE not in line]
        assert complaints == [], f"start {start}: {complaints}"
        for name, value in self.stored.params.items():
            assert link.param_get(name) == value, f"start {start}: {name}"
        if self.stored.mission.items:
            assert link.download().items[1:] == self.stored.mission.items[1:], \
                f"start {start}: the stored mission is not the one flown"
        assert len(list(self.logs.iterdir())) == start + 1, "a run wrote into another's logs"

    def run_until_killed(self, link: VehicleLink, pid: int) -> tuple[str, Stored, Stored]:
        """Operations until the kill; returns the operation killed and the stored state before
        and after it."""
        whole = self.rng.randrange(3)
        done = 0
        while True:
            k, self.k = self.k, self.k + 1
            doomed = done == whole
            after = Stored(dict(self.stored.params), self.stored.mission)
            if k % 4 == 0:
                kind, after.mission = "mission upload", mission_for(k)
                sends = 1 + len(after.mission.items)
            else:
                kind = "parameter set"
                name, value = param_for(k)
                after.params[name] = value
                sends = 1
            if doomed and kind in self.answer_s and self.rng.random() < 0.5:
                self._arm_kill(link, pid, sends - 1,
                               self.rng.uniform(0.3, 1.0) * self.answer_s[kind])
            elif doomed:
                self._arm_kill(link, pid, self.rng.randrange(sends),
                               self.rng.uniform(0.0, KILL_DELAY_S))
            else:
                last_send = self._time_sends(link)
            try:
                if kind == "mission upload":
                    link.upload(after.mission)
                else:
                    link.param_set(name, value)
            except Killed:
                return kind, self.stored, after
            assert not doomed, "the kill never came"
            self.answer_s[kind] = time.perf_counter() - last_send[0]
            self.stored = after
            done += 1

    @staticmethod
    def _time_sends(link: VehicleLink) -> list[float]:
        """A box that holds the time (``time.perf_counter``) of the link's latest send."""
        box = [time.perf_counter()]

        def on_send(msg: Any) -> None:
            box[0] = time.perf_counter()

        link.conn.mav.set_send_callback(on_send)
        return box

    def _arm_kill(self, link: VehicleLink, pid: int, at_send: int, delay_s: float) -> None:
        sent = 0

        def on_send(msg: Any) -> None:
            nonlocal sent
            sent += 1
            if sent == at_send + 1:
                time.sleep(delay_s)
                os.kill(pid, signal.SIGKILL)
                raise Killed

        link.conn.mav.set_send_callback(on_send)

    def check_after_kill(self, kind: str, before: Stored, after: Stored, start: int) -> None:
        """Every file loads and holds the state before or after the killed operation."""
        where = f"kill {start} ({kind})"
        mid_save = any(self.state.glob(".*.tmp"))
        registry = ParamRegistry(all_parameters(), self.state / "params.parm")
        assert registry.load() == [], where
        values = registry.changed()
        assert values in (before.changed(), after.changed()), where
        mission = MissionStore(self.state / "mission.json").load()
        assert mission in (before.mission, after.mission), where
        took = after if values == after.changed() and mission == after.mission else before
        self.stored = took
        self.figures.outcomes["mid-save" if mid_save else "new" if took is after else "old"] += 1
        self.figures.operations[kind] += 1
        self.check_killed_logs(where)

    def check_killed_logs(self, where: str) -> None:
        run = sorted(self.logs.iterdir())[-1]
        for tlog in run.glob("*.tlog"):
            reader = mavutil.mavlink_connection(str(tlog))
            kinds = set()
            while (msg := reader.recv_match()) is not None:
                kinds.add(msg.get_type())
            reader.close()
            assert "HEARTBEAT" in kinds, f"{where}: {tlog} lost its packets"
        rows = read_loop_log(run)
        assert rows.size >= 1 and all(math.isfinite(t) for t in rows["t_s"].ravel()), where
        with open(run / "events.csv", newline="", encoding="utf-8") as handle:
            assert next(csv.reader(handle)) == ["time_s", "severity", "text"], where
        assert all(isinstance(frame, can.Message) for frame in can.ASCReader(run / "can.asc"))

    # --- the campaign
    def run(self, kills: int, *, real_last_start: bool = False) -> Figures:
        """``kills`` starts, each killed; then one more start, checked clean and stopped with
        SIGTERM (exit 0): forked too, or (``real_last_start``) ``python -m autopilot`` itself."""
        server = ForkServer()
        try:
            for start in range(kills):
                log = self.folder / f"start-{start}.log"
                pid = server.start(self.argv(start), log)
                self.figures.starts += 1
                link = self.connect(pid)
                try:
                    self.check_clean_start(link, log, start)
                    kind, before, after = self.run_until_killed(link, pid)
                finally:
                    link.close()
                assert server.wait(pid) == -signal.SIGKILL
                self.check_after_kill(kind, before, after, start)
            log = self.folder / "last.log"
            if not real_last_start:
                pid = server.start(self.argv(kills), log)
                self.last_start(pid, log, kills, server.wait)
        finally:
            server.close()
        if real_last_start:
            with open(log, "w") as out:
                proc = subprocess.Popen([sys.executable, "-m", "autopilot", *self.argv(kills)],
                                        stdout=out, stderr=subprocess.STDOUT, cwd=ROOT,
                                        env={**os.environ, "PYTHONPATH": str(ROOT)})
            try:
                self.last_start(proc.pid, log, kills, lambda _: proc.wait(timeout=30))
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        return self.figures

    def last_start(self, pid: int, log: Path, start: int, wait: Callable[[int], int]) -> None:
        """The start after the last kill: clean, and it stops with exit 0 on SIGTERM."""
        self.figures.starts += 1
        link = self.connect(pid)
        try:
            self.check_clean_start(link, log, start)
        finally:
            link.close()
        os.kill(pid, signal.SIGTERM)
        assert wait(pid) == 0, log.read_text()


def _report(figures: Figures, kills: int, say: Callable[[str], None]) -> None:
    say(f"crash safety: {kills} kills, {figures.starts} starts; outcomes "
        f"{dict(sorted(figures.outcomes.items()))}; operations killed "
        f"{dict(sorted(figures.operations.items()))}")


def test_ten_kills_during_uploads_and_saves_leave_whole_files_and_clean_starts(
        tmp_path: Path) -> None:
    figures = Campaign(tmp_path, seed=13).run(10)
    _report(figures, 10, print)
    assert sum(figures.outcomes.values()) == 10


@pytest.mark.long
def test_a_hundred_kills_during_uploads_and_saves_leave_whole_files_and_clean_starts(
        tmp_path: Path) -> None:
    figures = Campaign(tmp_path, seed=1300).run(100, real_last_start=True)
    _report(figures, 100, print)
    assert sum(figures.outcomes.values()) == 100
    # the kills reached every moment of a save: before it, inside it and after it
    assert set(figures.outcomes) == {"old", "mid-save", "new"}


@pytest.mark.parametrize("name, content, message", [
    ("mission.json", '{"format": "ukwial-mission", "version": 1, "items": [{"comm',
     "not JSON"),
    ("signing.key", "00ff\n", "signing key has 2 bytes"),
])
def test_a_state_file_spoilt_by_hand_stops_the_start_with_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, content: str,
        message: str) -> None:
    from autopilot.__main__ import main
    state = tmp_path / "state"
    state.mkdir()
    (state / name).write_text(content)
    code = main(["--can", "virtual:spoilt", "--sensor-link",
                 f"udpin:127.0.0.1:{free_udp_port()}", "--params", str(state / "params.parm"),
                 "--gcs", f"udpout:127.0.0.1:{free_udp_port()}"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and message in lines[-1] and lines[-1].startswith("ukwial-autopilot: ")
    assert (state / name).read_text() == content          # left as found, for a person to see


def test_remove_leftovers_takes_only_the_temporary_files_of_that_file(tmp_path: Path) -> None:
    from hal.atomic_file import remove_leftovers, write_atomically
    write_atomically(tmp_path / "params.parm", b"A 1\n")
    leftovers = [tmp_path / ".params.parm.k2j4x.tmp", tmp_path / ".params.parm.0q9z1.tmp"]
    others = [tmp_path / ".mission.json.a1b2c.tmp", tmp_path / "params.parm.tmp",
              tmp_path / ".params.parmX.abcde.tmp"]
    for path in leftovers + others:
        path.write_bytes(b"half")
    assert sorted(remove_leftovers(tmp_path / "params.parm")) == sorted(leftovers)
    assert all(p.exists() for p in others) and not any(p.exists() for p in leftovers)
    assert (tmp_path / "params.parm").read_bytes() == b"A 1\n"
    assert remove_leftovers(tmp_path / "missing" / "params.parm") == []
