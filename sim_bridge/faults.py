"""Thruster faults: the modes, their text form (``3:dead@120``) and a schedule on simulated time.

Imports nothing of ours; never ``autopilot``. What each mode does to thrust and telemetry is
the thruster model's business (``sim_bridge.thrusters``); this module only says which mode each
thruster is in at a time.

Thrusters are numbered from 1 in the text form, as the paper says "thruster 3" (the third
``[[thrusters]]`` entry of the vehicle description); :class:`Fault` holds the 0-based index.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass


class FaultError(ValueError):
    """A fault specification that cannot be used (unknown mode, bad thruster number, bad time)."""


class FaultMode(enum.IntEnum):
    """What is wrong with a thruster; the integer is the code stored in truth files."""

    OK = 0
    """Healthy (also used to clear an earlier fault)."""
    DEAD = 1
    """Motor does not turn (open phase): no thrust; the ESC still reports, rpm 0, current ≈ 0."""
    ESC_OFFLINE = 2
    """ESC lost (no power or bus): no thrust, no Status, no NodeStatus."""
    TELEMETRY_LOST = 3
    """Thrust goes on as commanded, but the ESC stops sending Status."""
    STALLED = 4
    """Rotor jammed: rpm ≈ 0, current high, temperature climbs; no thrust."""
    PROPELLER_LOST = 5
    """Propeller gone: rpm above what the command gives (no load), no-load current, no thrust."""
    DEGRADED = 6
    """Fouled or damaged propeller: thrust × factor (0…1), rpm as commanded."""
    STUCK = 7
    """ESC ignores new commands and holds the one it had when the fault struck."""


_MODE_NAMES = {m.name.lower(): m for m in FaultMode}


@dataclass(frozen=True)
class Fault:
    """Thruster ``thruster`` (0-based) enters ``mode`` at simulated time ``at_s``.

    ``factor`` is the thrust factor of :attr:`FaultMode.DEGRADED` (ignored by other modes).
    """

    thruster: int
    mode: FaultMode
    at_s: float = 0.0
    factor: float = 1.0

    def __post_init__(self) -> None:
        if self.thruster < 0:
            raise FaultError(f"thruster index must be >= 0, got {self.thruster}")
        if not (math.isfinite(self.at_s) and self.at_s >= 0.0):
            raise FaultError(f"fault time must be a finite number >= 0 s, got {self.at_s}")
        if not 0.0 <= self.factor <= 1.0:
            raise FaultError(f"degraded thrust factor must be in 0..1, got {self.factor}")

    def describe(self) -> str:
        """The fault in its text form, thruster numbered from 1 (``3:degraded=0.5@60``)."""
        mode = self.mode.name.lower()
        if self.mode is FaultMode.DEGRADED:
            mode += f"={self.factor:g}"
        return f"{self.thruster + 1}:{mode}@{self.at_s:g}"


def parse_fault(text: str, thruster_count: int | None = None) -> Fault:
    """Parse ``N:MODE[=FACTOR][@TIME_S]`` (N counted from 1), e.g. ``3:dead@120``.

    Modes: ok, dead, esc_offline, telemetry_lost, stalled, propeller_lost, degraded=F, stuck.
    Without ``@TIME_S`` the fault is there from the start. ``thruster_count`` bounds N.
    """
    head, sep, rest = text.partition(":")
    if not sep:
        raise FaultError(f"fault {text!r}: expected THRUSTER:MODE[@TIME_S], e.g. 3:dead@120")
    try:
        number = int(head)
    except ValueError:
        raise FaultError(f"fault {text!r}: thruster number {head!r} is not an integer") from None
    if number < 1 or (thruster_count is not None and number > thruster_count):
        bound = f"1..{thruster_count}" if thruster_count is not None else ">= 1"
        raise FaultError(f"fault {text!r}: thruster number must be {bound} (counted from 1)")
    mode_text, _, time_text = rest.partition("@")
    name, _, factor_text = mode_text.partition("=")
    mode = _MODE_NAMES.get(name.strip().lower())
    if mode is None:
        raise FaultError(f"fault {text!r}: unknown mode {name!r}; modes: {', '.join(_MODE_NAMES)}")
    factor = 1.0
    if mode is FaultMode.DEGRADED:
        if not factor_text:
            raise FaultError(f"fault {text!r}: degraded needs a thrust factor, e.g. degraded=0.5")
        factor = _number(text, "factor", factor_text)
    elif factor_text:
        raise FaultError(f"fault {text!r}: only degraded takes =FACTOR")
    at_s = _number(text, "time", time_text) if time_text else 0.0
    return Fault(number - 1, mode, at_s, factor)


def _number(text: str, what: str, value: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise FaultError(f"fault {text!r}: {what} {value!r} is not a number") from None


class FaultSchedule:
    """Faults ordered by time; :meth:`advance` applies those that are due to ``modes``.

    ``modes[i]`` and ``factors[i]`` are thruster i's present mode and degraded factor. A later
    fault on the same thruster replaces the earlier one (``ok`` clears it).
    """

    def __init__(self, thruster_count: int, faults: Iterable[Fault] = ()) -> None:
        self.thruster_count = thruster_count
        self.modes = [FaultMode.OK] * thruster_count
        self.factors = [1.0] * thruster_count
        self._pending: list[Fault] = []
        self.history: list[Fault] = []
        self.next_at_s = math.inf
        """Time of the earliest pending fault (inf when none): a cheap check for the step loop."""
        for fault in faults:
            self.add(fault)

    def add(self, fault: Fault) -> None:
        """Schedule ``fault`` (at its ``at_s``; a time already past applies at the next advance)."""
        if fault.thruster >= self.thruster_count:
            raise FaultError(f"fault {fault.describe()}: this vehicle has {self.thruster_count} "
                             f"thrusters (numbered 1..{self.thruster_count})")
        self._pending.append(fault)
        self._pending.sort(key=lambda f: f.at_s)
        self.next_at_s = self._pending[0].at_s

    def advance(self, t_s: float) -> list[Fault]:
        """Apply every pending fault with ``at_s`` ≤ ``t_s``; returns those applied, in order."""
        applied = []
        while self._pending and self._pending[0].at_s <= t_s:
            fault = self._pending.pop(0)
            self.modes[fault.thruster] = fault.mode
            self.factors[fault.thruster] = fault.factor
            self.history.append(fault)
            applied.append(fault)
        self.next_at_s = self._pending[0].at_s if self._pending else math.inf
        return applied

    @property
    def pending(self) -> tuple[Fault, ...]:
        """Faults not applied yet, earliest first."""
        return tuple(self._pending)
