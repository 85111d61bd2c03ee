"""Thruster monitor: fault detection from ESC telemetry → the allocator's readiness mask, events.

Imports ``hal`` (the vehicle description, the telemetry samples, NodeStatus codes) and
``autopilot.params`` only; never ``sim_bridge``. Pure: times are the loop's clock (simulated
time in lockstep), nothing here reads a clock or the bus.

Each :meth:`ThrusterMonitor.update` takes the thrusts commanded over the interval that ends now
and the latest ``esc.Status`` / ``NodeStatus`` of every thruster, and returns each thruster's
state (``autopilot.health.state``: healthy, or failed with no, a known or an unknown force) and
the readiness mask P it gives, with the events of this call. A thruster found failed is out of
the mask in the same call, so the next τ is allocated without it.

The expected propeller speed of thruster i is the command's rpm (the description's thrust
curve: thrust → RawCommand → rpm) through a first-order lag with the thruster's
``time_constant_s``; disarmed, the command is 0. A Status is compared with the expected speeds
over the ``THR_FD_SKEW`` seconds before it was read (its values are that old at most), widened
by the time since the previous update (it may have arrived any time since: on a busy machine the
loop runs late and reads the Status in bunches, stamped together; measured at load 8 on two
cores, a loop at 86 Hz instead of 400 took a vertical thruster's 100 ms old rpm for a stuck
one while its command moved), and its
current with the load model I = I_max (|n|/n_max)³ V_nom/V (shaft power ∝ n³ at the measured
bus voltage V). The rules, in the order they name a failure (parameters ``THR_FD_*``):

===================== =================================================== ====================
rule                  condition (debounce)                                fault named
===================== =================================================== ====================
``telemetry_timeout`` no Status for > ``TLM_TO`` s while the other ESCs    telemetry_lost or
                      kept sending (``_SILENCE_HOLD_S``)                  esc_offline
``node_status``       NodeStatus silent > ``NODE_TO`` s while the others  esc_offline;
                      sent, or health ERROR / CRITICAL (at once)          esc_health
``under_current``     commanded load ≥ ``UC_MIN``·I_max and current <      dead (rpm 0),
                      ``UC_FRAC`` of it (``CUR_TIME``)                     propeller_lost (rpm>0)
``rpm_not_following`` rpm outside the expected band ± (``RPM_ABS``·n_max +  stalled (rpm 0 with
                      ``RPM_REL``·|n|) (``RPM_TIME``)                      current), dead, stuck,
                                                                          propeller_lost (over-
                                                                          speed, light current)
``rpm_held``          over ``STK_WIN`` s the expected rpm moved by ≥       stuck
                      ``STK_MOVE``·n_max and the reported one by less
                      than ``STK_FRAC`` of that (the window)
``over_current``      current > ``OC_FRAC``·model + ``OC_MIN``·I_max while  over_current;
                      the rpm follows (``CUR_TIME``)                      stalled when the rotor
                                                                          should turn and does
                                                                          not
``over_temperature``  ESC temperature > ``TEMP_MAX`` °C (``TEMP_TIME``)     over_temperature
``error_count``       ≥ ``ERR_N`` new ESC errors within ``ERR_WIN`` s       esc_errors; dead or
                                                                          stalled when the rotor
                                                                          should turn and does
                                                                          not
===================== =================================================== ====================

The three rpm/current rules are exclusive on each Status: under-current explains an rpm anomaly (a
lost propeller overspeeds, a dead motor reads 0), and an rpm anomaly explains a current anomaly (a
jammed rotor draws stall current), so each fault is named once. A dead motor commanded so little
that its load is below ``UC_MIN`` (its current then equals a healthy one's) is named by the rpm rule
("not turning": dead, or an ESC stuck at 0, which gives the same telemetry and no force either). A
rotor faster than its command asks for, the same way, is a lost propeller when its current is below
``UC_FRAC`` of the load at the rpm it reports (a propeller at that speed would draw it), a stuck ESC
that holds a larger command when the current fits the rpm; when that load is too small to tell, the
``rpm_held`` window does (a held rpm is a stuck ESC, one that moves with the command a lost
propeller), and until it can, both are named ("prop lost or stuck", unknown force); the thruster is
then commanded 0, so within a lag the window tells, and the failure is told again under its one
name. The rpm is signed, as DroneCAN's ``esc.Status`` specifies (an ESC that reports |rpm| would
look stuck in reverse).

**A stuck ESC** holds the command it had and ignores new ones: its rpm, current and temperature
are a healthy thruster's at that command. It shows only when the command moves away from the one
held. The ``rpm_held`` rule sees a move far inside the rpm band: the expected speed moved by
``STK_MOVE`` of n_max within ``STK_WIN`` while the reported one stayed put. What moves the command
on a steady leg is the effectiveness estimate's null-space dither (``autopilot.health.excitation``:
±``THR_EFF_DITHER`` of the thrust limit on every horizontal thruster, a 2 s sine, no net τ), so a
horizontal thruster stuck anywhere the dither runs is found within ``STK_WIN`` plus the time the
window needs to be all after the fault (≈ 1.2 s). The smallest stuck command found that way: with
the dither at a (N) on a thruster at thrust f of its limit F, the rpm moves by ≈ n_max a / (2 √(F
f)) peak to peak over half a period, 0.025 n_max at full thrust (a = 0.05 F), so ``STK_MOVE`` =
0.02 finds it at every thrust up to the limit; the dither stops while no horizontal thruster
carries more than a, so a thruster stuck at |f| < a while every other is below a too is seen
only when the commands move (then ``rpm_not_following`` or ``rpm_held``, whichever comes first).
The vertical thrusters of both frames are outside the dither; they are found when their command
moves by ``STK_MOVE`` within a window (a depth change) or beyond the band. A stuck thruster
fails with a **known force**: the reported rpm through the thruster's curve, refreshed with each
Status (the rpm is measured, so the lag between command and speed is already in it; the Status is
at most one period old), and the allocator takes that force off τ. An rpm that noisy real ESCs
report moves too; then the rule stays quiet rather than wrong (the window's spread must stay below
``STK_FRAC`` of the expected move).

**Telemetry gaps**: a thruster's silence is measured against the freshest Status of any of its ESCs,
not against the clock, so a gap common to every ESC (the bus, the ESCs' power, this process's own
receive path, a busy machine) is no failure of any thruster. While no ESC has sent for ``TLM_TO``
the monitor says so once ("ESC telemetry lost on all thrusters"; at most once in
``_COMMON_QUIET_S``, the next telling how many came meanwhile), keeps every thruster as it was (the
allocation and the thrusts go on) and judges no silence; when telemetry comes back it says so again,
silences count from then, and each thruster's expected rpm starts again from the rpm its first
Status reports (the motors may have stopped meanwhile). A single ESC going silent while the others
talk is still found within 100 ms (``TLM_TO`` + one Status period + ``_SILENCE_HOLD_S``). How
``TLM_TO`` was chosen: ``bench/bench_telemetry_gaps.py`` measures, at the autopilot on the wall
clock with the simulator in real time, normal scheduling and the machine loaded, how long each ESC
was silent while the others were not (the relative gap, what this rule judges) and how long the
whole bus was (the common gap, which it no longer judges). Measured 2026-12-23 at load 8–11 on two
cores, 20 s quiet and 20 s with three more busy loops: relative gaps p99 19–20 ms, at most 25–33 ms
(17 ms of it is the six ESCs' staggered sends); common gaps at most 10–33 ms from load alone. 70 ms
keeps one missed Status (≈ 40 ms plus jitter) well inside and still finds a lone silent ESC within
100 ms (70 + one period + ``_SILENCE_HOLD_S``); 50 ms would leave two missed Statuses (≈ 60 ms) too
little margin.

**Recovery**: by default a failure found while armed is latched until
:meth:`ThrusterMonitor.disarmed`, which clears every automatic failure (a fault still present is
found again). A thruster failed on telemetry alone (``telemetry_timeout``, not yet found offline)
is back, armed or not, once its Status has come again and followed its command for ``TLM_REC`` s;
that time doubles at each such return, and after ``TLM_FLAP`` returns since arming it stays out
until disarm (a link that flaps). While disarmed nothing is latched: a thruster is back at the
first Status on which no rule sees anything (an ESC that boots late is ready when it appears).
With ``THR_FD_RECOVER`` = 1 any failed thruster is re-admitted after ``REC_TIME`` s in which no
rule saw anything; the period doubles at each re-admission of that thruster until disarm,
because a thruster out of the mask is commanded 0 and a fault that only shows under load looks
healthy there. :meth:`ThrusterMonitor.set_manual` (and the bit masks ``THR_FD_OUT`` /
``THR_FD_IN`` at start) forces a thruster out or in; detection goes on underneath and takes over
again on ``None``. Events are changes of the mask, the common-mode gap and its end, and the one
"ESC offline" that follows a timeout; their ``text`` fits one STATUSTEXT (≤ 50 characters).

Not detected here: ``degraded`` (thrust × F with rpm, current and temperature of a healthy
thruster: the effectiveness fit finds it from the motion, ``autopilot.health.effectiveness``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import NamedTuple

from autopilot.health.state import HEALTHY, Condition, Fault, ThrusterState
from autopilot.params import ParamDef
from hal.dronecan_codec import Health
from hal.esc_telemetry import EscSample, NodeSample
from hal.frames import KELVIN_OFFSET
from hal.vehicle import Thruster, VehicleDescription

TELEMETRY_TIMEOUT = "telemetry_timeout"
NODE_STATUS = "node_status"
UNDER_CURRENT = "under_current"
RPM_NOT_FOLLOWING = "rpm_not_following"
RPM_HELD = "rpm_held"
OVER_CURRENT = "over_current"
OVER_TEMPERATURE = "over_temperature"
ERROR_COUNT = "error_count"
RULES = (TELEMETRY_TIMEOUT, NODE_STATUS, UNDER_CURRENT, RPM_NOT_FOLLOWING, RPM_HELD, OVER_CURRENT,
         OVER_TEMPERATURE, ERROR_COUNT)
"""The detection rules, in the order they name a failure found in the same call."""
MANUAL = "manual"
"""Rule of an event caused by :meth:`ThrusterMonitor.set_manual`."""
DISARMED = "disarmed"
"""Rule of the recovery event of a latched failure cleared by :meth:`ThrusterMonitor.disarmed`."""
RECOVERED = "recovered"
"""Rule of a re-admission (telemetry back, or a healthy period with ``THR_FD_RECOVER`` = 1)."""
COMMON_MODE = "common_mode"
"""Rule of the events of a telemetry gap on every ESC at once and of its end (``thruster`` None)."""

_MAX_THRUSTERS = 20
_COMMON_QUIET_S = 10.0
"""A common-mode gap is told at most once in this long (s); the next one told says how many came
since the last one told, this one included ("ESC telemetry lost on all thrusters (5 in 12 s)"):
on a machine so busy that gaps come every second the pilot hears of them, not of each."""
_FAILED_HEALTH = (Health.ERROR, Health.CRITICAL)
_SILENCE_HOLD_S = 0.01
"""How long (s, loop clock) one ESC's silence must hold before it fails: half a Status period.
The simulator and real ESC hosts send the nodes' Status one after another; a loop iteration that
reads the bus between two of them after a common stall would otherwise see the later ones silent
for the length of the stall."""

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("THR_FD_ENABLE", 1, 0, 1, "", "Thruster fault detection: 0 off (only manual "
             "in/out), 1 on", integer=True),
    ParamDef("THR_FD_TLM_TO", 0.07, 0.02, 2.0, "s", "Telemetry timeout: a thruster whose ESC "
             "sent no Status for this long while the other ESCs did fails; no ESC for this long "
             "is a common-mode gap, no failure (3.5 Status periods at 50 Hz; relative gaps "
             "measured at load 8-11 stay below 33 ms: bench/bench_telemetry_gaps.py)"),
    ParamDef("THR_FD_TLM_REC", 0.5, 0.05, 60.0, "s", "A thruster failed on telemetry alone "
             "is back after its Status followed its command this long (doubles at each return)"),
    ParamDef("THR_FD_TLM_FLAP", 3, 0, 100, "", "Returns from telemetry failures allowed while "
             "armed; after that many the thruster stays out until disarm", integer=True),
    ParamDef("THR_FD_NODE_TO", 3.0, 1.0, 30.0, "s", "NodeStatus timeout: an ESC node silent "
             "this long fails (DroneCAN's offline timeout is 3 s)"),
    ParamDef("THR_FD_SKEW", 0.03, 0.0, 0.2, "s", "Most a Status's values may lag its receive "
             "time; expected values over this window are accepted"),
    ParamDef("THR_FD_RPM_ABS", 0.1, 0.01, 1.0, "", "rpm tolerance, fraction of max rpm; also "
             "the speed below which a rotor counts as stopped"),
    ParamDef("THR_FD_RPM_REL", 0.1, 0.0, 1.0, "", "rpm tolerance added per unit of the "
             "expected rpm (fraction)"),
    ParamDef("THR_FD_RPM_TIME", 0.1, 0.0, 5.0, "s", "Debounce of the rpm rule"),
    ParamDef("THR_FD_STK_WIN", 1.0, 0.2, 10.0, "s", "Stuck ESC: window over which the "
             "expected rpm must move and the reported one stay put"),
    ParamDef("THR_FD_STK_MOVE", 0.02, 0.005, 0.5, "", "Stuck ESC: least move of the expected "
             "rpm within the window, fraction of max rpm"),
    ParamDef("THR_FD_STK_FRAC", 0.3, 0.01, 0.9, "", "Stuck ESC: the reported rpm moved less "
             "than this share of the expected move"),
    ParamDef("THR_FD_UC_FRAC", 0.4, 0.01, 1.0, "", "Under-current: current below this fraction "
             "of the commanded load fails"),
    ParamDef("THR_FD_UC_MIN", 0.08, 0.01, 1.0, "", "Under-current is judged only when the "
             "commanded load is at least this fraction of max current"),
    ParamDef("THR_FD_OC_FRAC", 1.5, 1.0, 10.0, "", "Over-current: current above this multiple "
             "of the load model (plus THR_FD_OC_MIN) fails"),
    ParamDef("THR_FD_OC_MIN", 0.1, 0.0, 2.0, "", "Over-current margin, fraction of max current"),
    ParamDef("THR_FD_CUR_TIME", 0.1, 0.0, 5.0, "s", "Debounce of the current rules"),
    ParamDef("THR_FD_TEMP_MAX", 90.0, 20.0, 200.0, "degC", "Over-temperature: ESC temperature "
             "above this fails"),
    ParamDef("THR_FD_TEMP_TIME", 1.0, 0.0, 60.0, "s", "Debounce of the temperature rule"),
    ParamDef("THR_FD_ERR_N", 3, 1, 1000, "", "ESC error count: this many new errors within "
             "THR_FD_ERR_WIN fail", integer=True),
    ParamDef("THR_FD_ERR_WIN", 1.0, 0.05, 60.0, "s", "Window of the error-count rule"),
    ParamDef("THR_FD_RECOVER", 0, 0, 1, "", "Recovery: 0 latched until disarm, 1 re-admit "
             "after THR_FD_REC_TIME healthy", integer=True),
    ParamDef("THR_FD_REC_TIME", 5.0, 0.5, 600.0, "s", "Healthy period before re-admission "
             "(doubles at each re-admission until disarm)"),
    ParamDef("THR_FD_OUT", 0, 0, 2 ** _MAX_THRUSTERS - 1, "", "Bit mask of thrusters marked out "
             "by hand (bit 0 = thruster 1)", integer=True),
    ParamDef("THR_FD_IN", 0, 0, 2 ** _MAX_THRUSTERS - 1, "", "Bit mask of thrusters forced in by "
             "hand, whatever the rules say (bit 0 = thruster 1)", integer=True),
)
_DEFS = {p.name: p for p in PARAMETERS}


@dataclass(frozen=True)
class MonitorConfig:
    """The monitor's parameters (see :data:`PARAMETERS` for units and meaning); fields are the
    parameter names after ``THR_FD_``, lower case."""

    enable: bool = True
    tlm_to: float = 0.07
    tlm_rec: float = 0.5
    tlm_flap: int = 3
    node_to: float = 3.0
    skew: float = 0.03
    rpm_abs: float = 0.1
    rpm_rel: float = 0.1
    rpm_time: float = 0.1
    stk_win: float = 1.0
    stk_move: float = 0.02
    stk_frac: float = 0.3
    uc_frac: float = 0.4
    uc_min: float = 0.08
    oc_frac: float = 1.5
    oc_min: float = 0.1
    cur_time: float = 0.1
    temp_max: float = 90.0
    temp_time: float = 1.0
    err_n: int = 3
    err_win: float = 1.0
    recover: bool = False
    rec_time: float = 5.0
    out: int = 0
    in_: int = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            _DEFS[_param_name(f.name)].check(float(value) if isinstance(value, bool) else value)
        if self.out & self.in_:
            raise ValueError(f"THR_FD_OUT ({self.out}) and THR_FD_IN ({self.in_}) both name "
                             f"thrusters {_bits(self.out & self.in_)}")

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> MonitorConfig:
        """The config from parameter values by name (missing names take their defaults)."""
        kwargs: dict[str, float | int | bool] = {}
        for f in fields(cls):
            definition = _DEFS[_param_name(f.name)]
            value = definition.check(values.get(definition.name, definition.default))
            kwargs[f.name] = (bool(value) if f.type == "bool"
                              else int(value) if definition.integer else value)
        return cls(**kwargs)  # type: ignore[arg-type]


def _param_name(field_name: str) -> str:
    return "THR_FD_" + field_name.rstrip("_").upper()


def _bits(mask: int) -> str:
    return ", ".join(str(i + 1) for i in range(_MAX_THRUSTERS) if mask >> i & 1)


@dataclass(frozen=True)
class ThrusterEvent:
    """A change of thruster ``thruster``'s readiness (0-based; 1-based in ``text``) at ``time_s``
    (s): ``failed`` True when it left the mask, False when it came back; ``rule`` says why and
    ``faults`` what it was named (the causes that fit). One event tells more without a change: a
    timed-out ESC found offline (``node_status``). ``thruster`` None: an event of every ESC at
    once, the common-mode telemetry gap and its end (``rule`` ``common_mode``, ``failed`` True
    when it began)."""

    time_s: float
    thruster: int | None
    failed: bool
    rule: str
    text: str
    faults: tuple[Fault, ...] = ()


@dataclass(frozen=True)
class MonitorReport:
    """One update's answer: the readiness mask P for the allocator and each thruster's state
    (thruster order), whether the ESC telemetry is lost on every thruster at once
    (``telemetry_lost``: a common-mode gap), which thrusters a rule is seeing something on that
    has not yet failed them (``suspect``: their force is in doubt), and the events of this call."""

    ready: tuple[bool, ...]
    events: tuple[ThrusterEvent, ...]
    states: tuple[ThrusterState, ...]
    telemetry_lost: bool = False
    suspect: tuple[bool, ...] = ()


def _newest(samples: Sequence[EscSample | NodeSample | None], start_s: float) -> float:
    """The latest receive time (s) among ``samples``, ``start_s`` when none is later."""
    newest = start_s
    for sample in samples:
        if sample is not None and sample.received_s > newest:
            newest = sample.received_s
    return newest


class _Finding(NamedTuple):
    """What a rule found: its name, the STATUSTEXT, the faults it names and what the thruster
    can still give."""

    rule: str
    text: str
    faults: tuple[Fault, ...]
    condition: Condition


_TIMED_OUT = (Fault.TELEMETRY_LOST, Fault.ESC_OFFLINE)
_AMBIGUOUS = (Fault.PROPELLER_LOST, Fault.STUCK)


class _Debounce:
    """A condition that must hold on every Status for ``hold_s`` before it confirms."""

    __slots__ = ("hold_s", "since_s")

    def __init__(self, hold_s: float) -> None:
        self.hold_s = hold_s
        self.since_s: float | None = None

    def feed(self, bad: bool, t_s: float) -> bool:
        """The condition at Status time ``t_s``; True once it has held for ``hold_s``."""
        if not bad:
            self.since_s = None
            return False
        if self.since_s is None:
            self.since_s = t_s
        return t_s - self.since_s >= self.hold_s - 1e-9


class _SlidingRange:
    """The largest and smallest of values pushed over the last ``span_s`` seconds, each in O(1)
    amortised (monotonic queues: a value that can no longer be the extreme is dropped)."""

    __slots__ = ("span_s", "first_s", "_times", "_high", "_low")

    def __init__(self, span_s: float) -> None:
        self.span_s = span_s
        self.first_s = math.inf
        """Time (s) of the oldest sample still in the window."""
        self._times: deque[float] = deque()
        self._high: deque[tuple[float, float]] = deque()
        self._low: deque[tuple[float, float]] = deque()

    def push(self, t_s: float, value: float) -> None:
        """Add ``value`` at ``t_s`` and drop what is older than ``span_s`` before it."""
        times, high, low = self._times, self._high, self._low
        times.append(t_s)
        while high and high[-1][1] <= value:
            high.pop()
        high.append((t_s, value))
        while low and low[-1][1] >= value:
            low.pop()
        low.append((t_s, value))
        oldest = t_s - self.span_s - 1e-9
        while times[0] < oldest:
            times.popleft()
        while high[0][0] < oldest:
            high.popleft()
        while low[0][0] < oldest:
            low.popleft()
        self.first_s = times[0]

    def spread(self) -> float:
        """Largest minus smallest value in the window (0 when empty)."""
        return self._high[0][1] - self._low[0][1] if self._times else 0.0

    def clear(self) -> None:
        """Forget every value."""
        self._times.clear()
        self._high.clear()
        self._low.clear()
        self.first_s = math.inf


class _Channel:
    """Everything the monitor keeps about one thruster."""

    def __init__(self, thruster: Thruster, config: MonitorConfig, start_s: float) -> None:
        self.thruster = thruster
        self.rpm_expected = 0.0
        self.gain_dt_s = 0.0
        self.gain = 0.0
        self.history: deque[tuple[float, float]] = deque([(start_s, 0.0)], maxlen=128)
        self.expected_range = _SlidingRange(config.stk_win)
        self.reported_range = _SlidingRange(config.stk_win)
        """The expected and the reported rpm at each Status over the last ``STK_WIN``."""
        self.last_sample: EscSample | None = None
        self.started_s = start_s
        self.silence_rule = _Debounce(_SILENCE_HOLD_S)
        self.rpm_rule = _Debounce(config.rpm_time)
        self.under_rule = _Debounce(config.cur_time)
        self.over_rule = _Debounce(config.cur_time)
        self.temp_rule = _Debounce(config.temp_time)
        self.errors: deque[tuple[float, int]] = deque()
        self.failure: _Finding | None = None
        self.anomaly = False
        self.healthy_since_s: float | None = None
        self.rec_time_s = config.rec_time
        self.tlm_rec_s = config.tlm_rec
        self.tlm_returns = 0
        self.manual: bool | None = None
        self.resync = False
        """Set at the end of a common-mode gap: the next Status restarts the expected rpm."""

    def restart_expectation(self, sample: EscSample) -> None:
        """The expected rpm from the reported one at ``sample`` (after a gap on every ESC the
        motors may have stopped, a power loss, or run on: what they did is what they report)."""
        self.resync = False
        self.rpm_expected = float(sample.status.rpm)
        self.history.clear()
        self.history.append((sample.received_s, self.rpm_expected))
        self.reset_rules()

    def reset_rules(self) -> None:
        for rule in (self.silence_rule, self.rpm_rule, self.under_rule, self.over_rule,
                     self.temp_rule):
            rule.since_s = None
        self.errors.clear()
        self.expected_range.clear()
        self.reported_range.clear()

    @property
    def ready(self) -> bool:
        return self.manual if self.manual is not None else self.failure is None

    def state(self) -> ThrusterState:
        """The thruster's state now: a stuck one's force from its latest reported rpm."""
        if self.manual is True or (self.manual is None and self.failure is None):
            return HEALTHY
        if self.manual is False:
            return ThrusterState(Condition.FAILED_NO_FORCE, (Fault.MANUAL,), 0.0, 0.0,
                                 "out by hand")
        failure = self.failure
        assert failure is not None
        force = 0.0
        if failure.condition is Condition.FAILED_KNOWN_FORCE and self.last_sample is not None:
            force = self.thruster.thrust_for_rpm(float(self.last_sample.status.rpm))
        return ThrusterState(failure.condition, failure.faults, 0.0, force, failure.text)

    def expected_band(self, t_s: float, skew_s: float) -> tuple[float, float]:
        """Lowest and highest expected rpm (signed) over [t − skew, t]."""
        low = high = None
        for when, rpm in reversed(self.history):
            if when > t_s + 1e-9:
                continue
            low = rpm if low is None else min(low, rpm)
            high = rpm if high is None else max(high, rpm)
            if when <= t_s - skew_s:
                break
        if low is None or high is None:
            first = self.history[0][1]
            return first, first
        return low, high


class ThrusterMonitor:
    """Fault detection on a vehicle's thrusters (see the module docstring)."""

    def __init__(self, vehicle: VehicleDescription, config: MonitorConfig) -> None:
        """``vehicle``: the frame (thruster order, curves, time constants, currents);
        ``config``: the ``THR_FD_*`` parameters."""
        if len(vehicle.thrusters) > _MAX_THRUSTERS:
            raise ValueError(f"{vehicle.name}: at most {_MAX_THRUSTERS} thrusters, got "
                             f"{len(vehicle.thrusters)}")
        self.vehicle = vehicle
        self.config = config
        self._channels: list[_Channel] | None = None
        self._now_s: float | None = None
        self._pending: list[ThrusterEvent] = []
        self._manual_at_start = [True if config.in_ >> i & 1 else False if config.out >> i & 1
                                 else None for i in range(len(vehicle.thrusters))]
        self._bus_silent_since_s: float | None = None
        self._read_late_s = 0.0
        """Time (s) since the previous update: a Status read now arrived at most that long ago."""
        self._bus_back_s = -math.inf
        self._gap_told_s = -math.inf
        self._gap_told = False
        self._gaps_untold = 0

    @property
    def thruster_count(self) -> int:
        """Number of thrusters (the length of every per-thruster sequence)."""
        return len(self.vehicle.thrusters)

    @property
    def telemetry_lost(self) -> bool:
        """Whether no ESC has sent a Status for ``THR_FD_TLM_TO`` (a common-mode gap)."""
        return self._bus_silent_since_s is not None

    def _start(self, now_s: float) -> list[_Channel]:
        channels = [_Channel(t, self.config, now_s) for t in self.vehicle.thrusters]
        for channel, manual in zip(channels, self._manual_at_start, strict=True):
            channel.manual = manual
        self._channels = channels
        return channels

    def update(self, now_s: float, thrusts_n: Sequence[float], *, armed: bool,
               statuses: Sequence[EscSample | None],
               node_statuses: Sequence[NodeSample | None]) -> MonitorReport:
        """One loop iteration at ``now_s`` (s, the loop's clock).

        ``thrusts_n``: the thrusts (N) commanded over the interval ending now (what the previous
        iteration sent), thruster order; ``armed``: whether they were sent armed (disarmed the
        ESCs get 0 and no failure is latched); ``statuses`` / ``node_statuses``: the latest
        samples in thruster order (None before the first). Raises ``ValueError`` (and changes
        nothing) for sequences of the wrong length, a non-finite thrust or a time before the
        previous call.
        """
        n = self.thruster_count
        for name, values in (("thrusts_n", thrusts_n), ("statuses", statuses),
                             ("node_statuses", node_statuses)):
            if len(values) != n:
                raise ValueError(f"{name}: expected {n} entries (one per thruster), got "
                                 f"{len(values)}")
        if not math.isfinite(now_s) or (self._now_s is not None and now_s < self._now_s):
            raise ValueError(f"now_s {now_s!r} is before the previous update ({self._now_s} s) "
                             "or not finite")
        for i, thrust in enumerate(thrusts_n):
            if not math.isfinite(thrust):
                raise ValueError(f"thrusts_n[{i}] is not finite: {thrust!r}")
        channels = self._channels if self._channels is not None else self._start(now_s)
        dt_s = now_s - (self._now_s if self._now_s is not None else now_s)
        self._now_s = now_s
        self._read_late_s = dt_s
        events, self._pending = self._pending, []
        newest_s = self._bus(now_s, _newest(statuses, channels[0].started_s), events)
        newest_node_s = _newest(node_statuses, channels[0].started_s)
        ready, states, suspect = [], [], []
        for i, channel in enumerate(channels):
            self._advance(channel, thrusts_n[i] if armed else 0.0, dt_s, now_s)
            was_ready = channel.ready
            change = self._check(i, channel, now_s, statuses[i], node_statuses[i], armed,
                                 newest_s, newest_node_s)
            is_ready = channel.ready
            if change is not None and (is_ready != was_ready or change[2]):
                events.append(ThrusterEvent(now_s, i, not is_ready, change[0].rule,
                                            change[0].text, change[0].faults))
            ready.append(is_ready)
            states.append(channel.state())
            suspect.append(channel.anomaly and is_ready)
        return MonitorReport(tuple(ready), tuple(events), tuple(states), self.telemetry_lost,
                             tuple(suspect))

    def _bus(self, now_s: float, newest_s: float,
             events: list[ThrusterEvent]) -> float | None:
        """The common-mode watch on ``newest_s``, the freshest Status of any ESC: that time
        (s), or None while the bus is silent (when no silence is judged); the gap's events."""
        assert self._channels is not None
        silent = now_s - newest_s > self.config.tlm_to + 1e-9
        if silent and self._bus_silent_since_s is None and self.config.enable:
            self._bus_silent_since_s = newest_s
            self._gaps_untold += 1
            self._gap_told = now_s - self._gap_told_s >= _COMMON_QUIET_S
            if self._gap_told:
                count = self._gaps_untold
                text = "ESC telemetry lost on all thrusters" + (
                    f" ({count} in {now_s - self._gap_told_s:.0f} s)" if count > 1 else "")
                self._gaps_untold, self._gap_told_s = 0, now_s
                events.append(ThrusterEvent(now_s, None, True, COMMON_MODE, text))
        elif not silent and self._bus_silent_since_s is not None:
            gap_s = newest_s - self._bus_silent_since_s
            self._bus_silent_since_s = None
            self._bus_back_s = newest_s
            for channel in self._channels:
                channel.resync = True
            if self._gap_told:
                events.append(ThrusterEvent(now_s, None, False, COMMON_MODE,
                                            f"ESC telemetry back after {gap_s:.2f} s"))
        return None if silent else newest_s

    def _advance(self, channel: _Channel, thrust_n: float, dt_s: float, now_s: float) -> None:
        """The expected rpm after ``dt_s`` of the command for ``thrust_n`` (first-order lag)."""
        if dt_s <= 0.0:
            return
        t = channel.thruster
        target = t.rpm_for_command(t.command_for_thrust(thrust_n))
        if dt_s != channel.gain_dt_s:
            channel.gain_dt_s = dt_s
            channel.gain = 1.0 - math.exp(-dt_s / t.time_constant_s)
        channel.rpm_expected += (target - channel.rpm_expected) * channel.gain
        channel.history.append((now_s, channel.rpm_expected))

    def _check(self, i: int, channel: _Channel, now_s: float, sample: EscSample | None,
               node: NodeSample | None, armed: bool, newest_s: float | None,
               newest_node_s: float) -> tuple[_Finding, bool, bool] | None:
        """Run the rules on thruster ``i``; fail or re-admit it. Returns (finding, failed,
        news) of a change of its automatic state (``news``: worth an event even with the mask
        unchanged), None when it stays as it was.

        The healthy period starts at a Status on which no rule saw anything (with fresh
        telemetry) and ends at any finding or anomaly. A telemetry timeout whose NodeStatus
        then goes silent too is told once more, as the ESC being offline."""
        if not self.config.enable:
            return None
        finding = self._timeouts(i, channel, now_s, sample, node, newest_s, newest_node_s)
        last = channel.last_sample
        if finding is None and sample is not None and (
                last is None or sample.received_s > last.received_s):
            channel.last_sample = sample
            if channel.resync:
                channel.restart_expectation(sample)
            finding, channel.anomaly = self._judge(i, channel, sample)
            failure = channel.failure
            if finding is None and failure is not None and failure.faults == _AMBIGUOUS:
                refined = self._told_apart(channel, f"Thruster {i + 1} failed:",
                                           float(sample.status.rpm), failure.rule)
                if refined is not None:
                    channel.failure = refined
                    return refined, True, channel.manual is None
            if not channel.anomaly and channel.healthy_since_s is None:
                channel.healthy_since_s = now_s
            elif channel.anomaly:
                channel.healthy_since_s = None
        if finding is not None:
            channel.healthy_since_s = None
            if channel.failure is None:
                channel.failure = finding
                return finding, True, False
            if (channel.failure.rule != TELEMETRY_TIMEOUT or finding.rule != NODE_STATUS
                    or Fault.ESC_OFFLINE not in finding.faults):
                return None
            channel.failure = finding
            return finding, True, channel.manual is None
        failure = channel.failure
        if failure is None or channel.healthy_since_s is None:
            return None
        healthy_s = now_s - channel.healthy_since_s
        if not armed:
            text = f"Thruster {i + 1} back: healthy while disarmed"
        elif (failure.rule == TELEMETRY_TIMEOUT and channel.tlm_returns < self.config.tlm_flap
              and healthy_s >= channel.tlm_rec_s - 1e-9):
            text = f"Thruster {i + 1} back: telemetry for {healthy_s:.1f} s"
            channel.tlm_returns += 1
            channel.tlm_rec_s *= 2.0
        elif self.config.recover and healthy_s >= channel.rec_time_s - 1e-9:
            text = f"Thruster {i + 1} back: healthy for {healthy_s:.1f} s"
            channel.rec_time_s *= 2.0
        else:
            return None
        channel.failure = None
        channel.reset_rules()
        return _Finding(RECOVERED, text, (), Condition.HEALTHY), False, False

    def _timeouts(self, i: int, channel: _Channel, now_s: float, sample: EscSample | None,
                  node: NodeSample | None, newest_s: float | None,
                  newest_node_s: float) -> _Finding | None:
        """The telemetry rules: Status or NodeStatus silent while the others' are not (none
        while the whole bus is silent: ``newest_s`` None), NodeStatus reporting ERROR/CRITICAL.
        Silences count from the end of the last common-mode gap at the earliest."""
        c = self.config
        name = f"Thruster {i + 1} failed:"
        if newest_s is not None:
            back_s = self._bus_back_s
            since = sample.received_s if sample is not None else channel.started_s
            since = since if since > back_s else back_s
            node_s = node.received_s if node is not None else channel.started_s
            node_silent_s = newest_node_s - (node_s if node_s > back_s else back_s)
            node_silent = node_silent_s > c.node_to + 1e-9
            silent = newest_s - since > c.tlm_to + 1e-9
            if ((silent or channel.silence_rule.since_s is not None)
                    and channel.silence_rule.feed(silent, now_s)):
                if node_silent:
                    return _Finding(NODE_STATUS,
                                    f"{name} ESC offline, silent {node_silent_s:.1f} s",
                                    (Fault.ESC_OFFLINE,), Condition.FAILED_NO_FORCE)
                return _Finding(TELEMETRY_TIMEOUT,
                                f"{name} no telemetry for {newest_s - since:.2f} s",
                                _TIMED_OUT, Condition.FAILED_UNKNOWN_FORCE)
            if node_silent:
                return _Finding(NODE_STATUS, f"{name} node silent for {node_silent_s:.1f} s",
                                (Fault.ESC_HEALTH,), Condition.FAILED_UNKNOWN_FORCE)
        if node is not None and node.status.health in _FAILED_HEALTH:
            return _Finding(NODE_STATUS, f"{name} ESC health {Health(node.status.health).name}",
                            (Fault.ESC_HEALTH,), Condition.FAILED_UNKNOWN_FORCE)
        return None

    def _judge(self, i: int, channel: _Channel, sample: EscSample
               ) -> tuple[_Finding | None, bool]:
        """The Status rules on a new sample: (a confirmed finding or None, any condition bad)."""
        c, t, s = self.config, channel.thruster, sample.status
        at_s = sample.received_s
        low, high = channel.expected_band(at_s, c.skew + self._read_late_s)
        rpm = float(s.rpm)
        current = s.current_a
        finite = math.isfinite(current) and math.isfinite(s.voltage_v)
        stop_rpm = c.rpm_abs * t.max_rpm
        stopped = abs(rpm) < stop_rpm
        slowest = 0.0 if low <= 0.0 <= high else min(abs(low), abs(high))
        fastest = max(abs(low), abs(high))
        volts = s.voltage_v if finite and s.voltage_v > 0.0 else self.vehicle.supply_voltage_v
        need_low = self._load_a(t, slowest if stopped else min(abs(rpm), slowest), volts)
        need_high = self._load_a(t, max(abs(rpm), fastest), volts)
        tolerance = stop_rpm + c.rpm_rel * fastest
        under = finite and need_low >= c.uc_min * t.max_current_a and current < c.uc_frac * need_low
        off_band = not (low - tolerance <= rpm <= high + tolerance)
        held = self._held(channel, at_s, 0.5 * (low + high), rpm) and not stopped
        over = (finite and not off_band
                and current > c.oc_frac * need_high + c.oc_min * t.max_current_a)
        hot = math.isfinite(s.temperature_k) and s.temperature_k - KELVIN_OFFSET > c.temp_max
        name = f"Thruster {i + 1} failed:"
        finding: _Finding | None = None
        if channel.under_rule.feed(under, at_s):
            finding = (_Finding(UNDER_CURRENT, f"{name} dead motor: rpm 0, {current:.1f} A",
                                (Fault.DEAD,), Condition.FAILED_NO_FORCE) if stopped else
                       _Finding(UNDER_CURRENT, f"{name} propeller lost: {s.rpm} rpm "
                                f"{current:.1f} A", (Fault.PROPELLER_LOST,),
                                Condition.FAILED_NO_FORCE))
        if channel.rpm_rule.feed(off_band and not under, at_s) and finding is None:
            finding = self._rpm_finding(channel, name, rpm, current, volts, low, high, stopped,
                                        finite)
        if held and finding is None:
            finding = self._stuck(channel, name, rpm, RPM_HELD)
        not_turning = stopped and fastest - abs(rpm) >= c.stk_move * t.max_rpm
        if channel.over_rule.feed(over and not under, at_s) and finding is None:
            finding = (_Finding(OVER_CURRENT, f"{name} jammed, rpm {rpm:.0f} at {current:.1f} A",
                                (Fault.STALLED,), Condition.FAILED_NO_FORCE) if not_turning else
                       _Finding(OVER_CURRENT, f"{name} over-current {current:.1f} A",
                                (Fault.OVER_CURRENT,), Condition.FAILED_UNKNOWN_FORCE))
        if channel.temp_rule.feed(hot, at_s) and finding is None:
            finding = _Finding(OVER_TEMPERATURE, f"{name} over-temperature "
                               f"{s.temperature_k - KELVIN_OFFSET:.0f} C",
                               (Fault.OVER_TEMPERATURE,), Condition.FAILED_UNKNOWN_FORCE)
        errors = self._new_errors(channel, at_s, s.error_count)
        if errors >= c.err_n and finding is None:
            finding = self._errors_finding(name, errors, not_turning,
                                           finite and current >= c.uc_min * t.max_current_a)
        return finding, under or off_band or held or over or hot or errors > 0

    def _rpm_finding(self, channel: _Channel, name: str, rpm: float, current: float,
                     volts: float, low: float, high: float, stopped: bool,
                     finite: bool) -> _Finding:
        """What an rpm outside its band is (module docstring): jammed or not turning when
        stopped; faster than asked the same way, a lost propeller when its current is light for
        the rpm, else (or when the load is too small to tell) a stuck ESC, or both."""
        c, t = self.config, channel.thruster
        want = round(high if abs(high) >= abs(low) else low)
        if stopped and finite and current >= c.uc_min * t.max_current_a:
            return _Finding(RPM_NOT_FOLLOWING, f"{name} jammed, rpm {rpm:.0f} at {current:.1f} A",
                            (Fault.STALLED,), Condition.FAILED_NO_FORCE)
        if stopped:      # a dead motor, or an ESC stuck at 0: the same telemetry, no force
            return _Finding(RPM_NOT_FOLLOWING, f"{name} not turning, want {want} rpm",
                            (Fault.DEAD, Fault.STUCK), Condition.FAILED_NO_FORCE)
        overspeed = abs(rpm) > max(abs(low), abs(high)) and rpm * want > 0.0
        load = self._load_a(t, abs(rpm), volts)
        if overspeed and finite and load >= c.uc_min * t.max_current_a:
            if current < c.uc_frac * load:
                return _Finding(RPM_NOT_FOLLOWING, f"{name} propeller lost: {rpm:.0f} rpm "
                                f"{current:.1f} A", (Fault.PROPELLER_LOST,),
                                Condition.FAILED_NO_FORCE)
        elif overspeed:
            return (self._told_apart(channel, name, rpm, RPM_NOT_FOLLOWING)
                    or _Finding(RPM_NOT_FOLLOWING, f"{name} prop lost or stuck, {rpm:.0f} rpm",
                                _AMBIGUOUS, Condition.FAILED_UNKNOWN_FORCE))
        return self._stuck(channel, name, rpm, RPM_NOT_FOLLOWING)

    def _told_apart(self, channel: _Channel, name: str, rpm: float, rule: str
                    ) -> _Finding | None:
        """A lost propeller or a stuck ESC, from the ``rpm_held`` window as far as it goes: once
        the expected rpm moved by ``STK_MOVE``, a reported rpm that stayed (less than
        ``STK_FRAC`` of that move) is a stuck ESC, one that moved with it a lost propeller (its
        rotor follows the command, only faster); None while the window cannot tell."""
        held = self._window_held(channel)
        if held is None:
            return None
        if held:
            return self._stuck(channel, name, rpm, rule)
        return _Finding(rule, f"{name} propeller lost: {rpm:.0f} rpm", (Fault.PROPELLER_LOST,),
                        Condition.FAILED_NO_FORCE)

    def _window_held(self, channel: _Channel) -> bool | None:
        """Over the ``rpm_held`` window: None while the expected rpm moved less than
        ``STK_MOVE`` of max rpm (nothing to tell by), else whether the reported rpm stayed
        (moved less than ``STK_FRAC`` of the expected move)."""
        c = self.config
        moved = channel.expected_range.spread()
        if moved < c.stk_move * channel.thruster.max_rpm:
            return None
        return channel.reported_range.spread() < c.stk_frac * moved

    def _errors_finding(self, name: str, errors: int, not_turning: bool,
                        loaded: bool) -> _Finding:
        """ESC errors (desyncs) on a rotor that should turn and does not (stopped, asked for at
        least ``STK_MOVE`` of max rpm more) are its motor's: dead, or jammed when it draws
        current (the ESC counts its failed starts before the current or the rpm rule has held
        long enough); otherwise the ESC's own."""
        if not_turning:
            kind, fault = ("jammed", Fault.STALLED) if loaded else ("dead motor", Fault.DEAD)
            return _Finding(ERROR_COUNT, f"{name} {kind}: {errors} ESC errors, rpm 0", (fault,),
                            Condition.FAILED_NO_FORCE)
        return _Finding(ERROR_COUNT, f"{name} {errors} ESC errors in {self.config.err_win:g} s",
                        (Fault.ESC_ERRORS,), Condition.FAILED_UNKNOWN_FORCE)

    @staticmethod
    def _stuck(channel: _Channel, name: str, rpm: float, rule: str) -> _Finding:
        force = channel.thruster.thrust_for_rpm(rpm)
        return _Finding(rule, f"{name} stuck at {force:.0f} N", (Fault.STUCK,),
                        Condition.FAILED_KNOWN_FORCE)

    def _held(self, channel: _Channel, t_s: float, expected_rpm: float, rpm: float) -> bool:
        """The ``rpm_held`` condition on the window ending at this Status (module docstring),
        judged only on a Status read within ``THR_FD_SKEW`` of the previous update: one read late
        may be older than the commands that moved the expected rpm at the window's end."""
        c = self.config
        expected, reported = channel.expected_range, channel.reported_range
        expected.push(t_s, expected_rpm)
        reported.push(t_s, rpm)
        if t_s - expected.first_s < c.stk_win - c.skew - 1e-9 or self._read_late_s > c.skew:
            return False     # the window not yet full, or this Status read late: judged on time
        return self._window_held(channel) is True

    def _new_errors(self, channel: _Channel, t_s: float, count: int) -> int:
        """ESC errors counted within the last ``THR_FD_ERR_WIN`` s (a count that went down, an
        ESC reboot, starts the window again)."""
        window = channel.errors
        if window and count < window[-1][1]:
            window.clear()
        window.append((t_s, count))
        while len(window) >= 2 and window[1][0] <= t_s - self.config.err_win:
            window.popleft()
        return count - window[0][1]

    def _load_a(self, t: Thruster, rpm: float, volts: float) -> float:
        """Current (A) the propeller load draws at ``rpm``: I_max (|n|/n_max)³ V_nom / V."""
        ratio = min(abs(rpm) / t.max_rpm, 1.0)
        nominal = self.vehicle.supply_voltage_v
        return t.max_current_a * ratio ** 3 * nominal / max(volts, 0.5 * nominal)

    def detected_failures(self) -> tuple[str | None, ...]:
        """Per thruster, the text of the failure the rules found and that no hand setting
        overrides ("Thruster 3 failed: no telemetry for 0.12 s"), or None: what arming is
        refused for. A thruster put out by hand is no failure here: the pilot chose it."""
        if self._channels is None:
            return (None,) * self.thruster_count
        return tuple(c.failure.text if c.failure is not None and c.manual is None else None
                     for c in self._channels)

    def set_manual(self, thruster: int, ready: bool | None) -> None:
        """Force thruster ``thruster`` (0-based) in (True) or out (False), or give it back to
        the rules (None). Takes effect in the next :meth:`update`, with an event if the mask
        changes. Raises ``IndexError`` for a thruster the vehicle does not have."""
        if not 0 <= thruster < self.thruster_count:
            raise IndexError(f"thruster {thruster} (0-based): this vehicle has "
                             f"{self.thruster_count} (0..{self.thruster_count - 1})")
        if self._channels is None:
            self._manual_at_start[thruster] = ready
            return
        channel = self._channels[thruster]
        was_ready = channel.ready
        channel.manual = ready
        if channel.ready == was_ready:
            return
        number = thruster + 1
        if ready is None:
            text = (f"Thruster {number} automatic: ready" if channel.ready else
                    f"Thruster {number} automatic: failed")
        else:
            text = f"Thruster {number} {'in' if ready else 'out'} by hand"
        self._pending.append(ThrusterEvent(self._now_s or 0.0, thruster, not channel.ready,
                                           MANUAL, text, channel.state().faults))

    def disarmed(self, now_s: float) -> None:
        """The vehicle disarmed at ``now_s``: clear every automatic failure (a fault still there
        is found again) and restart the re-admission periods and the count of telemetry
        returns. Events come with the next :meth:`update`."""
        if self._channels is None:
            return
        for i, channel in enumerate(self._channels):
            channel.rec_time_s = self.config.rec_time
            channel.tlm_rec_s = self.config.tlm_rec
            channel.tlm_returns = 0
            channel.reset_rules()
            channel.healthy_since_s = None
            if channel.failure is None:
                continue
            was_ready = channel.ready
            channel.failure = None
            if channel.ready != was_ready:
                self._pending.append(ThrusterEvent(now_s, i, False, DISARMED,
                                                   f"Thruster {i + 1} cleared on disarm"))
