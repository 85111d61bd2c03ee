"""Failsafes: each watches one thing on the loop's clock, fires within its timeout, says so (an
Event) and asks the vehicle for its action; it clears (and says so, but for the pilot input,
which ArduSub clears without a word) when the cause goes away.

Imports ``autopilot.events``, ``autopilot.params`` and ``hal.vehicle``; never the loop, the modes or
``sim_bridge`` (inputs are plain values and the estimate's fields). ArduSub's names, values and
defaults where ArduSub has them:

================ ============================================================================
FS_GCS_ENABLE    no GCS heartbeat for FS_GCS_TIMEOUT s while armed (after a first one was
                 heard; the MAVLink layer calls :meth:`Failsafes.gcs_heartbeat`): 0 off, 1 warn,
                 2 disarm, 3 depth hold (ALT_HOLD), 4 surface
FS_PILOT_INPUT   no pilot input for FS_PILOT_TIMEOUT s while armed (counted from arming): 0
                 off, 1 warn and centre the sticks, 2 disarm; said as ArduSub says it,
                 :data:`PILOT_LOST_TEXT`, once per loss
FS_LEAK_ENABLE   the leak detector is wet: 0 off, 1 warn, 2 surface
BATT_FS_LOW_ACT  voltage below BATT_LOW_VOLT for BATT_LOW_TIMER s, or less than BATT_LOW_MAH
                 left of BATT_CAPACITY: 0 none, 1 warn, 2 disarm, 3 surface (ArduSub's
                 Failsafe_Action_*); BATT_FS_CRT_ACT likewise with BATT_CRT_VOLT / _MAH
FS_EKF_ACTION    the estimate the mode needs is unhealthy for 1 s: a health flag false (for a
                 mode that holds position: position or velocity, as ArduSub's EKF check looks
                 at the velocity variance too; without a velocity the position loop is blind
                 and a DVL that lost bottom lock makes it swing), or the position σ above
                 FS_EKF_THRESH × WP_RADIUS (ArduSub's threshold is on the EKF's normalised
                 variances; ours has the position σ in metres, so the threshold is taken
                 relative to the acceptance radius): 0 off, 1 warn, 2 disarm, 3 depth hold
                 (ours: keeps depth and heading, which need no position)
FS_DOF_ACTION    (ours; ArduSub has none) the ready thrusters lost a degree of freedom (the
                 allocator's ``lost_dofs``, among them those a stuck thruster's force leaves
                 no margin on): 0 warn, 1 hold (stop and hold what is still controlled:
                 POSHOLD, else ALT_HOLD; ALT_HOLD when X or Y is lost), 2 surface
FS_DEPTH_ERR     (ours) the depth is off its target by more than this (m; 0 off) and has not
                 come ``ERROR_PROGRESS`` of it closer for ``ERROR_STALL_S`` (a commanded
                 descent closes at its rate and never fires): warn
FS_POS_ERR       (ours) likewise the horizontal position, off its leg (AUTO: off the line, or
                 back along it from the furthest point reached) or off the held target
                 (POSHOLD, GUIDED) by more than this (m; 0 off): warn; and
                 while a failed thruster pushes with a known force (a stuck one) the vehicle
                 was carried off by it: X and Y count as lost to it (FS_DOF_ACTION) until no
                 thruster pushes. At ±75 N Ukwiał's thruster 2 stuck at −53 N left the others
                 the margin to cancel it at rest, not against the 0.3 m/s current: carried
                 backwards along its leg and then 290 m off it, it flew on "in AUTO" until the
                 run's timeout.
FENCE_ACTION     the estimated position is outside the fence while armed (the vehicle
                 passes :func:`autopilot.fence.breach`'s reason: FENCE_ENABLE, FENCE_RADIUS,
                 FENCE_ALT_MIN): 0 report only, 1 surface (ArduPilot's name)
================ ============================================================================

A failed thruster that costs no DOF is the thruster monitor's event alone: the allocator
re-distributes and the vehicle carries on.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from autopilot.events import EventQueue, Severity
from autopilot.params import ParamDef, values_for
from hal.vehicle import DOF_NAMES

PILOT_LOST_TEXT = "Lost manual control"
"""What FS_PILOT_INPUT says when it fires (ArduSub's ``failsafe_pilot_input_check`` text)."""

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("FS_GCS_ENABLE", 0, 0, 4, "", "GCS failsafe: 0 off, 1 warn, 2 disarm, 3 depth "
             "hold, 4 surface", integer=True),
    ParamDef("FS_GCS_TIMEOUT", 5.0, 0.1, 120.0, "s", "GCS heartbeat timeout"),
    ParamDef("FENCE_ACTION", 1, 0, 1, "", "Fence breached in flight: 0 report only, 1 surface",
             integer=True),
    ParamDef("FS_PILOT_INPUT", 1, 0, 2, "", "Pilot input failsafe: 0 off, 1 warn and neutral "
             "sticks, 2 disarm", integer=True),
    ParamDef("FS_PILOT_TIMEOUT", 3.0, 0.1, 10.0, "s", "Pilot input timeout"),
    ParamDef("FS_LEAK_ENABLE", 1, 0, 2, "", "Leak failsafe: 0 off, 1 warn, 2 surface",
             integer=True),
    ParamDef("BATT_CAPACITY", 0.0, 0.0, 1e6, "mAh", "Battery capacity (0: unknown)"),
    ParamDef("BATT_LOW_VOLT", 10.5, 0.0, 1000.0, "V", "Low battery voltage (0: off)"),
    ParamDef("BATT_LOW_TIMER", 10.0, 0.0, 120.0, "s", "Time below a voltage before it counts"),
    ParamDef("BATT_LOW_MAH", 0.0, 0.0, 1e6, "mAh", "Low battery charge left (0: off)"),
    ParamDef("BATT_CRT_VOLT", 0.0, 0.0, 1000.0, "V", "Critical battery voltage (0: off)"),
    ParamDef("BATT_CRT_MAH", 0.0, 0.0, 1e6, "mAh", "Critical battery charge left (0: off)"),
    ParamDef("BATT_FS_LOW_ACT", 0, 0, 3, "", "Low battery: 0 none, 1 warn, 2 disarm, "
             "3 surface", integer=True),
    ParamDef("BATT_FS_CRT_ACT", 0, 0, 3, "", "Critical battery: 0 none, 1 warn, 2 disarm, "
             "3 surface", integer=True),
    ParamDef("FS_EKF_ACTION", 1, 0, 3, "", "Estimator failsafe: 0 off, 1 warn, 2 disarm, "
             "3 depth hold", integer=True),
    ParamDef("FS_EKF_THRESH", 0.8, 0.1, 10.0, "", "Position sigma limit, in WP_RADIUS"),
    ParamDef("FS_DOF_ACTION", 1, 0, 2, "", "Lost DOF: 0 warn, 1 hold, 2 surface", integer=True),
    ParamDef("FS_DEPTH_ERR", 0.5, 0.0, 100.0, "m", "Depth error warning: off the target depth "
             "by more than this, not closing (0 off)"),
    ParamDef("FS_POS_ERR", 5.0, 0.0, 1000.0, "m", "Position error warning: off the track or "
             "the held position by more than this, not closing (0 off)"),
)

