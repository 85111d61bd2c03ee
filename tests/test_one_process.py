"""One-process runs (issue 27 item 3): the simulator and the autopilot in one process on
python-can's ``virtual`` bus and an in-memory MAVLink sensor link (``hal.mavlink_memory``),
wired by ``mission.tools.one_process`` through the set-up both command lines run.

The same lockstep run in one process and as two processes (``python -m sim_bridge`` and
``python -m autopilot``, real subprocesses on the host-local multicast CAN bus and UDP) writes
the same truth file to the bit; a scenario run with the runner's ground station (whose commands
land at wall-clock moments, so no two runs are alike to the bit, in one process or two) scores
as two processes do."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hal.mavlink import open_connection
from hal.mavlink_memory import MemoryLink, is_memory_url
from mission.tools.one_process import run_together
from mission.tools.runner import RunError, RunOptions, free_port, run_scenario
from mission.tools.scenario import load_scenario
from tests.test_mission_runner import _short_scenario

REPO = Path(__file__).resolve().parent.parent
MISSION = str(REPO / "mission" / "missions" / "paper-track-local.waypoints")
SIM_S = 40.0


def test_an_in_memory_link_carries_whole_packets_to_every_other_end_in_order() -> None:
    assert is_memory_url("memory:run-1") and not is_memory_url("memory:")
    sender = open_connection("memory:t-order", source_system=1, source_component=191)
    first, second = MemoryLink("t-order"), MemoryLink("t-order")
    assert isinstance(sender, MemoryLink)
    for k in range(3):
        sender.mav.named_value_float_send(k, b"LEAK", float(k))
    for end in (first, second):
        got = [end.recv_msg() for _ in range(3)]
        assert [m.time_boot_ms for m in got] == [0, 1, 2]
        assert {(m.get_srcSystem(), m.get_srcComponent()) for m in got} == {(1, 191)}
        assert end.recv_msg() is None
    assert sender.recv_msg() is None                   # an end does not hear itself
    later = threading.Timer(0.05, lambda: first.mav.heartbeat_send(6, 8, 0, 0, 0))
    later.start()
    assert sender.select(5.0) and sender.recv_msg().get_type() == "HEARTBEAT"
    later.join()
    assert not sender.select(0.01)
    for end in (first, second):
        end.close()
    sender.mav.heartbeat_send(6, 8, 0, 0, 0)           # nobody left: dropped, counted
    assert sender.dropped == 1
    sender.close()


def test_the_autopilots_memory_transport_moves_whole_packets_and_counts_drops() -> None:
    from autopilot.links.transport import MemoryTransport, open_transport
    from hal.timing import WallClock
    vehicle = open_transport("memory:t-transport", WallClock())
    assert isinstance(vehicle, MemoryTransport)
    vehicle.send(b"nobody")                             # no ground station yet: dropped
    assert vehicle.counters.send_drops == 1 and vehicle.counters.packets_out == 0
    ground = open_connection("memory:t-transport", source_system=255, source_component=190)
    ground.mav.heartbeat_send(6, 8, 0, 0, 0)
    ground.mav.heartbeat_send(6, 8, 0, 0, 0)
    chunks = vehicle.receive()
    assert len(chunks) == 1 and vehicle.counters.packets_in == 1 and vehicle.receive() == []
    vehicle.send(chunks[0][1])
    assert [ground.recv_msg().get_type() for _ in range(2)] == ["HEARTBEAT", "HEARTBEAT"]
    vehicle.close()
    ground.close()


def _sides(folder: Path, can: str, sensor_out: str, sensor_in: str) -> tuple[list[str], ...]:
    """The options of a GCS-less lockstep run: the paper's track in its current, thruster 3
    dead mid-leg, 100 Hz frames (the scenario runs' rate), AUTO and armed by the autopilot's
    own options (simulated time, no ground station)."""
    folder.mkdir()
    simulator = ["--lockstep", "--can", can, "--sensor-link", sensor_out,
                 "--scenario", "paper_section5", "--seed", "1", "--loop-rate", "100",
                 "--fault", "3:dead@25", "--duration", f"{SIM_S:g}",
                 "--truth", str(folder / "truth.npz")]
    autopilot = ["--lockstep", "--can", can, "--sensor-link", sensor_in, "--mission", MISSION,
                 "--mode", "AUTO", "--arm", "--set", "FS_PILOT_INPUT=0",
                 "--params", str(folder / "params.parm"), "--log-dir", str(folder),
                 "--gcs", f"udpout:127.0.0.1:{free_port()}", "--duration", f"{SIM_S:g}"]
    return simulator, autopilot


def _two_processes(folder: Path) -> Path:
    """The run as ``python -m autopilot`` and ``python -m sim_bridge``; the autopilot is
    started first and listening before the simulator sends frame 0, so frame 0 goes out once
    (a copy re-sent to a slow starter would be an extra iteration of the autopilot's)."""
    port = free_port()
    simulator, autopilot = _sides(folder, f"udp_multicast:239.74.163.2,port={free_port()}",
                                  f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}")
    log = folder / "autopilot.log"
    with open(log, "wb") as out:
        vehicle = subprocess.Popen([sys.executable, "-m", "autopilot", *autopilot], stderr=out)
    try:
        deadline = time.monotonic() + 120.0
        while "lockstep clock" not in log.read_text() and vehicle.poll() is None:
            assert time.monotonic() < deadline, "the autopilot did not start"
            time.sleep(0.1)
        sim = subprocess.run([sys.executable, "-m", "sim_bridge", *simulator],
                             capture_output=True, text=True, timeout=600)
        vehicle.wait(timeout=60)
    finally:
        vehicle.kill()
    assert sim.returncode == 0 and vehicle.returncode == 0, sim.stderr
    assert "re-sending frame 0" not in sim.stderr, "frame 0 went out twice: not comparable"
    assert f"({round(SIM_S * 100)} frames, {round(SIM_S * 100)} answered, 0 unanswered" \
        in sim.stderr, sim.stderr
    return folder / "truth.npz"


def test_one_process_and_two_processes_write_the_same_truth_file_to_the_bit(
        tmp_path: Path) -> None:
    name = f"test-{tmp_path.name}"
    simulator, autopilot = _sides(tmp_path / "one", f"virtual:{name}", f"memory:{name}",
                                  f"memory:{name}")
    assert run_together(simulator, autopilot, threading.Event()) == 0
    two = _two_processes(tmp_path / "two")
    one, other = np.load(tmp_path / "one" / "truth.npz"), np.load(two)
    assert one.files == other.files and len(one["t_s"]) == round(SIM_S * 400)
    for key in one.files:
        floats = one[key].dtype.kind == "f"
        assert one[key].dtype == other[key].dtype, key
        assert np.array_equal(one[key], other[key], equal_nan=floats), key
    assert np.count_nonzero(one["thrust_n"]) and np.all(abs(one["rpm"][-100:, 2]) < 1.0)  # 3 dead
    assert (tmp_path / "one" / "truth.npz").read_bytes() == two.read_bytes()


def test_a_one_process_scenario_run_scores_as_two_processes_do(tmp_path: Path) -> None:
    scenario = load_scenario(_short_scenario(tmp_path, fault="3:dead:5.0"))
    runs = {one: run_scenario(scenario, RunOptions(out_dir=tmp_path / f"one-{one}",
                                                   progress=False, one_process=one))
            for one in (True, False)}
    one, two = runs[True], runs[False]
    assert one["mission_complete"] and two["mission_complete"] and "failure" not in one
    assert one["can"].startswith("CAN bus virtual:") and "one process" in one["can"]
    assert one["items_reached"] == two["items_reached"] == [1, 2]
    assert one["rms_cross_track_m"] == pytest.approx(two["rms_cross_track_m"], abs=0.02)
    assert one["sim_duration_s"] == pytest.approx(two["sim_duration_s"], abs=1.0)
    assert one["faults"][0]["detected_at_s"] == pytest.approx(two["faults"][0]["detected_at_s"],
                                                              abs=0.05)
    assert one["faults"][0]["reason"].startswith("Thruster 3 failed")
    out = tmp_path / "one-True"
    for name in ("truth.npz", "tracking.png", "summary.md", "ground.tlog", "results.json"):
        assert (out / name).is_file(), name
    assert list(out.rglob("can.asc")) and list(out.rglob("loop.csv"))
    assert "stopped at t=" in (out / "autopilot.log").read_text()
    simulator_log = (out / "simulator.log").read_text()
    assert re.search(r"\d+ answered, 0 unanswered", simulator_log), simulator_log
    assert not [t for t in threading.enumerate() if t.name.startswith("one-process")]


def test_a_one_process_run_that_cannot_start_says_why(tmp_path: Path) -> None:
    scenario = load_scenario(_short_scenario(tmp_path, extra="[params]\nNO_SUCH_PARAM = 1\n"))
    with pytest.raises(RunError, match="NO_SUCH_PARAM"):
        run_scenario(scenario, RunOptions(out_dir=tmp_path / "run", progress=False,
                                          one_process=True))
    assert not [t for t in threading.enumerate() if t.name.startswith("one-process")]
    with pytest.raises(RunError, match="lockstep"):
        run_scenario(scenario, RunOptions(out_dir=tmp_path / "rt", realtime=True,
                                          one_process=True))


def test_mission_run_one_process_from_the_command_line(tmp_path: Path) -> None:
    path = _short_scenario(tmp_path)
    done = subprocess.run([sys.executable, "-m", "mission", "run", str(path), "--one-process",
                           "--out", str(tmp_path / "run")], capture_output=True, text=True,
                          timeout=600, cwd=REPO)
    assert done.returncode == 0, done.stderr
    assert "control 127.0.0.1" not in done.stdout       # the simulator's line is logged only
    assert "virtual:" in (tmp_path / "run" / "results.json").read_text()
