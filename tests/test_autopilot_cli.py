"""The autopilot's command line: one-line errors, and ``python -m sim_bridge --lockstep`` with
``python -m autopilot --lockstep`` as two processes (their default links: CAN ``auto`` →
udp_multicast inside the test's network namespace, sensor link on 127.0.0.1:14560) holding
depth, every frame answered, a clean stop on SIGTERM / SIGINT with the run's logs written."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.truth import load_truth

ROOT = Path(__file__).resolve().parents[1]


def _env(tmp_path: Path) -> dict[str, str]:
    """The environment of a child: our tree first, parameters and state under ``tmp_path``."""
    return {**os.environ, "PYTHONPATH": str(ROOT), "XDG_STATE_HOME": str(tmp_path / "state")}


@pytest.mark.parametrize("argv, message", [
    (["--vehicle", "nope"], "no such vehicle"),
    (["--origin", "91,0"], "not a latitude,longitude"),
    (["--mode", "ACRO"], "mode 'ACRO'"),
    (["--set", "WPNAV_SPEED=0"], "WPNAV_SPEED: value 0 is outside 5..500"),
    (["--set", "NO_SUCH=1"], "unknown parameter 'NO_SUCH'"),
    (["--mission", "/nonexistent.waypoints"], "nonexistent"),
    (["--sensor-link", "udpin:127.0.0.1:99999"], "sensor link"),
    (["--priority", "100"], "--priority"),
    (["--frobnicate"], "unrecognized arguments"),
])
def test_bad_options_are_one_line_and_exit_2(tmp_path: Path, argv: list[str],
                                             message: str) -> None:
    result = subprocess.run([sys.executable, "-m", "autopilot", "--can", "virtual:cli", *argv],
                            capture_output=True, text=True, env=_env(tmp_path), timeout=60,
                            cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ukwial-autopilot: ") and message in lines[0]


def _read_until(process: subprocess.Popen[str], text: str, timeout_s: float = 60.0) -> str:
    """The child's stderr up to and including the line containing ``text``."""
    assert process.stderr is not None
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = process.stderr.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return "".join(lines)
    raise AssertionError(f"{text!r} never came: {''.join(lines)}")


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT])
def test_two_processes_in_lockstep_hold_depth_and_stop_cleanly(
        tmp_path: Path, netns_command, stop_signal: int) -> None:
    env = _env(tmp_path)
    autopilot = subprocess.Popen(
        netns_command(sys.executable, "-m", "autopilot", "--lockstep", "--mode", "ALT_HOLD",
                      "--arm", "--set", "FS_PILOT_INPUT=0", "--log-dir", str(tmp_path / "logs")),
        stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        sim = subprocess.run(
            netns_command(sys.executable, "-m", "sim_bridge", "--lockstep", "--loop-rate", "100",
                          "--answer-timeout", "10", "--start", "10,10,5,0", "--duration", "8",
                          "--truth", str(tmp_path / "truth.npz")),
            capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
        assert sim.returncode == 0, sim.stderr
        assert "800 frames, 800 answered, 0 unanswered" in sim.stderr
        time.sleep(0.5)
        autopilot.send_signal(stop_signal)
        _, err = autopilot.communicate(timeout=30)
    finally:
        if autopilot.poll() is None:
            autopilot.kill()
    assert autopilot.returncode == 0, err
    first = err.splitlines()[0]
    for part in ("ukwial on udp_multicast:239.74.163.2", "sensors udpin:127.0.0.1:14560",
                 "lockstep clock", "GCS udpout:127.0.0.1:14550"):
        assert part in first
    truth = load_truth(tmp_path / "truth.npz")
    held = truth["t_s"] > 3.0
    assert np.max(np.abs(truth["eta"][held, 2] - truth["eta"][held, 2][0])) <= 0.3
    (run,) = (tmp_path / "logs").iterdir()
    assert (run / "can.asc").stat().st_size > 0 and (run / "loop.csv").stat().st_size > 0
    events = (run / "events.csv").read_text()
    assert "Armed" in events and "Disarmed" in events               # neutral on the way out
    assert any(p.suffix == ".tlog" for p in run.iterdir())


def test_two_processes_on_the_wall_clock_hold_depth(tmp_path: Path, netns_command) -> None:
    env = _env(tmp_path)
    autopilot = subprocess.Popen(
        netns_command(sys.executable, "-m", "autopilot", "--mode", "ALT_HOLD", "--arm",
                      "--set", "FS_PILOT_INPUT=0"),
        stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        started = _read_until(autopilot, "loop scheduling: ")  # running before the plant starts
        sim = subprocess.run(
            netns_command(sys.executable, "-m", "sim_bridge", "--start", "10,10,5,0",
                          "--duration", "8", "--truth", str(tmp_path / "truth.npz")),
            capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
        assert sim.returncode == 0, sim.stderr
        policy = os.sched_getscheduler(autopilot.pid)  # `ip netns exec` execs the autopilot
        autopilot.send_signal(signal.SIGTERM)
        _, rest = autopilot.communicate(timeout=30)
        err = started + rest
    finally:
        if autopilot.poll() is None:
            autopilot.kill()
    assert autopilot.returncode == 0, err
    assert "wall clock" in err.splitlines()[0]
    # the loop runs as ArduPilot's Linux HAL runs its main loop (the test runs as root)
    assert "loop scheduling: SCHED_FIFO priority 12, memory locked" in err
    assert policy & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
    assert "scheduling: SCHED_FIFO priority 12, memory locked" in sim.stderr  # and the plant
    truth = load_truth(tmp_path / "truth.npz")
    held = truth["t_s"] > 4.0
    depth = truth["eta"][held, 2]
    assert np.max(np.abs(depth - depth[0])) <= 0.3
    assert np.max(np.abs(truth["command"][held])) > 0         # the autopilot was driving it
