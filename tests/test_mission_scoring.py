"""Scoring a run from its truth: track errors along the paper's track, waypoints, saturation,
energy; the run scenarios and their errors; the comparison table."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mission.files import load_mission_file, shipped_mission_path
from mission.tools import results as scoring
from mission.tools.campaign import campaign_runs
from mission.tools.compare import fault_table, markdown_table
from mission.tools.fault_names import blamed_thrusters, named_modes
from mission.tools.runner import track_of, write_vehicle
from mission.tools.scenario import (
    CAMPAIGN_BASES,
    RunScenarioError,
    available_scenarios,
    load_scenario,
)

PAPER = [(10, 10, 0), (10, 90, 90), (30, 90, 0), (30, 10, 270), (60, 10, 0), (60, 90, 90)]


def _track() -> list[scoring.Waypoint]:
    return [scoring.Waypoint(x, y, 5.0, math.radians(h)) for x, y, h in PAPER]


def _flown(offset_m: float, samples_per_leg: int = 200) -> np.ndarray:
    """A path along the paper's track, ``offset_m`` to the right of each leg, heading along it."""
    rows = []
    for (x0, y0, _), (x1, y1, h) in zip(PAPER, PAPER[1:], strict=False):
        d = np.array([x1 - x0, y1 - y0], float)
        d /= np.linalg.norm(d)
        right = np.array([-d[1], d[0]])
        for s in np.linspace(0.0, 1.0, samples_per_leg, endpoint=False):
            p = np.array([x0, y0]) + s * np.array([x1 - x0, y1 - y0]) + offset_m * right
            rows.append([p[0], p[1], 5.2, 0.0, 0.0, math.radians(h) + 0.01])
    return np.array(rows)


def test_shipped_track_is_the_papers() -> None:
    mission = load_mission_file(shipped_mission_path("paper-track-local.waypoints"))
    track = track_of(mission, {"x_m": 10.0, "y_m": 10.0, "z_m": 5.0, "heading_deg": 0.0})
    assert [(round(p.north_m, 3), round(p.east_m, 3), round(math.degrees(p.heading_rad)) % 360)
            for p in track] == [(x, y, h) for x, y, h in PAPER]


def test_cross_track_heading_and_depth_errors_along_the_track() -> None:
    flown = _flown(0.3)
    errors = scoring.track_errors(flown, _track())
    corners = np.array([(x, y) for x, y, _ in PAPER])
    clear = np.min(np.linalg.norm(flown[:, None, :2] - corners[None], axis=2), axis=1) > 3.0
    assert np.allclose(errors.cross_track_m[clear], 0.3)
    assert np.allclose(errors.heading_error_rad[clear], 0.01, atol=1e-9)
    assert np.allclose(errors.depth_error_m, 0.2)
    assert list(np.unique(errors.leg)) == [0, 1, 2, 3, 4]
    assert np.all(np.diff(errors.leg) >= 0)


