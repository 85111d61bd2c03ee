"""AUTO (ArduSub 3): fly the loaded mission (:mod:`autopilot.modes.mission_runner`). Needs a
position and a mission with at least one item after home. AUTO's own commands (DO_CHANGE_SPEED,
CONDITION_YAW while a run flies) and its progress as the ground station reads it
(:class:`MissionProgress`) are here.

Imports ``autopilot.modes`` and ``autopilot.result``; never the loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from autopilot.control.controller import Setpoints
from autopilot.modes.base import Mode, ModeContext
from autopilot.modes.mission_runner import MissionRunner, ToLocal
from autopilot.result import Result


@dataclass(frozen=True, slots=True)
class MissionProgress:
    """AUTO's mission as the ground station sees it.

    ``loaded``: a mission is stored for AUTO; ``run``: counts AUTO's runs (0 before the first; a
    new number each time AUTO is entered); ``running``: a run exists (it may be paused or
    finished); ``current``: the item being flown (0 without a run; the last once finished);
    ``total``: items after home in the run; ``reached``: the items reached in this run, in
    order; ``target_ned_m``: the position flown to (north, east, down m, NED about the origin),
    None while holding; ``cross_track_m``: the guidance's cross-track error of the leg (m,
    + right of the leg looking along it), None off a leg.
    """

    loaded: bool = False
    run: int = 0
    running: bool = False
    current: int = 0
    total: int = 0
    finished: bool = False
    reached: tuple[int, ...] = ()
    target_ned_m: tuple[float, float, float] | None = None
    cross_track_m: float | None = None


class Auto(Mode):
    """The mission, from item 1, each time AUTO is entered."""

    name = "AUTO"
    needs_position = True
    needs_depth = True
    needs_heading = True

    def __init__(self, to_local: ToLocal) -> None:
        self.to_local = to_local
        self.mission: Any = None
        self.runner: MissionRunner | None = None
        self.runs = 0
        """How many times AUTO was entered (each entry starts a new run)."""
        self._progress: MissionProgress | None = None
        """:meth:`progress` as last built; None once something it shows may have changed."""

    def load(self, mission: Any) -> None:
        """The mission to fly on the next entry (a ``mission.items.Mission``; None: none)."""
        self.mission = mission
        self._progress = None

    def refusal(self, estimate: Any) -> str | None:
        if self.mission is None or not self.mission.flyable:
            return "AUTO needs a mission"
        return super().refusal(estimate)

    def enter(self, ctx: ModeContext) -> None:
        self.runner = MissionRunner(self.mission.items, self.to_local)
        self.runs += 1
        self._progress = None
        self.runner.start(ctx)

    def run(self, ctx: ModeContext) -> Setpoints:
        assert self.runner is not None
        self._progress = None
        return self.runner.run(ctx)

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT: fly item ``seq`` next (``MissionRunner.set_current``); False
        without a run or for an item that is not there."""
        self._progress = None
        return self.runner is not None and self.runner.set_current(seq)

    def track_error_m(self) -> float | None:
        """How far (m) the vehicle is off its leg (``MissionRunner.track_error_m``)."""
        return self.runner.track_error_m if self.runner is not None else None

    def change_speed(self, speed_m_s: float, *, flying: bool) -> Result:
        """DO_CHANGE_SPEED: the speed of the legs from now on (m/s, in (0, 10]); ``flying``:
        AUTO is the vehicle's mode."""
        if not (math.isfinite(speed_m_s) and 0.0 < speed_m_s <= 10.0):
            return Result(False, f"speed {speed_m_s} m/s not in (0, 10]")
        if not flying or self.runner is None:
            return Result(False, "not in AUTO")
        self.runner.set_speed(speed_m_s)
        return Result(True)

    def set_heading(self, yaw_rad: float) -> bool:
        """CONDITION_YAW: hold ``yaw_rad`` (rad) until a waypoint gives its own; False without
        a run."""
        if self.runner is None:
            return False
        self.runner.set_heading(yaw_rad)
        return True

    def progress(self) -> MissionProgress:
        """The mission's progress now (see :class:`MissionProgress`): built again only after a
        step of AUTO, an entry, a load or a jump, so the loop's snapshot costs nothing outside
        AUTO."""
        if self._progress is None:
            runner, loaded = self.runner, self.mission is not None
            track = runner.track if runner is not None else None
            last = max(len(runner.items) - 1, 0) if runner is not None else 0
            # a finished run stays on its last item, as ArduPilot's MISSION_CURRENT does (the
            # runner's index is then past the end: "wp 3/2" on a ground station)
            self._progress = MissionProgress(loaded, self.runs) if runner is None else \
                MissionProgress(loaded, self.runs, True, min(int(runner.current), last), last,
                                runner.finished, runner.reached, runner.target,
                                None if track is None else track.cross_track_m)
        return self._progress
