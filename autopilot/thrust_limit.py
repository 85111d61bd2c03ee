"""A word to the pilot when the thrusters cannot give a DOF what the controllers ask.

Imports ``autopilot.events`` and ``autopilot.params``; pure otherwise (plain values in, events
out). Each step the allocator reports τ demanded and achieved (body frame, N and N·m); a DOF's
share is sᵢ = clip(τ_a,i / τ_d,i, 0, 1) (1 where nothing was asked). A DOF is limited while
sᵢ < ``THR_LIM_PCT`` % and the shortfall is more than ``_NEGLIGIBLE_REACH`` of what the ready
thrusters give on that DOF alone (so a DOF asked for almost nothing is not a limit). The speed
that fits (``autopilot.control.speed_fit``) is watched the same way: a leg flown at less than
``THR_LIM_PCT`` % of its speed is limited (the surge is then met, at the speed that fits).
Once a DOF or the speed has been limited for more than ``THR_LIM_TIME`` seconds one STATUSTEXT
says so ("Thrust limit: surge at 80 %", "Thrust limit: speed at 60 %"; WARNING, the share of
that step); it is said again only after it has been met for ``THR_LIM_CLEAR`` seconds (then
"Thrust limit over: surge", INFO), so a DOF cut now and then on a long leg is said once, not at
each turn. Disarmed, nothing is limited.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from autopilot.events import EventQueue, Severity
from autopilot.params import ParamDef, values_for

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("THR_LIM_TIME", 1.0, 0.1, 60.0, "s", "A DOF cut this long is said (STATUSTEXT)"),
    ParamDef("THR_LIM_PCT", 95.0, 1.0, 100.0, "%", "A DOF below this share of its demand is "
             "cut"),
    ParamDef("THR_LIM_CLEAR", 10.0, 0.1, 600.0, "s", "A limit said is over once met this long"),
)

WORDS = ("surge", "sway", "heave", "roll", "pitch", "yaw", "speed")
"""What a pilot calls the DOFs X Y Z K M N, and the speed of a leg."""

_NEGLIGIBLE_REACH = 0.01
"""A shortfall below this share of a DOF's reach alone (``axis_max``) is no limit."""

_NO_DEMAND = 1e-9
"""A demand smaller than this (N, N·m) asks nothing: its share is 1."""


@dataclass(frozen=True)
class ThrustLimitConfig:
    """``THR_LIM_TIME`` (s), ``THR_LIM_PCT`` as a share (0…1) and ``THR_LIM_CLEAR`` (s)."""

    time_s: float
    share: float
    clear_s: float

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> ThrustLimitConfig:
        """From parameter values (missing names take their defaults)."""
        v = values_for(PARAMETERS, values)
        return cls(v["THR_LIM_TIME"], v["THR_LIM_PCT"] / 100.0, v["THR_LIM_CLEAR"])


def dof_shares(tau_demanded: Sequence[float], tau_achieved: Sequence[float]) -> list[float]:
    """Per DOF [X Y Z K M N], the share of its demand delivered, in [0, 1]."""
    return [1.0 if abs(d) <= _NO_DEMAND else min(1.0, max(0.0, a / d))
            for d, a in zip(tau_demanded, tau_achieved, strict=True)]


class ThrustLimitWatch:
    """Per DOF and for the speed (``WORDS``): whether the pilot has been told of a limit, and
    since when that has been changing."""

    def __init__(self, config: ThrustLimitConfig, events: EventQueue) -> None:
        self.config = config
        self.events = events
        self.shares = [1.0] * 6
        """The latest step's share of each DOF's demand (X…N)."""
        self.said = [False] * len(WORDS)
        """Per entry of ``WORDS``: the pilot was told of a limit that is not over yet."""
        self._since: list[float | None] = [None] * len(WORDS)

    def update(self, now_s: float, tau_demanded: Sequence[float],
               tau_achieved: Sequence[float], axis_max: Sequence[float], speed_factor: float,
               *, armed: bool) -> None:
        """One step at ``now_s`` (s): what was delivered of what was asked (N, N·m), each DOF's
        reach alone (N, N·m) and the share of its speed a leg flies."""
        self.shares = dof_shares(tau_demanded, tau_achieved)
        limit = self.config.share
        cut = [armed and share < limit
               and abs(d - a) > _NEGLIGIBLE_REACH * reach
               for share, d, a, reach in zip(self.shares, tau_demanded, tau_achieved, axis_max,
                                             strict=True)]
        for i, (limited, share) in enumerate(zip(
                [*cut, armed and speed_factor < limit], [*self.shares, speed_factor],
                strict=True)):
            if limited == self.said[i]:          # nothing changing: forget any start
                self._since[i] = None
                continue
            started = self._since[i]
            if started is None:
                self._since[i] = now_s
            elif now_s - started > (self.config.time_s if limited else self.config.clear_s):
                self.said[i], self._since[i] = limited, None
                if limited:
                    self.events.post(now_s, Severity.WARNING,
                                     f"Thrust limit: {WORDS[i]} at {100.0 * share:.0f} %")
                else:
                    self.events.post(now_s, Severity.INFO, f"Thrust limit over: {WORDS[i]}")

