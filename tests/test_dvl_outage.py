"""The EKF's health through DVL outages (issue 26 item 4), closed loop on the real simulator.

- In one process (:class:`tests.closed_loop.ClosedLoop`, every step seen): POSHOLD with the
  USBL gone and the DVL's bottom lock lost for 10, 60 (and, marked ``long``, 300) s, with
  FS_EKF_ACTION 3 (depth hold, as a pilot would set it: in POSHOLD on a filter that only coasts,
  the position loop chases the estimate's drift and carried the vehicle 130 m off in 60 s,
  with the error at 3.3σ). The filter's position σ grows through the outage and the true error
  (the simulator's state) stays inside 3σ; the pilot hears "EKF3 IMU0 DVL lost" a second after
  the last fused report and "... regained" at the first one after; the EKF failsafe fires
  exactly ``EKF_DEBOUNCE_S`` after the σ passed FS_EKF_THRESH × WP_RADIUS and never before
  (the health flags' own limits, EK3_POS_OK_M and EK3_VEL_OK_M_S, are opened so that the σ
  threshold is the one criterion under test; the failsafe's other inputs are tested in
  ``test_failsafe.py``). Whether it fires in the 10 s outage depends on how fast the filter's
  σ grows (today: it does, 4.3 s into it).
- Over a seabed (the simulator's grid): a vehicle carried by the current across a trench
  deeper than the DVL's range loses bottom lock where the truth's altitude passes the range
  and finds it again beyond; the pilot hears both, and the filter's velocity σ grows while the
  lock is lost and shrinks when it is back, its position σ grows (no USBL).
- As processes with a pymavlink ground station (:class:`tests.stack.Stack`): the same
  STATUSTEXTs reach the client, and every EKF_STATUS_REPORT it reads matches the filter's state
  in the autopilot's loop log at that time (flags and σ); its velocity variance grows while the
  DVL is lost and shrinks when it is back, its position variance grows while it is lost; the
  truth file puts the estimate within 3σ of the truth all along.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autopilot.aiding import DVL_LOST_S, DVL_LOST_TEXT
from autopilot.failsafe import EKF_DEBOUNCE_S
from autopilot.loop_log import read_loop_log
from hal.mavlink import mavlink2
from hal.vehicle import load_vehicle
from mission.tools.estimate_error import loop_log_path, position_errors, read_estimate
from tests.closed_loop import ClosedLoop
from tests.stack import Stack

USBL_GONE_S = 8.0
"""The USBL's last fixes come before this (s): the position is dead-reckoned after it."""
LOST_S = 10.0
"""The DVL's bottom lock is lost from this time (s) on for the outage's length."""
AFTER_S = 3.0
"""How long each run goes on after the DVL is back (s)."""
DVL_PERIOD_S = 0.2
"""The simulated DVL's report interval (5 Hz)."""
HEALTH_OPEN = {"EK3_POS_OK_M": 50.0, "EK3_VEL_OK_M_S": 2.0}
"""The health flags' limits opened (see the module docstring)."""


def _grows(t_s: np.ndarray, values: np.ndarray, over_s: float) -> bool:
    """Whether a σ series grows over every ``over_s`` (s) of it: each value below every value
    ``over_s`` or more later. Not step by step: the heading's updates take a little off the
    position's σ through their correlation (in a 300 s outage, at σ ≈ 400 m, 1.4 % for up to
    12 s)."""
    later = np.searchsorted(t_s, t_s + over_s)
    tail_min = np.minimum.accumulate(values[::-1])[::-1]      # the least value from i on
    return bool(all(values[i] < tail_min[j] for i, j in enumerate(later) if j < len(values)))


def _outage_run(tmp_path: Path, outage_s: float) -> dict[str, Any]:
    """POSHOLD through a DVL outage of ``outage_s`` with no USBL: every step's time, the
    filter's position σ, the true horizontal error, whether the EKF failsafe is active and the
    flags are healthy; the events; the failsafe's σ limit (m)."""
    loop = ClosedLoop(tmp_path, params={"FS_PILOT_INPUT": 0, "FS_EKF_ACTION": 3,
                                        **HEALTH_OPEN},
                      sensor_faults=[f"usbl:outage@{USBL_GONE_S:g}",
                                     f"dvl:lost@{LOST_S:g}-{LOST_S + outage_s:g}"])
    rows: list[tuple[float, float, float, bool, bool]] = []

    def note(v: Any) -> None:
        e, s = v.snapshot.estimate, loop.sim.plant.state
        rows.append((v.clock.now_s(), e.position_sigma_m,
                     math.hypot(e.north_m - s[0], e.east_m - s[1]),
                     "ekf" in v.failsafes.active, e.position_ok and e.velocity_ok))

    try:
        v = loop.vehicle
        assert loop.settle() < USBL_GONE_S
        assert v.commands.arm().accepted and v.commands.set_mode("POSHOLD").accepted
        loop.run_until(LOST_S + outage_s + AFTER_S, note)
        limit = v.failsafes.config.ekf_sigma_limit_m
        events = v.events.drain()
        mode = v.commands.mode.name
        assert v.commands.armed
    finally:
        loop.close()
    t, sigma, error, fired, healthy = (np.array(c) for c in zip(*rows, strict=True))
    return {"t": t, "sigma": sigma, "error": error, "fired": fired, "healthy": healthy,
            "events": events, "limit": limit, "mode": mode}


