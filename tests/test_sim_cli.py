"""The simulator command line (python -m sim_bridge): help, a short real-time run, exit codes.

Bad values and their one-line answers: ``tests/test_sim_bad_input.py``.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from hal.can_bus import MULTICAST_SPEC, CanLink
from hal.esc_command import EscCommandSender
from hal.mavlink import mavutil
from hal.vehicle import load_vehicle
from sim_bridge.__main__ import build_parser, main
from sim_bridge.truth import load_truth
from tests.ports import free_udp_port


def test_help_explains_every_option_and_the_thruster_numbering():
    result = subprocess.run([sys.executable, "-m", "sim_bridge", "--help"], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0
    for action in build_parser()._actions:
        for flag in action.option_strings:
            assert flag in result.stdout
        assert action.help
    for mode in ("dead", "esc_offline", "telemetry_lost", "stalled", "propeller_lost",
                 "degraded=F", "stuck"):
        assert mode in result.stdout
    assert "counted from 1" in result.stdout


def test_a_short_real_time_run_obeys_commands_and_writes_truth(tmp_path):
    vehicle = load_vehicle("ukwial")
    truth = tmp_path / "rt.npz"
    gcs_port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", dialect="ardupilotmega")
    with CanLink("virtual:cli-rt") as autopilot:
        sender = EscCommandSender(autopilot, vehicle)
        stop = threading.Event()
        control_port = free_udp_port()
        replies = []

        def keep_commanding():
            ticks = 0
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as control:
                control.settimeout(0.01)
                while not stop.is_set():
                    sender.send_commands([2000] * 6, armed=True)
                    ticks += 1
                    if ticks >= 20 and not replies:  # while the run goes on, stall thruster 3
                        control.sendto(b"fault 3:stalled", ("127.0.0.1", control_port))
                        try:
                            replies.append(control.recv(512).decode())
                        except OSError:  # not listening yet: try again next tick
                            pass
                    stop.wait(0.01)

        thread = threading.Thread(target=keep_commanding, daemon=True)
        thread.start()
        try:
            code = main(["--can", "virtual:cli-rt", "--sensor-link",
                         f"udpout:127.0.0.1:{free_udp_port()}", "--duration", "0.5",
                         "--loop-rate", "100", "--truth", str(truth), "--start", "1,2,3,90",
                         "--gcs-truth", f"udpout:127.0.0.1:{gcs_port}", "--log-level", "WARNING",
                         "--control", str(control_port), "--priority", "0"])
        finally:
            stop.set()
            thread.join()
    assert code == 0
    data = load_truth(truth)
    assert data["t_s"][-1] == pytest.approx(0.5)
    assert data["eta"][0, :3] == pytest.approx((1.0, 2.0, 3.0), abs=0.01)
    assert data["command"][-1].tolist() == [2000] * 6
    assert replies and replies[0].startswith("ok 3:stalled@")
    assert data["fault"][-1].tolist() == [0, 0, 4, 0, 0, 0]  # FaultMode.STALLED
    states = []
    while (msg := gcs.recv_match(type="HIL_STATE_QUATERNION", blocking=True, timeout=0.5)):
        states.append(msg)
    gcs.close()
    assert len(states) == 6  # 10 Hz of simulated time: after the first step, then 0.1 … 0.5 s
    assert states[0].alt == pytest.approx(-3000, abs=20)


def test_sigterm_ends_a_run_cleanly_and_the_truth_is_written(tmp_path):
    truth = tmp_path / "stopped.npz"
    process = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge", "--can", "virtual:cli-term", "--sensor-link",
         f"udpout:127.0.0.1:{free_udp_port()}", "--truth", str(truth)],
        stderr=subprocess.PIPE, text=True)
    assert process.stderr is not None
    for line in process.stderr:  # wait until it runs
        if "real-time clock" in line:
            break
    time.sleep(0.3)
    process.send_signal(signal.SIGTERM)
    _, rest = process.communicate(timeout=30)
    assert process.returncode == 0, rest
    assert "truth:" in rest
    assert load_truth(truth)["t_s"][-1] > 0.0


def test_a_vehicle_that_pitches_over_stops_the_run_with_exit_3_and_its_truth(tmp_path, caplog):
    # Full forward thrust on the BlueROV2 Heavy's horizontal thrusters, 4 cm below the centre
    # of gravity, pitches it over within a second: past the model's range (θ = ±90°).
    vehicle = load_vehicle("bluerov2_heavy")
    truth = tmp_path / "flip.npz"
    with CanLink("virtual:cli-flip") as autopilot:
        sender = EscCommandSender(autopilot, vehicle)
        stop = threading.Event()

        def full_ahead():
            while not stop.is_set():
                sender.send_commands([8191, 8191, -8191, -8191, 0, 0, 0, 0], armed=True)
                stop.wait(0.01)

        thread = threading.Thread(target=full_ahead, daemon=True)
        thread.start()
        try:
            code = main(["--vehicle", "bluerov2_heavy", "--can", "virtual:cli-flip",
                         "--sensor-link", f"udpout:127.0.0.1:{free_udp_port()}",
                         "--duration", "5", "--truth", str(truth), "--log-level", "ERROR",
                         "--priority", "0"])
        finally:
            stop.set()
            thread.join()
    assert code == 3
    assert "stopped at t=" in caplog.text and "90°" in caplog.text
    assert abs(load_truth(truth)["eta"][-1, 4]) > 1.2


def test_ctrl_c_ends_a_lockstep_run_whose_autopilot_went_silent_without_its_answer_timeout(
        tmp_path, listener):
    """The trivial controller answers (the truth overlay shows the run stepping), then is
    stopped (SIGSTOP: silent, as a hung autopilot); Ctrl-C to the simulator then ends the run at
    once (the driver looks at its stop event every 0.1 s), not after the 60 s
    ``--answer-timeout`` it was given: exit 130, truth written."""
    port, can_port = free_udp_port(), free_udp_port()
    assert can_port != port
    can = f"{MULTICAST_SPEC},port={can_port}"
    controller = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.trivial_controller", "--can", can, "--sensor-link",
         f"udpin:127.0.0.1:{port}", "--idle-timeout", "120"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    truth = tmp_path / "truth.npz"
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge", "--lockstep", "--can", can, "--sensor-link",
         f"udpout:127.0.0.1:{port}", "--answer-timeout", "60", "--duration", "3600",
         "--truth", str(truth), "--gcs-truth", f"udpout:127.0.0.1:{listener.getsockname()[1]}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        listener.settimeout(60.0)
        listener.recv(512)                       # the run is stepping: frames are answered
        controller.send_signal(signal.SIGSTOP)
        time.sleep(0.5)                          # the simulator now waits on an answer
        sent = time.monotonic()
        sim.send_signal(signal.SIGINT)
        code = sim.wait(timeout=30)
        took = time.monotonic() - sent
    finally:
        controller.send_signal(signal.SIGCONT)
        controller.kill()
        controller.wait(timeout=10)
        if sim.poll() is None:
            sim.kill()
    assert code == 128 + signal.SIGINT, sim.stderr.read()
    assert took < 20.0, f"Ctrl-C took {took:.1f} s: an answer timeout was waited out"
    assert load_truth(truth)["t_s"][-1] > 0.0
