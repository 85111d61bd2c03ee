"""The Simulator object in-process: thrusters into the plant, truth file, scenario file, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.vehicle import load_vehicle
from sim_bridge.faults import Fault, FaultMode
from sim_bridge.scenario import SimulatorScenarioError, available_scenarios, load_scenario
from sim_bridge.sensors import BatterySample, ImuSample
from sim_bridge.simulator import Simulator, SimulatorConfig, SimulatorError
from sim_bridge.thrusters import MotorModel, ThrusterBank
from sim_bridge.truth import load_truth

UKWIAL = load_vehicle("ukwial")
DT = 1.0 / 400.0


def _surge_commands(thrust_per_horizontal_n: float) -> list[int]:
    """H1, H2 push forward with +f, H3, H4 (pointing aft) with −f; V1, V2 hold the buoyancy."""
    out = []
    for t in UKWIAL.thrusters:
        if t.direction[2] != 0.0:
            out.append(t.command_for_thrust(17.0 / 2))
        else:
            out.append(t.command_for_thrust(math.copysign(thrust_per_horizontal_n, t.direction[0])))
    return out


def test_steady_surge_through_the_thrusters_matches_the_surge_damping():
    sim = Simulator(UKWIAL, SimulatorConfig(eta0=(0.0, 0.0, 20.0, 0.0, 0.0, 0.0),
                                            record_truth=False))
    sim.run(_surge_commands(100.0), 60.0)
    X, u = sim.tau[0], sim.plant.nu[0]
    assert X == pytest.approx(4 * 0.875 * 100.0, rel=0.01)
    assert 10.0 * u + 227.18 * u * abs(u) == pytest.approx(X, rel=2e-3)
    assert sim.tau[1] == pytest.approx(0.0, abs=1.0) and sim.tau[5] == pytest.approx(0.0, abs=0.5)
    assert abs(sim.plant.eta[5]) < 0.01  # no yaw from a balanced surge demand


def test_propeller_speed_follows_its_command_with_the_thruster_time_constant():
    bank = ThrusterBank(UKWIAL)
    tau_s = UKWIAL.thrusters[0].time_constant_s
    commands = [8191, 0, 0, 0, 0, 0]
    modes, factors = [FaultMode.OK] * 6, [1.0] * 6
    steps = round(tau_s / DT)
    for k in range(steps):
        bank.step(commands, modes, factors, DT, k * DT)
    assert bank.rpm[0] == pytest.approx((1 - math.exp(-1)) * UKWIAL.thrusters[0].max_rpm, rel=1e-6)
    for k in range(steps, steps + round(10 * tau_s / DT)):
        tau = bank.step(commands, modes, factors, DT, k * DT)
    assert bank.thrust_n[0] == pytest.approx(750.0, rel=1e-4)
    np.testing.assert_allclose(tau, UKWIAL.configuration_matrix()[:, 0] * bank.thrust_n[0],
                               rtol=1e-4, atol=1e-9)


def test_full_reverse_is_limited_to_the_reverse_thrust():
    bank = ThrusterBank(UKWIAL)
    for k in range(4000):
        bank.step([-9000] * 6, [FaultMode.OK] * 6, [1.0] * 6, DT, k * DT)
    assert bank.thrust_n == pytest.approx([-750.0] * 6, rel=1e-4)
    assert bank.command == [-8191] * 6


def test_wrong_number_of_commands_is_refused():
    sim = Simulator(UKWIAL, SimulatorConfig(record_truth=False))
    with pytest.raises(ValueError, match="expected 6 ESC commands"):
        sim.step([0] * 4)


def test_truth_file_holds_every_step_and_numpy_reads_it(tmp_path):
    config = SimulatorConfig(eta0=(10.0, 10.0, 5.0, 0.0, 0.0, 0.0), seed=3,
                             faults=(Fault(2, FaultMode.DEGRADED, 0.5, 0.5),))
    sim = Simulator(UKWIAL, config)
    sim.run(_surge_commands(50.0), 1.0)
    path = sim.truth.save(tmp_path / "truth.npz")
    with np.load(path) as raw:
        assert set(raw.files) >= {"t_s", "eta", "nu", "tau", "thrust_n", "rpm", "command", "fault"}
    truth = load_truth(path)
    assert truth["t_s"].shape == (400,) and truth["eta"].shape == (400, 6)
    assert truth["t_s"][0] == pytest.approx(DT) and truth["t_s"][-1] == pytest.approx(1.0)
    assert list(truth["thruster_names"]) == [t.name for t in UKWIAL.thrusters]
    np.testing.assert_allclose(truth["eta"][-1], sim.plant.eta)
    assert list(truth["fault_events"]) == ["3:degraded=0.5@0.5"]
    assert set(truth["fault"][truth["t_s"] > 0.5, 2]) == {int(FaultMode.DEGRADED)}
    assert truth["meta"]["vehicle"] == "ukwial" and truth["meta"]["fault_modes"]["dead"] == 1
    np.testing.assert_allclose(truth["tau"], truth["thrust_n"] @ UKWIAL.configuration_matrix().T,
                               atol=1e-9)


def test_truth_can_be_decimated(tmp_path):
    sim = Simulator(UKWIAL, SimulatorConfig(truth_every=4))
    sim.run(duration_s=1.0)
    assert len(load_truth(sim.truth.save(tmp_path / "t.npz"))["t_s"]) == 100


def test_a_controller_callable_is_asked_each_frame_with_that_frame_s_sensors():
    seen = []

    def controller(t_s, samples):
        seen.append((t_s, samples[0]))
        return [0] * 6

    sim = Simulator(UKWIAL, SimulatorConfig(loop_rate_hz=100.0, record_truth=False))
    sim.run(duration_s=0.1, controller=controller)
    assert [round(t, 6) for t, _ in seen] == [round(0.01 * k, 6) for k in range(10)]
    assert all(isinstance(s, ImuSample) and s.time_us == round(t * 1e6) for t, s in seen)


def test_a_fault_injected_for_later_waits_for_its_time():
    sim = Simulator(UKWIAL, SimulatorConfig(record_truth=False))
    sim.inject_fault(Fault(0, FaultMode.STALLED, 0.5))
    sim.run(duration_s=0.25)
    assert sim.modes[0] is FaultMode.OK
    sim.run(duration_s=0.5)
    assert sim.modes[0] is FaultMode.STALLED


@pytest.mark.parametrize(("change", "message"), [
    ({"physics_rate_hz": 200.0}, ">= 400"),
    ({"loop_rate_hz": 300.0}, "integer multiple"),
    ({"loop_rate_hz": 800.0}, "loop rate"),
])
def test_bad_rates_are_refused(change, message):
    with pytest.raises(SimulatorError, match=message):
        SimulatorConfig(**change)


def test_scenario_file_sets_start_current_faults_and_sensors(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text("""
seed = 7
duration_s = 600.0
[start]
x_m = 10.0
y_m = 10.0
z_m = 5.0
heading_deg = 90.0
[[current]]
speed_m_s = 0.3
direction_deg = 135.0
[[fault]]
thruster = 3
mode = "degraded"
factor = 0.5
at_s = 60.0
[sensors]
usbl_noise_m = 1.0
leak_at_s = 300.0
""")
    scenario = load_scenario(path, 6)
    assert scenario.seed == 7 and scenario.duration_s == 600.0
    assert scenario.eta0 == pytest.approx((10.0, 10.0, 5.0, 0.0, 0.0, math.pi / 2))
    assert scenario.current[0].speed_m_s == 0.3
    assert scenario.faults == (Fault(2, FaultMode.DEGRADED, 60.0, 0.5),)
    sensors = scenario.sensors()
    assert sensors.usbl_noise_m == 1.0 and sensors.leak_at_s == 300.0


@pytest.mark.parametrize(("text", "message"), [
    ("colour = 'red'", "colour: unknown key"),
    ("[start]\nroll_deg = 3", "start.roll_deg: unknown key"),
    ("[[fault]]\nthruster = 9\nmode = 'dead'", r"fault\[0\].*1..6"),
    ("[[current]]\nspeed_m_s = -1\ndirection_deg = 0", r"current\[0\].*>= 0"),
    ("[sensors]\nusbl_noise_m = 'big'", "sensors.usbl_noise_m: must be a number"),
    ("seed = -3", "seed: must be an integer"),
    ("seed = ", "TOML syntax"),
])
def test_bad_scenario_files_are_refused_naming_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SimulatorScenarioError, match=message):
        load_scenario(path, 6)


def test_the_paper_scenarios_are_shipped():
    assert available_scenarios() == ["paper_section5", "paper_section5_thruster3_failed",
                                     "paper_section5_thruster3_fails_midway"]
    healthy = load_scenario("paper_section5", 6)
    assert healthy.eta0 == (10.0, 10.0, 5.0, 0.0, 0.0, 0.0) and healthy.faults == ()
    assert (healthy.current[0].speed_m_s, healthy.current[0].direction_deg) == (0.3, 135.0)
    assert load_scenario("paper_section5_thruster3_failed", 6).faults == (
        Fault(2, FaultMode.DEAD, 0.0),)
    assert load_scenario("paper_section5_thruster3_fails_midway", 6).faults[0].at_s == 150.0


@settings(max_examples=50, deadline=None)
@given(st.integers(-8191, 8191))
def test_thrust_follows_the_description_s_curve_at_every_speed(command):
    bank = ThrusterBank(UKWIAL)
    for k in range(20):
        bank.step([command] * 6, [FaultMode.OK] * 6, [1.0] * 6, DT, k * DT)
    for t, rpm, thrust in zip(UKWIAL.thrusters, bank.rpm, bank.thrust_n, strict=True):
        assert thrust == pytest.approx(t.thrust_for_rpm(rpm), rel=1e-12, abs=1e-12)


def test_a_battery_runs_down_its_voltage_falls_and_the_sensors_report_it():
    motor = MotorModel(battery_capacity_mah=20.0, supply_resistance_ohm=0.0)
    sim = Simulator(UKWIAL, SimulatorConfig(motor=motor, record_truth=False))
    sim.run([8191, 8191, -8191, -8191, 0, 0], 2.0)
    bank = sim.thrusters
    # four thrusters near full current, 12 A each: about 48 A for 2 s = 27 mAh > 20 mAh
    assert bank.consumed_mah > 20.0
    assert bank.remaining_pct == 0.0
    assert bank.supply_voltage_v == pytest.approx(0.8 * UKWIAL.supply_voltage_v)
    [battery] = [s for s in sim.sense() if isinstance(s, BatterySample)]  # 1 Hz: due at 2 s
    assert battery.remaining_pct == 0.0 and battery.consumed_mah == bank.consumed_mah
    assert battery.voltage_v == pytest.approx(0.8 * UKWIAL.supply_voltage_v, rel=0.01)


def test_a_tether_supply_reports_unknown_charge():
    assert ThrusterBank(UKWIAL).remaining_pct == -1.0


@pytest.mark.parametrize("physics_rate_hz", [400.0, 420.0, 1000.0])
def test_the_motor_model_keeps_its_50_hz_grid_at_any_physics_rate(physics_rate_hz):
    """Idle ESCs draw a constant current, so the charge used after 10 s is exactly that current
    over 10 s: the motor updates neither drift off their grid nor skip the last interval."""
    sim = Simulator(UKWIAL, SimulatorConfig(physics_rate_hz=physics_rate_hz,
                                            loop_rate_hz=physics_rate_hz, record_truth=False))
    sim.run(duration_s=10.0)
    idle_a = len(UKWIAL.thrusters) * MotorModel().idle_current_a
    assert sim.thrusters.consumed_mah == pytest.approx(idle_a * 10.0 / 3.6, rel=1e-9)
