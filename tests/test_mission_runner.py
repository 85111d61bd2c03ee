"""The scenario runner, the ground-station command line and campaigns, end to end: real simulator
and autopilot processes, a real ground station over MAVLink, real files. Short runs (a 15 m leg)
keep the suite fast; the paper's full track is `make demo`."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from hal.mavlink import mavlink2
from mission.files import save_wpl
from mission.items import Mission, MissionItem
from mission.tools.campaign import CampaignRun, run_many
from mission.tools.runner import RunError, RunOptions, run_scenario
from mission.tools.scenario import load_scenario
from tests.stack import Stack

SCHEMA = {"scenario": str, "vehicle": str, "seed": int, "mission_complete": bool,
          "waypoints_reached": int, "waypoints_total": int, "sim_duration_s": float,
          "wall_s": float, "rms_cross_track_m": float, "max_cross_track_m": float,
          "max_depth_error_m": float,
          "rms_heading_error_deg": float, "rms_depth_error_m": float, "max_thrust_n": float,
          "saturated_fraction": float, "energy_wh": float, "faults": list,
          "rms_position_error_m": float, "max_position_error_m": float, "dvl_outages": list,
          "params": dict}


def _wp(north: float, east: float, heading: float) -> MissionItem:
    return MissionItem(command=mavlink2.MAV_CMD_NAV_WAYPOINT, frame=mavlink2.MAV_FRAME_LOCAL_NED,
                       param2=1.0, param4=heading, x=north, y=east, z=5.0)


def _short_scenario(folder: Path, *, fault: str = "", extra: str = "") -> Path:
    mission = Mission((_wp(0, 0, 0), _wp(10, 10, 90), _wp(10, 25, 90)))
    save_wpl(folder / "short.waypoints", mission)
    faults = ""
    if fault:
        number, mode, at = fault.split(":")
        faults = f'\n[[simulator.fault]]\nthruster = {number}\nmode = "{mode}"\nat_s = {at}\n'
    path = folder / "short.toml"
    path.write_text(f'''description = "a 15 m leg east"
vehicle = "ukwial"
mission = "{folder / 'short.waypoints'}"
seed = 3
timeout_s = 150.0
loop_rate_hz = 100.0
{extra}
[simulator.start]
x_m = 10.0
y_m = 10.0
z_m = 5.0
heading_deg = 90.0

[[simulator.current]]
speed_m_s = 0.3
direction_deg = 135.0
{faults}''')
    return path


def test_a_short_run_end_to_end_writes_results_plots_and_logs(tmp_path: Path) -> None:
    scenario = load_scenario(_short_scenario(tmp_path, fault="3:dead:5.0"))
    out = tmp_path / "run"
    results = run_scenario(scenario, RunOptions(out_dir=out, progress=False))
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk == json.loads(json.dumps(results))
    for key, kind in SCHEMA.items():
        assert isinstance(on_disk[key], kind), (key, on_disk[key])
    assert on_disk["mission_complete"] and on_disk["waypoints_reached"] == 1
    assert on_disk["waypoints_total"] == 1
    assert on_disk["items_reached"] == [1, 2]  # MISSION_ITEM_REACHED for the start and the leg
    assert 0.0 <= on_disk["rms_cross_track_m"] < 1.0 and on_disk["rms_depth_error_m"] < 0.3
    assert 0 < on_disk["max_thrust_n"] <= 750.0 and on_disk["energy_wh"] > 0
    # the estimate against the truth, every sensor working: no outage to score the end of
    assert on_disk["rms_position_error_m"] <= on_disk["max_position_error_m"] < 1.5
    assert on_disk["dvl_outages"] == [] and on_disk["outage_end_position_error_m"] is None
    fault = on_disk["faults"][0]
    assert (fault["thruster"], fault["mode"], fault["injected_at_s"]) == (3, "dead", 5.0)
    assert 0 <= fault["detected_at_s"] - 5.0 <= 0.3
    assert fault["reason"].startswith("Thruster 3 failed")
    for name in ("truth.npz", "tracking.png", "track.png", "estimate.png", "summary.md",
                 "autopilot.log", "simulator.log", "ground.tlog", "vehicle.toml",
                 "simulator.toml"):
        assert (out / name).is_file(), name
    assert list(out.rglob("*.tlog")) and list(out.rglob("can.asc"))
    assert "a 15 m leg east" in (out / "summary.md").read_text()


def test_a_run_ends_when_a_failsafe_takes_the_vehicle_out_of_auto(tmp_path: Path) -> None:
    # both vertical thrusters: heave is lost (one alone holds the depth, pitch left to the hull)
    both = '[[simulator.fault]]\nthruster = 6\nmode = "dead"\nat_s = 3.0\n'
    scenario = load_scenario(_short_scenario(tmp_path, fault="5:dead:3.0", extra=both))
    results = run_scenario(scenario, RunOptions(out_dir=tmp_path / "run", progress=False))
    assert not results["mission_complete"]
    assert "left AUTO" in results["failure"] and "POSHOLD" in results["failure"]
    assert results["sim_duration_s"] < 30.0
    assert results["faults"][0]["detected_at_s"] is not None


def test_a_run_that_cannot_start_says_why_and_leaves_no_process(tmp_path: Path) -> None:
    scenario = load_scenario(_short_scenario(tmp_path, extra="[params]\nNO_SUCH_PARAM = 1\n"))
    out = tmp_path / "run"
    with pytest.raises(RunError, match="NO_SUCH_PARAM"):
        run_scenario(scenario, RunOptions(out_dir=out, progress=False))
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    assert left.stdout == ""


def test_campaign_on_a_dask_local_cluster(tmp_path: Path) -> None:
    distributed = pytest.importorskip("dask.distributed")
    base = _short_scenario(tmp_path, fault="3:dead:5.0")
    runs = [CampaignRun(f"c-{mode}", str(base), None, ((3, mode),), 3)
            for mode in ("dead", "stalled")]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        results = run_many([r.scenario() for r in runs], tmp_path / "campaign",
                           scheduler=cluster.scheduler_address)
    assert [r["scenario"] for r in results] == ["c-dead", "c-stalled"]
    assert all(r["mission_complete"] for r in results)
    assert [r["faults"][0]["mode"] for r in results] == ["dead", "stalled"]
    assert all(r["faults"][0]["detected_at_s"] is not None for r in results)
    assert "dead" in results[0]["faults"][0]["named"]     # "not turning": dead, or stuck at 0
    assert results[1]["faults"][0]["named"] == ["stalled"]
    assert all(r["blamed"] == [] for r in results)
    table = (tmp_path / "campaign" / "campaign.md").read_text()
    assert "c-dead" in table and "c-stalled" in table and "| 3 stalled |" in table
    finished = tmp_path / "campaign" / "c-dead" / "results.json"
    stamp = finished.stat().st_mtime_ns
    again = run_many([r.scenario() for r in runs], tmp_path / "campaign", resume=True)
    assert again == results and finished.stat().st_mtime_ns == stamp, "resumed: nothing re-run"


def _cli(*args: str, master: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mission", "--master", master, *args],
                          capture_output=True, text=True, timeout=120)


def test_ground_station_cli_against_the_real_autopilot(tmp_path: Path) -> None:
    from mission.tools.runner import free_port
    cli_port = free_port()
    stack = Stack(tmp_path, autopilot_args=["--gcs", f"udpout:127.0.0.1:{cli_port}"])
    master = f"udpin:127.0.0.1:{cli_port}"
    try:
        mission = Mission((_wp(0, 0, 0), _wp(10, 10, 90), _wp(10, 25, math.nan)))
        save_wpl(tmp_path / "m.waypoints", mission)
        done = _cli("upload", str(tmp_path / "m.waypoints"), master=master)
        assert done.returncode == 0 and "uploaded 3 items" in done.stdout, done.stderr
        done = _cli("download", str(tmp_path / "back.plan"), master=master)
        assert done.returncode == 0 and (tmp_path / "back.plan").is_file()
        assert _cli("param", "set", "WPNAV_SPEED", "45", master=master).stdout.strip() == \
            "WPNAV_SPEED 45"
        refused = _cli("param", "set", "WPNAV_SPEED", "99999", master=master)
        assert refused.returncode == 1 and "refused" in refused.stderr
        assert _cli("param", "get", "WPNAV_SPEED", master=master).stdout.strip() == \
            "WPNAV_SPEED 45"
        assert _cli("mode", "ALT_HOLD", master=master).returncode == 0
        assert _cli("arm", master=master).returncode == 0
        assert _cli("disarm", master=master).returncode == 0
        bad = _cli("mode", "WARP", master=master)
        assert bad.returncode == 1 and "unknown mode 'WARP'" in bad.stderr
        monitor = subprocess.Popen([sys.executable, "-m", "mission", "--master", master,
                                    "monitor"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True)
        try:
            _, shown = monitor.communicate(timeout=6)
        except subprocess.TimeoutExpired:
            monitor.terminate()
            _, shown = monitor.communicate(timeout=10)
        assert "ALT_HOLD disarmed" in shown and "rpm/" in shown and "mission" in shown
        nobody = _cli("--timeout", "1", "arm", master=f"udpin:127.0.0.1:{free_port()}")
        assert nobody.returncode == 1 and "no heartbeat" in nobody.stderr
    finally:
        stack.close()
