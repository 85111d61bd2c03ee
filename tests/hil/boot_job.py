"""The SocketCAN HIL test's one guest boot, as a job that can run beside the rest of the suite.

    python -m tests.hil.boot_job FOLDER

One boot of the qemu guest (``tests/hil/qemu_guest.py``) runs, one after the other, the HAL
round trip for each frame (``vcan_esc_roundtrip.py``) and the whole stack on ``vcan0``
(``whole_stack.sh``), then writes ``FOLDER/done.json``: the guest's return code, the job's output
and the console. Under emulation the boot takes minutes of which the guest spends much waiting;
``make test`` therefore starts this job in the background when the session starts
(``tests/conftest.py``, ``UKWIAL_HIL_EARLY=1``), so those minutes overlap the other tests instead
of holding one pytest worker, and ``tests/test_hil_socketcan.py`` waits for ``done.json``.
Run alone (no ``UKWIAL_HIL_JOB``) the test module calls :func:`boot` itself.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
import traceback
from pathlib import Path

from hal.mavlink import mavlink2
from mission.files import save_wpl
from mission.items import Mission, MissionItem
from tests.hil.qemu_guest import GuestImage, GuestRun, run_in_guest

REPO = Path(__file__).resolve().parent.parent.parent
HIL = Path(__file__).parent
FRAMES = ("ukwial", "bluerov2_heavy")
LEG_END = (10.0, 25.0, 5.0)
"""North, east, down (m) of the leg's end: 15 m along the paper's first leg from its start."""
GUEST_TIMEOUT_S = 1200.0
"""Longest the guest may run (s); the script's own waits end well before (whole_stack.sh)."""
DONE = "done.json"


def _leg_mission(path: Path) -> None:
    def waypoint(north: float, east: float, heading_deg: float) -> MissionItem:
        return MissionItem(command=mavlink2.MAV_CMD_NAV_WAYPOINT,
                           frame=mavlink2.MAV_FRAME_LOCAL_NED, param2=1.0,
                           param4=heading_deg, x=north, y=east, z=5.0)
    save_wpl(path, Mission((waypoint(0, 0, 0), waypoint(10, 10, 90),
                            waypoint(LEG_END[0], LEG_END[1], 90))))


def boot(folder: Path) -> GuestRun:
    """Boot the guest once for both parts of the HIL test, with ``folder`` as its job folder;
    also written to ``folder/done.json``."""
    image = GuestImage.prepare()
    # the guest's root is read-only: compile our modules here, or every process in the guest
    # compiles them again under emulation (seconds each)
    subprocess.run([sys.executable, "-m", "compileall", "-q", "hal", "autopilot", "sim_bridge",
                    "mission"], cwd=REPO, check=True, capture_output=True)
    folder.mkdir(parents=True, exist_ok=True)
    _leg_mission(folder / "leg.waypoints")
    py = shlex.quote(sys.executable)
    script = (f"cd {shlex.quote(str(REPO))}\n"
              f"PYTHONDONTWRITEBYTECODE=1 {py} {shlex.quote(str(HIL / 'vcan_esc_roundtrip.py'))}"
              f" {folder}/roundtrip {' '.join(FRAMES)} > {folder}/roundtrip.txt 2>&1\n"
              f"echo $? > {folder}/roundtrip.rc\n"
              f"PYTHONDONTWRITEBYTECODE=1 sh {shlex.quote(str(HIL / 'whole_stack.sh'))} {py} "
              f"{folder}/leg.waypoints {folder}/whole-stack\n")
    run = run_in_guest(image, script, folder, timeout_s=GUEST_TIMEOUT_S)
    (folder / "console.txt").write_text(run.console)
    _write_done(folder, run)
    return run


def _write_done(folder: Path, run: GuestRun) -> None:
    partial = folder / (DONE + ".partial")
    partial.write_text(json.dumps({"returncode": run.returncode, "output": run.output,
                                   "console": run.console}))
    partial.rename(folder / DONE)


def wait_for(folder: Path, timeout_s: float = GUEST_TIMEOUT_S + 300.0) -> GuestRun:
    """The run a background :func:`boot` in ``folder`` left, once ``done.json`` is there (a
    boot that failed before the guest ran leaves its traceback as the output, code −1).

    Raises RuntimeError when it is not there within ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    done = folder / DONE
    while not done.exists():
        if time.monotonic() > deadline:
            raise RuntimeError(f"the background HIL boot in {folder} left no {DONE} in "
                               f"{timeout_s:.0f} s")
        time.sleep(1.0)
    data = json.loads(done.read_text())
    return GuestRun(returncode=data["returncode"], output=data["output"],
                    console=data["console"])


def main() -> None:
    """``python -m tests.hil.boot_job FOLDER``: :func:`boot`, and ``done.json`` whatever
    happens (a failure before the guest ran: its traceback, code −1)."""
    folder = Path(sys.argv[1])
    try:
        boot(folder)
    except Exception:
        _write_done(folder, GuestRun(returncode=-1, output=traceback.format_exc(), console=""))
        raise


if __name__ == "__main__":
    main()