EKF_DEBOUNCE_S = 1.0
"""An unhealthy estimate must last this long before FS_EKF_ACTION fires (ArduPilot's 1 s)."""

ERROR_STALL_S = 2.0
"""A depth or position error beyond its limit that has not shrunk for this long (s) is warned
of."""

ERROR_PROGRESS = 0.1
"""Shrinking by this share of its limit (FS_DEPTH_ERR, FS_POS_ERR) counts as closing."""


class ErrorStall:
    """Whether an error (m) beyond ``limit`` has not come ``ERROR_PROGRESS`` of it closer for
    ``ERROR_STALL_S``: fed each iteration's error, held until the error is back within it."""

    def __init__(self) -> None:
        self._mark: tuple[float, float] | None = None
        """(time s, error m) when the error last came closer, while beyond the limit."""

    def update(self, now_s: float, error_m: float, limit_m: float) -> bool:
        """True while ``error_m`` is beyond ``limit_m`` (> 0) and stalled."""
        if limit_m <= 0.0 or error_m <= limit_m:
            self._mark = None
            return False
        mark = self._mark
        if mark is None or error_m < mark[1] - ERROR_PROGRESS * limit_m:
            self._mark = mark = (now_s, error_m)
        return now_s - mark[0] >= ERROR_STALL_S


