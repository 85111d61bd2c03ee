"""Two processes on udp_multicast inside a network namespace: commands one way, telemetry back.

The test runs this file as a script twice (``autopilot`` and ``escs`` roles) with
``ip netns exec`` (fixture ``netns_command`` from conftest.py) and talks to both over their
stdin/stdout. The autopilot listens before the ESC nodes start and the ESC nodes run before the
first command, so "nothing lost" is exact: every count received equals the count sent.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import can

from hal.can_bus import DEFAULT_MULTICAST_GROUP, MULTICAST_SPEC, CanLink
from hal.esc_command import EscCommandSender
from hal.esc_node import EscNodeHost
from hal.esc_telemetry import EscTelemetry
from hal.timing import WallClock
from hal.vehicle import load_vehicle

VEHICLE = "bluerov2_heavy"  # 8 ESCs: RawCommand is a 3-frame transfer with its CRC
COMMANDS = 200
COMMAND_RATE_HZ = 100.0
UDP_MULTICAST_PORT = 43113  # python-can's udp_multicast default


def _autopilot_role() -> None:
    vehicle = load_vehicle(VEHICLE)
    link = CanLink(MULTICAST_SPEC)
    telemetry = EscTelemetry(link, vehicle, clock=WallClock())
    sender = EscCommandSender(link, vehicle)
    telemetry.start()
    print("ready", flush=True)
    sys.stdin.readline()  # go
    period_s = 1.0 / COMMAND_RATE_HZ
    next_s = time.monotonic()
    sent = 0
    for k in range(COMMANDS):
        thrusts = [(k % 40 - 20) * 1.0 * (i + 1) / 8 for i in range(len(vehicle.thrusters))]
        sent += sender.send_thrusts(thrusts, armed=True)
        next_s += period_s
        time.sleep(max(next_s - time.monotonic(), 0.0))
    print("sent", flush=True)
    sys.stdin.readline()  # stop: the ESC nodes have stopped; drain what is still arriving
    last = telemetry.counters().frames_received
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        time.sleep(0.3)
        now = telemetry.counters().frames_received
        if now == last:
            break
        last = now
    telemetry.stop()
    counters = telemetry.counters()
    print(json.dumps({
        "commands_sent": sent,
        "last_commands": list(sender.last_commands),
        "status_counts": telemetry.status_counts(),
        "node_status_counts": telemetry.node_status_counts(),
        "counters": counters.__dict__,
        "rpm_of_esc_5": telemetry.status(5).status.rpm if telemetry.status(5) else None,
    }), flush=True)
    link.close()


def _escs_role() -> None:
    link = CanLink(MULTICAST_SPEC)
    host = EscNodeHost.from_vehicle(load_vehicle(VEHICLE), link)
    host.esc(5).set_telemetry(rpm=-777, voltage_v=16.0)
    started_s = time.monotonic()
    host.start()
    print("ready", flush=True)
    sys.stdin.readline()  # stop
    host.stop()
    span_s = time.monotonic() - started_s
    print(json.dumps({
        "raw_commands_received": host.raw_commands_received,
        "last_raw_command": list(host.last_raw_command),
        "status_sent": {n.esc_index: n.status_sent for n in host.nodes},
        "node_status_sent": {n.node_id: n.node_status_sent for n in host.nodes},
        "send_failures": host.send_failures,
        "span_s": span_s,
    }), flush=True)
    link.close()


def _auto_role() -> None:
    with CanLink("auto") as first, CanLink("auto") as second:
        first.send(can.Message(arbitration_id=0x1234, data=b"auto", is_extended_id=True))
        msg = second.recv(5.0)
        print(json.dumps({"spec": first.spec, "data": bytes(msg.data).decode() if msg else None,
                          "receive_buffer_bytes": second.receive_buffer_bytes}))


def _garbage_role() -> None:
    with (CanLink(MULTICAST_SPEC) as link, CanLink(MULTICAST_SPEC) as peer,
          socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp):
        udp.sendto(b"\xc1 not a frame", (DEFAULT_MULTICAST_GROUP, UDP_MULTICAST_PORT))
        first = link.recv(0.5)  # the garbage: counted, no frame
        peer.send(can.Message(arbitration_id=0x42, data=b"ok", is_extended_id=True))
        second = link.recv(2.0)  # the next frame still comes through
        health = link.health()
    print(json.dumps({"first": first is not None,
                      "second": second.arbitration_id if second else None,
                      "receive_errors": health.receive_errors, "reopens": health.reopens}))


def _start(netns_command, role: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(netns_command(sys.executable, __file__, role), stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.strip() == "ready", f"{role} did not start: {line!r} {proc.stderr.read()}"
    return proc


def _tell(proc: subprocess.Popen[str], word: str) -> None:
    proc.stdin.write(word + "\n")
    proc.stdin.flush()


def _result(proc: subprocess.Popen[str]) -> dict:
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def test_commands_and_telemetry_cross_processes_at_real_rates_with_nothing_lost(netns_command):
    autopilot = _start(netns_command, "autopilot")
    escs = _start(netns_command, "escs")
    try:
        _tell(autopilot, "go")
        assert autopilot.stdout.readline().strip() == "sent"
        _tell(escs, "stop")
        esc_side = _result(escs)
        _tell(autopilot, "stop")
        autopilot_side = _result(autopilot)
    finally:
        for proc in (autopilot, escs):
            if proc.poll() is None:
                proc.kill()
    assert autopilot_side["commands_sent"] == COMMANDS
    assert esc_side["raw_commands_received"] == COMMANDS
    assert esc_side["last_raw_command"] == autopilot_side["last_commands"]
    assert autopilot_side["status_counts"] == esc_side["status_sent"]
    assert autopilot_side["node_status_counts"] == esc_side["node_status_sent"]
    assert autopilot_side["rpm_of_esc_5"] == -777
    counters = autopilot_side["counters"]
    for name in ("unknown_node_frames", "malformed_frames", "crc_failures",
                 "unassemblable_transfers", "send_failures", "wrong_esc_index"):
        assert counters[name] == 0, name
    assert esc_side["send_failures"] == 0
    span_s = esc_side["span_s"]
    for esc_index, sent in esc_side["status_sent"].items():
        assert 0.8 * 50.0 * span_s <= sent <= 50.0 * span_s + 1, (esc_index, sent, span_s)
    for node_id, sent in esc_side["node_status_sent"].items():
        assert int(0.8 * span_s) <= sent <= span_s + 1, (node_id, sent, span_s)


def test_auto_opens_the_multicast_bus_in_a_namespace_without_kernel_can(netns_command):
    run = subprocess.run(netns_command(sys.executable, __file__, "auto"), capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["spec"] == MULTICAST_SPEC and result["data"] == "auto"
    assert result["receive_buffer_bytes"] > 0  # a socket bus; the size is capped by rmem_max


def test_a_datagram_that_is_not_a_frame_is_counted_and_the_bus_carries_on(netns_command):
    run = subprocess.run(netns_command(sys.executable, __file__, "garbage"), capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result == {"first": False, "second": 0x42, "receive_errors": 1, "reopens": 0}


if __name__ == "__main__":
    roles = {"autopilot": _autopilot_role, "escs": _escs_role, "auto": _auto_role,
             "garbage": _garbage_role}
    roles[sys.argv[1]]()
