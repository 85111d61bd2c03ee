"""The simulator's seabed (issue 26 item 3): flat, sloped or a CSV grid; the DVL's bottom lock
between the description's altitudes and below its turn-rate limit, its confidence falling toward
the edges; the echo sounder's range and signal quality; the scenario file and ``--seabed``."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from hal.vehicle import load_vehicle
from sim_bridge.__main__ import build_parser, config_from_args
from sim_bridge.scenario import SimulatorScenarioError, parse_scenario
from sim_bridge.seabed import FlatSeabed, GridSeabed, SeabedError, SlopedSeabed, parse_seabed
from sim_bridge.sensors import (
    INVALID_SIGNAL_PCT,
    DvlSample,
    RangeSample,
    SensorConfig,
    SensorSuite,
)

UKWIAL = load_vehicle("ukwial")
DVL = UKWIAL.dvl
SOUNDER = UKWIAL.rangefinder


def _samples(depth_m: float, *, seabed_m: float = 40.0, rates: tuple[float, ...] = (0.0,) * 3,
             roll_rad: float = 0.0, seconds: float = 1.0) -> list[object]:
    """What the sensors report over ``seconds`` at a fixed state above a flat seabed."""
    suite = SensorSuite(SensorConfig(rangefinder_noise_m=0.0), seed=3,
                        seabed=FlatSeabed(seabed_m), dvl=DVL, rangefinder=SOUNDER)
    state = (0.0, 0.0, depth_m, roll_rad, 0.0, 0.0, 0.0, 0.0, 0.0, *rates)
    out: list[object] = []
    for k in range(round(seconds * 100)):
        out += suite.sample(k / 100, state, 0.01)
    return out


def _confidences(depth_m: float, *, seabed_m: float = 40.0,
                 rates: tuple[float, ...] = (0.0,) * 3) -> set[float]:
    """The DVL's confidences (%) over a second at a fixed state above a flat seabed."""
    return {s.confidence_pct for s in _samples(depth_m, seabed_m=seabed_m, rates=rates)
            if isinstance(s, DvlSample)}


def test_the_three_seabeds_give_their_depths_and_bad_ones_are_refused(tmp_path: Path) -> None:
    assert parse_seabed("30").depth_m(5.0, -7.0) == 30.0
    slope = parse_seabed("30,0.1,90")
    assert isinstance(slope, SlopedSeabed)
    assert (slope.depth_m(0.0, 10.0), slope.depth_m(0.0, -10.0),
            slope.depth_m(50.0, 0.0)) == pytest.approx((31.0, 29.0, 30.0))
    bed = tmp_path / "bed.csv"
    bed.write_text("north\\east, 0, 10, 20\n0, 12.0, 12.5, 13.0\n10, 11.0, 11.5, 12.0\n")
    grid = parse_seabed(str(bed))
    assert isinstance(grid, GridSeabed)
    assert grid.depth_m(5.0, 5.0) == pytest.approx(11.75)        # bilinear in the cell
    assert grid.depth_m(-50.0, 100.0) == pytest.approx(13.0)     # held at the corner beyond it
    for text, reason in (("deep", "expected DEPTH"), ("30,0.1", "expected DEPTH"),
                         ("-5", "> 0 m"), (str(tmp_path / "none.csv"), "cannot read")):
        with pytest.raises(SeabedError, match=reason):
            parse_seabed(text)
    bed.write_text("n\\e, 0, 10\n0, 12, -1\n10, 11, 11\n")
    with pytest.raises(SeabedError, match="> 0 m"):
        GridSeabed.from_csv(bed)


