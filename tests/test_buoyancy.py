"""A vehicle never trimmed to its description (issue 24 item 2): the simulator's buoyancy offset
(``SIM_BUOYANCY``, N, + up) and the depth hold against it, in the closed loop in one process
(real simulator, vehicle loop and estimator), measured on the simulator's truth."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hal.vehicle import load_vehicle
from sim_bridge.__main__ import build_parser, config_from_args
from sim_bridge.buoyancy import BuoyancyError, BuoyancyOffset, parse_buoyancy
from sim_bridge.scenario import SimulatorScenarioError, parse_scenario
from sim_bridge.simulator import Simulator, SimulatorConfig
from tests.closed_loop import ClosedLoop


def test_the_offset_steps_at_its_times_and_bad_text_is_refused_with_the_reason() -> None:
    offset = BuoyancyOffset([parse_buoyancy("-10"), parse_buoyancy("10@15")])
    assert (offset.at(0.0), offset.at(14.9), offset.at(15.0)) == (-10.0, -10.0, 10.0)
    assert BuoyancyOffset().at(3.0) == 0.0
    for text, reason in (("ten", "with numbers"), ("1@2@3", "N\\[@START_S\\]"),
                         ("5@-1", "start must be >= 0"), ("nan", "must be finite")):
        with pytest.raises(BuoyancyError, match=reason):
            parse_buoyancy(text)
    with pytest.raises(BuoyancyError, match="increasing start times"):
        BuoyancyOffset([parse_buoyancy("1@5"), parse_buoyancy("2@5")])


def test_the_scenario_file_and_the_command_line_carry_the_offset() -> None:
    scenario = parse_scenario({"buoyancy": [{"offset_n": 10.0, "start_s": 15.0},
                                            {"offset_n": -10.0}]}, "s.toml", 6)
    assert [(b.start_s, b.offset_n) for b in scenario.buoyancy] == [(0.0, -10.0), (15.0, 10.0)]
    with pytest.raises(SimulatorScenarioError, match="s.toml: buoyancy\\[0\\].offset_n"):
        parse_scenario({"buoyancy": [{"offset_n": "heavy"}]}, "s.toml", 6)
    with pytest.raises(SimulatorScenarioError,
                       match="s.toml: buoyancy\\[0\\].newtons: unknown key"):
        parse_scenario({"buoyancy": [{"newtons": 1.0}]}, "s.toml", 6)
    args = build_parser().parse_args(["--buoyancy", "10@20", "--buoyancy", "-5"])
    offset = config_from_args(args, 6, scenario).buoyancy      # the options replace the file's
    assert (offset.at(0.0), offset.at(20.0)) == (-5.0, 10.0)
    run = subprocess.run([sys.executable, "-m", "sim_bridge", "--buoyancy", "ten"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "buoyancy 'ten'" in run.stderr


def test_an_offset_up_lifts_the_plant_by_its_force_over_its_mass() -> None:
    """Thrusters off, level: 10 N more buoyancy is 10 N / m₃ more upward acceleration."""
    vehicle = load_vehicle("ukwial")

    def rise_after(offset: str) -> float:
        sim = Simulator(vehicle, SimulatorConfig(
            eta0=(0.0, 0.0, 10.0, 0.0, 0.0, 0.0), record_truth=False,
            buoyancy=BuoyancyOffset([parse_buoyancy(offset)])))
        sim.run(duration_s=0.05)
        return 10.0 - sim.plant.state[2]

    extra_m = rise_after("10") - rise_after("0")
    accel = 10.0 / vehicle.rigid_body.mass_matrix_diag[2]
    assert extra_m == pytest.approx(0.5 * accel * 0.05 ** 2, rel=0.05)


def _hold(tmp_path: Path, vehicle: str, buoyancy: list[str], until_s: float
          ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """ALT_HOLD at 10 m with the simulator's buoyancy offset ``buoyancy``: truth time, depth,
    the depth held and the time ALT_HOLD was entered."""
    loop = ClosedLoop(tmp_path, vehicle, start=(0.0, 0.0, 10.0, 0.0),
                      params={"FS_PILOT_INPUT": 0}, buoyancy=buoyancy)
    try:
        v = loop.vehicle
        entry_s = loop.settle()
        assert v.commands.set_mode("ALT_HOLD").accepted and v.commands.arm().accepted
        loop.run_until(until_s, lambda v: v.commands.pilot_input(0, 0, 500, 0))
        held = v.snapshot.setpoints.depth_m
        truth = loop.truth()
    finally:
        loop.close()
    assert held is not None
    return truth["t_s"], truth["eta"][:, 2], held, entry_s


def test_ukwial_holds_depth_within_0_1_m_at_minus_and_plus_10_n_and_through_the_step(
        tmp_path: Path) -> None:
    """−10 N (heavy) to 15 s, then +10 N (light): a 20 N step the integral takes out."""
    t, depth, held, entry_s = _hold(tmp_path, "ukwial", ["-10", "10@15"], 35.0)
    assert entry_s < 10.0
    after_entry = t >= entry_s + 5.0
    assert np.max(np.abs(depth[after_entry] - held)) <= 0.1
    heavy = after_entry & (t < 15.0)
    light = t >= 25.0
    assert np.any(heavy) and np.max(np.abs(depth[heavy] - held)) <= 0.1
    assert np.max(np.abs(depth[light] - held)) <= 0.05          # settled at +10 N


def test_no_windup_while_saturated_bluerov2_heavy_comes_back_without_overshoot(
        tmp_path: Path) -> None:
    """250 N heavier for 6 s, more than its 161 N of heave: it sinks with the thrusters at
    their limit; the offset gone, it climbs back and stops at the depth held, not above it."""
    t, depth, held, _ = _hold(tmp_path, "bluerov2_heavy", ["-250@8", "0@14"], 32.0)
    sunk = depth[(t >= 8.0) & (t < 16.0)]
    assert np.max(sunk) - held > 1.0                            # it really was overpowered
    back = t >= 16.0
    assert np.min(depth[back] - held) >= -0.05                  # no overshoot above
    assert np.max(np.abs(depth[t >= 26.0] - held)) <= 0.05
