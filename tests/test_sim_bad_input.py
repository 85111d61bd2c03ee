"""Every bad value given to ``python -m sim_bridge`` gets one line and exit 2, before any work.

Each case runs the real command line in a subprocess, in an empty working folder, with the
sensor link pointed at a UDP socket of the test: the answer is one line on stderr naming the
value and what is allowed, the exit status is 2, no file appears and no datagram arrives. Then
the behaviour a user relies on: the lockstep startup wait that Ctrl-C ends, the startup timeout
that stops the run, the exit codes, the truth kept when its place went away, faults logged.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hal.vehicle import load_vehicle
from sim_bridge.__main__ import main
from sim_bridge.simulator import Simulator, SimulatorConfig
from sim_bridge.truth import TruthFileError, load_truth

SIM = [sys.executable, "-m", "sim_bridge"]


def _received(sock: socket.socket) -> int:
    count = 0
    while True:
        try:
            sock.recv(65536)
        except BlockingIOError:
            return count
        count += 1


def _files(folder: Path) -> set[Path]:
    return set(folder.rglob("*"))


@pytest.mark.parametrize(("argv", "expected"), [
    (["--vehicle", "FOLDER"], "is a folder; expected a vehicle description .toml file"),
    (["--vehicle", "missing/frame.toml"], "cannot read: No such file or directory"),
    (["--vehicle", "submarine"], "no such vehicle; shipped frames: bluerov2_heavy, ukwial"),
    (["--sensor-link", "udpout:127.0.0.1:99999"], "port 99999 is not 1..65535"),
    (["--sensor-link", "garbage"], "'garbage': not a network URL; expected udpout:HOST:PORT"),
    (["--sensor-link", "/dev/null"], "'/dev/null': not a network URL"),
    (["--sensor-link", ""], "the URL is empty; expected udpout:HOST:PORT"),
    (["--sensor-link", "udpout:127.0.0.1:0"], "port 0 is not 1..65535"),
    (["--sensor-link", "udpin:127.0.0.1:99999"], "MAVLink link 'udpin:127.0.0.1:99999'"),
    (["--gcs-truth", "udpout:127.0.0.1:99999"], "--gcs-truth: MAVLink link"),
    (["--gcs-truth", "garbage"], "--gcs-truth: MAVLink link 'garbage': not a network URL"),
    (["--gcs-truth", ""], "--gcs-truth: MAVLink link: the URL is empty"),
    (["--control", "99999"], "argument --control: must be an integer 0..65535, got 99999"),
    (["--control", "-1"], "argument --control: must be an integer 0..65535, got -1"),
    (["--answer-timeout", "-1"], "argument --answer-timeout: must be a finite number > 0 s"),
    (["--answer-timeout", "0"], "argument --answer-timeout: must be a finite number > 0 s"),
    (["--startup-timeout", "-1"], "argument --startup-timeout: must be >= 0 s, got -1"),
    (["--startup-timeout", "nan"], "argument --startup-timeout: must be >= 0 s, got nan"),
    (["--esc-timeout", "-1"], "argument --esc-timeout: must be a finite number > 0 s"),
    (["--loop-rate", "0"], "argument --loop-rate: must be a finite number > 0 Hz, got 0"),
    (["--loop-rate", "7"], "must be an integer multiple of the loop rate 7 Hz"),
    (["--physics-rate", "100"], "argument --physics-rate: must be a finite number >= 400 Hz"),
    (["--priority", "100"], "argument --priority: must be an integer 0..99, got 100"),
    (["--duration", "0"], "argument --duration: must be > 0 s, got 0"),
    (["--duration", "-5"], "argument --duration: must be > 0 s, got -5"),
    (["--duration", "nan"], "argument --duration: must be > 0 s, got nan"),
    (["--duration", "soon"], "argument --duration: must be > 0 s, got 'soon'"),
    (["--truth-every", "0"], "argument --truth-every: must be an integer >= 1, got 0"),
    (["--seed", "-1"], "argument --seed: must be an integer >= 0, got -1"),
    (["--leak-at", "-1"], "argument --leak-at: must be a finite number >= 0 s"),
    (["--battery-mah", "0"], "argument --battery-mah: must be a finite number > 0 mAh"),
    (["--dvl-dropouts", "-0.1"], "argument --dvl-dropouts: must be a finite number >= 0 per s"),
    (["--start", "1,2,nan,0"], "expected X,Y,Z,HEADING_DEG, finite numbers"),
    (["--origin", "91,0"], "expected LAT,LON in degrees (-90..90, -180..180)"),
    (["--current", "fast"], "SPEED@DIR"),
    (["--fault", "9:dead@10"], "thruster number must be 1..6"),
    (["--fault", "3:melted"], "unknown mode 'melted'"),
    (["--fault", "3:dead@nan"], "fault time must be a finite number >= 0 s"),
    (["--truth", "FOLDER"], "is a folder; give a file name such as"),
    (["--truth", ""], "truth file: the path is empty"),
    (["--truth", "/proc/run.npz"], "truth file /proc/run.npz: cannot write in /proc"),
    (["--truth", "FILE/run.npz"], "is a file, not a folder"),
    (["--scenario", "nope"], "nope: no such scenario; shipped scenarios: paper_section5, "),
    (["--scenario", "FOLDER"], "is a folder; expected a scenario .toml file"),
    (["--scenario", "missing.toml"], "missing.toml: cannot read: No such file or directory"),
    (["--can", "socketcan:ukwialnone0"], "CAN bus:"),
])
def test_a_bad_value_gets_one_line_exit_2_and_nothing_is_written_or_sent(
        argv, expected, tmp_path, listener):
    (tmp_path / "FOLDER").mkdir()
    (tmp_path / "FILE").write_text("not a folder\n")
    argv = [a.replace("FOLDER", str(tmp_path / "FOLDER")).replace("FILE", str(tmp_path / "FILE"))
            for a in argv]
    before = _files(tmp_path)
    options = {"--sensor-link": f"udpout:127.0.0.1:{listener.getsockname()[1]}",
               "--can": "virtual:bad-input", "--duration": "1", "--truth": "run.npz",
               "--startup-timeout": "0.1"}
    for name in argv[::2]:
        options.pop(name, None)
    defaults = [item for pair in options.items() for item in pair]
    result = subprocess.run([*SIM, *argv, *defaults, "--lockstep"], capture_output=True,
                            text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("ukwial-sim: error: ")
    assert expected in lines[0]
    assert result.stdout == ""
    assert _files(tmp_path) == before
    assert _received(listener) == 0


def _wait_for(process: subprocess.Popen[str], text: str) -> list[str]:
    """stderr lines of ``process`` up to and including the first that contains ``text``."""
    assert process.stderr is not None
    seen = []
    for line in process.stderr:
        seen.append(line)
        if text in line:
            return seen
    raise AssertionError(f"{text!r} never came; stderr: {''.join(seen)}")


@pytest.mark.parametrize(("signum", "duration", "code"), [
    (signal.SIGINT, ["--duration", "300"], 130),
    (signal.SIGTERM, ["--duration", "300"], 143),
    (signal.SIGINT, [], 0),
])
def test_the_lockstep_startup_wait_ends_at_once_on_a_signal_with_its_exit_code(
        signum, duration, code, tmp_path, listener):
    # An endless startup wait: without the signal, the process would never end.
    process = subprocess.Popen(
        [*SIM, "--can", "virtual:bad-input-wait", "--lockstep", "--startup-timeout", "inf",
         "--sensor-link", f"udpout:127.0.0.1:{listener.getsockname()[1]}",
         "--truth", str(tmp_path / "run.npz"), *duration],
        stderr=subprocess.PIPE, text=True)
    _wait_for(process, "waiting for the autopilot's first RawCommand")
    process.send_signal(signum)
    _, rest = process.communicate(timeout=30)
    assert process.returncode == code, rest
    assert "nothing was simulated" in rest and not (tmp_path / "run.npz").exists()
    assert _received(listener) >= 1  # frame 0, re-sent while waiting


def test_nobody_answering_stops_the_run_after_the_startup_timeout_with_exit_4(tmp_path, listener):
    result = subprocess.run(
        [*SIM, "--can", "virtual:bad-input-alone", "--lockstep", "--startup-timeout", "0.5",
         "--answer-timeout", "0.2", "--duration", "300",
         "--sensor-link", f"udpout:127.0.0.1:{listener.getsockname()[1]}",
         "--truth", str(tmp_path / "run.npz")],
        capture_output=True, text=True, timeout=60)
    assert result.returncode == 4, result.stderr
    assert ("no RawCommand answered the first sensor frame within 0.5 s; start the autopilot "
            "(or python -m sim_bridge.trivial_controller)") in result.stderr
    assert "virtual:bad-input-alone" in result.stderr
    assert not (tmp_path / "run.npz").exists()


def test_control_0_reports_the_port_bound_and_run_time_faults_are_logged(tmp_path, listener):
    truth = tmp_path / "run.npz"
    process = subprocess.Popen(
        [*SIM, "--can", "virtual:bad-input-control", "--control", "0", "--loop-rate", "100",
         "--sensor-link", f"udpout:127.0.0.1:{listener.getsockname()[1]}",
         "--truth", str(truth), "--fault", "2:dead@9999"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert process.stdout is not None
    first = process.stdout.readline().split()
    assert first[0] == "control"
    host, port = first[1].split(":")
    assert host == "127.0.0.1" and 0 < int(port) <= 65535
    replies = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as control:
        control.settimeout(10.0)
        for command in (b"fault 3:dead", b"fault 3:melted"):
            control.sendto(command, ("127.0.0.1", int(port)))
            replies.append(control.recv(512).decode())
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=30)
    assert process.returncode == 0, err  # no duration: a signal is the run's ordinary end
    assert replies[0].startswith("ok 3:dead@") and replies[1].startswith("error ")
    assert f"control on 127.0.0.1:{port}" in err
    assert "'fault 3:dead' -> ok 3:dead@" in err
    assert "'fault 3:melted' -> error fault '3:melted': unknown mode" in err
    assert "faults not reached by the end of the run" in err and "2:dead@9999" in err
    events = load_truth(truth)["fault_events"].tolist()
    assert len(events) == 1 and events[0].startswith("3:dead@")
    assert truth.stat().st_mode & 0o777 == 0o644       # a run file, not a secret


def test_a_fault_after_the_runs_end_is_reported_before_the_run(tmp_path, listener):
    result = subprocess.run(
        [*SIM, "--can", "virtual:bad-input-late", "--duration", "0.2", "--fault", "3:dead@400",
         "--sensor-link", f"udpout:127.0.0.1:{listener.getsockname()[1]}"],
        capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "fault 3:dead@400 comes after the run's end (0.2 s) and will not happen" in result.stderr


def test_a_truth_file_that_cannot_be_written_at_the_end_is_kept_elsewhere(tmp_path, listener):
    folder = tmp_path / "out"
    spare = tmp_path / "spare"
    spare.mkdir()
    folder.mkdir()
    process = subprocess.Popen(
        [*SIM, "--can", "virtual:bad-input-gone", "--duration", "3", "--loop-rate", "100",
         "--sensor-link", f"udpout:127.0.0.1:{listener.getsockname()[1]}",
         "--truth", str(folder / "run.npz")],
        stderr=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(spare)})
    _wait_for(process, "real-time clock")
    folder.rmdir()
    folder.write_text("the folder became a file during the run\n")
    _, err = process.communicate(timeout=60)
    assert process.returncode == 5, err
    kept = list(spare.glob("ukwial-truth-*.npz"))
    assert len(kept) == 1
    assert f"cannot write {folder / 'run.npz'}" in err and f"kept in {kept[0]} instead" in err
    assert load_truth(kept[0])["t_s"][-1] == pytest.approx(3.0)


def _truth_file(tmp_path: Path) -> Path:
    sim = Simulator(load_vehicle("ukwial"), SimulatorConfig(loop_rate_hz=100.0))
    sim.run(duration_s=0.1)
    assert sim.truth is not None
    return sim.truth.save(tmp_path / "whole.npz")


def _write_npy(path: Path) -> None:
    with path.open("wb") as handle:
        np.save(handle, np.arange(3.0))


@pytest.mark.parametrize(("make", "expected"), [
    (lambda whole, p: p.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2]),
     "truncated or damaged .npz"),
    (lambda whole, p: p.write_text("t_s,x,y\n0,1,2\n"), "not an .npz file (text or another"),
    (lambda whole, p: p.write_bytes(b""), "truncated or damaged .npz"),
    (lambda whole, p: np.savez(p, t_s=np.arange(3.0), samples=np.zeros(3)),
     "an .npz but not a truth file: it lacks eta, nu, tau"),
    (lambda whole, p: _write_npy(p), "a single .npy array, not a truth .npz file"),
    (lambda whole, p: None, "cannot read: No such file or directory"),
    (lambda whole, p: p.mkdir(), "cannot read: Is a directory"),
])
def test_load_truth_names_the_file_and_what_is_wrong(make, expected, tmp_path):
    whole = _truth_file(tmp_path)
    bad = tmp_path / "bad.npz"
    make(whole, bad)
    with pytest.raises(TruthFileError) as caught:
        load_truth(bad)
    assert str(caught.value).startswith(f"{bad}: ")
    assert expected in str(caught.value)
    assert len(load_truth(whole)["t_s"]) == 40  # the whole file still reads


def _open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


@pytest.mark.parametrize("case", ["control port taken", "sensor link fails", "a whole run"])
def test_every_way_out_of_main_closes_each_link_and_restores_the_signal_handlers(case, listener):
    sensor = f"udpout:127.0.0.1:{listener.getsockname()[1]}"
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        argv = {"control port taken": ["--control", str(taken.getsockname()[1]),
                                       "--gcs-truth", sensor],
                "sensor link fails": ["--gcs-truth", "udpout:127.0.0.1:0"],
                "a whole run": ["--control", "0", "--gcs-truth", sensor]}[case]
        before = _open_fds()
        code = main(["--can", "virtual:bad-input-exits", "--sensor-link", sensor,
                     "--duration", "0.05", "--log-level", "ERROR", *argv, "--priority", "0"])
        after = _open_fds()
    assert code == (0 if case == "a whole run" else 2)
    assert after == before
    assert {s: signal.getsignal(s) for s in handlers} == handlers


@pytest.mark.parametrize(("argv", "expected"), [
    (["--vehicle", "/"], "/: (file): is a folder"),
    (["--idle-timeout", "0"], "argument --idle-timeout: must be > 0 s, got 0"),
    (["--first-timeout", "nan"], "argument --first-timeout: must be > 0 s, got nan"),
    (["--sensor-link", "garbage"], "--sensor-link 'garbage': not a network URL"),
    (["--sensor-link", "udpin:127.0.0.1:99999"], "cannot listen there"),
])
def test_the_trivial_controller_answers_a_bad_value_in_one_line(argv, expected):
    result = subprocess.run([sys.executable, "-m", "sim_bridge.trivial_controller", "--can",
                             "virtual:bad-input-trivial", *argv], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], result.stderr
    assert lines[0].startswith("python -m sim_bridge.trivial_controller: error: ")