def _check_outage(run: dict[str, Any], outage_s: float) -> str:
    """The assertions of the module docstring on one :func:`_outage_run`; a line of figures."""
    t, sigma, error, fired, limit = run["t"], run["sigma"], run["error"], run["fired"], \
        run["limit"]
    back_s = LOST_S + outage_s
    lost = (t >= LOST_S) & (t < back_s)
    # σ grows while the DVL is lost (:func:`_grows`), and the true error stays inside 3σ (the
    # truth says how much the filter is off; an honest filter knows it)
    assert _grows(t[lost], sigma[lost], 20.0) and sigma[lost][-1] > 2.0 * sigma[lost][0]
    assert np.all(error <= 3.0 * sigma + 0.05), float(np.max(error - 3.0 * sigma))
    end = int(np.searchsorted(t, back_s))
    # the pilot hears the DVL lost a second after its last fused report, regained at the next
    texts = [(e.time_s, e.text) for e in run["events"]]
    lost_at = [ts for ts, text in texts if text == DVL_LOST_TEXT]
    back_at = [(ts, text) for ts, text in texts if text.startswith("EKF3 IMU0 DVL regained")]
    assert len(lost_at) == 1 and len(back_at) == 1, texts
    assert LOST_S - DVL_PERIOD_S + DVL_LOST_S - 1e-6 <= lost_at[0] <= LOST_S + DVL_LOST_S + 0.05
    assert back_s <= back_at[0][0] <= back_s + DVL_PERIOD_S + 0.05
    # "... regained after S s": from the last fused report before the outage to the first after
    assert 0.0 <= float(back_at[0][1].split()[-2]) - outage_s <= 2 * DVL_PERIOD_S + 0.05
    # the failsafe fires EKF_DEBOUNCE_S after σ passed the limit (and stayed past it), not before
    over = sigma > limit
    expected = None
    for i in np.flatnonzero(over):
        start = i
        while start > 0 and over[start - 1]:
            start -= 1
        if t[i] - t[start] >= EKF_DEBOUNCE_S - 1e-9:
            expected = i
            break
    first = int(np.argmax(fired)) if fired.any() else None
    assert first == expected, (first, expected, limit)
    # until it fired, the flags' opened limits held: the σ was the cause
    assert np.all(run["healthy"][:len(t) if expected is None else expected + 1])
    said = [ts for ts, text in texts if text.startswith("EKF failsafe")]
    assert said == ([] if expected is None else [t[expected]])
    assert run["mode"] == ("POSHOLD" if expected is None else "ALT_HOLD")   # FS_EKF_ACTION 3
    fired_at = "no" if expected is None else f"{t[expected] - LOST_S:.1f} s into it"
    return (f"DVL outage {outage_s:g} s: σ {sigma[lost][0]:.2f} → {sigma[end - 1]:.2f} m, true "
            f"error at its end {error[end - 1]:.2f} m; EKF failsafe (σ > {limit:g} m) {fired_at}")


@pytest.mark.parametrize("outage_s", [10.0, 60.0])
def test_an_outage_grows_the_sigma_with_the_error_and_fs_ekf_fires_when_it_passes_the_threshold(
        tmp_path: Path, outage_s: float) -> None:
    print(_check_outage(_outage_run(tmp_path, outage_s), outage_s))


@pytest.mark.long
def test_a_300_s_outage_grows_the_sigma_with_the_error_and_fires_fs_ekf_once(
        tmp_path: Path) -> None:
    print(_check_outage(_outage_run(tmp_path, 300.0), 300.0))


TRENCH_CSV = """north\\east, -100, 100
-100, 40, 40
15, 40, 40
16, 90, 90
20, 90, 90
21, 40, 40
100, 40, 40
"""
"""A seabed 40 m deep with a trench 90 m deep from 16 m to 20 m north (m, local NED)."""


