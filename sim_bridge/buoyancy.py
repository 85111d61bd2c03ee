"""Buoyancy offset: the simulated vehicle lighter or heavier than its description says, as
ArduPilot SITL's ``SIM_BUOYANCY`` (N, + up), constant or stepping at given times.

Imports ``sim_bridge.schedule`` only; never ``autopilot``.

The description's net buoyancy (``rigid_body.net_buoyancy_n``, B − W) is what the autopilot
feeds forward; a real vehicle is never trimmed to it (foam, payload, a flooded tube). The
offset is a vertical force in NED, + up, applied at the centre of gravity (no moment), on top of
the plant's own restoring forces. Text form, as ``--buoyancy``: ``N[@START_S]``, e.g. ``10``
(10 N up from the start) or ``-10@20`` (10 N down from 20 s).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from sim_bridge.schedule import StepTimes


class BuoyancyError(ValueError):
    """A buoyancy offset that cannot be used (not a number, unsorted times)."""


@dataclass(frozen=True)
class BuoyancyStep:
    """From ``start_s`` (simulated seconds) on, the offset is ``offset_n`` (N, + up)."""

    start_s: float
    offset_n: float

    def __post_init__(self) -> None:
        for name in ("start_s", "offset_n"):
            if not math.isfinite(getattr(self, name)):
                raise BuoyancyError(f"buoyancy {name} must be finite, got {getattr(self, name)}")


class BuoyancyOffset:
    """A piecewise-constant offset: the step with the latest ``start_s`` ≤ t applies (0 N
    before the first)."""

    def __init__(self, steps: Sequence[BuoyancyStep] = ()) -> None:
        self._times = StepTimes([s.start_s for s in steps], "buoyancy steps", BuoyancyError)
        self.steps = tuple(steps)

    def at(self, t_s: float) -> float:
        """The offset (N, + up) at simulated time ``t_s``."""
        i = self._times.index_at(t_s)
        return self.steps[i].offset_n if i >= 0 else 0.0


def parse_buoyancy(text: str) -> BuoyancyStep:
    """``N[@START_S]`` → a :class:`BuoyancyStep`; :class:`BuoyancyError` naming what is wrong."""
    parts = text.split("@")
    if len(parts) > 2:
        raise BuoyancyError(f"buoyancy {text!r}: expected N[@START_S]")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise BuoyancyError(f"buoyancy {text!r}: expected N[@START_S] with numbers") from None
    step = BuoyancyStep(values[1] if len(values) == 2 else 0.0, values[0])
    if step.start_s < 0.0:
        raise BuoyancyError(f"buoyancy {text!r}: the start must be >= 0 s")
    return step