def test_bottom_lock_comes_and_goes_with_the_altitude() -> None:
    """Ukwiał's DVL locks from 0.5 m to 60 m above the bed; in the top fifth of that span its
    confidence falls toward 20 %; out of it the report is invalid (confidence 0, no motion)."""
    assert DVL is not None and (DVL.min_altitude_m, DVL.max_altitude_m) == (0.5, 60.0)
    assert _confidences(20.0, seabed_m=40.0) == {100.0}              # 20 m up: full lock
    edge = _confidences(20.0, seabed_m=20.0 + 55.0)                  # 55 m up: near the top
    assert len(edge) == 1 and 20.0 < edge.pop() < 100.0
    assert _confidences(20.0, seabed_m=20.0 + 61.0) == {0.0}         # above its range
    assert _confidences(20.0, seabed_m=20.3) == {0.0}                # closer than 0.5 m
    lost = [s for s in _samples(20.0, seabed_m=81.0) if isinstance(s, DvlSample)]
    assert all(s.position_delta_m == (0.0, 0.0, 0.0) for s in lost)


def test_bottom_lock_is_lost_in_a_steep_turn_and_degrades_before() -> None:
    assert DVL is not None
    limit = DVL.max_rate_rad_s
    assert _confidences(20.0, rates=(0.0, 0.0, 0.5 * limit)) == {100.0}
    turning = _confidences(20.0, rates=(0.0, 0.0, 0.95 * limit)).pop()
    assert 20.0 < turning < 100.0
    assert _confidences(20.0, rates=(0.0, 0.3 * limit, 1.0 * limit)) == {0.0}


def test_the_echo_sounder_reports_the_altitude_within_its_span_and_invalid_beyond() -> None:
    assert SOUNDER is not None and SOUNDER.max_distance_m == 30.0
    ranges = [s for s in _samples(10.0, seabed_m=12.0) if isinstance(s, RangeSample)]
    assert len(ranges) == 10                                          # 10 Hz
    assert {(round(s.distance_m, 6), s.quality_pct) for s in ranges} == {(2.0, 100)}
    assert {(s.min_distance_m, s.max_distance_m) for s in ranges} == {(0.5, 30.0)}
    tilted = next(s for s in _samples(10.0, seabed_m=12.0, roll_rad=math.radians(25.0))
                  if isinstance(s, RangeSample))
    assert tilted.distance_m == pytest.approx(2.0 / math.cos(math.radians(10.0)))
    far = [s for s in _samples(5.0, seabed_m=40.0) if isinstance(s, RangeSample)]
    assert {(s.distance_m, s.quality_pct) for s in far} == {(30.0, INVALID_SIGNAL_PCT)}
    near_top = next(s for s in _samples(5.0, seabed_m=5.0 + 28.0) if isinstance(s, RangeSample))
    assert 20 <= near_top.quality_pct < 90                            # below ArduSub's 90 %
    assert not any(isinstance(s, RangeSample) for s in SensorSuite(rangefinder=SOUNDER).sample(
        0.0, (0.0,) * 12, 0.01))                                      # no seabed: no echo


def test_the_scenario_file_and_the_command_line_carry_the_seabed(tmp_path: Path) -> None:
    scenario = parse_scenario({"seabed": {"depth_m": 12.0, "grade": 0.05, "toward_deg": 0.0}},
                              str(tmp_path / "s.toml"), 6)
    assert scenario.seabed is not None and scenario.seabed.depth_m(10.0, 0.0) == 12.5
    (tmp_path / "bed.csv").write_text("n\\e, 0, 10\n0, 12, 12\n10, 14, 14\n")
    grid = parse_scenario({"seabed": {"file": "bed.csv"}}, str(tmp_path / "s.toml"), 6).seabed
    assert grid is not None and grid.depth_m(5.0, 5.0) == 13.0      # relative to the scenario
    for table, reason in (({"depth_m": -1.0}, "seabed: seabed depth"),
                          ({"depth": 1.0}, "seabed.depth: unknown key"),
                          ({"file": "bed.csv", "depth_m": 3.0}, "seabed.file")):
        with pytest.raises(SimulatorScenarioError, match=reason):
            parse_scenario({"seabed": table}, "s.toml", 6)
    args = build_parser().parse_args(["--seabed", "20"])
    config = config_from_args(args, 6, scenario)
    assert config.seabed == FlatSeabed(20.0)                         # the option wins
    run = subprocess.run([sys.executable, "-m", "sim_bridge", "--seabed", "deep"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "seabed 'deep'" in run.stderr