def test_bottom_lock_comes_and_goes_over_a_trench_and_the_filter_knows_it(
        tmp_path: Path) -> None:
    bed = tmp_path / "trench.csv"
    bed.write_text(TRENCH_CSV, encoding="utf-8")
    loop = ClosedLoop(tmp_path, current=(0.5, 0.0), seabed=str(bed),
                      sensor_faults=[f"usbl:outage@{USBL_GONE_S:g}"])
    rows: list[tuple[float, ...]] = []

    def note(v: Any) -> None:
        e, s = v.snapshot.estimate, loop.sim.plant.state
        rows.append((v.clock.now_s(), loop.sim.sensors.altitude_m(s), e.velocity_sigma_m_s,
                     e.position_sigma_m, math.hypot(e.north_m - s[0], e.east_m - s[1])))

    try:
        v = loop.vehicle
        loop.settle()                  # disarmed: the current carries the vehicle north
        loop.run_until(40.0, note)
        texts = [(e.time_s, e.text) for e in v.events.drain()]
    finally:
        loop.close()
    t, altitude, velocity, position, error = (np.array(c) for c in zip(*rows, strict=True))
    dvl = load_vehicle("ukwial").dvl
    assert dvl is not None
    out = t[np.argmax(altitude > dvl.max_altitude_m)]            # the truth leaves the range
    back = t[(t > out) & (altitude <= dvl.max_altitude_m)][0]     # and comes back into it
    assert 5.0 <= back - out <= 30.0, (out, back)
    lost_at = [ts for ts, text in texts if text == DVL_LOST_TEXT]
    back_at = [ts for ts, text in texts if text.startswith("EKF3 IMU0 DVL regained")]
    assert len(lost_at) == 1 and len(back_at) == 1, texts
    assert out + DVL_LOST_S - 2 * DVL_PERIOD_S <= lost_at[0] <= out + DVL_LOST_S + 0.05
    assert back <= back_at[0] <= back + DVL_PERIOD_S + 0.05
    before = (t > out - 4.0) & (t < out)
    lost = (t >= out) & (t < back)
    after = t > back + 2.0
    # predicted from the thrust (EK3_VEL_AID 1) the velocity's σ grows less than a random
    # walk's, to what the model's damping holds it at (0.10 -> 0.16 -> 0.09 m/s here)
    assert velocity[lost].max() > 1.5 * velocity[before].max()
    assert velocity[after].max() < 0.65 * velocity[lost].max()
    assert _grows(t[lost], position[lost], 1.0) and position[lost][-1] > position[lost][0]
    assert np.all(error <= 3.0 * position + 0.05)
    print(f"trench: lock lost {out:.1f}–{back:.1f} s, said at {lost_at[0]:.2f} / "
          f"{back_at[0]:.2f} s; velocity σ {velocity[before].max():.3f} → "
          f"{velocity[lost].max():.3f} → {velocity[after].max():.3f} m/s, position σ "
          f"{position[lost][0]:.2f} → {position[lost][-1]:.2f} m, error ≤ "
          f"{error.max():.2f} m")


def _boot_times(received: list[Any], index: int) -> tuple[float, float]:
    """The loop times (s) of the messages with a time stamp just before and after
    ``received[index]`` (the link keeps their order): the step that sent it lies between."""
    stamped = [(i, m.time_boot_ms / 1000.0) for i, m in enumerate(received)
               if hasattr(m, "time_boot_ms")]
    before = max((ts for i, ts in stamped if i < index), default=0.0)
    after = min((ts for i, ts in stamped if i > index), default=math.inf)
    return before, after


_FLAG_BITS = {"yaw_ok": mavlink2.EKF_ATTITUDE,
              "vel_ok": mavlink2.EKF_VELOCITY_HORIZ | mavlink2.EKF_VELOCITY_VERT,
              "pos_ok": mavlink2.EKF_POS_HORIZ_REL | mavlink2.EKF_POS_HORIZ_ABS,
              "depth_ok": mavlink2.EKF_POS_VERT_ABS}


