"""A new user's first scenario run (issue 23): ``python -m mission run`` as a subprocess, a short
mission flown by the real simulator and autopilot in lockstep; what it leaves must be whole."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hal.mavlink import mavutil
from tests.test_mission_runner import _short_scenario


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The run folder of one short run and what the runner printed on stderr (its bar)."""
    folder = tmp_path_factory.mktemp("new-user-run")
    scenario = _short_scenario(folder)
    done = subprocess.run([sys.executable, "-m", "mission", "run", str(scenario),
                           "--out", str(folder / "run")], capture_output=True, text=True,
                          timeout=300, cwd=folder)
    assert done.returncode == 0, done.stderr[-3000:]
    return folder / "run", done.stderr


def test_the_progress_bar_ends_at_100_percent_of_what_was_run(
        short_run: tuple[Path, str]) -> None:
    run, stderr = short_run
    frames = [f for f in stderr.replace("\r", "\n").splitlines() if "sim s" in f]
    last = frames[-1]
    assert "100%|" in last, frames
    seconds = json.loads((run / "results.json").read_text())["sim_duration_s"]
    done, total = last.split("| ", 1)[1].split(" sim s")[0].split("/")
    assert done == total and float(total) < 150.0 and float(total) >= seconds - 1.0, last
    assert ", wp 2/2]" in last and "] ," not in last  # no stray leading comma


def test_ground_tlog_holds_the_ground_stations_traffic(short_run: tuple[Path, str]) -> None:
    run, _ = short_run
    log = mavutil.mavlink_connection(str(run / "ground.tlog"))
    kinds: dict[str, int] = {}
    while (msg := log.recv_match()) is not None:
        kinds[msg.get_type()] = kinds.get(msg.get_type(), 0) + 1
    log.close()
    for sent in ("MISSION_COUNT", "MISSION_ITEM_INT", "COMMAND_LONG", "MANUAL_CONTROL"):
        assert kinds.get(sent), (sent, kinds)
    for received in ("MISSION_ACK", "COMMAND_ACK", "MISSION_ITEM_REACHED", "STATUSTEXT",
                     "GLOBAL_POSITION_INT"):
        assert kinds.get(received), (received, kinds)


def test_an_auto_run_has_no_pilot_input_failsafe(short_run: tuple[Path, str]) -> None:
    """Neither in what the ground station heard (results.json) nor in what the vehicle said
    (its events.csv); the neutral sticks reached the vehicle well within FS_PILOT_TIMEOUT (3 s)
    of its own (simulated) time, from arming to the end."""
    run, _ = short_run
    texts = [e["text"] for e in json.loads((run / "results.json").read_text())["events"]]
    assert "Mission complete" in texts
    (events_csv,) = run.glob("*/events.csv")
    said = [row["text"] for row in csv.DictReader(events_csv.open(encoding="utf-8"))]
    assert "Armed" in said
    for heard in (texts, said):
        assert not [t for t in heard if "ilot input" in t or "manual control" in t], heard
    log = mavutil.mavlink_connection(str(run / "ground.tlog"))
    vehicle_s, sticks_s = 0.0, []
    while (msg := log.recv_match()) is not None:
        if msg.get_type() == "MANUAL_CONTROL":
            sticks_s.append(vehicle_s)
        elif getattr(msg, "time_boot_ms", None) is not None:
            vehicle_s = msg.time_boot_ms / 1000.0
    log.close()
    gaps = [b - a for a, b in zip(sticks_s, [*sticks_s[1:], vehicle_s], strict=True)]
    assert sticks_s and sticks_s[0] < 1.0 and max(gaps) < 1.0, max(gaps)


def test_one_simulator_on_its_bus_is_no_node_id_conflict(short_run: tuple[Path, str]) -> None:
    """The run's own udp_multicast bus loops every frame back to its sender: neither end takes
    its own frames, or one node's NodeStatus, for a second node with its id."""
    run, _ = short_run
    texts = [e["text"] for e in json.loads((run / "results.json").read_text())["events"]]
    assert not [t for t in texts if t.startswith("CAN node")], texts
    assert "another node on the bus" not in (run / "simulator.log").read_text()


def _glob(pattern: str, cwd: Path) -> list[str]:
    """What the shell makes of ``pattern`` in ``cwd`` (sorted; a trailing / keeps folders)."""
    matches = sorted(str(p.relative_to(cwd)) for p in cwd.glob(pattern.rstrip("/")))
    if pattern.endswith("/"):
        matches = [m + "/" for m in matches if (cwd / m).is_dir()]
    return matches