def position_error_m(estimate: Any, setpoints: Any, track_error_m: float | None
                     ) -> float | None:
    """How far (m) the vehicle is off its leg (``track_error_m``, the mode's, where it flies
    one) or off the position its mode holds (``setpoints``' north/east, m NED); None where no
    position is held or known (the position failsafe's measure)."""
    if not estimate.position_ok:
        return None
    if track_error_m is not None:
        return track_error_m
    if setpoints.north_m is None or setpoints.east_m is None:
        return None
    return math.hypot(setpoints.north_m - estimate.north_m, setpoints.east_m - estimate.east_m)


class Action(enum.Enum):
    """What a failsafe asks the vehicle to do (beyond its event)."""

    WARN = "warn"
    DISARM = "disarm"
    DEPTH_HOLD = "depth_hold"
    HOLD = "hold"
    SURFACE = "surface"
    NEUTRAL_PILOT = "neutral_pilot"


@dataclass(frozen=True)
class FailsafeConfig:
    """The failsafe parameters (see :data:`PARAMETERS`), SI units."""

    gcs_enable: int
    gcs_timeout_s: float
    pilot_enable: int
    pilot_timeout_s: float
    leak_enable: int
    batt_capacity_mah: float
    batt_low_volt: float
    batt_low_timer_s: float
    batt_low_mah: float
    batt_crt_volt: float
    batt_crt_mah: float
    batt_low_action: int
    batt_crt_action: int
    ekf_action: int
    ekf_sigma_limit_m: float
    dof_action: int
    depth_error_m: float
    fence_action: int
    position_error_m: float

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> FailsafeConfig:
        """From parameter values (missing names take defaults; WP_RADIUS scales FS_EKF_THRESH)."""
        v = values_for(PARAMETERS, values)
        return cls(int(v["FS_GCS_ENABLE"]), v["FS_GCS_TIMEOUT"], int(v["FS_PILOT_INPUT"]),
                   v["FS_PILOT_TIMEOUT"], int(v["FS_LEAK_ENABLE"]), v["BATT_CAPACITY"],
                   v["BATT_LOW_VOLT"], v["BATT_LOW_TIMER"], v["BATT_LOW_MAH"],
                   v["BATT_CRT_VOLT"], v["BATT_CRT_MAH"], int(v["BATT_FS_LOW_ACT"]),
                   int(v["BATT_FS_CRT_ACT"]), int(v["FS_EKF_ACTION"]),
                   v["FS_EKF_THRESH"] * float(values.get("WP_RADIUS", 1.0)),
                   int(v["FS_DOF_ACTION"]), v["FS_DEPTH_ERR"], int(v["FENCE_ACTION"]),
                   v["FS_POS_ERR"])


_GCS_ACTIONS = {1: Action.WARN, 2: Action.DISARM, 3: Action.DEPTH_HOLD, 4: Action.SURFACE}
_PILOT_ACTIONS = {1: Action.NEUTRAL_PILOT, 2: Action.DISARM}
_LEAK_ACTIONS = {1: Action.WARN, 2: Action.SURFACE}
_BATT_ACTIONS = {1: Action.WARN, 2: Action.DISARM, 3: Action.SURFACE}
_EKF_ACTIONS = {1: Action.WARN, 2: Action.DISARM, 3: Action.DEPTH_HOLD}
_DOF_ACTIONS = {0: Action.WARN, 1: Action.HOLD, 2: Action.SURFACE}
_FENCE_ACTIONS = {0: Action.WARN, 1: Action.SURFACE}


def _dof_cause(stuck: Sequence[int]) -> str:
    """What cost the lost DOFs, for their text: the failed thrusters, or the stuck ones' force."""
    if not stuck:
        return "thrusters"
    return f"stuck thruster{'s' if len(stuck) > 1 else ''} {' '.join(map(str, stuck))}"


