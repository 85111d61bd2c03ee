"""The autopilot's thruster bus facade (hal.thruster_bus) against simulated ESC nodes."""

from __future__ import annotations

import can

from hal.can_bus import CanLink
from hal.esc_node import EscNodeHost
from hal.thruster_bus import ThrusterBus
from hal.vehicle import load_vehicle


def test_thrusts_reach_the_escs_and_their_telemetry_comes_back_with_health(tmp_path):
    vehicle = load_vehicle("ukwial")
    now = [0.0]
    log_path = tmp_path / "thrusters.blf"
    with ThrusterBus(vehicle, "virtual:thruster-bus", clock=lambda: now[0],
                     log_path=log_path) as thrusters, CanLink("virtual:thruster-bus") as esc_link:
        host = EscNodeHost.from_vehicle(vehicle, esc_link)
        thrusts = [100.0, -100.0, 50.0, -50.0, 0.0, 750.0]
        for k in range(20):  # 20 loops at 100 Hz in lockstep
            now[0] = k * 0.01
            n = host.raw_commands_received
            assert thrusters.send_thrusts(thrusts, armed=True)
            thrusters.publish_node_status(now[0])
            assert host.wait_for_command(n, 5.0)
            for node in host.nodes:
                node.rpm = vehicle.thrusters[node.esc_index].rpm_for_command(node.command)
            host.service(now[0])
            thrusters.poll()
        expected = [t.command_for_thrust(f) for t, f in zip(vehicle.thrusters, thrusts,
                                                             strict=True)]
        assert [host.esc(i).command for i in range(6)] == expected
        sample = thrusters.status(5)
        assert sample is not None and sample.status.rpm == 1500 and sample.received_s <= 0.19
        assert sorted(thrusters.statuses()) == [0, 1, 2, 3, 4, 5]
        assert thrusters.node_status(20) is not None
        counters, health = thrusters.counters(), thrusters.health()
    assert counters.unknown_node_frames == counters.malformed_frames == 0
    assert health.send_failures == 0 and health.frames_sent == 20 * 2 + 1
    assert thrusters.health().state == "closed"
    assert len(list(can.LogReader(log_path))) == health.frames_sent + health.frames_received
