"""Partial thruster faults: the effectiveness estimate from the motion, allocation with it, and
how it is reported (loop log, MAVLink, STATUSTEXT).

The closed-loop tests use the in-process loop (real simulator with ``degraded=F``: thrust × F,
telemetry normal; real estimator on noisy sensors; real monitor, allocator, vehicle loop) and
judge against the simulator's truth. The short ones here stay in ``make test``; the paper's full
track on both frames with and without the estimate, the 30-minute healthy run and the
mis-calibrated run are behind ``long`` (``make reliability``) and print the figures.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from autopilot.health.effectiveness import (
    PARAMETERS,
    EffectivenessConfig,
    EffectivenessEstimator,
    judged_thrusters,
)
from autopilot.links.vehicle_face import effectiveness_values
from autopilot.loop_log import read_loop_log
from autopilot.params import ParamError, ParamRegistry
from hal.mavlink import mavutil
from hal.vehicle import load_vehicle
from mission.files import load_mission_file, shipped_mission_path
from mission.items import Mission, MissionItem
from mission.tools.fault_names import blamed_thrusters
from tests.closed_loop import ClosedLoop
from tests.test_closed_loop_navigation import CURRENT, cross_track_m

M = mavutil.mavlink


def test_the_horizontal_thrusters_are_judged_on_both_frames_and_the_vertical_ones_not():
    assert judged_thrusters(load_vehicle("ukwial")) == (0, 1, 2, 3)
    assert judged_thrusters(load_vehicle("bluerov2_heavy")) == (0, 1, 2, 3)


def test_parameters_are_checked_and_the_defaults_are_the_documented_ones(tmp_path: Path):
    config = EffectivenessConfig.from_params({})
    assert (config.enable, config.report_below, config.failed_below) == (True, 0.8, 0.2)
    registry = ParamRegistry(PARAMETERS, tmp_path / "p.parm")
    with pytest.raises(ParamError):
        registry.set("THR_EFF_REPORT", 2.0)
    assert registry["THR_EFF_REPORT"] == 0.8


def _estimate(**values: float) -> SimpleNamespace:
    base = dict(u_m_s=0.0, v_m_s=0.0, w_m_s=0.0, p_rad_s=0.0, q_rad_s=0.0, r_rad_s=0.0,
                roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, velocity_ok=True, heading_ok=True)
    return SimpleNamespace(**{**base, **values})


def test_disabled_every_thruster_is_at_one_and_ready():
    vehicle = load_vehicle("ukwial")
    estimator = EffectivenessEstimator(vehicle, EffectivenessConfig(enable=False))
    for k in range(200):
        report = estimator.update(0.01 * k, _estimate(u_m_s=0.5), [50.0] * 6, [True] * 6)
    assert report.effectiveness == (1.0,) * 6 and report.allocate == (1.0,) * 6
    assert report.ready == (True,) * 6 and not report.events


def test_a_thruster_that_is_not_used_is_not_judged():
    """Thrust on the horizontal thrusters only in surge, none ever on thruster 3 or 4's side:
    whatever the motion does, an unused thruster keeps its prior (σ not below the threshold),
    gives no event and stays at 1 for the allocator."""
    vehicle = load_vehicle("ukwial")
    estimator = EffectivenessEstimator(vehicle, EffectivenessConfig(enable=True))
    report = estimator.report
    for k in range(1000):
        report = estimator.update(0.05 * k, _estimate(u_m_s=0.3 * math.sin(0.05 * k)),
                                  [0.0] * 6, [True] * 6)
        assert not report.events
    assert report.allocate == (1.0,) * 6
    assert all(s > EffectivenessConfig(enable=True).sigma_max for s in report.sigma[:4])
    assert all(math.isnan(s) for s in report.sigma[4:])


def test_effectiveness_values_are_named_for_named_value_float():
    report = SimpleNamespace(effectiveness=(1.0, 0.55, 1.0), sigma=(0.02, 0.03, math.nan),
                             current_ned_m_s=(-0.2, 0.2))
    values = effectiveness_values(report)
    assert values == {"THR_EFF_1": 1.0, "THR_EFF_2": 0.55, "THR_EFF_3": 1.0, "THR_SIG_1": 0.02,
                      "THR_SIG_2": 0.03, "CURRENT_N": -0.2, "CURRENT_E": 0.2}
    assert all(len(name) <= 10 for name in values)


def _mission(points: list[tuple[float, float, float]]) -> Mission:
    home = MissionItem(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_LOCAL_NED)
    return Mission((home,) + tuple(
        MissionItem(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_LOCAL_NED, param2=1.0, param4=heading,
                    x=n, y=e, z=5.0) for n, e, heading in points))


SHORT_TRACK = [(10.0, 90.0, 90.0), (30.0, 90.0, 0.0), (30.0, 70.0, 270.0)]
"""A leg east, a turn north, a turn west: the turns excite what a straight leg does not."""
SHORT_START = (10.0, 60.0, 5.0, 90.0)


def _fly(tmp_path: Path, vehicle: str, track, start, *, faults=(), params=None,
         damping_scale: float = 1.0, limit_s: float = 200.0, log: bool = False):
    """Fly ``track`` in AUTO; returns (time, effectiveness rows, P rows, events, truth, 1σ
    rows)."""
    loop = ClosedLoop(tmp_path, vehicle, start=start, current=CURRENT, faults=faults,
                      params={"FS_PILOT_INPUT": 0, "THR_EFF_ENABLE": 1, **(params or {})},
                      damping_scale=damping_scale, log=log)
    times, effectiveness, P, sigma = [], [], [], []
    try:
        v = loop.vehicle
        mission = _mission(track) if isinstance(track, list) else track
        assert v.commands.load_mission(mission).accepted
        loop.settle()
        assert v.commands.arm().accepted and v.commands.set_mode("AUTO").accepted
        runner = v.commands.auto.runner
        assert runner is not None

        def record(v) -> None:
            times.append(v.clock.now_s())
            effectiveness.append(v.snapshot.effectiveness.effectiveness)
            sigma.append(v.snapshot.effectiveness.sigma)
            P.append(v.allocator.P.tolist())

        while not runner.finished:
            assert v.clock.now_s() < limit_s, f"mission stuck at item {runner.current}"
            loop.run_until(v.clock.now_s() + 1.0, record)
        texts = [e.text for e in v.events.drain()]
        truth = loop.truth()
    finally:
        loop.close()
    return (np.array(times), np.array(effectiveness), np.array(P), texts, truth,
            np.array(sigma))


def test_thruster_3_at_half_thrust_is_estimated_reported_and_allocated_with(tmp_path: Path):
    """Half thrust on H3 from mid-leg: by the end of the short track (two turns later) e3 is
    within ±0.1 of 0.5 and the allocator uses it; no other thruster is reported, none fails,
    the track is kept. (How fast: the long test on the paper's track.)"""
    fault_s = 20.0
    t, e, P, texts, truth, sigma = _fly(tmp_path, "ukwial", SHORT_TRACK, SHORT_START,
                                        faults=[f"3:degraded=0.5@{fault_s}"], log=True)
    assert abs(e[-1, 2] - 0.5) <= 0.1
    before = t < fault_s                       # the first acceleration swings e, unsure (σ)
    assert np.all(e[before, :4][sigma[before, :4] <= EffectivenessConfig().sigma_max] >= 0.8)
    assert np.all(P[before] == 1.0)
    assert np.all(e[:, 4:] == 1.0)                                   # V1, V2: not judged
    reports = [x for x in texts if x.startswith("Thruster 3 at ") and x.endswith("of its thrust")]
    assert reports and not any(x.startswith(("Thruster 1 at", "Thruster 2 at", "Thruster 4 at"))
                               for x in texts)
    assert not any("failed" in x for x in texts)
    np.testing.assert_allclose(P[-1, 2], e[-1, 2], atol=0.06)        # allocated with it
    assert np.all(P[-1, [0, 1, 3, 4, 5]] == 1.0)
    log = read_loop_log(tmp_path / "log")
    assert {"eff_3", "eff_sigma_3", "P_3", "current_n"} <= set(log.dtype.names)
    assert abs(float(log["eff_3"][-1]) - 0.5) <= 0.1
    eta = truth["eta"]
    xtrack = cross_track_m(eta[truth["t_s"] >= fault_s, :2],
                           [SHORT_START[:2]] + [(n, ea) for n, ea, _ in SHORT_TRACK])
    assert np.sqrt(np.mean(xtrack ** 2)) <= 0.25


def test_ten_percent_more_damping_than_the_model_raises_no_alarm(tmp_path: Path):
    t, e, P, texts, _, _ = _fly(tmp_path, "ukwial", SHORT_TRACK, SHORT_START, damping_scale=1.1)
    assert not any("of its thrust" in x for x in texts), texts
    assert np.all(P == 1.0)                                    # the allocation never changed


# --- the figures (long): the paper's track on both frames, with and without the estimate


PAPER_START = (10.0, 10.0, 5.0, 0.0)
FAULT_S = 85.0
"""Mid-leg 2 of the paper's track, as ``mission/tools/scenarios/garus-thruster3-fails.toml``."""


def _paper_run(tmp_path: Path, vehicle: str, fault: str | None, estimate: bool):
    mission = load_mission_file(shipped_mission_path("paper-track-local.waypoints"))
    t, e, P, texts, truth, _ = _fly(tmp_path, vehicle, mission, PAPER_START,
                                    faults=[fault] if fault else [], limit_s=600.0,
                                    params={"THR_EFF_ENABLE": int(estimate)})
    track = [(10, 10), (10, 90), (30, 90), (30, 10), (60, 10), (60, 90)]
    rest = truth["t_s"] >= FAULT_S
    xtrack = cross_track_m(truth["eta"][rest, :2], track)
    return t, e, P, texts, (float(np.sqrt(np.mean(xtrack ** 2))), float(np.abs(xtrack).max()))


def _limited(tmp_path: Path, vehicle: str) -> str:
    """``vehicle``, or for ``NAME@LIMIT`` the description with every thruster at ±LIMIT N
    written to ``tmp_path`` (the scenarios' ``thrust_limit_n``, as the runner writes it)."""
    name, _, limit = vehicle.partition("@")
    if not limit:
        return name
    import tomli_w

    from mission.tools.runner import vehicle_toml
    data = vehicle_toml(name)
    data.setdefault("thruster_defaults", {}).update(max_forward_n=float(limit),
                                                   max_reverse_n=float(limit))
    for thruster in data["thrusters"]:
        for key in ("max_forward_n", "max_reverse_n"):
            thruster.pop(key, None)
    path = tmp_path / f"{name}-{limit}n.toml"
    tmp_path.mkdir(parents=True, exist_ok=True)
    path.write_bytes(tomli_w.dumps(data).encode("utf-8"))
    return str(path)


@pytest.mark.long
@pytest.mark.parametrize("vehicle", ["ukwial", "ukwial@75", "bluerov2_heavy"])
def test_paper_track_with_thruster_3_at_half_thrust_figures(tmp_path: Path, vehicle: str):
    """e₃ against 0.5 after the fault (printed: when first within ±0.1, when for good); RMS
    cross-track over the rest of the track against the nominal run's, with the estimate and
    without it (binary P). ``ukwial@75``:
    Ukwiał with ±75 N thrusters (DESIGN.md: the level of the paper's speeds)."""
    fault = f"3:degraded=0.5@{FAULT_S}"
    vehicle = _limited(tmp_path, vehicle)
    *_, (nominal, nominal_max) = _paper_run(tmp_path / "nominal", vehicle, None, True)
    t, e, P, texts, (with_estimate, estimate_max) = _paper_run(tmp_path / "estimate", vehicle,
                                                               fault, True)
    *_, (binary, binary_max) = _paper_run(tmp_path / "binary", vehicle, fault, False)
    outside = (t >= FAULT_S) & (np.abs(e[:, 2] - 0.5) > 0.1)
    last_out = np.flatnonzero(outside)[-1] if outside.any() else None
    settled_s = (0.0 if last_out is None else math.inf if last_out + 1 == t.size
                 else float(t[last_out + 1] - FAULT_S))
    inside = np.flatnonzero((t >= FAULT_S) & ~outside)
    first_s = float(t[inside[0]] - FAULT_S) if inside.size else math.inf
    others = float(e[t >= FAULT_S][:, [0, 1, 3]].min())
    reports = [x for x in texts if "of its thrust" in x]
    print(f"\n{Path(vehicle).stem}: e3 first within ±0.1 of 0.5 {first_s:.1f} s after the "
          f"fault, within for good from {settled_s:.1f} s, at the end {e[-1, 2]:.3f} (allocated "
          f"with {P[-1, 2]:.2f}); lowest other "
          f"{others:.2f}; reports {reports}; RMS cross-track after the fault: nominal "
          f"{nominal:.3f} m, with the estimate {with_estimate:.3f} m "
          f"({with_estimate / nominal:.2f}×), binary P {binary:.3f} m ({binary / nominal:.2f}×); "
          f"largest: nominal {nominal_max:.2f} m, with the estimate {estimate_max:.2f} m, binary "
          f"P {binary_max:.2f} m")
    # Issue 14's "e3 within ±0.1 of 0.5 within 10 s of the fault", on every frame (on BlueROV2
    # its thrusters are at their limits when the fault comes: the single-fault step isolation,
    # autopilot.health.fault_isolation, finds it without the dither). Thruster 3 and no other is
    # reported, the allocator ends with its estimate within ±0.1 (±0.2 at ±75 N, where thruster
    # 3 is at its limit for most of the rest of the track, the dither half-wave, and the estimate
    # wanders once found), and the track is kept within 1.2×.
    assert first_s <= 10.0
    assert any(x.startswith("Thruster 3 at ") for x in reports)
    assert not any(x.startswith(("Thruster 1 ", "Thruster 2 ", "Thruster 4 ")) for x in reports)
    assert abs(P[-1, 2] - 0.5) <= (0.2 if vehicle.endswith("-75n.toml") else 0.1)
    assert with_estimate <= 1.2 * nominal


@pytest.mark.long
@pytest.mark.parametrize("vehicle", ["ukwial", "bluerov2_heavy"])
def test_a_healthy_30_minute_run_has_no_thruster_below_085_and_no_alarm(tmp_path: Path,
                                                                        vehicle: str):
    """The paper's track flown back and forth for 30 minutes with the simulator's noise and
    current: no thruster estimated below 0.85 once judged (confident), no report, P stays 1."""
    points = [(10.0, 90.0, 90.0), (30.0, 90.0, 0.0), (30.0, 10.0, 270.0), (60.0, 10.0, 0.0),
              (60.0, 90.0, 90.0), (60.0, 10.0, 270.0), (30.0, 10.0, 180.0), (30.0, 90.0, 90.0),
              (10.0, 90.0, 180.0), (10.0, 10.0, 270.0)]
    loop = ClosedLoop(tmp_path, vehicle, start=PAPER_START, current=CURRENT,
                      params={"FS_PILOT_INPUT": 0, "THR_EFF_ENABLE": 1})
    lowest = 1.0
    try:
        v = loop.vehicle
        assert v.commands.load_mission(_mission(points)).accepted
        loop.settle()
        assert v.commands.arm().accepted and v.commands.set_mode("AUTO").accepted
        confident_max = EffectivenessConfig().sigma_max

        def watch(v) -> None:
            nonlocal lowest
            r = v.snapshot.effectiveness
            for e, s in zip(r.effectiveness, r.sigma, strict=True):
                if s <= confident_max:
                    lowest = min(lowest, e)
            assert np.all(v.allocator.P == 1.0)

        while v.clock.now_s() < 1800.0:
            if v.commands.auto.runner is not None and v.commands.auto.runner.finished:
                assert v.commands.start_mission().accepted
            loop.run_until(v.clock.now_s() + 10.0, watch)
        texts = [e.text for e in v.events.drain()]
    finally:
        loop.close()
    print(f"\n{vehicle}: 30 min healthy, lowest confident estimate {lowest:.3f}")
    assert not any("of its thrust" in x for x in texts), texts
    assert lowest >= 0.85


@pytest.mark.long
@pytest.mark.parametrize("vehicle", ["ukwial", "bluerov2_heavy"])
def test_paper_track_with_10_percent_more_damping_raises_no_alarm(tmp_path: Path,
                                                                  vehicle: str):
    mission = load_mission_file(shipped_mission_path("paper-track-local.waypoints"))
    t, e, P, texts, _, _ = _fly(tmp_path, vehicle, mission, PAPER_START, damping_scale=1.1,
                                limit_s=600.0)
    print(f"\n{vehicle}: damping × 1.1, lowest estimate {e[:, :4].min():.3f}")
    assert not any("of its thrust" in x for x in texts), texts
    assert np.all(P == 1.0)


def test_with_a_horizontal_thruster_dead_the_three_left_are_not_judged(tmp_path: Path):
    """Thruster 3 dead from the start, failed by the monitor within its first second: three
    horizontal thrusters are left for X, Y and N, the allocation has no null space among them
    (no dither), and on a straight leg with the current astern the fit traded their e's against
    the current (it settled on "the water moves east at 0.7 m/s, thruster 1 gives 35 %" and
    blamed the healthy thruster 1 27 s into the paper's first leg; here, on the same leg, it
    had thruster 1 at 3 %, 2 at 30 % and 4 at 170 %). The fit holds instead: nobody else is
    blamed, the three keep P = 1 and their estimates stay where they were."""
    times, effectiveness, P, texts, _, _ = _fly(tmp_path, "ukwial", [(10.0, 90.0, 90.0)],
                                                (10.0, 10.0, 5.0, 0.0), faults=["3:dead@0"])
    assert any(t.startswith("Thruster 3 failed") for t in texts), texts
    assert blamed_thrusters(texts, [3]) == [], texts
    assert times[-1] > 70.0
    assert (P[:, [0, 1, 3]] == 1.0).all()
    others = effectiveness[:, [0, 1, 3]]
    assert others.min() > 0.9 and others.max() < 1.1, (others.min(), others.max())
