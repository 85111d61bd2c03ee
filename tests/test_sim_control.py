"""Run-time control of the simulator over local UDP (sim_bridge.control): faults, leak, time."""

from __future__ import annotations

import socket

import pytest

from hal.vehicle import load_vehicle
from sim_bridge.control import ControlPort
from sim_bridge.faults import FaultMode
from sim_bridge.sensors import LeakSample
from sim_bridge.simulator import Simulator, SimulatorConfig


@pytest.fixture
def port_and_client():
    sim = Simulator(load_vehicle("ukwial"), SimulatorConfig(record_truth=False))
    control = ControlPort(sim, 0)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(2.0)
    yield sim, control, client
    client.close()
    control.close()


def _ask(control: ControlPort, client: socket.socket, text: str) -> str:
    client.sendto(text.encode(), ("127.0.0.1", control.port))
    for _ in range(1000):
        if control.poll():
            break
    return client.recv(512).decode()


def test_a_fault_sent_over_udp_applies_at_the_present_simulated_time(port_and_client):
    sim, control, client = port_and_client
    sim.run(duration_s=0.5)
    assert _ask(control, client, "fault 3:dead") == "ok 3:dead@0.5"
    assert sim.modes[2] is FaultMode.DEAD
    assert _ask(control, client, "fault 2:degraded=0.5@2").startswith("ok 2:degraded=0.5@2")
    sim.run(duration_s=2.0)
    assert sim.modes[1] is FaultMode.DEGRADED
    assert _ask(control, client, "fault 3:ok") == "ok 3:ok@2.5"
    assert sim.modes[2] is FaultMode.OK


def test_leak_and_time_commands(port_and_client):
    sim, control, client = port_and_client
    sim.run(duration_s=1.0)
    assert _ask(control, client, "time") == "ok 1.000000"
    assert _ask(control, client, "leak") == "ok leak at 1"
    leaks = []
    for _ in range(800):
        leaks += [s for s in sim.sense() if isinstance(s, LeakSample)]
        sim.step([0] * 6)
    assert leaks and all(s.wet for s in leaks)


@pytest.mark.parametrize(("text", "reply"), [
    ("fault 9:dead", "error fault '9:dead': thruster number must be 1..6"),
    ("fault", "error unknown command"),
    ("explode", "error unknown command 'explode'"),
])
def test_bad_commands_are_answered_and_change_nothing(port_and_client, text, reply):
    sim, control, client = port_and_client
    assert _ask(control, client, text).startswith(reply)
    assert all(m is FaultMode.OK for m in sim.modes)
