"""Hardware-in-the-loop on a real kernel SocketCAN vcan0, inside a qemu guest (issue 13, item 8).

This machine's kernel has no CAN; Debian's has vcan. The guest (``tests/hil/qemu_guest.py``)
chroots into the host's root, so it runs this checkout and its virtual environment. One boot
(a boot and the first imports cost tens of seconds under emulation) runs, one after the other:

1. ``tests/hil/vcan_esc_roundtrip.py``: the autopilot's ESC command sender and telemetry receiver
   on one SocketCAN socket, one simulated DroneCAN ESC per thruster on another, for each frame;
2. ``tests/hil/whole_stack.sh``: the simulator and the autopilot as two processes on
   ``socketcan:vcan0`` in lockstep fly the first 15 m of the paper's first leg; thruster 3's
   ESC goes offline mid-leg (detected, re-allocated, the leg completed); then vcan0 goes down
   and up again with the vehicle holding at the leg's end, and both sides carry on.

The guest's logs (CAN logs of both parts, the processes' logs, the console) are kept as CI
artefacts in ``$UKWIAL_HIL_ARTEFACTS`` (default ``runs/hil/`` in the checkout, ignored by git).

Skipped, with the reason, where no guest can be booted (no qemu, busybox or kernel and no root
apt-get to fetch one); with ``UKWIAL_REQUIRE_HIL=1`` (set by ``.ci/run``) that is a failure.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
import pytest

from hal.vehicle import load_vehicle
from tests.hil.boot_job import FRAMES, LEG_END, wait_for
from tests.hil.boot_job import boot as boot_guest
from tests.hil.qemu_guest import GuestRun, unavailable_reason

REPO = Path(__file__).resolve().parent.parent
ARTEFACTS = Path(os.environ.get("UKWIAL_HIL_ARTEFACTS", REPO / "runs" / "hil"))
"""Where the guest's logs are kept after the run (replaced by each run)."""


@dataclass(frozen=True)
class Boot:
    """What the one guest boot left: its job folder and the run's exit code and output."""

    folder: Path
    run: GuestRun

    @property
    def stack(self) -> Path:
        return self.folder / "whole-stack"

    def failure(self) -> str:
        return f"guest job:\n{self.run.output}\n--- console ---\n{self.run.console}"


@pytest.fixture(scope="module")
def boot(tmp_path_factory: pytest.TempPathFactory) -> Boot:
    reason = unavailable_reason()
    if reason is not None:
        if os.environ.get("UKWIAL_REQUIRE_HIL") == "1":
            pytest.fail(f"UKWIAL_REQUIRE_HIL=1 but no qemu guest can be booted: {reason}")
        pytest.skip(f"no qemu guest for the SocketCAN HIL test: {reason}")
    early = os.environ.get("UKWIAL_HIL_JOB")      # booted in the background (tests/conftest.py)
    if early:
        folder = Path(early)
        run = wait_for(folder)
    else:
        folder = tmp_path_factory.mktemp("hil")
        run = boot_guest(folder)
    shutil.rmtree(ARTEFACTS, ignore_errors=True)
    shutil.copytree(folder, ARTEFACTS)
    return Boot(folder, run)


@pytest.mark.parametrize("frame", FRAMES)
def test_esc_commands_and_telemetry_cross_a_real_socketcan_vcan0(boot: Boot, frame: str) -> None:
    rc = boot.folder / "roundtrip.rc"
    assert rc.exists() and rc.read_text().strip() == "0", \
        f"{(boot.folder / 'roundtrip.txt').read_text()}\n{boot.failure()}"
    report = json.loads((boot.folder / "roundtrip" / f"{frame}.json").read_text())
    vehicle = load_vehicle(frame)
    indices = [str(t.esc_index) for t in vehicle.thrusters]
    expected = report["expected_commands"]
    for thruster in vehicle.thrusters:
        i = str(thruster.esc_index)
        assert report["esc_commands"][i] == expected[thruster.esc_index] != 0
        assert report["commands_received"][i] == report["loops"]
        rpm = round(thruster.rpm_for_command(expected[thruster.esc_index]))
        assert report["reported_rpm"][i] == rpm
        assert report["node_status_counts"][str(thruster.node_id)] >= 1
    # Status at 50 Hz is once per 20 ms step; the stepped scheduler may start a step late
    assert sorted(report["status_counts"]) == sorted(indices)
    assert all(0.95 * report["loops"] <= n <= report["loops"] + 1
               for n in report["status_counts"].values())
    assert report["malformed"] == 0 and report["crc_failures"] == 0
    frames = list(can.LogReader(str(boot.folder / "roundtrip" / f"{frame}-can.log")))
    assert any(not f.is_rx for f in frames) and any(f.is_rx for f in frames)


