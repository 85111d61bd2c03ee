"""SURFTRAK (ArduSub 21, issue 26 item 5) in the closed loop in one process: the real simulator
over a seabed (its echo sounder's DISTANCE_SENSOR and its DVL over the UDP sensor link), the
real vehicle loop and estimator. Over a slope it holds the altitude it read on entry; past a
cliff, beyond the echo sounder's 30 m, it falls back to depth hold and says so. Measured on the
simulator's truth: altitude = seabed depth − depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from autopilot.events import Event
from autopilot.modes.surftrak import LOST_TEXT, Surftrak
from tests.closed_loop import ClosedLoop

NEUTRAL = (0, 0, 500, 0)
FORWARD = (80, 0, 500, 0)      # ≈ 0.65 m/s ahead (north) on Ukwiał
CLIFF_NORTH_M = 30.0


def _slope_then_cliff(folder: Path) -> Path:
    """A seabed 10 % deeper per metre north (12 m at 20 m north) to a cliff at 30 m north,
    60 m deep beyond it (CSV grid, ``sim_bridge.seabed``)."""
    path = folder / "slope-cliff.csv"
    path.write_text("north\\east, -100, 100\n-20, 8, 8\n30, 13, 13\n30.01, 60, 60\n"
                    "200, 60, 60\n")
    return path


def test_surftrak_holds_2_m_over_a_slope_and_falls_back_to_depth_hold_past_a_cliff(
        tmp_path: Path) -> None:
    bed_file = _slope_then_cliff(tmp_path)
    loop = ClosedLoop(tmp_path, start=(5.0, 0.0, 8.5, 0.0), params={"FS_PILOT_INPUT": 0},
                      seabed=str(bed_file))
    events: list[Event] = []
    try:
        v = loop.vehicle
        v.events.subscribe(events.append)
        entry_s = loop.settle()
        assert v.commands.set_mode("SURFTRAK").accepted and v.commands.arm().accepted
        surftrak = v.commands.mode
        assert isinstance(surftrak, Surftrak) and surftrak.altitude_target_m is not None
        altitude = loop.sim.sensors.altitude_m(loop.sim.plant.state)    # risen a little, unarmed
        assert abs(surftrak.altitude_target_m - altitude) < 0.05        # the range on entry
        loop.run_until(entry_s + 1.0, lambda v: v.commands.pilot_input(*NEUTRAL))
        moving_s = v.clock.now_s()
        while loop.sim.plant.state[0] < CLIFF_NORTH_M + 1.0:
            v.commands.pilot_input(*FORWARD)
            loop.step()
        past_cliff_s = v.clock.now_s()
        loop.run_until(past_cliff_s + 4.0, lambda v: v.commands.pilot_input(*NEUTRAL))
        held_m = v.snapshot.setpoints.depth_m
        truth = loop.truth()
    finally:
        loop.close()
    t, eta, altitude = truth["t_s"], truth["eta"], truth["altitude_m"]
    over_slope = (t >= moving_s + 5.0) & (eta[:, 0] < CLIFF_NORTH_M - 0.5)
    error = altitude[over_slope] - surftrak.altitude_target_m
    assert eta[over_slope, 0].max() - eta[over_slope, 0].min() > 15.0    # ≥ 1.5 m of slope
    print(f"SURFTRAK over a 10 % slope: altitude error RMS {np.sqrt(np.mean(error ** 2)):.3f} m,"
          f" max {np.max(np.abs(error)):.3f} m over {t[over_slope][-1] - t[over_slope][0]:.0f} s")
    assert np.max(np.abs(error)) <= 0.2
    lost = [e for e in events if e.text == LOST_TEXT]
    assert len(lost) == 1 and lost[0].time_s < past_cliff_s              # said at the cliff
    assert not surftrak.tracking and held_m is not None
    after = t >= lost[0].time_s + 2.0
    assert np.max(np.abs(eta[after, 2] - held_m)) <= 0.15               # depth held
