"""Thruster monitor: every simulated fault found, named and out of the mask in time; no false
alarm; recovery and manual in/out as configured.

Real parts in one process (``tests/monitor_rig.py``): the simulator's thrusters and fault
injection behind HAL ESC nodes on a python-can ``virtual`` bus, read by the HAL's
``ThrusterBus``, stepped in lockstep at 400 Hz with a varying command profile.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import pytest

from autopilot.health.state import Condition, Fault
from autopilot.health.thruster_monitor import (
    COMMON_MODE,
    DISARMED,
    ERROR_COUNT,
    MANUAL,
    NODE_STATUS,
    OVER_CURRENT,
    OVER_TEMPERATURE,
    PARAMETERS,
    RECOVERED,
    RPM_HELD,
    RPM_NOT_FOLLOWING,
    TELEMETRY_TIMEOUT,
    MonitorConfig,
    ThrusterMonitor,
)
from autopilot.params import ParamError
from hal.dronecan_codec import EscStatus, Health
from hal.esc_node import SimulatedEsc
from hal.vehicle import load_vehicle
from tests.monitor_rig import (
    EXPECTED,
    LOOP_RATE_HZ,
    TELEMETRY_MODES,
    NodeHook,
    Rig,
    random_profile,
    run_fault_case,
    sine_profile,
)

UKWIAL = load_vehicle("ukwial")
BLUEROV = load_vehicle("bluerov2_heavy")
HORIZONTAL = (0, 1, 2, 3)  # the horizontal thrusters of both frames (thruster order)
HEALTHY_MINUTES = 30.0
HEALTHY_MINUTES_SHORT = 2.5
"""The healthy run's length in ``make test`` (the 30-minute one is marked ``long``, in ``make
reliability``). It is the suite's longest test by far (5 minutes took 90 s of one worker on a
quiet machine, 214 s loaded), and 2.5 minutes still hold the thrusters at full forward, full
reverse and idle for over a minute of frames each and reverse them hundreds of times."""
STATUSTEXT_CHARS = 50


def _limit_s(mode: str) -> float:
    """Detection limits after the injection: telemetry loss 100 ms, a stuck ESC its rpm_held
    window (THR_FD_STK_WIN) and 0.3 s, the others 300 ms."""
    if mode == "stuck":
        return MonitorConfig().stk_win + 0.3
    return 0.1 if mode in TELEMETRY_MODES else 0.3


def _check_case(vehicle, thruster: int, mode: str) -> None:
    case = run_fault_case(vehicle, thruster, mode)
    rules, fragment = EXPECTED[mode]
    assert case.event is not None, f"{mode} on thruster {thruster + 1} not detected"
    assert case.onset_s is not None and case.latency_s is not None
    assert case.event.thruster == thruster and case.event.rule in rules, case.event
    assert mode in {f.value for f in case.event.faults}, case.event
    assert fragment in case.event.text and case.event.text.startswith(
        f"Thruster {thruster + 1} failed: "), case.event.text
    assert len(case.event.text) <= STATUSTEXT_CHARS
    assert 0.0 <= case.latency_s <= _limit_s(mode), (mode, thruster, case.latency_s)
    assert not case.ready[thruster], "a failed thruster stays in the mask of its own report"
    assert sum(case.ready) == len(vehicle.thrusters) - 1
    assert [e.thruster for e in case.events] == [thruster]


@pytest.mark.parametrize("mode", sorted(EXPECTED))
@pytest.mark.parametrize("thruster", HORIZONTAL)
def test_every_fault_on_each_horizontal_ukwial_thruster_is_found_named_and_masked(thruster,
                                                                                  mode):
    _check_case(UKWIAL, thruster, mode)


@pytest.mark.parametrize("mode", sorted(EXPECTED))
@pytest.mark.parametrize("thruster", (0, 3))
def test_bluerov2_heavy_spot_checks(thruster, mode):
    _check_case(BLUEROV, thruster, mode)


def test_a_dead_motor_commanded_too_little_to_judge_its_current_is_not_turning():
    """At 9 % thrust the load current is below THR_FD_UC_MIN (a healthy motor draws no more
    than a dead one): the rpm rule names it, and says it is not turning, not jammed."""
    case = run_fault_case(UKWIAL, 1, "dead", amplitude=0.1)
    assert case.event is not None and case.latency_s is not None
    assert case.event.rule == RPM_NOT_FOLLOWING
    assert case.event.text.startswith("Thruster 2 failed: not turning, want ")
    assert case.latency_s <= 0.3


def test_a_dead_motor_barely_commanded_is_named_dead_by_its_escs_desync_errors():
    """Hovering, a thruster asked for under 1 % of its thrust (up to 134 rpm, inside the rpm
    rule's 150 rpm band, far below any current threshold), but its ESC counts failed starts; the
    errors on a rotor that should turn name it dead (they were "3 ESC errors in 1 s", a fault of
    no named kind: make demo's thruster 3 off from the start)."""
    case = run_fault_case(UKWIAL, 2, "dead", amplitude=0.008)
    assert case.event is not None and case.event.rule == ERROR_COUNT, case.event
    assert case.event is not None and case.event.faults == (Fault.DEAD,), case.event
    assert "dead motor" in case.event.text and len(case.event.text) <= STATUSTEXT_CHARS


def test_a_stalled_rotor_barely_commanded_is_named_stalled_not_over_current():
    """Under 1 % thrust, inside the rpm band: the jammed rotor's stall current is over the load
    model's, but a rotor that should turn and does not is stalled (the campaign's vertical
    thruster at hover was "over-current 1.7 A")."""
    case = run_fault_case(UKWIAL, 4, "stalled", amplitude=0.008)
    assert case.event is not None and case.event.faults == (Fault.STALLED,), case.event
    assert "jammed" in case.event.text


@pytest.mark.parametrize("thruster", HORIZONTAL)
def test_degraded_thrust_with_normal_telemetry_goes_undetected(thruster):
    """The documented blind spot: thrust × 0.5 with a healthy thruster's rpm and current."""
    case = run_fault_case(UKWIAL, thruster, "degraded=0.5", window_s=4.0)
    assert case.event is None and case.events == []
    assert all(case.ready)


@pytest.mark.parametrize("minutes", [
    HEALTHY_MINUTES_SHORT, pytest.param(HEALTHY_MINUTES, marks=pytest.mark.long)])
def test_no_false_alarm_over_a_long_healthy_run_with_varying_commands(minutes):
    """Simulated minutes (2.5 in ``make test``, 30 in ``make reliability``) of holds at full
    forward/reverse and idle, ramps, steps and sines through zero on every thruster: not one
    event."""
    rig = Rig(UKWIAL, random_profile(UKWIAL, seed=7))
    seen = {"full_forward": 0, "full_reverse": 0, "idle": 0, "reversals": 0}
    previous = [0.0] * len(UKWIAL.thrusters)
    try:
        for _ in range(round(minutes * 60.0 * LOOP_RATE_HZ)):
            report = rig.step()
            assert report.events == (), report.events
            for i, (f, t) in enumerate(zip(rig.thrusts, UKWIAL.thrusters, strict=True)):
                seen["full_forward"] += f >= t.max_forward_n
                seen["full_reverse"] += f <= -t.max_reverse_n
                seen["idle"] += f == 0.0
                seen["reversals"] += f * previous[i] < 0.0
            previous = list(rig.thrusts)
    finally:
        rig.close()
    assert all(report.ready)
    frames_per_minute = 60.0 * LOOP_RATE_HZ
    assert min(seen["full_forward"], seen["full_reverse"], seen["idle"]) > frames_per_minute
    assert seen["reversals"] > 100


def test_bluerov2_heavy_healthy_and_disarmed_raise_no_alarm():
    rig = Rig(BLUEROV, sine_profile(BLUEROV, amplitude=0.9))
    try:
        rig.armed = False
        rig.run(5.0)
        rig.armed = True
        rig.run(20.0)
    finally:
        rig.close()
    assert rig.events == [] and all(rig.ready)


def _node_fault(thruster: int, at_s: float, **change: float) -> NodeHook:
    """A node hook: from ``at_s`` thruster ``thruster``'s ESC reports ``change``: ``health``,
    a telemetry field's value, ``current_factor`` (its current × factor) or ``error_rate``
    (an error count climbing at that many per second). The telemetry changes where the
    simulator's node gets it, its ``telemetry_source``, so it holds for every Status sent."""
    state = {"now_s": 0.0, "installed": False}

    def faulty(status: EscStatus) -> EscStatus:
        values: dict[str, float] = {}
        for name, value in change.items():
            if name == "error_rate":
                values["error_count"] = (status.error_count
                                         + math.floor((state["now_s"] - at_s) * value))
            elif name == "current_factor":
                values["current_a"] = status.current_a * value
            elif name != "health":
                values[name] = value
        return dataclasses.replace(status, **values)

    def hook(now_s: float, nodes: list[SimulatedEsc]) -> None:
        state["now_s"] = now_s
        if now_s < at_s:
            return
        node = nodes[thruster]
        if "health" in change:
            node.health = int(change["health"])
        if not state["installed"]:
            source = node.telemetry_source
            assert source is not None
            node.telemetry_source = lambda: faulty(source())
            state["installed"] = True
    return hook


@pytest.mark.parametrize("thruster", HORIZONTAL)
def test_an_offline_esc_is_told_apart_from_lost_telemetry_once_its_node_is_silent(thruster):
    offline = run_fault_case(UKWIAL, thruster, "esc_offline", window_s=5.0, until_first=False)
    lost = run_fault_case(UKWIAL, thruster, "telemetry_lost", window_s=5.0, until_first=False)
    assert [e.rule for e in lost.events] == [TELEMETRY_TIMEOUT]
    assert [(e.thruster, e.failed, e.rule) for e in offline.events] == [
        (thruster, True, TELEMETRY_TIMEOUT), (thruster, True, NODE_STATUS)]
    told = offline.events[1]
    assert f"Thruster {thruster + 1} failed: ESC offline, silent 3." in told.text
    assert 2.0 < told.time_s - offline.injected_s <= 3.0 + 0.01  # NodeStatus is 1 Hz
    assert not offline.ready[thruster] and not lost.ready[thruster]


@pytest.mark.parametrize(("change", "rule", "fragment"), [
    ({"current_factor": 2.5}, OVER_CURRENT, "over-current"),
    ({"temperature_k": 273.15 + 95.0}, OVER_TEMPERATURE, "over-temperature 95 C"),
    ({"error_rate": 5.0}, ERROR_COUNT, "3 ESC errors in 1 s"),
    ({"health": Health.ERROR}, NODE_STATUS, "ESC health ERROR"),
])
def test_rules_no_simulated_fault_exercises(change, rule, fragment):
    """Over-current (fouling), over-temperature, a climbing error count and an ESC that says
    ERROR, put into the real ESC node's telemetry from 2 s on."""
    thruster = 2
    rig = Rig(UKWIAL, sine_profile(UKWIAL), node_hook=_node_fault(thruster, 2.0, **change))
    try:
        rig.run(6.0, until=lambda report: bool(report.events))
    finally:
        rig.close()
    assert len(rig.events) == 1, rig.events
    event = rig.events[0]
    assert (event.thruster, event.failed, event.rule) == (thruster, True, rule)
    assert fragment in event.text and len(event.text) <= STATUSTEXT_CHARS
    assert event.time_s >= 2.0
    assert not rig.ready[thruster]


def test_failure_latched_until_disarm_then_cleared_and_found_again_if_still_there():
    """Lost telemetry comes back by itself (its Status follows the command again); an ESC found
    offline stays out until disarm, and is found again after it if still silent."""
    rig = Rig(UKWIAL, sine_profile(UKWIAL))
    try:
        rig.run(1.0)
        rig.sim.inject_fault("2:telemetry_lost")
        rig.sim.inject_fault("3:esc_offline")
        rig.run(0.5)
        assert rig.ready[1:3] == (False, False)
        rig.sim.inject_fault("2:ok")
        rig.run(10.0)
        assert rig.ready[1:3] == (True, False), "telemetry back is enough, offline is latched"
        assert [(e.thruster, e.rule) for e in rig.events] == [
            (1, TELEMETRY_TIMEOUT), (2, TELEMETRY_TIMEOUT), (1, RECOVERED), (2, NODE_STATUS)]
        rig.monitor.disarmed(rig.sim.t_s)
        before = len(rig.events)
        rig.run(0.2)
    finally:
        rig.close()
    after = rig.events[before:]
    assert [(e.thruster, e.failed, e.rule) for e in after] == [
        (2, False, DISARMED), (2, True, NODE_STATUS)], "the offline ESC found again"
    assert after[0].text == "Thruster 3 cleared on disarm"
    assert rig.ready[1] and not rig.ready[2]


def test_lost_telemetry_returns_armed_each_time_later_until_it_flaps_too_often():
    """THR_FD_TLM_REC (0.5 s) of Status that follows the command brings a thruster failed on
    telemetry alone back while armed, doubling each time; after THR_FD_TLM_FLAP returns it
    stays out until disarm."""
    rig = Rig(UKWIAL, sine_profile(UKWIAL), MonitorConfig(tlm_flap=2))
    waits = []
    try:
        for _ in range(3):
            rig.run(1.0)
            rig.sim.inject_fault("4:telemetry_lost")
            rig.run(0.3)
            assert not rig.ready[3]
            state = rig.report.states[3]
            assert state.condition is Condition.FAILED_UNKNOWN_FORCE
            assert state.faults == (Fault.TELEMETRY_LOST, Fault.ESC_OFFLINE)
            rig.sim.inject_fault("4:ok")
            back_s = rig.sim.t_s
            if rig.run(3.0, until=lambda report: any(not e.failed for e in report.events)):
                assert rig.events[-1].text.startswith("Thruster 4 back: telemetry for")
                waits.append(rig.events[-1].time_s - back_s)
    finally:
        rig.close()
    assert waits == [pytest.approx(0.5, abs=0.03), pytest.approx(1.0, abs=0.03)]
    assert not rig.ready[3], "the third return is refused: the link flaps"


@pytest.mark.parametrize("mode", ["telemetry_lost", "esc_offline"])
def test_a_gap_on_every_esc_at_once_is_one_common_mode_event_and_fails_no_thruster(mode):
    """Every ESC silent for 0.25 s (a bus or power hiccup, a stalled sender): said once, the
    thrusters stay in, and their silence counts again only from the gap's end."""
    rig = Rig(UKWIAL, sine_profile(UKWIAL))
    try:
        rig.run(1.0)
        for n in range(1, 7):
            rig.sim.inject_fault(f"{n}:{mode}")
        lost = rig.run(0.25, until=lambda report: report.telemetry_lost)
        rig.run(0.25)
        assert lost and rig.report.telemetry_lost and all(rig.ready)
        for n in range(1, 7):
            rig.sim.inject_fault(f"{n}:ok")
        rig.run(2.0)
    finally:
        rig.close()
    assert all(rig.ready) and not rig.report.telemetry_lost
    assert [(e.thruster, e.failed, e.rule) for e in rig.events] == [
        (None, True, COMMON_MODE), (None, False, COMMON_MODE)]
    assert rig.events[0].text == "ESC telemetry lost on all thrusters"
    assert rig.events[1].text.startswith("ESC telemetry back after 0.")


def test_common_mode_gaps_are_told_at_most_once_in_10_s_the_next_with_their_count():
    """A machine so busy that every ESC pauses each second: the pilot hears of it, not of each."""
    rig = Rig(UKWIAL, sine_profile(UKWIAL))
    try:
        rig.run(1.0)
        for _ in range(6):                                  # a 0.15 s gap every 2.2 s
            for n in range(1, 7):
                rig.sim.inject_fault(f"{n}:telemetry_lost")
            rig.run(0.15)
            for n in range(1, 7):
                rig.sim.inject_fault(f"{n}:ok")
            rig.run(2.05)
    finally:
        rig.close()
    assert all(rig.ready)
    told = [e.text for e in rig.events]
    assert told[:2] == ["ESC telemetry lost on all thrusters", told[1]]
    assert told[1].startswith("ESC telemetry back after 0.")
    assert len(told) == 4 and told[2] == "ESC telemetry lost on all thrusters (5 in 11 s)"
    assert told[3].startswith("ESC telemetry back after 0.")


def test_a_lost_propeller_at_low_thrust_is_named_a_lost_propeller():
    """At 15 % thrust its load is below THR_FD_UC_MIN, so the under-current rule does not judge
    it; the rpm rule sees the overspeed and the light current at that rpm (it was "stuck")."""
    case = run_fault_case(UKWIAL, 1, "propeller_lost", amplitude=0.15)
    assert case.event is not None and case.latency_s is not None and case.latency_s <= 0.3
    assert case.event.faults == (Fault.PROPELLER_LOST,), case.event
    assert case.event.text.startswith("Thruster 2 failed: propeller lost: ")


def _steady_with_dither(thrust_share: float) -> Callable[[float], list[float]]:
    """Every thruster at ``thrust_share`` of its forward limit, the horizontal ones with the
    effectiveness estimate's null-space dither on top (±THR_EFF_DITHER of the limit, 2 s)."""
    def profile(t_s: float) -> list[float]:
        dither = 0.05 * math.sin(math.pi * t_s)
        return [t.max_forward_n * (thrust_share + (dither if k in HORIZONTAL else 0.0))
                for k, t in enumerate(UKWIAL.thrusters)]
    return profile


@pytest.mark.parametrize("share", [0.15, 0.9])
def test_a_stuck_esc_at_steady_thrust_is_found_by_the_dither_within_2_s_with_its_force(share):
    """A cruise leg: the command moves only by the dither, far inside the rpm band; the held rpm
    is found by rpm_held, and the thruster fails with its known force."""
    rig = Rig(UKWIAL, _steady_with_dither(share))
    try:
        rig.run(3.0)
        rig.sim.inject_fault("2:stuck")
        injected_s = rig.sim.t_s
        rig.run(2.0, until=lambda report: not report.ready[1])
        state = rig.report.states[1]
        held_n = rig.sim.thrusters.thrust_n[1]
    finally:
        rig.close()
    assert [(e.thruster, e.rule) for e in rig.events] == [(1, RPM_HELD)]
    assert rig.events[0].time_s - injected_s <= 2.0
    assert state.condition is Condition.FAILED_KNOWN_FORCE and state.faults == (Fault.STUCK,)
    assert state.force_n == pytest.approx(held_n, rel=0.02)
    assert rig.events[0].text == f"Thruster 2 failed: stuck at {state.force_n:.0f} N"


def test_disarmed_nothing_is_latched():
    """An ESC that drops out while disarmed is out while it is silent and back with its
    telemetry, without a disarm transition."""
    rig = Rig(UKWIAL, sine_profile(UKWIAL), armed=False)
    try:
        rig.run(1.0)
        rig.sim.inject_fault("5:esc_offline")
        rig.run(0.5)
        assert not rig.ready[4]
        rig.sim.inject_fault("5:ok")
        rig.run(0.1)
    finally:
        rig.close()
    assert all(rig.ready)
    assert [(e.thruster, e.failed, e.rule) for e in rig.events] == [
        (4, True, TELEMETRY_TIMEOUT), (4, False, RECOVERED)]
    assert rig.events[1].text == "Thruster 5 back: healthy while disarmed"


def test_readmission_after_a_healthy_period_doubles_each_time():
    rig = Rig(UKWIAL, sine_profile(UKWIAL), MonitorConfig(recover=True, rec_time=1.0))
    waits = []
    try:
        for _ in range(2):
            rig.run(1.0)
            rig.sim.inject_fault("1:propeller_lost")
            rig.run(0.5)
            assert not rig.ready[0]
            rig.sim.inject_fault("1:ok")
            back_s = rig.sim.t_s
            rig.run(3.0, until=lambda report: bool(report.events))
            event = rig.events[-1]
            assert (event.thruster, event.failed, event.rule) == (0, False, RECOVERED)
            assert "back: healthy for" in event.text and len(event.text) <= STATUSTEXT_CHARS
            assert rig.ready[0]
            waits.append(event.time_s - back_s)
    finally:
        rig.close()
    assert waits == [pytest.approx(1.0, abs=0.06), pytest.approx(2.0, abs=0.06)]
    assert [e.failed for e in rig.events] == [True, False, True, False]


def test_manual_out_and_in_and_back_to_automatic():
    rig = Rig(UKWIAL, sine_profile(UKWIAL),
              MonitorConfig.from_params({"THR_FD_OUT": 0b100}))
    try:
        rig.run(0.1)
        assert rig.ready == (True, True, False, True, True, True)
        rig.monitor.set_manual(0, False)
        rig.run(0.1)
        assert not rig.ready[0]
        rig.sim.inject_fault("4:dead")
        rig.run(1.0)
        assert not rig.ready[3]
        rig.monitor.set_manual(3, True)
        rig.run(1.0)
        assert rig.ready[3], "forced in whatever the rules say"
        rig.monitor.set_manual(3, None)
        rig.monitor.set_manual(2, None)
        rig.run(0.1)
    finally:
        rig.close()
    assert rig.ready == (False, True, True, False, True, True)
    manual = [(e.thruster, e.failed, e.text) for e in rig.events if e.rule == MANUAL]
    assert manual == [
        (0, True, "Thruster 1 out by hand"),
        (3, False, "Thruster 4 in by hand"),
        (3, True, "Thruster 4 automatic: failed"),
        (2, False, "Thruster 3 automatic: ready"),
    ]
    with pytest.raises(IndexError, match="thruster 6"):
        rig.monitor.set_manual(6, True)


def test_parameters_are_one_documented_thr_fd_group():
    names = [p.name for p in PARAMETERS]
    assert len(set(names)) == len(names)
    assert all(n.startswith("THR_FD_") and len(n) <= 16 for n in names)
    assert all(p.description for p in PARAMETERS)
    assert MonitorConfig.from_params({}) == MonitorConfig()
    config = MonitorConfig.from_params({"THR_FD_TLM_TO": 0.1, "THR_FD_RECOVER": 1,
                                        "THR_FD_ERR_N": 5})
    assert (config.tlm_to, config.recover, config.err_n) == (0.1, True, 5)


@pytest.mark.parametrize(("values", "message"), [
    ({"THR_FD_TLM_TO": 5.0}, "THR_FD_TLM_TO: value 5 is outside"),
    ({"THR_FD_ERR_N": 2.5}, "THR_FD_ERR_N: value 2.5 is not an integer"),
    ({"THR_FD_RPM_ABS": float("nan")}, "THR_FD_RPM_ABS: value nan is not finite"),
])
def test_config_refuses_a_bad_value_naming_it(values, message):
    with pytest.raises(ParamError, match=message):
        MonitorConfig.from_params(values)


def test_config_refuses_a_thruster_both_out_and_in():
    with pytest.raises(ValueError, match="both name thrusters 2"):
        MonitorConfig.from_params({"THR_FD_OUT": 0b11, "THR_FD_IN": 0b10})


def test_update_refuses_bad_input_and_changes_nothing():
    monitor = ThrusterMonitor(UKWIAL, MonitorConfig())
    none6 = (None,) * 6
    first = monitor.update(1.0, [0.0] * 6, armed=True, statuses=none6, node_statuses=none6)
    with pytest.raises(ValueError, match="thrusts_n: expected 6"):
        monitor.update(1.01, [0.0] * 5, armed=True, statuses=none6, node_statuses=none6)
    with pytest.raises(ValueError, match=r"thrusts_n\[2\] is not finite"):
        monitor.update(1.01, [0.0, 0.0, math.inf, 0, 0, 0], armed=True, statuses=none6,
                       node_statuses=none6)
    with pytest.raises(ValueError, match="before the previous update"):
        monitor.update(0.5, [0.0] * 6, armed=True, statuses=none6, node_statuses=none6)
    assert first.ready == (True,) * 6
    later = monitor.update(1.05, [0.0] * 6, armed=True, statuses=none6, node_statuses=none6)
    assert later.events == () and all(later.ready)
    silent = monitor.update(1.08, [0.0] * 6, armed=True, statuses=none6, node_statuses=none6)
    assert all(silent.ready) and silent.telemetry_lost, "no ESC at all: common-mode, no failure"
    assert [e.text for e in silent.events] == ["ESC telemetry lost on all thrusters"]