def _events(boot: Boot) -> list[tuple[float, str]]:
    logs = sorted((boot.stack / "log").glob("*/events.csv"))
    assert logs, f"the autopilot wrote no events.csv\n{boot.failure()}"
    with open(logs[-1], newline="") as handle:
        return [(float(row["time_s"]), row["text"]) for row in csv.DictReader(handle)]


def _first(events: list[tuple[float, str]], prefix: str, after_s: float = -1.0) -> float:
    times = [t for t, text in events if text.startswith(prefix) and t >= after_s]
    assert times, f"no event {prefix!r} after t={after_s} s: {events}"
    return times[0]


def test_the_whole_stack_on_vcan0_flies_the_leg_with_thruster_3_failing(boot: Boot) -> None:
    """Thruster 3's ESC goes offline at 4 s: detected within 0.2 s, re-allocated (the others
    carry the leg), and the leg's end reached."""
    assert (boot.stack / "phases.log").exists(), boot.failure()
    phases = (boot.stack / "phases.log").read_text()
    assert "vcan0 down" in phases, f"{phases}\n{boot.failure()}"
    events = _events(boot)
    failed = _first(events, "Thruster 3 failed")
    assert 4.0 <= failed <= 4.2
    complete = _first(events, "Mission complete", failed)
    assert [t for t, text in events if text.startswith("Thruster") and t < complete] \
        == [t for t, text in events if text.startswith("Thruster 3 failed") and t < complete]
    truth = np.load(boot.stack / "truth.npz")
    t_s, eta = truth["t_s"], truth["eta"]
    at_end = eta[np.searchsorted(t_s, complete)]
    assert math.hypot(at_end[0] - LEG_END[0], at_end[1] - LEG_END[1]) < 1.5
    assert abs(at_end[2] - LEG_END[2]) < 0.5
    # re-allocated: from the failure on the autopilot gives thruster 3 nothing, the other
    # horizontal ones carry the leg
    (loop_csv,) = (boot.stack / "log").glob("*/loop.csv")
    with open(loop_csv, newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if failed < float(r["t_s"]) < complete]
    assert rows
    assert all(float(r["thrust_3"]) == 0.0 for r in rows)
    assert all(any(abs(float(r[f"thrust_{n}"])) > 1.0 for n in (1, 2, 4)) for r in rows)
    frames = list(can.LogReader(str(next((boot.stack / "log").glob("*/can.asc")))))
    assert any(not f.is_rx for f in frames) and any(f.is_rx for f in frames)


def test_both_sides_carry_on_after_vcan0_goes_down_and_up(boot: Boot) -> None:
    """vcan0 down: both processes' CAN links say so once (ENETDOWN on their sockets), and the
    autopilot takes the silence of every ESC at once for the common-mode gap it is, failing no
    thruster (issue 22); up: both links say so, lockstep goes on, the telemetry is back, thruster
    3 is still failed and the vehicle holds at the leg's end on the other five."""
    phases = (boot.stack / "phases.log").read_text()
    assert "recovered" in phases and "status 0" in phases, f"{phases}\n{boot.failure()}"
    events = _events(boot)
    complete = _first(events, "Mission complete")
    lost = _first(events, "ESC telemetry lost on all thrusters", complete)
    last_back = _first(events, "ESC telemetry back after", lost)
    thrusters = [text for _, text in events if text.startswith("Thruster")]
    assert thrusters and all(text.startswith("Thruster 3 failed") for text in thrusters), events
    for name in ("autopilot", "simulator"):
        log = (boot.stack / f"{name}.log").read_text()
        assert len(re.findall(r"network interface is down", log)) == 1, log[-3000:]
        assert len(re.findall(r"network interface is up again", log)) == 1, log[-3000:]
        assert "Traceback" not in log, log[-3000:]
    stats = re.search(r"ran [\d.]+ s simulated in [\d.]+ s wall \((\d+) frames, (\d+) answered, "
                      r"(\d+) unanswered", (boot.stack / "simulator.log").read_text())
    assert stats is not None
    frames, answered, unanswered = map(int, stats.groups())
    assert unanswered >= 1 and answered + unanswered == frames
    truth = np.load(boot.stack / "truth.npz")
    t_s, eta = truth["t_s"], truth["eta"]
    assert t_s[-1] > last_back + 1.0   # it held on the thrusters for a while after the gap
    assert math.hypot(eta[-1, 0] - LEG_END[0], eta[-1, 1] - LEG_END[1]) < 2.0
    assert abs(eta[-1, 2] - LEG_END[2]) < 0.5
    assert np.any(truth["command"][t_s > last_back][:, [0, 1, 3]] != 0)
