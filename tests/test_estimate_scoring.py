"""The estimate's error against the truth (issue 26 item 6): the figures of a known truth and
estimate pair, read from real files (a loop log as the autopilot writes it, a truth file as the
simulator writes it); the DVL outages a scenario names reach the simulator and its truth file;
a run's parameters overridden on the command line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hal.vehicle import load_vehicle
from mission.tools.cli import _param_overrides
from mission.tools.compare import markdown_table
from mission.tools.estimate_error import (
    dvl_outages,
    estimate_figures,
    read_estimate,
    run_estimate_figures,
)
from mission.tools.param_file import ParamInputError
from mission.tools.plots import plot_estimate
from mission.tools.report import report_run
from mission.tools.scenario import load_scenario
from sim_bridge.scenario import SimulatorScenarioError, parse_scenario
from sim_bridge.simulator import Simulator, SimulatorConfig
from sim_bridge.truth import write_npz


def _truth(t_s: np.ndarray, meta: dict[str, object]) -> dict[str, np.ndarray]:
    """A vehicle running north at 1 m/s from the origin, east 0: truth arrays as the
    simulator's file holds them (only those the scoring reads)."""
    eta = np.zeros((len(t_s), 6))
    eta[:, 0] = t_s
    return {"t_s": t_s, "eta": eta, "meta": np.array(json.dumps(meta))}


def _loop_csv(folder: Path, rows: list[tuple[float, float, float, float]]) -> None:
    """A loop log with the columns the scoring reads among others, as ``folder/loop.csv``."""
    lines = ["t_s,mode,north_m,east_m,pos_ok,pos_sigma_m"]
    lines += [f"{t},3,{n},{e},1,{s}" for t, n, e, s in rows]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "loop.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")


def test_the_figures_of_a_known_estimate_against_a_known_truth(tmp_path: Path) -> None:
    # truth: 1 m/s north; the estimate (a row every 0.25 s) lags 1 m behind it, but from 20 s
    # to 30 s (a DVL outage) it drifts 0.3 m/s east, its last row in it (29.75 s) 2.925 m east
    # with σ 2.45 m; from 30 s (the DVL back) it is 1 m behind again
    t = np.arange(0.0, 40.001, 0.01)
    truth = _truth(t, {"sensor_faults": [
        {"text": "dvl:lost@20-30", "sensor": "dvl", "mode": "lost", "start_s": 20.0,
         "end_s": 30.0},
        {"text": "usbl:outage@5", "sensor": "usbl", "mode": "outage", "start_s": 5.0,
         "end_s": None}]})
    rows = []
    for k in range(0, 41 * 4):
        ts = k * 0.25
        lost = 20.0 <= ts < 30.0
        rows.append((ts, ts - 1.0, 0.3 * (ts - 20.0) if lost else 0.0,
                     0.5 + 0.2 * (ts - 20.0) if lost else 0.5))
    # the autopilot's log folder of this start, and of an earlier start that is not scored
    _loop_csv(tmp_path / "20261224-092734", rows)
    _loop_csv(tmp_path / "20261224-081500", [(ts, 100.0, 100.0, 1.0) for ts, *_ in rows])
    figures = run_estimate_figures(tmp_path, truth, (10.0, 40.0))
    errors = np.array([math.hypot(1.0, e) for ts, _, e, _ in rows if 10.0 <= ts <= 40.0])
    assert figures["rms_position_error_m"] == pytest.approx(float(np.sqrt(np.mean(errors ** 2))))
    assert figures["max_position_error_m"] == pytest.approx(math.hypot(1.0, 2.925))
    assert figures["outage_end_position_error_m"] == pytest.approx(math.hypot(1.0, 2.925))
    (outage,) = figures["dvl_outages"]
    assert outage["start_s"] == 20.0 and outage["end_s"] == 30.0
    assert outage["distance_m"] == pytest.approx(10.0, abs=0.02)      # 10 s at 1 m/s
    assert outage["end_position_sigma_m"] == pytest.approx(2.45)
    # an outage outside the window is not counted; no loop log: no figures, no crash
    assert run_estimate_figures(tmp_path, truth, (31.0, 40.0))["outage_end_position_error_m"] \
        is None
    empty = estimate_figures(None, t, truth["eta"], [(20.0, 30.0)], (0.0, 40.0))
    assert math.isnan(empty["rms_position_error_m"]) and empty["dvl_outages"] == []
    # the plot: estimate and truth with the 3σ band, the outage shaded
    path = plot_estimate(truth, read_estimate(tmp_path), tmp_path, title="known pair",
                         window=(10.0, 40.0), outages=[(20.0, 30.0)])
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_an_outage_without_an_end_lasts_to_the_end_and_only_dvl_outages_count() -> None:
    faults = [{"sensor": "dvl", "mode": "outage", "start_s": 50.0, "end_s": None},
              {"sensor": "dvl", "mode": "stuck", "start_s": 5.0, "end_s": 9.0},
              {"sensor": "usbl", "mode": "outage", "start_s": 1.0, "end_s": 2.0},
              {"sensor": "dvl", "mode": "lost", "start_s": 10.0, "end_s": 12.0}]
    assert dvl_outages({"sensor_faults": faults}, 80.0) == [(10.0, 12.0), (50.0, 80.0)]
    assert dvl_outages({}, 80.0) == []


