"""SURFTRAK (ArduSub 21, surface tracking): ALT_HOLD whose depth target follows the seabed, so the
vehicle holds its altitude above it (m) from the downward rangefinder.

Imports ``autopilot.modes`` and ``autopilot.rangefinder``; never the loop.

As ArduSub's ``ModeSurftrak``: the altitude target is the range on entry ("rangefinder target
is 2.00 meters", ArduSub's words), set only deeper than ``SURFTRAK_DEPTH``; the depth target is
the filtered seabed depth (``autopilot.rangefinder``) less the altitude target, with the
seabed's rate as the rate feed-forward, and never shallower than ``SURFTRAK_DEPTH``. With the
throttle stick out the vehicle climbs or descends as in ALT_HOLD; on release the altitude target
moves by the depth the pilot changed (to the stopping point of the release), and a target
outside the rangefinder's span is dropped and taken again from the next good range.

Departures, as issue 26 asks: ArduSub enters SURFTRAK without a rangefinder and waits for one;
we refuse the mode ("SURFTRAK needs a healthy rangefinder"). When the range is lost ArduSub
keeps the last seabed offset without a word; we fall back to holding the depth target of the
moment and say so (:data:`LOST_TEXT`; ArduSub has no text for it), and track again at the same
altitude target when the range is back (:data:`BACK_TEXT`).
"""

from __future__ import annotations

from typing import Any

from autopilot.control.controller import Setpoints
from autopilot.events import Severity
from autopilot.modes.alt_hold import AltHold
from autopilot.modes.base import ModeContext
from autopilot.modes.pilot import manual_forces, stick_out
from autopilot.rangefinder import RangeTracker

TARGET_TEXT = "rangefinder target is {altitude_m:.2f} meters"
"""ArduSub's STATUSTEXT when SURFTRAK takes an altitude target."""
LOST_TEXT = "SURFTRAK: rangefinder lost, holding depth"
BACK_TEXT = "SURFTRAK: rangefinder back, {altitude_m:.2f} m"


class Surftrak(AltHold):
    """Attitude held, altitude above the seabed held (depth hold without a range), horizontal
    translation manual."""

    name = "SURFTRAK"

    def __init__(self, rangefinder: RangeTracker) -> None:
        super().__init__()
        self.rangefinder = rangefinder
        self.altitude_target_m: float | None = None
        """The altitude held above the seabed (m; None: none yet)."""
        self.tracking = False
        """The depth target follows the seabed now (else the depth is held)."""
        self._pilot_from_m: float | None = None
        self._depth_target_m = 0.0
        self._said: str | None = None

    def refusal(self, estimate: Any) -> str | None:
        reason = super().refusal(estimate)
        if reason is None and not self.rangefinder.ok():
            reason = f"{self.name} needs a healthy rangefinder"
        return reason

    def enter(self, ctx: ModeContext) -> None:
        super().enter(ctx)
        self.altitude_target_m, self._pilot_from_m = None, None
        self._depth_target_m = ctx.estimate.depth_m
        self.tracking = self.rangefinder.ok()
        self._take_target(ctx)

    def run(self, ctx: ModeContext) -> Setpoints:
        sp = Setpoints()
        manual_forces(ctx, sp, heave=False, yaw=False)
        self.heading.apply(ctx, sp)
        rf, depth = self.rangefinder, ctx.estimate.depth_m
        ok = rf.ok()
        if ok != self.tracking:
            self.tracking = ok
            if ok and self.altitude_target_m is not None:
                ctx.events.post(ctx.now_s, Severity.INFO,
                                BACK_TEXT.format(altitude_m=self.altitude_target_m))
            elif not ok:
                ctx.events.post(ctx.now_s, Severity.WARNING, LOST_TEXT)
                self.depth.reset(self._depth_target_m)
        stick = stick_out(ctx.pilot.z, ctx.config.deadzone)
        if stick and self._pilot_from_m is None:     # the pilot takes the depth from the target
            self._pilot_from_m = self._depth_target_m
            self.depth.reset(self._depth_target_m)
        self.depth.apply(ctx, sp)        # the pilot's rate, the release's brake or the held depth
        if not stick and self._pilot_from_m is not None:    # released: move the altitude target
            brake = self.depth.target.brake
            stop = brake.stop[0] if brake is not None else depth
            self._move_target(stop - self._pilot_from_m, rf.span_m)
            self._pilot_from_m = None
        if not stick and ok:
            if self.altitude_target_m is None:
                self._take_target(ctx)
            if self.altitude_target_m is not None and rf.seabed_depth_m is not None:
                target = rf.seabed_depth_m - self.altitude_target_m
                floor = rf.config.surftrak_depth_m
                sp.depth_m = max(target, floor)
                sp.depth_rate_m_s = rf.seabed_rate_m_s if target > floor else 0.0
                sp.depth_accel_m_s2 = 0.0
        self._depth_target_m = sp.depth_m if sp.depth_m is not None else depth
        return sp

    def exit(self, ctx: ModeContext) -> None:
        self._said = None

    def _take_target(self, ctx: ModeContext) -> None:
        """The current altitude becomes the target (deeper than SURFTRAK_DEPTH only)."""
        rf, depth = self.rangefinder, ctx.estimate.depth_m
        if (rf.seabed_depth_m is None or not rf.ok()
                or depth <= rf.config.surftrak_depth_m):
            return
        self.altitude_target_m = rf.seabed_depth_m - depth
        text = TARGET_TEXT.format(altitude_m=self.altitude_target_m)
        if text != self._said:        # arming enters the mode again: one word for one target
            ctx.events.post(ctx.now_s, Severity.INFO, text)
            self._said = text

    def _move_target(self, deeper_m: float, span_m: tuple[float, float]) -> None:
        """The pilot moved the vehicle ``deeper_m`` (m, down): the altitude target follows, or
        is dropped when it leaves the rangefinder's span."""
        if self.altitude_target_m is None:
            return
        moved = self.altitude_target_m - deeper_m
        self.altitude_target_m = moved if span_m[0] <= moved <= span_m[1] else None
