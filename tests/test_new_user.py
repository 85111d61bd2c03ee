"""What a new user hits first (issue 23): each bad value on a command line is one line naming it,
an exit status other than 0, and nothing sent or written.

Every command runs as the user runs it (a subprocess); a UDP socket on 127.0.0.1 stands where the
vehicle or the autopilot would listen and must hear nothing.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest


def _heard(sock: socket.socket) -> bytes:
    try:
        return sock.recv(65535)
    except BlockingIOError:
        return b""


def _run(module: str, argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", module, *argv], capture_output=True, text=True,
                          timeout=60, cwd=cwd)


def _one_line(done: subprocess.CompletedProcess[str]) -> str:
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    return lines[0]


@pytest.mark.parametrize(("param_args", "files", "message"), [
    (["set", "WPNAV_SPEED", "abc"], {}, "WPNAV_SPEED: value 'abc' is not a number"),
    (["set", "WPNAV_SPEED", "nan"], {}, "WPNAV_SPEED: value 'nan' is not a finite number"),
    (["set", "WPNAV_SPEED"], {}, "param set takes 2 argument(s), got 1"),
    (["load", "notaparamfile.txt"], {},
     "notaparamfile.txt: cannot be read as a parameter file (No such file or directory)"),
    (["load", "notaparamfile.txt"], {"notaparamfile.txt": "hello there friend\n"},
     "notaparamfile.txt:1: expected 'NAME VALUE', got 'hello there friend'"),
    (["load", "p.parm"], {"p.parm": "WPNAV_SPEED 100\nPSC_POSXY_P fast\n"},
     "p.parm:2: PSC_POSXY_P: value 'fast' is not a number"),
    (["load", "p.parm"], {"p.parm": "# nothing but a comment\n"}, "p.parm: no 'NAME VALUE' line"),
])
def test_mission_param_bad_value_is_refused_before_the_vehicle_is_reached(
        param_args: list[str], files: dict[str, str], message: str, tmp_path: Path,
        listener: socket.socket) -> None:
    for name, text in files.items():
        (tmp_path / name).write_text(text, encoding="utf-8")
    port = listener.getsockname()[1]
    done = _run("mission", ["--master", f"udpout:127.0.0.1:{port}", "--timeout", "30", "param",
                            *param_args], tmp_path)
    assert done.returncode == 2
    line = _one_line(done)
    assert line.startswith("ukwial-mission param: error: ") and message in line, line
    assert _heard(listener) == b""  # no heartbeat, no PARAM_SET: the vehicle was never asked


def test_mission_master_port_out_of_range_is_named(tmp_path: Path) -> None:
    done = _run("mission", ["--master", "udpin:127.0.0.1:99999", "mode", "AUTO"], tmp_path)
    assert done.returncode == 1
    line = _one_line(done)
    assert line.startswith("ukwial-mission mode: cannot open 'udpin:127.0.0.1:99999'"), line
    assert "port must be 0-65535" in line


@pytest.mark.parametrize(("argv", "message"), [
    (["--start", "1,2"], "argument --start: start '1,2': expected X,Y,Z,HEADING_DEG"),
    (["--start", "1,2,3,4,5"], "argument --start: start '1,2,3,4,5': expected X,Y,Z,HEADING_DEG"),
    (["--current", "5@400"], "current '5@400': direction must be 0 <= DIR < 360 degrees"),
    (["--current", "0.3@-45"], "current '0.3@-45': direction must be 0 <= DIR < 360 degrees"),
    (["--current", "0.3@360"], "current '0.3@360': direction must be 0 <= DIR < 360 degrees"),
])
def test_simulator_bad_start_or_current_is_one_line(argv: list[str], message: str,
                                                    tmp_path: Path,
                                                    listener: socket.socket) -> None:
    port = listener.getsockname()[1]
    done = _run("sim_bridge", [*argv, "--duration", "1", "--can", "virtual:new-user",
                               "--sensor-link", f"udpout:127.0.0.1:{port}",
                               "--truth", "run.npz"], tmp_path)
    assert done.returncode == 2
    line = _one_line(done)
    assert line.startswith("ukwial-sim: error: ") and message in line, line
    assert _heard(listener) == b""
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("sets", "message"), [
    (["WPNAV_SPEED=abc"], "WPNAV_SPEED: value 'abc' is not a number (--set WPNAV_SPEED=abc)"),
    (["WPNAV_SPEED=100", "WPNAV_SPEED=abc"],
     "WPNAV_SPEED: value 'abc' is not a number (--set WPNAV_SPEED=abc)"),
    (["WPNAV_SPEED"], "--set WPNAV_SPEED: expected NAME=VALUE"),
    (["WPNAV_SPEED=100", "NOPE=1"], "unknown parameter 'NOPE' (--set NOPE=1)"),
])
def test_autopilot_bad_set_names_the_parameter_and_changes_nothing(
        sets: list[str], message: str, tmp_path: Path) -> None:
    params = tmp_path / "params.parm"
    done = _run("autopilot", ["--params", str(params),
                              *[arg for text in sets for arg in ("--set", text)]], tmp_path)
    assert done.returncode == 2
    line = _one_line(done)
    assert line == f"ukwial-autopilot: {message}", line
    assert not params.exists()  # the good --set before the bad one was not stored either


@pytest.mark.parametrize("duration", ["nan", "0", "-5", "soon"])
def test_autopilot_bad_duration_is_one_line(duration: str, tmp_path: Path) -> None:
    done = _run("autopilot", ["--params", str(tmp_path / "p.parm"), "--duration", duration],
                tmp_path)
    assert done.returncode == 2
    line = _one_line(done)
    assert line.startswith("ukwial-autopilot: error: argument --duration: must be > 0 s, got "), \
        line
    assert line.split(", got ", 1)[1].split(" (see")[0].strip("'") == duration