class Failsafes:
    """Every failsafe of the vehicle; :meth:`update` once per loop iteration.

    ``active`` holds the names of the failsafes that have fired and not cleared (``gcs``,
    ``pilot``, ``leak``, ``battery_low``, ``battery_critical``, ``ekf``, ``dof``, ``depth``).
    """

    def __init__(self, config: FailsafeConfig, events: EventQueue) -> None:
        self.config = config
        self.events = events
        self.active: frozenset[str] = frozenset()
        """Replaced, never changed, when a failsafe fires or clears (the loop's snapshot holds
        it as is)."""
        self._last_gcs_s: float | None = None
        self._last_pilot_s: float | None = None
        self._armed_s: float | None = None
        self._low_volt_since: float | None = None
        self._crt_volt_since: float | None = None
        self._ekf_bad_since: float | None = None
        self._depth_stall = ErrorStall()
        self._position_stall = ErrorStall()
        self.lost_dofs: tuple[str, ...] = ()
        """The DOFs the last :meth:`update` counted lost (the allocator's, and X and Y when a
        stuck thruster carried the vehicle off)."""
        self._carried_off = False
        """A stuck thruster's force carried the vehicle off its track (FS_POS_ERR) and pushes
        still: X and Y are lost to it."""
        self._wet = False
        self._battery: Any = None

    # --- inputs between updates
    def gcs_heartbeat(self, now_s: float) -> None:
        """A ground-station HEARTBEAT arrived (the MAVLink layer calls this)."""
        self._last_gcs_s = now_s

    def pilot_input(self, now_s: float) -> None:
        """A MANUAL_CONTROL arrived."""
        self._last_pilot_s = now_s

    @property
    def last_battery(self) -> Any:
        """The latest BatteryMeasurement (None before the first)."""
        return self._battery

    def battery(self, measurement: Any) -> None:
        """The latest BatteryMeasurement."""
        self._battery = measurement

    def leak(self, wet: bool) -> None:
        """The leak detector's latest reading (latched wet until :meth:`reset_leak`)."""
        self._wet = self._wet or wet

    def reset_leak(self) -> None:
        """Forget a wet reading (after the housing was dried)."""
        self._wet = False

    # --- one iteration
    def update(self, now_s: float, *, armed: bool, estimate: Any, needs_position: bool,
               needs_depth: bool, lost_dofs: Sequence[str], stuck: Sequence[int] = (),
               depth_target_m: float | None = None,
               position_error_m: float | None = None,
               fence_breach: str | None = None) -> list[Action]:
        """Check every failsafe at ``now_s``; returns the actions that fired now.
        ``fence_breach``: why the vehicle is outside the fence (None: inside, or unknown).
        ``stuck``: the failed thrusters (from 1) that push with a known force; the lost DOFs'
        text names them ("Lost DOF X Y: stuck thruster 2", else "…: thrusters").
        ``position_error_m``: the horizontal distance (m) off the leg or the held target (None:
        no position held).
        ``depth_target_m``: the depth the mode holds (m, down; None: not held)."""
        c = self.config
        actions: list[Action] = []
        if not armed:
            self._armed_s = None
        elif self._armed_s is None:
            self._armed_s = now_s

        gcs_lost = (armed and c.gcs_enable > 0 and self._last_gcs_s is not None
                    and now_s - self._last_gcs_s > c.gcs_timeout_s)
        self._edge(now_s, "gcs", gcs_lost, _GCS_ACTIONS.get(c.gcs_enable), actions,
                   "GCS failsafe: no heartbeat", "GCS heartbeat back")

        since = self._last_pilot_s if self._last_pilot_s is not None else self._armed_s
        if self._armed_s is not None and since is not None:
            since = max(since, self._armed_s)
        pilot_lost = (armed and c.pilot_enable > 0 and since is not None
                      and now_s - since > c.pilot_timeout_s)
        self._edge(now_s, "pilot", pilot_lost, _PILOT_ACTIONS.get(c.pilot_enable), actions,
                   PILOT_LOST_TEXT, None)
        if pilot_lost and c.pilot_enable == 1:
            actions.append(Action.NEUTRAL_PILOT)

        self._edge(now_s, "leak", c.leak_enable > 0 and self._wet,
                   _LEAK_ACTIONS.get(c.leak_enable), actions, "Leak detected!", "Leak cleared")

        low, critical = self._battery_state(now_s)
        self._edge(now_s, "battery_low", low and c.batt_low_action > 0,
                   _BATT_ACTIONS.get(c.batt_low_action), actions, "Battery low", "Battery ok")
        self._edge(now_s, "battery_critical", critical and c.batt_crt_action > 0,
                   _BATT_ACTIONS.get(c.batt_crt_action), actions, "Battery critical",
                   "Battery no longer critical")

        unhealthy = (needs_position and (not estimate.position_ok or not estimate.velocity_ok
                                         or estimate.position_sigma_m > c.ekf_sigma_limit_m)) \
            or (needs_depth and not estimate.depth_ok)
        if not unhealthy:
            self._ekf_bad_since = None
        elif self._ekf_bad_since is None:
            self._ekf_bad_since = now_s
        ekf_bad = (armed and c.ekf_action > 0 and self._ekf_bad_since is not None
                   and now_s - self._ekf_bad_since >= EKF_DEBOUNCE_S)
        self._edge(now_s, "ekf", ekf_bad, _EKF_ACTIONS.get(c.ekf_action), actions,
                   "EKF failsafe: estimate unhealthy", "EKF healthy again")

        c_pos = c.position_error_m
        off_track = (armed and position_error_m is not None
                     and (self._position_stall.update(now_s, position_error_m, c_pos)
                          or ("position" in self.active and position_error_m > c_pos > 0.0)))
        if position_error_m is not None or not armed:
            self._edge(now_s, "position", off_track, Action.WARN, actions,
                       f"Position error: {position_error_m or 0.0:.1f} m off target",
                       "Position error cleared")
        self._carried_off = bool(stuck) and armed and (self._carried_off or off_track)
        lost = tuple(lost_dofs)
        if self._carried_off:
            lost = tuple(d for d in DOF_NAMES
                         if d in lost or d in ("X", "Y"))
        self.lost_dofs = lost
        self._edge(now_s, "dof", armed and bool(lost), _DOF_ACTIONS.get(c.dof_action), actions,
                   f"Lost DOF {' '.join(lost)}: {_dof_cause(stuck)}", "DOF control restored")

        error = (abs(depth_target_m - estimate.depth_m) if depth_target_m is not None
                 and estimate.depth_ok else 0.0)
        stalled = self._depth_stall.update(now_s, error, c.depth_error_m)   # held until back
        off = armed and (stalled or ("depth" in self.active and error > c.depth_error_m > 0.0))
        self._edge(now_s, "depth", off, Action.WARN, actions,
                   f"Depth error: {error:.1f} m off target", "Depth error cleared")

        self._edge(now_s, "fence", armed and fence_breach is not None,
                   _FENCE_ACTIONS.get(c.fence_action), actions,
                   f"Fence breached: {fence_breach}", "Fence: back inside")
        return actions

    def _battery_state(self, now_s: float) -> tuple[bool, bool]:
        c, b = self.config, self._battery
        if b is None:
            return False, False
        volt = b.voltage_v
        left = (c.batt_capacity_mah - b.consumed_mah
                if c.batt_capacity_mah > 0 and b.consumed_mah is not None else math.inf)

        def timed(since: float | None, below: bool) -> float | None:
            return (since if since is not None else now_s) if below else None

        self._low_volt_since = timed(self._low_volt_since,
                                     c.batt_low_volt > 0 and volt < c.batt_low_volt)
        self._crt_volt_since = timed(self._crt_volt_since,
                                     c.batt_crt_volt > 0 and volt < c.batt_crt_volt)
        low = ((self._low_volt_since is not None
                and now_s - self._low_volt_since >= c.batt_low_timer_s)
               or (c.batt_low_mah > 0 and left < c.batt_low_mah))
        critical = ((self._crt_volt_since is not None
                     and now_s - self._crt_volt_since >= c.batt_low_timer_s)
                    or (c.batt_crt_mah > 0 and left < c.batt_crt_mah))
        return low, critical

    def _edge(self, now_s: float, name: str, bad: bool, action: Action | None,
              actions: list[Action], fired_text: str, cleared_text: str | None) -> None:
        """Fire ``name`` on its rising edge (event + action), clear it on the falling edge
        (with ``cleared_text``, if any)."""
        if bad and name not in self.active:
            self.active = self.active | {name}
            self.events.post(now_s, Severity.CRITICAL, fired_text)
            if action is not None and action is not Action.NEUTRAL_PILOT:
                actions.append(action)
        elif not bad and name in self.active:
            self.active = self.active - {name}
            if cleared_text is not None:
                self.events.post(now_s, Severity.INFO, cleared_text)
