"""Partial faults in the mission tools: the scenarios, the campaign's runs, results.json's fault
entries (estimated effectiveness, detection at the first crossing of the reporting threshold)
and the table's partial-fault column."""

from __future__ import annotations

from types import SimpleNamespace

from mission.tools.campaign import campaign_runs
from mission.tools.compare import markdown_table, partial_text
from mission.tools.runner import FlightLog, RunOptions, _fault_records
from mission.tools.scenario import PARTIAL_FAULTS, load_scenario


def _named_value(name: str, value: float) -> SimpleNamespace:
    return SimpleNamespace(get_type=lambda: "NAMED_VALUE_FLOAT", name=name, value=value,
                           time_boot_ms=None)


def _statustext(text: str) -> SimpleNamespace:
    return SimpleNamespace(get_type=lambda: "STATUSTEXT", text=text, time_boot_ms=None)


def test_a_partial_fault_is_detected_when_the_confident_estimate_first_crosses_the_threshold():
    """At 86 s the estimate is below the threshold but unsure (σ 0.2): not a detection."""
    scenario = load_scenario("garus-thruster3-degraded")
    flight = FlightLog()
    for t, e3, sigma3 in [(80.0, 1.0, 0.02), (86.0, 0.7, 0.2), (89.0, 0.95, 0.03),
                          (90.0, 0.79, 0.03), (91.0, 0.82, 0.03), (93.0, 0.6, 0.02),
                          (200.0, 0.52, 0.01)]:
        flight.sim_time_s = t
        flight.take(_named_value("THR_SIG_3", sigma3))     # (it comes after its THR_EFF_3:
        flight.take(_named_value("THR_EFF_3", e3))         # here first, for the test's sake)
        flight.take(_named_value("THR_EFF_1", 1.0))
    flight.sim_time_s = 92.0
    flight.take(_statustext("Thruster 3 at 79 % of its thrust"))
    fault, = _fault_records(scenario, RunOptions(out_dir=None), flight)  # type: ignore[arg-type]
    assert (fault["thruster"], fault["mode"], fault["factor"]) == (3, "degraded", 0.5)
    assert fault["detected_at_s"] == 90.0 and fault["estimated_effectiveness"] == 0.52
    assert fault["reason"] == "Thruster 3 at 79 % of its thrust"


def test_a_missed_partial_fault_says_so_and_a_dead_one_keeps_its_statustext():
    flight = FlightLog()
    flight.sim_time_s = 100.0
    flight.take(_named_value("THR_EFF_3", 0.9))
    flight.take(_statustext("Thruster 3 at 85 % of its thrust"))   # before a later crossing
    missed, = _fault_records(load_scenario("garus-thruster3-degraded"),
                             RunOptions(out_dir=None), flight)     # type: ignore[arg-type]
    assert missed["detected_at_s"] is None and missed["estimated_effectiveness"] == 0.9
    flight.take(_statustext("Thruster 3 failed: no telemetry for 0.07 s"))
    dead, = _fault_records(load_scenario("garus-thruster3-fails"),
                           RunOptions(out_dir=None), flight)       # type: ignore[arg-type]
    assert dead["detected_at_s"] == 100.0 and dead["reason"].startswith("Thruster 3 failed")


def test_the_campaign_runs_each_partial_fault_on_each_horizontal_thruster():
    runs = campaign_runs(quick=False)
    partial = {(r.faults[0][0], r.faults[0][1], r.thrust_limit_n) for r in runs
               if len(r.faults) == 1 and r.faults[0][1] in PARTIAL_FAULTS}
    for limit in (None, 75.0):
        for thruster in (1, 2, 3, 4):
            for mode in PARTIAL_FAULTS:
                assert (thruster, mode, limit) in partial
    assert not any(n in (5, 6) and mode != "degraded=0.5" for n, mode, _ in partial)
    scenario = next(r for r in runs if r.faults == ((2, "degraded=0.2"),)).scenario()
    assert scenario.simulator["fault"] == [{"thruster": 2, "mode": "degraded", "factor": 0.2,
                                            "at_s": 85.0}]
    assert any(r.faults == ((3, "degraded=0.5"),) for r in campaign_runs(quick=True))


def test_the_table_has_a_partial_fault_column():
    rows = [{"scenario": "p", "faults": [{"thruster": 3, "mode": "degraded", "factor": 0.5,
                                          "injected_at_s": 85.0, "detected_at_s": 93.0,
                                          "estimated_effectiveness": 0.493}]},
            {"scenario": "d", "faults": [{"thruster": 3, "mode": "dead", "injected_at_s": 85.0,
                                          "detected_at_s": 85.1}]}]
    table = markdown_table(rows).splitlines()
    assert "partial fault" in table[0]
    assert "3 degraded=0.5: 8.00 s" in table[2] and "| 3: 0.49 (0.5) |" in table[2]
    assert partial_text(rows[1]) == "–"


def test_a_run_with_a_partial_fault_end_to_end_scores_the_estimate(tmp_path):
    """Simulator and autopilot processes, a ground station over MAVLink: thruster 3 at half
    thrust from mid-leg; results.json's fault entry has the estimate streamed at the end and
    when it first fell below the reporting threshold. (How close and how fast: the in-process
    tests in tests/test_effectiveness.py, which are deterministic; a run through processes is
    not, the ground station's commands land at wall-clock moments.)"""
    from hal.mavlink import mavlink2
    from mission.files import save_wpl
    from mission.items import Mission, MissionItem
    from mission.tools.runner import run_scenario

    def wp(north: float, east: float, heading: float) -> MissionItem:
        return MissionItem(command=mavlink2.MAV_CMD_NAV_WAYPOINT,
                           frame=mavlink2.MAV_FRAME_LOCAL_NED, param2=1.0, param4=heading,
                           x=north, y=east, z=5.0)

    save_wpl(tmp_path / "turns.waypoints",
             Mission((wp(10, 60, 90), wp(10, 90, 90), wp(30, 90, 0), wp(30, 70, 270))))
    path = tmp_path / "partial.toml"
    path.write_text(f'''description = "a leg east, north, west; thruster 3 at half thrust"
vehicle = "ukwial"
mission = "{tmp_path / 'turns.waypoints'}"
seed = 1
timeout_s = 200.0
loop_rate_hz = 50.0

[params]
THR_EFF_ENABLE = 1

[simulator.start]
x_m = 10.0
y_m = 60.0
z_m = 5.0
heading_deg = 90.0

[[simulator.current]]
speed_m_s = 0.3
direction_deg = 135.0

[[simulator.fault]]
thruster = 3
mode = "degraded"
factor = 0.5
at_s = 20.0
''')
    results = run_scenario(load_scenario(path), RunOptions(out_dir=tmp_path / "run",
                                                           progress=False))
    assert results["mission_complete"], results.get("failure")
    fault, = results["faults"]
    assert (fault["mode"], fault["factor"]) == ("degraded", 0.5)
    assert fault["estimated_effectiveness"] < 0.8                     # found degraded
    assert fault["detected_at_s"] is not None and fault["detected_at_s"] > 20.0
    assert fault["reason"].startswith("Thruster 3 at ")
    assert f"| 3: {fault['estimated_effectiveness']:.2f} (0.5) |" in markdown_table([results])
