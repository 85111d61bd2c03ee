"""Lockstep over real links: UDP sensor link, python-can buses, a trivial controller answering.

In one process (``virtual`` CAN, threads) and as separate processes (``udp_multicast`` inside the
test network namespace): two runs with one seed give byte-identical truth files; a missing answer
is treated as ESCs treat it.
"""

from __future__ import annotations

import itertools
import logging
import subprocess
import sys
import time

import numpy as np
import pytest

from hal.can_bus import CanLink
from hal.vehicle import load_vehicle
from sim_bridge.current import SeaCurrent
from sim_bridge.drivers import LockstepDriver
from sim_bridge.esc_bus import EscBus
from sim_bridge.faults import parse_fault
from sim_bridge.sensor_link import SensorSender
from sim_bridge.simulator import Simulator, SimulatorConfig
from sim_bridge.trivial_controller import TrivialController, surge_and_turn
from sim_bridge.truth import load_truth
from tests.ports import free_udp_port

UKWIAL = load_vehicle("ukwial")
_channels = itertools.count()




class AnswersUntil(TrivialController):
    """A trivial controller that stops answering frames stamped at or after ``limit_us``."""

    limit_us = 250_000

    def poll(self, timeout_s: float = 0.1) -> bool:
        msg = self.connection.recv_match(type="HIL_SENSOR", blocking=True, timeout=timeout_s)
        if msg is None or msg.time_usec >= self.limit_us:
            return False
        self.sender.send_commands(list(self.pattern(msg.time_usec)), armed=True)
        self.answered += 1
        return True


