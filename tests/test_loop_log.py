"""The loop log of a closed-loop run: rows of estimate, setpoints, τ and thrusts; events; plot."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from autopilot.loop_log import read_loop_log
from autopilot.plot_log import main as plot_main
from mission.tools.estimate_error import read_estimate
from tests.closed_loop import ClosedLoop


def test_loop_log_rows_events_and_plot(tmp_path: Path) -> None:
    loop = ClosedLoop(tmp_path, log=True, params={"LOG_LOOP_DIV": 5, "FS_PILOT_INPUT": 0})
    health: dict[float, tuple[float, ...]] = {}
    try:
        v = loop.vehicle
        loop.settle()
        assert v.commands.set_mode("ALT_HOLD").accepted and v.commands.arm().accepted
        loop.run_until(3.0, lambda v: health.update({round(v.snapshot.time_s, 6): (
            (e := v.snapshot.estimate).position_sigma_m, e.velocity_sigma_m_s, e.depth_sigma_m,
            e.heading_sigma_rad, e.velocity_ok, e.depth_ok, e.heading_ok)}))
        # lockstep: exactly one RawCommand answered each sensor frame, armed or not (the last
        # one may still be on its way into the simulator's thread)
        deadline = time.monotonic() + 5.0
        while loop.escs.commands_received < v.iterations and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.1)
        assert loop.escs.commands_received == v.iterations
    finally:
        loop.close()
    folder = tmp_path / "log"
    log = read_loop_log(folder)
    assert len(log) == -(-v.iterations // 5) and v.iterations >= 150    # 1 row in 5
    armed = log[log["armed"] == 1]
    assert np.all(armed["mode"] == 2)
    assert np.allclose(armed["sp_depth_m"], armed["sp_depth_m"][0])
    assert np.allclose(armed["tau_d_Z"], armed["tau_a_Z"])
    assert set(log["ready"]) == {"RRRRRR"}
    assert np.all(np.diff(log["t_s"]) > 0)
    # the filter's σ and health flags as the step's estimate had them (EKF_STATUS_REPORT's,
    # the EKF failsafe's), and the estimate the mission tools score against the truth
    columns = ("pos_sigma_m", "vel_sigma_m_s", "depth_sigma_m", "yaw_sigma", "vel_ok",
               "depth_ok", "yaw_ok")
    logged = [row for row in log if float(row["t_s"]) >= min(health)]
    assert len(logged) >= 5 and all(round(float(row["t_s"]), 6) in health for row in logged)
    for row in logged:
        assert np.allclose([float(row[c]) for c in columns], health[round(float(row["t_s"]), 6)],
                           rtol=1e-5, atol=1e-9), row
    track = read_estimate(folder)
    assert track is not None and np.array_equal(track.sigma_m, log["pos_sigma_m"])
    assert np.array_equal(track.north_m, log["north_m"])
    events = (folder / "events.csv").read_text().splitlines()
    assert events[0] == "time_s,severity,text" and any("Armed" in e for e in events)
    assert plot_main([str(folder)]) == 0 and (folder / "loop.png").stat().st_size > 10_000
