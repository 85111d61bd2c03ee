"""One thruster's health as every part sees it: the monitor and the effectiveness fit write it,
the allocator, the failsafes, the reports and the logs read it.

Imports nothing of ours; pure records.

A thruster is in one of five conditions (DESIGN.md, "The vehicle process"):

=========================== ============================ =====================================
condition                   allocated with               faults that lead there
=========================== ============================ =====================================
``HEALTHY``                 P = 1                        —
``DEGRADED``                P = e (its effectiveness)    degraded (the effectiveness fit)
``FAILED_NO_FORCE``         P = 0, no force              dead, stalled, propeller_lost,
                                                         esc_offline, out by hand, e < 0.2
``FAILED_KNOWN_FORCE``      P = 0, its force taken off τ stuck (force from the reported rpm)
``FAILED_UNKNOWN_FORCE``    P = 0, assumed no force      telemetry_lost, ESC health, over-
                                                         current, over-temperature, ESC errors
=========================== ============================ =====================================

What "unknown force" assumes, and why: a thruster failed on anything but a stopped rotor or a
held command is commanded 0 from then on. An ESC that still hears the bus then stops its motor
within its lag, and one that does not (its node gone) stops on DroneCAN's command timeout, so
taking its force as 0 is right within a fraction of a second in either case; what cannot be
known is whether it obeys, so the effectiveness fit judges no other thruster while one is in
this condition (``autopilot.health.effectiveness``: a force nobody accounts for must not be
blamed on a healthy neighbour).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Condition(enum.Enum):
    """What a thruster can still be used for (module docstring)."""

    HEALTHY = "healthy"
    DEGRADED = "degraded"
    FAILED_NO_FORCE = "failed, no force"
    FAILED_KNOWN_FORCE = "failed, known force"
    FAILED_UNKNOWN_FORCE = "failed, unknown force"

    @property
    def ready(self) -> bool:
        """Whether the allocator may command it (P > 0)."""
        return self in (Condition.HEALTHY, Condition.DEGRADED)

    @property
    def letter(self) -> str:
        """One letter for the loop log's ``ready`` column: R, D, F, K, U."""
        return _LETTERS[self]


_LETTERS = {Condition.HEALTHY: "R", Condition.DEGRADED: "D", Condition.FAILED_NO_FORCE: "F",
            Condition.FAILED_KNOWN_FORCE: "K", Condition.FAILED_UNKNOWN_FORCE: "U"}


class Fault(enum.Enum):
    """What a thruster's fault is named; the values are the simulator's fault modes where one
    exists (``sim_bridge.faults.FaultMode``), so a campaign can check the name against the cause."""

    DEAD = "dead"
    ESC_OFFLINE = "esc_offline"
    TELEMETRY_LOST = "telemetry_lost"
    STALLED = "stalled"
    PROPELLER_LOST = "propeller_lost"
    STUCK = "stuck"
    DEGRADED = "degraded"
    ESC_HEALTH = "esc_health"
    OVER_CURRENT = "over_current"
    OVER_TEMPERATURE = "over_temperature"
    ESC_ERRORS = "esc_errors"
    MANUAL = "manual"


@dataclass(frozen=True)
class ThrusterState:
    """One thruster's health: its ``condition``; ``faults``, the causes that fit what was seen
    (two where the telemetry cannot tell them apart, none while healthy); ``effectiveness`` e
    (1 healthy, the fit's estimate when degraded, 0 once failed); ``force_n``, the force (N,
    along the thruster's direction) of a ``FAILED_KNOWN_FORCE`` thruster, refreshed with each
    Status, 0 otherwise; ``text``, what the pilot was told (empty while healthy)."""

    condition: Condition = Condition.HEALTHY
    faults: tuple[Fault, ...] = ()
    effectiveness: float = 1.0
    force_n: float = 0.0
    text: str = ""

    @property
    def ready(self) -> bool:
        """Whether the allocator may command it."""
        return self.condition.ready

    @property
    def fault_names(self) -> str:
        """The faults' names joined by " or " ("propeller_lost or stuck"), empty when none."""
        return " or ".join(f.value for f in self.faults)


HEALTHY = ThrusterState()
"""The state of a thruster nothing is wrong with."""


def with_effectiveness(state: ThrusterState, fit_ready: bool, e: float) -> ThrusterState:
    """The monitor's ``state`` of a thruster with the effectiveness fit's verdict on it
    (``autopilot.health.effectiveness``): ``fit_ready`` False once its e fell below
    ``THR_EFF_FAILED``, ``e`` the effectiveness to allocate with. The monitor's failure wins:
    a thruster its telemetry condemns is out whatever its motion said."""
    if not state.ready:
        return state
    if not fit_ready:
        return ThrusterState(Condition.FAILED_NO_FORCE, (Fault.DEGRADED,), 0.0, 0.0,
                             "effectiveness below THR_EFF_FAILED")
    if e < 1.0:
        return ThrusterState(Condition.DEGRADED, (Fault.DEGRADED,), e, 0.0,
                             f"at {round(100.0 * e)} % of its thrust")
    return state
