"""The bench ESC emulator's command line (python -m hal.esc_node) and the CAN log it writes.

Bad values: one line naming the value and what is allowed, exit 2, no file. SIGTERM ends a run
with its log complete (``.asc`` end block, ``.blf`` readable), and the log's stamps never go
backwards, even when an interface stamps received frames on a clock of its own.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import can
import pytest

from hal.can_log import CanLog
from tests.ports import free_udp_port

ESC_NODE = [sys.executable, "-m", "hal.esc_node"]

COMMANDER = """
import sys, time
from hal.can_bus import CanLink
from hal.esc_command import EscCommandSender
from hal.vehicle import load_vehicle
with CanLink(sys.argv[1]) as link:
    sender = EscCommandSender(link, load_vehicle("bluerov2_heavy"))
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        sender.send_commands([400] * 8, armed=True)
        time.sleep(0.01)
"""


@pytest.mark.parametrize(("argv", "expected"), [
    (["--log", "bus.txt"], "CAN log bus.txt: suffix must be one of .asc, .blf, .log, .trc"),
    (["--log", "FOLDER"], "suffix must be one of .asc, .blf, .log, .trc"),
    (["--log", "FOLDER.asc"], "is a folder; give a file name such as"),
    (["--log", "nowhere/bus.asc"], "CAN log nowhere/bus.asc: folder nowhere does not exist"),
    (["--vehicle", "FOLDER"], "is a folder; expected a vehicle description .toml file"),
    (["--vehicle", "gone.toml"], "gone.toml: (file): cannot read: No such file or directory"),
    (["--vehicle", "submarine"], "no such vehicle; shipped frames: bluerov2_heavy, ukwial"),
    (["--timeout", "-1"], "argument --timeout: must be a finite number > 0 s, got -1"),
    (["--seconds", "0"], "argument --seconds: must be a finite number > 0 s, got 0"),
    (["--seconds", "nan"], "argument --seconds: must be a finite number > 0 s, got nan"),
    (["--bus", "socketcan:ukwialnone0"], "cannot open CAN bus 'socketcan:ukwialnone0'"),
])
def test_a_bad_value_gets_one_line_exit_2_and_no_file(argv, expected, tmp_path):
    (tmp_path / "FOLDER").mkdir()
    (tmp_path / "FOLDER.asc").mkdir()
    before = set(tmp_path.rglob("*"))
    options = {"--bus": "virtual:esc-node-bad", "--seconds": "0.5", "--log": "bus.asc"}
    for name in argv[::2]:
        options.pop(name, None)
    defaults = [item for pair in options.items() for item in pair]
    result = subprocess.run([*ESC_NODE, *argv, *defaults], capture_output=True, text=True,
                            timeout=60, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("python -m hal.esc_node: error: ") and expected in lines[0]
    assert result.stdout == ""
    assert set(tmp_path.rglob("*")) == before


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_sigterm_closes_the_can_log_whole_with_stamps_in_order(suffix, netns_command, tmp_path):
    spec = f"udp_multicast:239.74.163.2,port={free_udp_port()}"
    log = tmp_path / f"bus{suffix}"
    node = subprocess.Popen(netns_command(*ESC_NODE, "--bus", spec, "--vehicle",
                                          "bluerov2_heavy", "--log", str(log)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert node.stdout is not None
    node.stdout.readline()  # the first status line: the node runs
    commander = subprocess.run(netns_command(sys.executable, "-c", COMMANDER, spec, "1.0"),
                               capture_output=True, text=True, timeout=60)
    assert commander.returncode == 0, commander.stderr
    node.send_signal(signal.SIGTERM)
    _, err = node.communicate(timeout=30)
    assert node.returncode == 0, err  # no --seconds: SIGTERM is the ordinary end
    frames = list(can.LogReader(str(log)))
    received = [f for f in frames if f.is_rx]
    sent = [f for f in frames if not f.is_rx]
    assert len(received) > 20 and len(sent) > 20
    stamps = [f.timestamp for f in frames]
    assert stamps == sorted(stamps)
    if suffix == ".asc":
        assert log.read_text().rstrip().endswith("End TriggerBlock")


def test_two_emulators_on_one_bus_each_say_every_shared_node_id_once(netns_command):
    spec = f"udp_multicast:239.74.163.2,port={free_udp_port()}"
    first = subprocess.Popen(netns_command(*ESC_NODE, "--bus", spec),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert first.stdout is not None
    first.stdout.readline()  # the first status line: the node runs
    second = subprocess.run(netns_command(*ESC_NODE, "--bus", spec, "--seconds", "2.5"),
                            capture_output=True, text=True, timeout=60)
    first.send_signal(signal.SIGTERM)
    _, first_err = first.communicate(timeout=30)
    assert first.returncode == second.returncode == 0, (first_err, second.stderr)
    for err in (first_err, second.stderr):
        said = [line for line in err.splitlines() if "another node on the bus" in line]
        assert sorted(said) == [f"python -m hal.esc_node: CAN node {n}: another node on the bus "
                                "sends with this node's ID" for n in range(20, 26)], (
                                    first_err, second.stderr, second.stdout)


def test_sigterm_cuts_a_bounded_run_short_with_exit_143(tmp_path):
    log = tmp_path / "bus.asc"
    node = subprocess.Popen([*ESC_NODE, "--bus", "virtual:esc-node-term", "--seconds", "300",
                             "--log", str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert node.stdout is not None
    node.stdout.readline()
    node.send_signal(signal.SIGTERM)
    _, err = node.communicate(timeout=30)
    assert node.returncode == 143, err
    assert log.read_text().rstrip().endswith("End TriggerBlock")
    assert len(list(can.LogReader(str(log)))) > 0


def _frame(stamp: float) -> can.Message:
    return can.Message(timestamp=stamp, arbitration_id=0x1004, data=b"\x01\x02\xc0")


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log", ".trc"])
def test_log_stamps_never_go_backwards_when_an_interface_uses_its_own_clock(suffix, tmp_path):
    path = tmp_path / f"mixed{suffix}"
    log = CanLog(path)
    log(_frame(0.0), False)
    log(_frame(5.25), True)  # received, stamped by the interface on a clock started at 0
    log(_frame(0.0), False)
    log(_frame(4e9), True)  # and one stamped far in the future
    log(_frame(0.0), False)
    log.close()
    stamps = [f.timestamp for f in can.LogReader(str(path))]
    assert len(stamps) == 5
    assert stamps == sorted(stamps)
    assert stamps[-1] - stamps[0] < 60.0  # one clock: the whole log spans this test only


def test_a_log_refuses_a_bad_path_before_creating_anything(tmp_path):
    with pytest.raises(ValueError, match="suffix must be one of"):
        CanLog(tmp_path / "bus.csv")
    assert list(Path(tmp_path).iterdir()) == []
