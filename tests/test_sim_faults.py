"""Thruster faults: each mode's signature on the bus, read back through the HAL's telemetry side."""

from __future__ import annotations

import itertools
import math

import pytest

from hal.can_bus import CanLink
from hal.dronecan_codec import Health
from hal.esc_command import EscCommandSender
from hal.esc_telemetry import EscTelemetry
from hal.vehicle import load_vehicle
from sim_bridge.esc_bus import EscBus
from sim_bridge.faults import Fault, FaultError, FaultMode, FaultSchedule, parse_fault
from sim_bridge.simulator import Simulator, SimulatorConfig

UKWIAL = load_vehicle("ukwial")
THIRD = 2  # "thruster 3" of the paper, 0-based
COMMAND = 6000
FAULT_AT_S = 1.0
_channels = itertools.count()


class Bench:
    """A simulator with its ESC nodes on a virtual bus, and the autopilot's HAL on the other end."""

    def __init__(self, faults: list[str]) -> None:
        channel = f"virtual:sim-faults-{next(_channels)}"
        self.sim = Simulator(UKWIAL, SimulatorConfig(
            eta0=(0.0, 0.0, 20.0, 0.0, 0.0, 0.0), record_truth=False, loop_rate_hz=100.0,
            faults=tuple(parse_fault(f, len(UKWIAL.thrusters)) for f in faults)))
        self.sim_link, self.autopilot_link = CanLink(channel), CanLink(channel)
        self.escs = EscBus(self.sim, self.sim_link)
        self.sender = EscCommandSender(self.autopilot_link, UKWIAL)
        self.telemetry = EscTelemetry(self.autopilot_link, UKWIAL, clock=self.sim)
        self.esc_index = UKWIAL.thrusters[THIRD].esc_index
        self.node_id = UKWIAL.thrusters[THIRD].node_id

    def run(self, seconds: float, command: int = COMMAND) -> None:
        """Command every thruster to ``command`` each frame for ``seconds`` (lockstep order)."""
        for _ in range(round(seconds / self.sim.frame_s)):
            self.escs.publish()
            self.escs.service(self.sim.t_s)
            count = self.escs.commands_received
            self.sender.send_commands([command] * len(UKWIAL.thrusters), armed=True)
            assert self.escs.wait_for_command(count, timeout_s=2.0)
            self.sim.step(self.escs.commands())
            self.telemetry.poll(max_frames=1000)

    def status(self):
        sample = self.telemetry.status(self.esc_index)
        assert sample is not None
        return sample

    def close(self) -> None:
        self.sim_link.close()
        self.autopilot_link.close()


@pytest.fixture
def bench_of():
    made = []

    def make(*faults: str) -> Bench:
        made.append(Bench(list(faults)))
        return made[-1]

    yield make
    for bench in made:
        bench.close()


@pytest.fixture(scope="module")
def healthy():
    """Telemetry and thrust of a healthy thruster 3 at COMMAND, for comparison."""
    bench = Bench([])
    bench.run(3.0)
    yield bench.status().status, bench.sim.thrusters.thrust_n[THIRD]
    bench.close()


def test_healthy_thruster_reports_the_commanded_speed_and_a_load_current(healthy):
    status, thrust = healthy
    expected_rpm = UKWIAL.thrusters[THIRD].rpm_for_command(COMMAND)
    assert status.rpm == pytest.approx(expected_rpm, abs=2)
    assert 2.0 < status.current_a < UKWIAL.thrusters[THIRD].max_current_a
    assert status.voltage_v < UKWIAL.supply_voltage_v  # the supply sags under load
    assert status.error_count == 0
    assert thrust == pytest.approx(UKWIAL.thrusters[THIRD].thrust_for_command(COMMAND), rel=1e-3)


def test_dead_thruster_reports_rpm_0_idle_current_rising_errors_and_warning(bench_of):
    bench = bench_of(f"{THIRD + 1}:dead@{FAULT_AT_S}")
    bench.run(2.0)
    errors_then = bench.status().status.error_count
    bench.run(1.0)
    status = bench.status().status
    assert status.rpm == 0
    assert status.current_a < 0.5
    assert status.error_count > errors_then > 0
    assert bench.telemetry.node_status(bench.node_id).status.health == Health.WARNING
    assert bench.sim.thrusters.thrust_n[THIRD] == 0.0
    assert bench.status().received_s > bench.sim.t_s - 0.1  # still reporting


