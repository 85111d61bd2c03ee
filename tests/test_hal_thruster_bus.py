"""The autopilot's thruster bus facade (hal.thruster_bus) against simulated ESC nodes."""

from __future__ import annotations

import dataclasses

import can

from hal.can_bus import BusState, CanLink
from hal.esc_node import EscNodeHost
from hal.thruster_bus import ThrusterBus, Thrusters
from hal.timing import LockstepClock
from hal.vehicle import load_vehicle


def test_thrusts_reach_the_escs_and_their_telemetry_comes_back_with_health(tmp_path):
    vehicle = load_vehicle("ukwial")
    clock = LockstepClock()
    log_path = tmp_path / "thrusters.blf"
    with ThrusterBus(vehicle, "virtual:thruster-bus", clock=clock,
                     log_path=log_path) as thrusters, CanLink("virtual:thruster-bus") as esc_link:
        host = EscNodeHost.from_vehicle(vehicle, esc_link)
        thrusts = [100.0, -100.0, 50.0, -50.0, 0.0, 750.0]
        for k in range(20):  # 20 loops at 100 Hz in lockstep
            clock.set_s(k * 0.01)
            n = host.raw_commands_received
            assert thrusters.send_thrusts(thrusts, armed=True)
            thrusters.publish_node_status(clock.now_s())
            assert host.wait_for_command(n, 5.0)
            for node in host.nodes:
                node.set_telemetry(
                    rpm=vehicle.thrusters[node.esc_index].rpm_for_command(node.command))
            host.service(clock.now_s())
            thrusters.poll()
        expected = [t.command_for_thrust(f) for t, f in zip(vehicle.thrusters, thrusts,
                                                             strict=True)]
        assert [host.esc(i).command for i in range(6)] == expected
        sample = thrusters.status(5)
        assert sample is not None and sample.status.rpm == 1500 and sample.received_s <= 0.19
        assert [s.status.esc_index for s in thrusters.thruster_statuses() if s] == [*range(6)]
        assert thrusters.node_status(20) is not None
        counters, health = thrusters.counters(), thrusters.health()
    assert counters.unknown_node_frames == counters.malformed_frames == 0
    assert health.send_failures == 0 and health.frames_sent == 20 * 2 + 1
    assert thrusters.health().state is BusState.CLOSED
    assert len(list(can.LogReader(log_path))) == health.frames_sent + health.frames_received


def test_thruster_order_is_the_description_s_whatever_the_wiring():
    """ESC indices and node ids wired in reverse of the thruster order: every per-thruster
    answer still belongs to its thruster."""
    base = load_vehicle("ukwial")
    n = len(base.thrusters)
    vehicle = dataclasses.replace(base, thrusters=tuple(
        dataclasses.replace(t, esc_index=n - 1 - i, node_id=40 + n - 1 - i)
        for i, t in enumerate(base.thrusters)))
    clock = LockstepClock()
    with CanLink("virtual:thruster-order") as esc_link:
        thrusters: Thrusters = ThrusterBus(vehicle, "virtual:thruster-order", clock=clock)
        host = EscNodeHost.from_vehicle(vehicle, esc_link)
        assert thrusters.thruster_statuses() == (None,) * n
        commands = [100 * (i + 1) for i in range(n)]
        for k in range(10):
            clock.set_s(k * 0.02)
            count = host.raw_commands_received
            assert thrusters.send_commands(commands, armed=True)
            assert host.wait_for_command(count, 5.0)
            for node in host.nodes:
                node.set_telemetry(rpm=node.command)
            host.service(clock.now_s())
            thrusters.poll()
        statuses = thrusters.thruster_statuses()
        node_statuses = thrusters.thruster_node_statuses()
        thrusters.close()
    for i, t in enumerate(vehicle.thrusters):
        sample, node_sample = statuses[i], node_statuses[i]
        assert sample is not None and node_sample is not None
        assert (sample.status.rpm, sample.status.esc_index, sample.node_id) == (
            commands[i], t.esc_index, t.node_id)
        assert sample.received_s == clock.now_s()