def _demo_layout(short_run: tuple[Path, str], tmp_path: Path) -> Path:
    """A ``runs/`` as ``make demo`` and the README leave it: ``runs/demo/`` with a run folder
    beside ``demo.json`` and ``demo.md``, and the run's own loop-log folder under ``runs/``."""
    run, _ = short_run
    runs = tmp_path / "runs"
    shutil.copytree(run, runs / "demo" / "short")
    (runs / "demo" / "demo.json").write_text("[]\n")
    (runs / "demo" / "demo.md").write_text("| run |\n")
    loop_dir = next(p.parent for p in run.glob("*/loop.csv"))
    shutil.copytree(loop_dir, runs / loop_dir.name)
    return runs


def test_compare_over_the_demo_folder_skips_its_table_files(
        short_run: tuple[Path, str], tmp_path: Path) -> None:
    _demo_layout(short_run, tmp_path)
    done = subprocess.run([sys.executable, "-m", "mission", "compare",
                           *_glob("runs/demo/*", tmp_path)],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert [line for line in done.stdout.splitlines() if line.startswith("| short |")]
    assert done.stderr.splitlines() == [
        "ukwial-mission compare: skipped runs/demo/demo.json: a file, not a run folder",
        "ukwial-mission compare: skipped runs/demo/demo.md: a file, not a run folder"]
    none = subprocess.run([sys.executable, "-m", "mission", "compare", "runs/demo/demo.json"],
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert none.returncode == 1
    assert none.stderr.splitlines()[-1] == ("ukwial-mission compare: no finished run folder "
                                            "(with results.json) among the 1 argument(s)")


def test_plot_log_over_a_runs_glob_skips_the_demo_folder(
        short_run: tuple[Path, str], tmp_path: Path) -> None:
    runs = _demo_layout(short_run, tmp_path)
    done = subprocess.run([sys.executable, "-m", "autopilot.plot_log",
                           *_glob("runs/*/", tmp_path)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stderr.splitlines() == ["python -m autopilot.plot_log: skipped runs/demo: no "
                                        "loop.csv (not a run folder of --log-dir)"]
    (drawn,) = done.stdout.splitlines()
    assert (tmp_path / drawn).stat().st_size > 10_000 and drawn.startswith("runs/2")
    assert not (runs / "demo" / "loop.png").exists()
    none = subprocess.run([sys.executable, "-m", "autopilot.plot_log", "runs/demo/"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert none.returncode == 2
    assert none.stderr.splitlines()[-1] == ("python -m autopilot.plot_log: error: no run folder "
                                            "among 1 argument(s)")


def test_the_readme_lockstep_pair_with_one_duration_both_stop_every_frame_answered(
        tmp_path: Path) -> None:
    from hal.can_bus import DEFAULT_MULTICAST_GROUP
    from mission.tools.runner import free_port
    sensor_port = free_port()
    can = f"udp_multicast:{DEFAULT_MULTICAST_GROUP},port={free_port()}"
    simulator = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge", "--lockstep", "--scenario", "paper_section5",
         "--duration", "2", "--truth", "run.npz", "--can", can,
         "--sensor-link", f"udpout:127.0.0.1:{sensor_port}"],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        autopilot = subprocess.run(
            [sys.executable, "-m", "autopilot", "--lockstep", "--mode", "AUTO", "--arm",
             "--log-dir", "runs/lockstep", "--duration", "2", "--can", can,
             "--sensor-link", f"udpin:127.0.0.1:{sensor_port}",
             "--gcs", f"udpout:127.0.0.1:{free_port()}", "--params", "p.parm",
             "--mission", str(Path(__file__).parent.parent / "mission" / "missions"
                              / "paper-track-local.waypoints")],
            cwd=tmp_path, capture_output=True, text=True, timeout=120)
        _, simulator_log = simulator.communicate(timeout=60)
    finally:
        if simulator.poll() is None:
            simulator.kill()
            simulator.wait()
    assert autopilot.returncode == 0, autopilot.stderr[-2000:]
    assert simulator.returncode == 0, simulator_log[-2000:]
    assert "(800 frames, 800 answered, 0 unanswered" in simulator_log
    assert list((tmp_path / "runs" / "lockstep").glob("*/loop.csv"))
