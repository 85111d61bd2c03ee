"""AUTO (ArduSub 3): fly the loaded mission (:mod:`autopilot.modes.mission_runner`). Needs a
position and a mission with at least one item after home.

Imports ``autopilot.modes``; never the loop.
"""

from __future__ import annotations

from typing import Any

from autopilot.control.controller import Setpoints
from autopilot.modes.base import Mode, ModeContext
from autopilot.modes.mission_runner import MissionRunner, ToLocal


class Auto(Mode):
    """The mission, from item 1, each time AUTO is entered."""

    number = 3
    name = "AUTO"
    needs_position = True
    needs_depth = True
    needs_heading = True

    def __init__(self, to_local: ToLocal) -> None:
        self.to_local = to_local
        self.mission: Any = None
        self.runner: MissionRunner | None = None

    def load(self, mission: Any) -> None:
        """The mission to fly on the next entry (a ``mission.items.Mission``)."""
        self.mission = mission

    def refusal(self, estimate: Any) -> str | None:
        if self.mission is None or len(self.mission.items) < 2:
            return "AUTO needs a mission"
        return super().refusal(estimate)

    def enter(self, ctx: ModeContext) -> None:
        self.runner = MissionRunner(self.mission.items, self.to_local)
        self.runner.start(ctx)

    def run(self, ctx: ModeContext) -> Setpoints:
        assert self.runner is not None
        return self.runner.run(ctx)