def test_waypoints_reached_in_order_only() -> None:
    flown = _flown(0.0)
    assert scoring.waypoints_reached(np.vstack([flown, [[60, 90, 5, 0, 0, 0]]]), _track(),
                                     1.0) == 5
    assert scoring.waypoints_reached(flown[: len(flown) // 2], _track(), 1.0) == 2


def test_saturation_and_energy() -> None:
    thrust = np.array([[74.5, 0.0], [10.0, -75.0], [10.0, 10.0], [0.0, 0.0]])
    low, high = np.array([-75.0, -75.0]), np.array([75.0, 75.0])
    assert scoring.saturated_fraction(thrust, low, high) == 0.5
    assert scoring.energy_wh(np.array([0.0, 1800.0, 3600.0]), np.array([100.0] * 3)) == 100.0


def test_shipped_scenarios_load_and_75n_writes_the_limit_into_the_vehicle(tmp_path: Path) -> None:
    names = available_scenarios()
    assert {"garus-nominal", "garus-thruster3-off", "garus-thruster3-fails", "garus-75n-nominal",
            "garus-75n-thruster3-off", "garus-75n-thruster3-fails"} <= set(names)
    scenario = load_scenario("garus-75n-thruster3-off")
    assert scenario.thrust_limit_n == 75.0 and scenario.faults()[0]["thruster"] == 3
    from hal.vehicle import load_vehicle_file
    vehicle = load_vehicle_file(write_vehicle(scenario, tmp_path))
    assert {t.max_forward_n for t in vehicle.thrusters} == {75.0}


def test_every_shipped_frame_flies_the_paper_track_in_a_shipped_scenario_and_the_campaign() -> None:
    for name in ("bluerov2-nominal", "bluerov2-thruster1-fails", "bluerov2-25n-nominal",
                 "bluerov2-25n-thruster1-fails"):
        scenario = load_scenario(name)
        assert scenario.vehicle == "bluerov2_heavy"
        assert scenario.mission == "paper-track-local.waypoints"
        assert scenario.thrust_limit_n == (25.0 if "25n" in name else None)
        assert [f["thruster"] for f in scenario.faults()] == ([1] if "fails" in name else [])
    runs = [run for base in CAMPAIGN_BASES for run in campaign_runs(quick=True, base=base)]
    levels = {(r.name.split("-")[0], r.thrust_limit_n) for r in runs}
    assert levels == {("ukwial", None), ("ukwial", 75.0), ("bluerov2_heavy", None),
                      ("bluerov2_heavy", 25.0)}
    assert len({r.name for r in runs}) == len(runs)


@pytest.mark.parametrize(("text", "message"), [
    ('vehicle = "ukwial"\nmission = "m"\nspeed = 3\n', "unknown field(s) speed"),
    ('vehicle = "ukwial"\nmission = "m"\ntimeout_s = -1\n', "timeout_s: must be > 0"),
    ('mission = "m"\n', "vehicle: must name a vehicle"),
    ('vehicle = "ukwial"\nmission = "m"\nseed = 1.5\n', "seed: must be an integer"),
    ("vehicle = [\n", "not valid TOML"),
])
def test_bad_scenarios_are_refused_naming_the_field(tmp_path: Path, text: str,
                                                    message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(RunScenarioError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_scenario(path)


def test_unknown_scenario_lists_the_shipped_ones() -> None:
    with pytest.raises(RunScenarioError,
                       match="shipped: bluerov2-25n-nominal, .*garus-75n-nominal"):
        load_scenario("nope")


def test_comparison_table_has_a_row_per_run() -> None:
    rows = [{"scenario": "a", "rms_cross_track_m": 0.1234, "mission_complete": True,
             "faults": [{"thruster": 3, "mode": "dead", "injected_at_s": 10.0,
                         "detected_at_s": 10.08}]},
            {"scenario": "b", "rms_cross_track_m": math.nan, "faults": []}]
    table = markdown_table(rows).splitlines()
    assert len(table) == 4
    assert "| a |" in table[2] and "0.123" in table[2] and "3 dead: 0.08 s" in table[2]
    assert "| b |" in table[3] and "–" in table[3]


def _fault_run(faults: list[dict], *, complete: bool = True, blamed: tuple[int, ...] = (),
               events: tuple[str, ...] = ()) -> dict:
    return {"mission_complete": complete, "rms_cross_track_m": 0.137, "faults": faults,
            "blamed": list(blamed), "events": [{"t_s": 90.0, "text": t} for t in events]}


def test_statustexts_name_the_simulators_modes_and_healthy_thrusters_blamed_are_found() -> None:
    assert named_modes("Thruster 2 failed: stuck at 85 N") == ("stuck",)
    assert named_modes("Thruster 1 failed: no telemetry for 0.08 s") == ("telemetry_lost",
                                                                        "esc_offline")
    assert named_modes("Thruster 3 failed: prop lost or stuck, 311 rpm") == ("propeller_lost",
                                                                            "stuck")
    assert named_modes("Thruster 3 at 55 % of its thrust") == ("degraded",)
    assert named_modes("Thruster 3 failed: 3 ESC errors in 1 s") == ()
    assert named_modes(None) == ()
    texts = ["Armed", "Thruster 2 failed: stuck at 85 N", "Thruster 1 at 17 % of its thrust",
             "Thruster 1 failed: 7 % of its thrust", "ESC telemetry lost on all thrusters"]
    assert blamed_thrusters(texts, [2]) == [1]
    assert blamed_thrusters(texts, [1, 2]) == []


def test_fault_table_has_a_row_per_mode_a_column_per_thruster_and_the_pairs_and_healthy() -> None:
    def fault(n: int, mode: str, named: list[str]) -> dict:
        return {"thruster": n, "mode": mode, "injected_at_s": 85.0, "detected_at_s": 85.9,
                "named": named}
    table = fault_table([
        _fault_run([fault(2, "stuck", ["stuck"])]),
        _fault_run([fault(5, "stuck", ["dead"])], complete=False,
                   events=("Lost DOF Z M: thrusters", "Mode POSHOLD")),
        _fault_run([fault(1, "dead", ["dead"])], blamed=(3,)),
        _fault_run([fault(1, "dead", ["dead"]), fault(2, "dead", ["dead"])], complete=False,
                   events=("Lost DOF Y N: thrusters", "Mode POSHOLD")),
        _fault_run([]), {"scenario": "x", "failure": "could not start"}])
    lines = table.splitlines()
    assert lines[0] == "| mode | thruster 1 | thruster 2 | thruster 5 |"
    assert lines[2] == ("| stuck | – | 0.90 s ✓ 0.137 m | 0.90 s as dead not completed: lost Z M "
                        "→ POSHOLD |")
    assert lines[3] == "| dead | 0.90 s ✓ 0.137 m, blamed 3 | – | – |"
    assert "| 1+2 dead | 1 dead: 0.90 s; 2 dead: 0.90 s | Lost DOF Y N: thrusters → Mode " \
           "POSHOLD |" in lines
    assert lines[-1] == ("1 fault-free runs: 1 completed, RMS cross-track 0.137–0.137 m, "
                         "thrusters reported: none")


def test_the_shipped_surftrak_scenario_is_a_pilot_run_over_a_slope_and_bad_pilots_are_refused(
        tmp_path: Path) -> None:
    scenario = load_scenario("garus-surftrak")
    assert scenario.pilot is not None and scenario.mission == ""
    assert (scenario.pilot.mode, scenario.pilot.sticks) == ("SURFTRAK", (80, 0, 500, 0))
    assert scenario.simulator["seabed"]["grade"] == 0.1
    path = tmp_path / "bad.toml"
    for pilot, message in (('mode = "SURFTRAK"\nsticks = [0, 0, 1500, 0]\nduration_s = 9',
                            "pilot.sticks"),
                           ('sticks = [0, 0, 500, 0]\nduration_s = 9', "pilot.mode"),
                           ('mode = "SURFTRAK"\nsticks = [0, 0, 500, 0]\nhow = 1', "pilot:")):
        path.write_text(f'vehicle = "ukwial"\n[pilot]\n{pilot}\n')
        with pytest.raises(RunScenarioError, match=message):
            load_scenario(path)
    path.write_text('vehicle = "ukwial"\nmission = "m"\n[pilot]\nmode = "SURFTRAK"\n'
                    'sticks = [0, 0, 500, 0]\nduration_s = 9\n')
    with pytest.raises(RunScenarioError, match="a \\[pilot\\] run flies no mission"):
        load_scenario(path)