class SlowToStart(TrivialController):
    """Takes 0.35 s over its first answer (starting up), so it finds several copies of frame 0
    queued behind it (the simulator re-sends it every answer timeout, 0.1 s here), and 0.05 s
    over each of the next three (a cold start): an answer to a copy would come after the
    simulator has sent frame 1 and be taken for frame 1's."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        quick, answers = self.pattern, itertools.count()

        def slow(time_usec: int):
            time.sleep((0.35, 0.05, 0.05, 0.05)[k] if (k := next(answers)) < 4 else 0.0)
            return quick(time_usec)

        self.pattern = slow


def _run_in_process(tmp_path, name: str, *, seed: int, duration_s: float = 2.0,
                    controller_class=TrivialController, loop_rate_hz: float = 400.0,
                    answer_timeout_s: float = 2.0, startup_timeout_s: float = 10.0,
                    esc_timeout_s: float = 0.5):
    channel = f"virtual:sim-lockstep-{next(_channels)}"
    port = free_udp_port()
    controller = controller_class(UKWIAL, CanLink(channel), f"udpin:127.0.0.1:{port}")
    controller.start()
    config = SimulatorConfig(
        seed=seed, eta0=(10.0, 10.0, 5.0, 0.0, 0.0, 0.0), loop_rate_hz=loop_rate_hz,
        current=SeaCurrent.constant(0.3, 135.0), faults=(parse_fault("3:dead@1.0"),))
    sim = Simulator(UKWIAL, config)
    link = CanLink(channel)
    sensors = SensorSender(f"udpout:127.0.0.1:{port}")
    try:
        driver = LockstepDriver(sim, EscBus(sim, link, timeout_s=esc_timeout_s), sensors,
                                answer_timeout_s=answer_timeout_s,
                                startup_timeout_s=startup_timeout_s)
        stats = driver.run(duration_s)
    finally:
        controller.stop()
        controller.sender.link.close()
        sensors.close()
        link.close()
    assert sim.truth is not None
    return sim.truth.save(tmp_path / f"{name}.npz"), stats


def test_two_lockstep_runs_with_one_seed_give_identical_truth_files(tmp_path):
    first, stats = _run_in_process(tmp_path, "first", seed=7)
    second, _ = _run_in_process(tmp_path, "second", seed=7)
    assert stats.frames == stats.answered == 800 and stats.missed == 0
    assert first.read_bytes() == second.read_bytes()
    truth = load_truth(first)
    assert truth["t_s"][-1] == pytest.approx(2.0)
    assert len(truth["t_s"]) == 800
    assert list(truth["fault_events"]) == ["3:dead@1"]
    assert truth["meta"]["seed"] == 7
    assert truth["meta"]["current_segments"] == [[0.0, 0.3, 135.0]]
    assert np.all(truth["thrust_n"][truth["t_s"] > 1.0, 2] == 0.0)
    assert np.any(truth["command"][:, 0] != 0)  # the controller's commands drove the plant


def test_another_seed_gives_other_sensor_noise_but_the_same_commands_path(tmp_path):
    first, _ = _run_in_process(tmp_path, "a", seed=1, duration_s=0.5)
    second, _ = _run_in_process(tmp_path, "b", seed=2, duration_s=0.5)
    # the trivial controller ignores the sensor values, so the physics is identical
    a, b = load_truth(first), load_truth(second)
    np.testing.assert_array_equal(a["eta"], b["eta"])
    assert a["meta"]["seed"] != b["meta"]["seed"]


def test_unanswered_frames_keep_the_last_command_until_the_esc_timeout_then_stop(
        tmp_path, caplog):
    caplog.set_level(logging.WARNING, logger="sim_bridge")
    path, stats = _run_in_process(tmp_path, "missing", seed=1, duration_s=0.4,
                                  controller_class=AnswersUntil, loop_rate_hz=100.0,
                                  answer_timeout_s=0.1, esc_timeout_s=0.05)
    assert stats.answered == 25 and stats.missed == 15
    truth = load_truth(path)
    t, command = truth["t_s"], truth["command"]
    last = command[t <= 0.25][-1]
    assert np.any(last != 0)
    held = (t > 0.25) & (t <= 0.25 + 0.05)
    assert np.all(command[held] == last)  # ESC timeout 0.05 s of simulated time
    assert np.all(command[t > 0.25 + 0.05 + 0.011] == 0)
    assert "no RawCommand within 0.100 s after the sensors of t=0.2500 s" in caplog.text


def test_copies_of_the_first_frame_found_queued_are_answered_once(tmp_path):
    """The simulator re-sends frame 0 until it is answered; a slow starter answers the first
    copy and not the others, so every frame's answer is its own (one answer taken for the next
    frame's would put the run a frame off: commands one frame late)."""
    path, stats = _run_in_process(tmp_path, "slow", seed=1, duration_s=0.1,
                                  controller_class=SlowToStart, loop_rate_hz=100.0,
                                  answer_timeout_s=0.1)
    assert stats.missed == 0 and stats.answered == stats.frames == 10
    truth = load_truth(path)
    pattern = surge_and_turn(len(UKWIAL.thrusters))
    frame_start_us = np.floor((truth["t_s"] - 1.0 / 400.0) * 100.0 + 1e-9).astype(int) * 10_000
    expected = np.array([pattern(int(t)) for t in frame_start_us])
    np.testing.assert_array_equal(truth["command"], expected)


def _cli_run(netns_command, tmp_path, name: str) -> bytes:
    truth = tmp_path / f"{name}.npz"
    controller = subprocess.Popen(netns_command(
        sys.executable, "-m", "sim_bridge.trivial_controller", "--can",
        "udp_multicast:239.74.163.2", "--sensor-link", "udpin:127.0.0.1:14560",
        "--idle-timeout", "0.5"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sim = subprocess.run(netns_command(
            sys.executable, "-m", "sim_bridge", "--lockstep", "--can",
            "udp_multicast:239.74.163.2", "--sensor-link", "udpout:127.0.0.1:14560",
            "--current", "0.3@135", "--fault", "3:stalled@0.5", "--seed", "5",
            "--duration", "1.5", "--start", "10,10,5,0", "--truth", str(truth),
            "--answer-timeout", "2"), capture_output=True, text=True, timeout=120)
    finally:
        _, controller_err = controller.communicate(timeout=30)
    assert sim.returncode == 0, sim.stderr
    assert "600 answered, 0 unanswered" in sim.stderr, sim.stderr
    assert "answered 600 sensor frames" in controller_err
    return truth.read_bytes()


def test_separate_processes_in_lockstep_give_identical_truth_files(netns_command, tmp_path):
    assert _cli_run(netns_command, tmp_path, "one") == _cli_run(netns_command, tmp_path, "two")
