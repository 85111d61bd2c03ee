"""Simulated ESC nodes (hal.esc_node) on a real python-can virtual bus, on a stepped clock."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hal.can_bus import CanLink, socketcan_interface_exists
from hal.dronecan_codec import (
    ESC_STATUS_ID,
    NODE_STATUS_ID,
    Decoder,
    Encoder,
    EscStatus,
    Health,
    NodeMode,
)
from hal.esc_node import EscNodeError, EscNodeHost, SimulatedEsc
from hal.vehicle import load_vehicle


def _drain(link: CanLink, decoder: Decoder) -> list:
    out = []
    while (msg := link.recv(0.0)) is not None:
        received = decoder.feed(msg)
        if received is not None:
            out.append(received)
    return out


def test_each_node_takes_its_entry_of_one_raw_command(virtual_link_pair):
    autopilot, escs = virtual_link_pair
    host = EscNodeHost.from_vehicle(load_vehicle("bluerov2_heavy"), escs)
    commands = [100 * (i + 1) * (-1) ** i for i in range(8)]
    before = host.raw_commands_received
    assert autopilot.send_all(Encoder(10).raw_command(commands)) == 3
    assert host.wait_for_command(before, timeout_s=5.0)
    host.service(0.01)
    assert [host.esc(t.esc_index).command for t in host.nodes] == commands
    assert all(not n.timed_out for n in host.nodes)
    assert host.last_raw_command == tuple(commands)


def test_wait_for_command_returns_false_when_none_arrives(virtual_link_pair):
    _, escs = virtual_link_pair
    host = EscNodeHost.from_vehicle(load_vehicle("ukwial"), escs)
    assert not host.wait_for_command(host.raw_commands_received, timeout_s=0.01)


def test_command_timeout_stops_the_motor(virtual_link_pair):
    autopilot, escs = virtual_link_pair
    host = EscNodeHost.from_vehicle(load_vehicle("ukwial"), escs, timeout_s=0.25)
    encoder = Encoder(10)
    node = host.esc(1)
    t = 0.0
    for _ in range(10):  # commands at 100 Hz for 0.1 s
        n = host.raw_commands_received
        autopilot.send_all(encoder.raw_command([0, 4000, 0, 0, 0, 0]))
        assert host.wait_for_command(n, 5.0)
        host.service(t)
        t += 0.01
    assert node.command == 4000 and not node.timed_out
    host.service(t + 0.2)  # 0.2 s of silence: still within the timeout
    assert node.command == 4000
    host.service(t + 0.3)  # past 0.25 s
    assert node.command == 0 and node.timed_out


def test_status_and_node_status_rates_hold_in_simulated_time(virtual_link_pair):
    autopilot, escs = virtual_link_pair
    host = EscNodeHost.from_vehicle(load_vehicle("ukwial"), escs)
    decoder = Decoder()
    received = []
    step_s = 1.0 / 300.0  # not a multiple of the 20 ms status period
    for k in range(3000):  # 10 s of simulated time
        host.service(k * step_s)
        if k % 50 == 0:
            received += _drain(autopilot, decoder)
    received += _drain(autopilot, decoder)
    for node in host.nodes:
        statuses = [r for r in received
                    if r.source_node_id == node.node_id and r.data_type_id == ESC_STATUS_ID]
        node_statuses = [r for r in received
                         if r.source_node_id == node.node_id and r.data_type_id == NODE_STATUS_ID]
        assert 499 <= len(statuses) <= 501
        assert 10 <= len(node_statuses) <= 11
        assert {r.value.esc_index for r in statuses} == {node.esc_index}
        assert [r.transfer_id for r in statuses[:40]] == [i % 32 for i in range(40)]
    assert decoder.counters.malformed_frames == decoder.counters.crc_failures == 0


def test_telemetry_values_and_node_health_are_sent(virtual_link_pair):
    autopilot, escs = virtual_link_pair
    host = EscNodeHost.from_vehicle(load_vehicle("ukwial"), escs)
    node = host.esc(3)
    node.set_telemetry(rpm=-1234.4, current_a=3.5, voltage_v=298.0, temperature_k=305.5,
                       error_count=9, power_rating_pct=42)
    node.health, node.mode = Health.WARNING, NodeMode.MAINTENANCE
    for k in range(201):
        host.service(k * 0.01)
    received = [r for r in _drain(autopilot, Decoder()) if r.source_node_id == node.node_id]
    status = [r.value for r in received if r.data_type_id == ESC_STATUS_ID][-1]
    assert (status.esc_index, status.rpm, status.current_a, status.voltage_v,
            status.temperature_k, status.error_count, status.power_rating_pct) == (
                3, -1234, 3.5, 298.0, 305.5, 9, 42)
    node_status = [r.value for r in received if r.data_type_id == NODE_STATUS_ID][-1]
    assert (node_status.health, node_status.mode, node_status.uptime_s) == (
        Health.WARNING, NodeMode.MAINTENANCE, 1)
    with pytest.raises(TypeError, match="unknown telemetry field"):
        node.set_telemetry(rpms=1)


def test_a_telemetry_source_is_asked_only_when_a_status_goes_out(virtual_link_pair):
    autopilot, escs = virtual_link_pair
    host = EscNodeHost.from_vehicle(load_vehicle("ukwial"), escs)
    node = host.esc(2)
    asked = []

    def source() -> EscStatus:
        asked.append(len(asked))
        return EscStatus(2, rpm=100 * len(asked), current_a=1.0, voltage_v=300.0,
                         temperature_k=300.0)

    node.telemetry_source = source
    for k in range(400):  # 1 s of 400 Hz steps: 50 Status
        host.service(k / 400.0)
    statuses = [r.value for r in _drain(autopilot, Decoder())
                if r.source_node_id == node.node_id and r.data_type_id == ESC_STATUS_ID]
    assert len(asked) == node.status_sent == len(statuses) == 50
    assert [s.rpm for s in statuses] == [100 * (i + 1) for i in range(50)]
    node.telemetry_source = lambda: EscStatus(3)
    with pytest.raises(ValueError, match="ESC index 3"):
        host.service(2.0)


def test_offline_node_sends_nothing_and_ignores_commands(virtual_link_pair):
    autopilot, escs = virtual_link_pair
    host = EscNodeHost.from_vehicle(load_vehicle("ukwial"), escs)
    node = host.esc(0)
    node.online = False
    n = host.raw_commands_received
    autopilot.send_all(Encoder(10).raw_command([3000, 3000, 0, 0, 0, 0]))
    assert host.wait_for_command(n, 5.0)
    for k in range(100):
        host.service(k * 0.01)
        if k == 10:
            assert host.esc(1).command == 3000
    assert node.command == 0 and node.commands_received == 0
    sources = {r.source_node_id for r in _drain(autopilot, Decoder())}
    assert node.node_id not in sources
    assert host.esc(1).node_id in sources


def test_telemetry_lost_node_obeys_commands_but_sends_no_status(virtual_link_pair):
    autopilot, escs = virtual_link_pair
    host = EscNodeHost.from_vehicle(load_vehicle("ukwial"), escs)
    node = host.esc(2)
    node.telemetry_enabled = False
    n = host.raw_commands_received
    autopilot.send_all(Encoder(10).raw_command([0, 0, -2500, 0, 0, 0]))
    assert host.wait_for_command(n, 5.0)
    for k in range(150):
        host.service(k * 0.01)
        if k == 10:
            assert node.command == -2500
    received = [r for r in _drain(autopilot, Decoder()) if r.source_node_id == node.node_id]
    assert {r.data_type_id for r in received} == {NODE_STATUS_ID}
    assert node.status_sent == 0 and node.node_status_sent == 2


def test_index_beyond_the_command_keeps_no_command(virtual_link_pair):
    autopilot, escs = virtual_link_pair
    host = EscNodeHost.from_vehicle(load_vehicle("bluerov2_heavy"), escs)
    n = host.raw_commands_received
    autopilot.send_all(Encoder(10).raw_command([500] * 4))
    assert host.wait_for_command(n, 5.0)
    host.service(0.0)
    assert host.esc(3).command == 500
    assert host.esc(4).commands_received == 0 and host.esc(4).timed_out


def test_real_time_thread_answers_commands_and_sends_status(virtual_link_pair):
    autopilot, escs = virtual_link_pair
    host = EscNodeHost.from_vehicle(load_vehicle("ukwial"), escs)
    host.start()
    try:
        n = host.raw_commands_received
        autopilot.send_all(Encoder(10).raw_command([7, 7, 7, 7, 7, 7]))
        assert host.wait_for_command(n, timeout_s=5.0)
        assert host.esc(5).command == 7
        with pytest.raises(EscNodeError, match="real-time thread"):
            host.service(0.0)
        decoder = Decoder()
        seen: set[int] = set()
        while len(seen) < 6:
            msg = autopilot.recv(5.0)
            assert msg is not None, "no Status from the real-time host"
            received = decoder.feed(msg)
            if received is not None and received.data_type_id == ESC_STATUS_ID:
                seen.add(received.value.esc_index)
    finally:
        host.stop()


def test_host_refuses_clashing_nodes(virtual_link_pair):
    _, escs = virtual_link_pair
    with pytest.raises(EscNodeError, match="node_id"):
        EscNodeHost(escs, [SimulatedEsc(20, 0), SimulatedEsc(20, 1)])
    with pytest.raises(EscNodeError, match="esc_index"):
        EscNodeHost(escs, [SimulatedEsc(20, 0), SimulatedEsc(21, 0)])


def test_bench_emulator_cli_runs_and_reports_a_bus_it_cannot_open(tmp_path):
    log = tmp_path / "bench.asc"
    ok = subprocess.run([sys.executable, "-m", "hal.esc_node", "--bus", "virtual:cli",
                         "--vehicle", "bluerov2_heavy", "--seconds", "0.1", "--log", str(log)],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    assert "0:-- 1:--" in ok.stdout and log.exists()
    channel = "ukwialnone0" if socketcan_interface_exists("vcan0") else "vcan0"
    bad = subprocess.run([sys.executable, "-m", "hal.esc_node", "--bus", f"socketcan:{channel}"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert "udp_multicast:239.74.163.2" in bad.stderr and "virtual:NAME" in bad.stderr