def test_a_pymavlink_client_hears_the_dvl_lost_and_regained_and_reads_the_filters_state(
        tmp_path: Path) -> None:
    lost_at, back_at = 8.0, 14.0
    stack = Stack(tmp_path, autopilot_args=["--set", "LOG_LOOP_DIV=1"],   # every step logged
                  sim_args=["--sensor-fault", f"usbl:outage@{lost_at - 2:g}",
                            "--sensor-fault", f"dvl:lost@{lost_at:g}-{back_at:g}"])
    try:
        received = stack.received
        while not any(m.get_type() == "STATUSTEXT" and m.text.startswith("EKF3 IMU0 DVL "
                                                                           "regained")
                      for m in received):
            stack.gcs.pump(0.1)
        end = back_at + 5.0
        while not received or getattr(received[-1], "time_boot_ms", 0) < end * 1000:
            stack.gcs.pump(0.1)
    finally:
        stack.close()
    path = loop_log_path(tmp_path / "log")
    assert path is not None
    log = read_loop_log(path.parent)
    t_log = log["t_s"]
    texts = [(i, m.text) for i, m in enumerate(received) if m.get_type() == "STATUSTEXT"]
    lost = [_boot_times(received, i)[0] for i, text in texts if text == DVL_LOST_TEXT]
    back = [_boot_times(received, i)[0] for i, text in texts
            if text.startswith("EKF3 IMU0 DVL regained")]
    assert len(lost) == 1 and len(back) == 1, texts
    assert lost_at + DVL_LOST_S - DVL_PERIOD_S - 0.2 <= lost[0] <= lost_at + DVL_LOST_S + 0.2
    assert back_at - 0.2 <= back[0] <= back_at + DVL_PERIOD_S + 0.2
    # every EKF_STATUS_REPORT is the filter's state at the step that sent it: its σ (m; the
    # message's "variances", float32) and flags are the loop log's in the rows of that step
    reports = []
    for i, m in enumerate(received):
        if m.get_type() != "EKF_STATUS_REPORT":
            continue
        before, after = _boot_times(received, i)
        rows = log[(t_log >= before - 1e-6) & (t_log <= after + 1e-6)]
        if before < 3.0 or not len(rows):
            continue   # the filter's first seconds: the loop log of a fresh start
        ok = []
        for row in rows:
            flags = sum(bit for name, bit in _FLAG_BITS.items() if row[name])
            ok.append(flags == m.flags and all(
                abs(reported - min(float(row[name]), 10.0)) <= 1e-5 * max(1.0, reported)
                for reported, name in ((m.pos_horiz_variance, "pos_sigma_m"),
                                       (m.velocity_variance, "vel_sigma_m_s"),
                                       (m.pos_vert_variance, "depth_sigma_m"),
                                       (m.compass_variance, "yaw_sigma"))))
        assert any(ok), (before, after, m)
        reports.append((before, m.velocity_variance, m.pos_horiz_variance))
    # the truth file says how far off the estimate was: inside 3σ all along (the scoring's own
    # reading of the loop log and the truth, mission/tools/estimate_error.py)
    truth = np.load(tmp_path / "truth.npz")
    track = read_estimate(path.parent)
    assert track is not None
    settled = track.t_s >= 3.0
    errors = position_errors(track, truth["t_s"], truth["eta"])
    assert np.all(errors[settled] <= 3.0 * track.sigma_m[settled] + 0.05)
    at_end = int(np.searchsorted(track.t_s, back_at)) - 1
    times, velocity, position = (np.array(c) for c in zip(*reports, strict=True))
    print(f"{len(times)} EKF_STATUS_REPORTs matched the loop log; DVL lost at {lost[0]:.2f} s, "
          f"regained at {back[0]:.2f} s; velocity σ {velocity[times < lost_at].max():.3f} → "
          f"{velocity.max():.3f} → {velocity[times > back_at + 2.0].max():.3f} m/s, position σ "
          f"{position[times < lost_at].max():.2f} → {position[times < back_at].max():.2f} m, "
          f"true error at the outage's end {errors[at_end]:.2f} m (σ {track.sigma_m[at_end]:.2f} "
          f"m)")
    assert len(times) >= 3 * (end - 5.0)   # EXTRA3 at 3 Hz
    was = (times > lost_at - 4.0) & (times < lost_at)
    lost_window = (times > lost_at + DVL_LOST_S) & (times < back_at)
    again = times > back_at + 2.0
    # the velocity variance grows while the DVL is lost and shrinks when it is back (predicted
    # from the thrust, EK3_VEL_AID 1, it grows less than a random walk's: 0.093 -> 0.112 m/s in
    # these 6 s); the position's grows while it is lost (no USBL: nothing brings it down)
    assert velocity[lost_window].max() > 1.1 * velocity[was].max()
    assert velocity[again].max() < 0.9 * velocity[lost_window].max()
    assert position[lost_window][-1] > 1.5 * position[was].max()     # 0.25 -> 0.47 m
    assert _grows(times[lost_window], position[lost_window], 1.0)