def test_a_simulator_scenario_names_its_sensor_faults_and_the_truth_lists_them(
        tmp_path: Path) -> None:
    scenario = parse_scenario({"sensor_faults": ["dvl:lost@1-2", "usbl:outage@0.5"]}, "s.toml",
                              4)
    assert [f.describe() for f in scenario.sensor_faults] == ["dvl:lost@1-2", "usbl:outage@0.5"]
    for bad, says in ((["dvl:gone@1"], "sensor_faults: .*no mode 'gone'"),
                      ("dvl:lost@1", "must be a list of texts")):
        with pytest.raises(SimulatorScenarioError, match=says):
            parse_scenario({"sensor_faults": bad}, "s.toml", 4)
    vehicle = load_vehicle("ukwial")
    sim = Simulator(vehicle, SimulatorConfig(loop_rate_hz=100.0,
                                             sensor_faults=scenario.sensor_faults))
    sim.step([0] * len(vehicle.thrusters))
    path = write_npz(tmp_path / "truth.npz", sim.truth.arrays())
    meta = json.loads(str(np.load(path)["meta"]))
    assert meta["sensor_faults"] == [
        {"text": "dvl:lost@1-2", "sensor": "dvl", "mode": "lost", "start_s": 1.0, "end_s": 2.0},
        {"text": "usbl:outage@0.5", "sensor": "usbl", "mode": "outage", "start_s": 0.5,
         "end_s": None}]


def test_the_shipped_outage_scenario_and_a_parameter_overridden_for_a_run() -> None:
    scenario = load_scenario("garus-dvl-outage")
    assert scenario.simulator["model_error"] == 0.2
    assert scenario.simulator["sensor_faults"] == ["usbl:outage@10", "dvl:lost@115-175"]
    assert scenario.mission == "paper-track-local.waypoints"
    parse_scenario({k: v for k, v in scenario.simulator.items()}, "garus-dvl-outage.toml", 4)
    assert _param_overrides(["FS_EKF_ACTION=0", " WPNAV_SPEED = 50 "]) == {
        "FS_EKF_ACTION": 0.0, "WPNAV_SPEED": 50.0}
    for bad in ("FS_EKF_ACTION", "=3", "WPNAV_SPEED=fast"):
        with pytest.raises(ParamInputError):
            _param_overrides([bad])


def test_the_run_report_says_the_estimates_error_and_each_outages_end(tmp_path: Path) -> None:
    results = {"scenario": "s", "mission_complete": True, "rms_position_error_m": 0.42,
               "max_position_error_m": 1.3, "dvl_outages": [
                   {"start_s": 130.0, "end_s": 190.0, "end_position_error_m": 1.25,
                    "end_position_sigma_m": 0.9, "distance_m": 60.2}]}
    assert ("position estimate against the truth: RMS 0.42 m, max 1.30 m; DVL outage 130–190 "
            "s: 1.25 m off at its end (σ 0.90 m, 60.2 m flown)") in report_run(tmp_path, results)
    results["rms_position_error_m"] = math.nan           # a run without a loop log
    assert "position estimate" not in report_run(tmp_path, results)


def test_the_comparison_table_puts_the_estimates_errors_side_by_side() -> None:
    aided = {"scenario": "garus-dvl-outage", "rms_position_error_m": 0.61,
             "outage_end_position_error_m": 1.234}
    unaided = {"scenario": "garus-dvl-outage", "rms_position_error_m": 42.1,
               "outage_end_position_error_m": None}
    header, _, *rows = markdown_table([aided, unaided]).splitlines()
    titles = [c.strip() for c in header.strip("|").split("|")]
    cells = [[c.strip() for c in row.strip("|").split("|")] for row in rows]
    nav, end = titles.index("RMS nav error m"), titles.index("DVL outage end error m")
    assert (cells[0][nav], cells[0][end]) == ("0.61", "1.23")
    assert (cells[1][nav], cells[1][end]) == ("42.10", "–")