def test_esc_offline_sends_nothing_and_gives_no_thrust(bench_of):
    bench = bench_of(f"{THIRD + 1}:esc_offline@{FAULT_AT_S}")
    bench.run(3.0)
    assert bench.status().received_s <= FAULT_AT_S + 0.05
    assert bench.telemetry.node_status(bench.node_id).received_s <= FAULT_AT_S + 0.05
    assert bench.sim.thrusters.thrust_n[THIRD] == 0.0
    others = [bench.telemetry.status(t.esc_index) for t in UKWIAL.thrusters if t is not
              UKWIAL.thrusters[THIRD]]
    assert all(s.received_s > bench.sim.t_s - 0.1 for s in others)


def test_telemetry_lost_keeps_thrust_and_node_status_but_stops_status(bench_of, healthy):
    bench = bench_of(f"{THIRD + 1}:telemetry_lost@{FAULT_AT_S}")
    bench.run(3.5)
    assert bench.status().received_s <= FAULT_AT_S + 0.05
    assert bench.telemetry.node_status(bench.node_id).received_s > FAULT_AT_S + 1.0
    assert bench.sim.thrusters.thrust_n[THIRD] == pytest.approx(healthy[1], rel=1e-6)


def test_stalled_thruster_reports_rpm_0_high_current_and_heats_up(bench_of, healthy):
    bench = bench_of(f"{THIRD + 1}:stalled@{FAULT_AT_S}")
    bench.run(3.0)
    status = bench.status().status
    assert status.rpm == 0
    assert status.current_a > 2.0 * healthy[0].current_a
    assert status.temperature_k > healthy[0].temperature_k
    assert status.error_count > 0
    assert bench.telemetry.node_status(bench.node_id).status.health == Health.WARNING
    assert bench.sim.thrusters.thrust_n[THIRD] == 0.0


def test_propeller_lost_reports_high_rpm_low_current_and_gives_no_thrust(bench_of, healthy):
    bench = bench_of(f"{THIRD + 1}:propeller_lost@{FAULT_AT_S}")
    bench.run(3.0)
    status = bench.status().status
    assert status.rpm == pytest.approx(1.3 * healthy[0].rpm, abs=2)
    assert status.current_a < 0.2 * healthy[0].current_a
    assert bench.telemetry.node_status(bench.node_id).status.health == Health.OK
    assert bench.sim.thrusters.thrust_n[THIRD] == 0.0


def test_degraded_thruster_gives_a_fraction_of_the_thrust_at_normal_rpm(bench_of, healthy):
    bench = bench_of(f"{THIRD + 1}:degraded=0.5@{FAULT_AT_S}")
    bench.run(3.0)
    assert bench.status().status.rpm == pytest.approx(healthy[0].rpm, abs=2)
    assert bench.sim.thrusters.thrust_n[THIRD] == pytest.approx(0.5 * healthy[1], rel=1e-6)


def test_stuck_esc_ignores_new_commands(bench_of):
    bench = bench_of(f"{THIRD + 1}:stuck@{FAULT_AT_S}")
    bench.run(2.0)
    held_rpm = bench.status().status.rpm
    bench.run(2.0, command=-3000)
    assert bench.status().status.rpm == held_rpm
    assert bench.sim.thrusters.command[THIRD] == COMMAND
    assert bench.sim.thrusters.command[0] == -3000


def test_a_stuck_esc_freed_and_stuck_again_holds_its_new_command(bench_of):
    bench = bench_of(f"{THIRD + 1}:stuck@0.5", f"{THIRD + 1}:ok@1.0", f"{THIRD + 1}:stuck@2.0")
    bench.run(1.5)
    bench.run(1.0, command=-3000)
    bench.run(1.0, command=5000)
    assert bench.sim.thrusters.command[THIRD] == -3000


def test_ok_clears_a_fault_and_the_esc_obeys_again(bench_of, healthy):
    bench = bench_of(f"{THIRD + 1}:propeller_lost@{FAULT_AT_S}", f"{THIRD + 1}:ok@2.0")
    bench.run(4.0)
    assert bench.sim.thrusters.thrust_n[THIRD] == pytest.approx(healthy[1], rel=1e-3)


