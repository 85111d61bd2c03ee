"""Hardware-in-the-loop: the HAL on a real kernel SocketCAN vcan0, inside a qemu guest.

This machine's kernel has no CAN; Debian's has vcan. The guest (``tests/hil/qemu_guest.py``)
chroots into the host's root, so it runs this checkout and its virtual environment, creates
vcan0 and runs ``tests/hil/vcan_esc_roundtrip.py``: the autopilot's ESC command sender and
telemetry receiver on one SocketCAN socket, one simulated DroneCAN ESC per thruster on another.

Skipped, with the reason, where no guest can be booted (no qemu, busybox or kernel and no root
apt-get to fetch one); with ``UKWIAL_REQUIRE_HIL=1`` (set by ``.ci/run``) that is a failure.
"""

import json
import os
import shlex
import sys
from pathlib import Path

import can
import pytest

from hal.vehicle import load_vehicle

sys.path.insert(0, str(Path(__file__).parent))
from hil.qemu_guest import GuestImage, run_in_guest, unavailable_reason  # noqa: E402

ROUNDTRIP = Path(__file__).parent / "hil" / "vcan_esc_roundtrip.py"


@pytest.fixture(scope="module")
def guest_image() -> GuestImage:
    reason = unavailable_reason()
    if reason is not None:
        if os.environ.get("UKWIAL_REQUIRE_HIL") == "1":
            pytest.fail(f"UKWIAL_REQUIRE_HIL=1 but no qemu guest can be booted: {reason}")
        pytest.skip(f"no qemu guest for the SocketCAN HIL test: {reason}")
    return GuestImage.prepare()


@pytest.mark.parametrize("frame", ["ukwial", "bluerov2_heavy"])
def test_esc_commands_and_telemetry_cross_a_real_socketcan_vcan0(guest_image, frame, tmp_path):
    script = (f"PYTHONDONTWRITEBYTECODE=1 {shlex.quote(sys.executable)} "
              f"{shlex.quote(str(ROUNDTRIP))} {frame} can.log > report.json\n")
    run = run_in_guest(guest_image, script, tmp_path, timeout_s=400)
    assert run.returncode == 0, f"guest job failed:\n{run.output}\n--- console ---\n{run.console}"
    report = json.loads((tmp_path / "report.json").read_text())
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
    frames = list(can.LogReader(str(tmp_path / "can.log")))
    assert any(not f.is_rx for f in frames) and any(f.is_rx for f in frames)
