"""The simulator told to use more damping than the vehicle description (mis-calibration runs):
``SimulatorConfig.damping_scale``, the scenario's ``damping_scale`` and ``--damping-scale``."""

import math
import subprocess
import sys

import pytest

from hal.vehicle import load_vehicle
from sim_bridge.plant import PlantError, PlantParameters
from sim_bridge.scenario import SimulatorScenarioError, parse_scenario
from sim_bridge.simulator import Simulator, SimulatorConfig, SimulatorError


def _coast(scale: float) -> float:
    """Surge speed (m/s) after 0.05 s of coasting from 1 m/s with the thrusters off."""
    sim = Simulator(load_vehicle("ukwial"), SimulatorConfig(
        nu0=(1.0, 0.0, 0.0, 0.0, 0.0, 0.0), eta0=(0.0, 0.0, 5.0, 0.0, 0.0, 0.0),
        damping_scale=scale, record_truth=False, loop_rate_hz=100.0))
    sim.run(duration_s=0.05)
    return sim.plant.state[6]


def test_ten_percent_more_damping_slows_the_coasting_vehicle_faster():
    nominal, damped = _coast(1.0), _coast(1.1)
    assert 0.0 < damped < nominal < 1.0
    # u̇ = −(d_l u + d_q u²)/m: over a short coast, 10 % more of both loses about 10 % more
    assert 1.05 < (1.0 - damped) / (1.0 - nominal) < 1.12


def test_the_scale_multiplies_both_damping_tables_and_nothing_else():
    base = PlantParameters.from_vehicle(load_vehicle("ukwial"))
    scaled = base.with_damping_scale(1.1)
    assert scaled.linear_damping == tuple(1.1 * d for d in base.linear_damping)
    assert scaled.quadratic_damping == tuple(1.1 * d for d in base.quadratic_damping)
    assert scaled.mass_diag == base.mass_diag
    assert scaled.righting_moment_nm == base.righting_moment_nm
    assert base.with_damping_scale(1.0) is base


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_a_damping_scale_that_is_not_positive_and_finite_is_refused(bad):
    with pytest.raises(PlantError):
        PlantParameters.from_vehicle(load_vehicle("ukwial")).with_damping_scale(bad)
    with pytest.raises(SimulatorError, match="damping scale"):
        SimulatorConfig(damping_scale=bad)


def test_the_scenario_file_carries_the_damping_scale():
    assert parse_scenario({"damping_scale": 1.1}, "s.toml", 6).damping_scale == 1.1
    assert parse_scenario({}, "s.toml", 6).damping_scale is None
    with pytest.raises(SimulatorScenarioError, match="s.toml: damping_scale"):
        parse_scenario({"damping_scale": 0}, "s.toml", 6)
    with pytest.raises(SimulatorScenarioError, match="s.toml: damping_scale"):
        parse_scenario({"damping_scale": "more"}, "s.toml", 6)


def test_the_command_line_refuses_a_bad_damping_scale_in_one_line():
    run = subprocess.run([sys.executable, "-m", "sim_bridge", "--damping-scale", "-2"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "--damping-scale" in run.stderr
