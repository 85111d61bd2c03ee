"""A 60 s DVL outage mid-leg with no USBL (issue 26, item 1), in the closed loop of
``tests/closed_loop.py`` (real simulator, real estimator on its noisy sensors, real loop)
flying AUTO over the paper's track in its 0.3 m/s current, the simulated hull 20 % off the
autopilot's model (``model_error`` 0.2: mass and Coriolis × 1.2, damping × 0.8): the
model-aided filter (``EK3_VEL_AID`` = 1) against the same run with the aiding off (0, the
velocity a random walk), side by side. Errors against the simulator's truth.

Timeline (simulated s): settled and armed by 10, 1 m/s along the legs: the first (80 m east)
to about 85, the second (20 m north) to about 105, the third (80 m west) to about 182. No USBL
from 100 to 178; no DVL from 118 to 178, mid-way along the third leg, after two turns, so the
current the filter flies with is what it re-learnt on this leg; both back at 178, and the mission
flown to its end (the model-aided run; the other stops at the outage's end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mission.files import load_mission_file, shipped_mission_path
from tests.closed_loop import ClosedLoop

CURRENT = (0.3, 135.0)
MODEL_ERROR = 0.2
USBL_OUT = (100.0, 178.0)
DVL_OUT = (118.0, 178.0)
MISSION_LIMIT_S = 600.0


@dataclass(frozen=True)
class Outage:
    """One run: the horizontal position error (m) at the end of the DVL outage, the distance
    (m) flown over ground during it, the reported position σ (m) one row a second with its
    times (s), whether the mission reached every waypoint, and how many updates the thrusters'
    effectiveness fit made while the DVL was lost."""

    error_m: float
    flown_m: float
    t_s: np.ndarray
    sigma_m: np.ndarray
    finished: bool
    fit_updates_in_outage: int


def _fly(tmp_path: Path, aided: int, *, to_the_end: bool) -> Outage:
    mission = load_mission_file(shipped_mission_path("paper-track-local.waypoints"))
    loop = ClosedLoop(tmp_path / f"aid{aided}", current=CURRENT, model_error=MODEL_ERROR,
                      params={"FS_PILOT_INPUT": 0, "FS_EKF_ACTION": 0, "EK3_VEL_AID": aided},
                      sensor_faults=[f"usbl:outage@{USBL_OUT[0]:g}-{USBL_OUT[1]:g}",
                                     f"dvl:outage@{DVL_OUT[0]:g}-{DVL_OUT[1]:g}"])
    times: list[float] = []
    sigmas: list[float] = []
    track: list[tuple[float, float]] = []
    try:
        v = loop.vehicle
        assert v.commands.load_mission(mission).accepted
        assert loop.settle() < 10.0
        assert v.commands.arm().accepted and v.commands.set_mode("AUTO").accepted
        runner = v.commands.auto.runner
        assert runner is not None
        error_m = math.nan
        fit_updates = {}
        end_s = MISSION_LIMIT_S if to_the_end else DVL_OUT[1] + 1.0
        while not runner.finished and v.clock.now_s() < end_s:
            loop.run_until(round(v.clock.now_s()) + 1.0)
            t, e, s = v.clock.now_s(), v.snapshot.estimate, loop.sim.plant.state
            times.append(t)
            sigmas.append(e.position_sigma_m)
            if DVL_OUT[0] <= t <= DVL_OUT[1]:
                track.append((s[0], s[1]))
            if abs(t - DVL_OUT[1]) < 0.5:
                error_m = math.hypot(e.north_m - s[0], e.east_m - s[1])
            for mark in (DVL_OUT[0] + 2.0, DVL_OUT[1]):     # lost 1 s after its last report
                if abs(t - mark) < 0.5:
                    fit_updates[mark] = v.health.effectiveness.updates
        finished = runner.finished and runner.reached == tuple(range(1, len(mission.items)))
    finally:
        loop.close()
    flown = float(np.hypot(*np.diff(np.array(track), axis=0).T).sum())
    return Outage(error_m, flown, np.array(times), np.array(sigmas), finished,
                  fit_updates[DVL_OUT[1]] - fit_updates[DVL_OUT[0] + 2.0])


def test_a_60_s_dvl_outage_without_usbl_ends_within_1_5_m_model_aided_and_worse_without(
        tmp_path: Path) -> None:
    aided = _fly(tmp_path, 1, to_the_end=True)
    unaided = _fly(tmp_path, 0, to_the_end=False)
    print(f"\n60 s DVL outage, no USBL, mid-leg, model error {MODEL_ERROR:.0%}: position error "
          f"at its end {aided.error_m:.2f} m model-aided (EK3_VEL_AID=1, {aided.flown_m:.0f} m "
          f"flown), {unaided.error_m:.2f} m unaided (0, {unaided.flown_m:.0f} m flown)")
    assert aided.error_m <= 1.5
    assert aided.error_m <= 0.05 * aided.flown_m
    assert unaided.error_m > 2.0 * aided.error_m
    assert aided.finished, "the model-aided run must fly the mission to its end"
    # the velocity is then the filter's model's, from the thrusts the fit tests: it holds
    assert aided.fit_updates_in_outage == 0
    out = (aided.t_s >= DVL_OUT[0]) & (aided.t_s <= DVL_OUT[1])
    sigma = aided.sigma_m[out]
    assert np.all(np.diff(sigma) > 0.0), "σ must grow while the DVL is out"
    assert aided.error_m < 3.0 * sigma[-1]                 # and cover the error it made
    after = (aided.t_s >= DVL_OUT[1] + 10.0) & (aided.t_s <= DVL_OUT[1] + 40.0)
    assert aided.sigma_m[after].max() < 0.5 * sigma[-1]    # and shrink once they are back