def test_faults_can_be_injected_at_run_time(bench_of):
    bench = bench_of()
    bench.run(0.5)
    fault = bench.sim.inject_fault("3:dead")
    assert (fault.thruster, fault.mode, fault.at_s) == (THIRD, FaultMode.DEAD, pytest.approx(0.5))
    bench.run(0.5)
    assert bench.status().status.rpm == 0
    assert bench.sim.modes[THIRD] is FaultMode.DEAD


def test_the_escs_stop_when_commands_stop():
    sim = Simulator(UKWIAL, SimulatorConfig(record_truth=False))
    with CanLink(f"virtual:sim-faults-{next(_channels)}") as link:
        escs = EscBus(sim, link, timeout_s=0.5)
        node = escs.nodes[0]
        node.command, node.last_command_s, node.timed_out = 4000, 0.0, False
        escs.service(0.4)
        assert escs.commands()[0] == 4000
        escs.service(0.6)
        assert escs.commands()[0] == 0


@pytest.mark.parametrize(("text", "expected"), [
    ("3:dead@120", Fault(2, FaultMode.DEAD, 120.0)),
    ("1:degraded=0.25@60", Fault(0, FaultMode.DEGRADED, 60.0, 0.25)),
    ("6:esc_offline", Fault(5, FaultMode.ESC_OFFLINE, 0.0)),
    ("2:STUCK@1.5", Fault(1, FaultMode.STUCK, 1.5)),
])
def test_fault_text_names_thrusters_from_1(text, expected):
    fault = parse_fault(text, 6)
    assert fault == expected
    assert parse_fault(fault.describe(), 6) == fault


@pytest.mark.parametrize(("text", "message"), [
    ("dead@120", "THRUSTER:MODE"),
    ("0:dead", "counted from 1"),
    ("7:dead", "1..6"),
    ("x:dead", "not an integer"),
    ("3:exploded", "unknown mode"),
    ("3:degraded@5", "needs a thrust factor"),
    ("3:degraded=1.5", "0..1"),
    ("3:dead=0.5", "only degraded"),
    ("3:dead@soon", "not a number"),
    ("3:dead@-1", ">= 0"),
])
def test_bad_fault_text_is_refused_with_a_message(text, message):
    with pytest.raises(FaultError, match=message):
        parse_fault(text, 6)


def test_schedule_applies_faults_in_time_order_and_later_ones_replace_earlier():
    schedule = FaultSchedule(4, [Fault(1, FaultMode.OK, 20.0), Fault(1, FaultMode.DEAD, 10.0)])
    assert schedule.next_at_s == 10.0
    assert schedule.advance(5.0) == [] and schedule.modes[1] is FaultMode.OK
    assert [f.mode for f in schedule.advance(10.0)] == [FaultMode.DEAD]
    assert schedule.modes[1] is FaultMode.DEAD
    schedule.advance(30.0)
    assert schedule.modes[1] is FaultMode.OK and math.isinf(schedule.next_at_s)
    with pytest.raises(FaultError, match="4 thrusters"):
        schedule.add(Fault(4, FaultMode.DEAD))


@pytest.mark.parametrize("name", ["ukwial", "bluerov2_heavy"])
def test_one_node_per_thruster_with_the_description_s_node_id_and_esc_index(name):
    vehicle = load_vehicle(name)
    sim = Simulator(vehicle, SimulatorConfig(record_truth=False, loop_rate_hz=100.0))
    channel = f"virtual:sim-faults-{next(_channels)}"
    with CanLink(channel) as sim_link, CanLink(channel) as autopilot_link:
        escs = EscBus(sim, sim_link)
        telemetry = EscTelemetry(autopilot_link, vehicle, clock=sim)
        for _ in range(30):
            escs.publish()
            escs.service(sim.t_s)
            sim.step([0] * len(vehicle.thrusters))
            telemetry.poll(max_frames=1000)
        for t in vehicle.thrusters:
            assert telemetry.status(t.esc_index).node_id == t.node_id
            assert telemetry.node_status(t.node_id) is not None
        counters = telemetry.counters()
        assert counters.wrong_esc_index == 0 and counters.unknown_node_frames == 0
