"""The simulated hull differs from the vehicle description the autopilot reads (issue 26 item 2):
``model_error`` scales mass and added mass (with the Coriolis terms) by 1 + e and the damping
by 1 − e, from ``SimulatorConfig``, the scenario file and ``--model-error``."""

import subprocess
import sys

import pytest

from hal.vehicle import load_vehicle
from sim_bridge.__main__ import build_parser, config_from_args
from sim_bridge.plant import PlantError, PlantParameters
from sim_bridge.scenario import SimulatorScenarioError, parse_scenario
from sim_bridge.simulator import Simulator, SimulatorConfig, SimulatorError


def test_the_error_scales_mass_and_coriolis_up_and_damping_down_and_keeps_restoring() -> None:
    base = PlantParameters.from_vehicle(load_vehicle("ukwial"))
    wrong = base.with_model_error(0.2)
    assert wrong.mass_diag == pytest.approx([1.2 * m for m in base.mass_diag])
    assert wrong.coriolis_translational == pytest.approx(
        [1.2 * a for a in base.coriolis_translational])
    assert wrong.coriolis_rotational == pytest.approx([1.2 * b for b in base.coriolis_rotational])
    assert wrong.linear_damping == pytest.approx([0.8 * d for d in base.linear_damping])
    assert wrong.quadratic_damping == pytest.approx([0.8 * d for d in base.quadratic_damping])
    assert (wrong.net_buoyancy_n, wrong.righting_moment_nm) == (base.net_buoyancy_n,
                                                                base.righting_moment_nm)
    assert base.with_model_error(0.0) is base
    for bad in (1.0, -1.0, float("nan")):
        with pytest.raises(PlantError, match="model error"):
            base.with_model_error(bad)
        with pytest.raises(SimulatorError, match="model error"):
            SimulatorConfig(model_error=bad)


def test_a_heavier_hull_answers_a_thrust_step_more_slowly() -> None:
    """The same surge command for 0.5 s: with 20 % more mass the speed reached is lower."""
    def speed_after_push(error: float) -> float:
        vehicle = load_vehicle("ukwial")
        sim = Simulator(vehicle, SimulatorConfig(eta0=(0.0, 0.0, 5.0, 0.0, 0.0, 0.0),
                                                 model_error=error, record_truth=False,
                                                 loop_rate_hz=100.0))
        push = [vehicle.thrusters[0].command_for_thrust(100.0)] * 2 + [
            vehicle.thrusters[0].command_for_thrust(-100.0)] * 2 + [0, 0]
        sim.run(push, duration_s=0.5)
        return sim.plant.state[6]

    nominal, heavy = speed_after_push(0.0), speed_after_push(0.2)
    assert 0.0 < heavy < nominal
    assert heavy / nominal == pytest.approx(1.0 / 1.2, rel=0.1)


def test_the_scenario_file_and_the_command_line_carry_the_error() -> None:
    scenario = parse_scenario({"model_error": 0.2}, "s.toml", 6)
    assert scenario.model_error == 0.2 and parse_scenario({}, "s.toml", 6).model_error is None
    for bad in (1.5, "big"):
        with pytest.raises(SimulatorScenarioError, match="s.toml: model_error"):
            parse_scenario({"model_error": bad}, "s.toml", 6)
    parser = build_parser()
    assert config_from_args(parser.parse_args([]), 6, scenario).model_error == 0.2
    assert config_from_args(parser.parse_args(["--model-error", "-0.1"]), 6,
                            scenario).model_error == -0.1      # the option wins
    run = subprocess.run([sys.executable, "-m", "sim_bridge", "--model-error", "2"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "--model-error" in run.stderr
