"""The joystick's buttons as ArduSub reads them (``ArduSub/joystick.cpp``): MANUAL_CONTROL's
``buttons`` bit i is button i (0…15) and its extension ``buttons2`` bit i button 16 + i, as
ArduSub joins them (``buttons | buttons2 << 16``); ``BTNi_FUNCTION`` (i 0…31) is what it does,
``BTNi_SFUNCTION`` what it does while the shift button is held. Functions act on the press
(edge-triggered: a button held down acts once), with ArduSub's numbers and its default map.

Imports ``autopilot.events`` and ``autopilot.params``; never the loop (the vehicle is any
object with :class:`Pilotable`'s methods).

Functions done here: 1 shift, 2 arm toggle, 3 arm, 4 disarm, 5 MANUAL, 6 STABILIZE,
7 ALT_HOLD, 8 POSHOLD, 9 AUTO, 11 GUIDED, 42 gain up, 43 gain down (by
(JS_GAIN_MAX − JS_GAIN_MIN) / (JS_GAIN_STEPS − 1), "Gain: 60%"), 48 input hold (the sticks'
x, y, throttle as they are, beyond 5 % of travel, kept added to the sticks: "Input Hold Set",
"Input Hold Disabled"). Arming from a button is refused as the command is, with its
STATUSTEXT ("PreArm: …"). Mount, camera, lights, trim, relay, servo and script functions:
neither shipped frame has those outputs, so they say "Button i: function f not available" once
per press; so do 10 CIRCLE and 12 ACRO (modes we do not have) and 41 gain toggle (not done).
A value outside ArduSub's numbers is refused as a parameter (0…111).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

from autopilot.events import Severity
from autopilot.params import ParamDef, values_for

BUTTONS = 32
"""Buttons 0…31: ``buttons`` and ``buttons2`` (ArduSub's BTN0_ … BTN31_)."""
SHIFT, ARM_TOGGLE, ARM, DISARM = 1, 2, 3, 4
MODE_FUNCTIONS = {5: "MANUAL", 6: "STABILIZE", 7: "ALT_HOLD", 8: "POSHOLD", 9: "AUTO",
                  11: "GUIDED"}
GAIN_UP, GAIN_DOWN, INPUT_HOLD = 42, 43, 48
_HOLD_DEADBAND = 50
"""MANUAL_CONTROL units (of ±1000) a stick must be off centre for input hold to keep it."""

DEFAULT_MAP: tuple[tuple[int, int], ...] = (
    (0, 0), (5, 0), (7, 0), (6, 0),
    (4, 0), (1, 0), (3, 0), (21, 0),
    (48, 0), (23, 27), (22, 26), (42, 47),
    (43, 46), (33, 45), (32, 44), (0, 0),
)
"""ArduSub's ``default_js_buttons``: (function, shift function) of buttons 0…15; 16…31 have
none (ArduSub sets no default for them)."""

PARAMETERS: tuple[ParamDef, ...] = tuple(
    ParamDef(f"BTN{i}_{kind}FUNCTION", float(pair[k]), 0.0, 111.0, "",
             f"Button {i} function{' with shift held' if kind else ''} (ArduSub's numbers)",
             integer=True)
    for i, pair in enumerate(DEFAULT_MAP + ((0, 0),) * (BUTTONS - len(DEFAULT_MAP)))
    for k, kind in enumerate(("", "S"))) + (
    ParamDef("JS_GAIN_MIN", 0.25, 0.1, 0.8, "", "Lowest pilot gain the gain buttons set"),
    ParamDef("JS_GAIN_MAX", 1.0, 0.2, 1.0, "", "Highest pilot gain the gain buttons set"),
    ParamDef("JS_GAIN_STEPS", 4.0, 1.0, 10.0, "", "Gain settings from min to max", integer=True),
)


class Pilotable(Protocol):
    """What the buttons act on."""

    armed: bool

    def arm(self, force: bool = False) -> object: ...

    def arming_refusal(self) -> str | None: ...

    def disarm(self, force: bool = False) -> object: ...

    def set_mode(self, mode: int | str) -> object: ...

    def say(self, severity: int, text: str) -> None: ...


@dataclass(frozen=True)
class JoystickConfig:
    """The button map and the gain range (see ``PARAMETERS``)."""

    functions: tuple[tuple[int, int], ...]
    gain_default: float
    gain_min: float
    gain_max: float
    gain_steps: int

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> JoystickConfig:
        """From parameter values (this module's and JS_GAIN_DEFAULT); JS_GAIN_MAX below
        JS_GAIN_MIN counts as JS_GAIN_MIN (ArduSub constrains it so)."""
        v = values_for(PARAMETERS, values)
        low = v["JS_GAIN_MIN"]
        high = max(low, v["JS_GAIN_MAX"])
        return cls(tuple((int(v[f"BTN{i}_FUNCTION"]), int(v[f"BTN{i}_SFUNCTION"]))
                         for i in range(BUTTONS)),
                   float(values.get("JS_GAIN_DEFAULT", 0.5)), low, high, int(v["JS_GAIN_STEPS"]))


class Joystick:
    """Button presses → vehicle actions; the pilot gain and the input hold they set."""

    def __init__(self, config: JoystickConfig) -> None:
        self.config = config
        self.gain = min(max(config.gain_default, config.gain_min), config.gain_max)
        """The pilot gain now: share of full thrust at full stick."""
        self.hold = (0, 0, 0)
        """Input hold: added to x, y and throttle (MANUAL_CONTROL units)."""
        self._buttons = 0
        self._last_sticks = (0, 0, 500)

    def update(self, buttons: int, x: int, y: int, z: int, vehicle: Pilotable) -> None:
        """A MANUAL_CONTROL's buttons (bits 0…31: ``buttons | buttons2 << 16``) and sticks
        (x, y −1000…1000, z 0…1000): act on each button pressed since the last one, shift read
        first."""
        c = self.config
        pressed = buttons & ~self._buttons
        self._buttons = buttons
        self._last_sticks = (x, y, z)
        shift = any(buttons >> i & 1 and c.functions[i][0] == SHIFT for i in range(BUTTONS))
        for i in range(BUTTONS):
            if pressed >> i & 1:
                function = c.functions[i][1 if shift else 0]
                if function != SHIFT:
                    self._act(i, function, vehicle)

    def sticks(self, x: int, y: int, z: int) -> tuple[int, int, int]:
        """The sticks with the input hold added (MANUAL_CONTROL units)."""
        hx, hy, hz = self.hold
        return x + hx, y + hy, z + hz

    def _act(self, button: int, function: int, vehicle: Pilotable) -> None:
        if function == 0:
            return
        if function == ARM or (function == ARM_TOGGLE and not vehicle.armed):
            reason = None if vehicle.armed else vehicle.arming_refusal()
            if reason is not None:
                vehicle.say(Severity.WARNING, f"PreArm: {reason}")
            vehicle.arm()
        elif function in (DISARM, ARM_TOGGLE):
            vehicle.disarm()
        elif function in MODE_FUNCTIONS:
            vehicle.set_mode(MODE_FUNCTIONS[function])
        elif function in (GAIN_UP, GAIN_DOWN):
            self._gain(function, vehicle)
        elif function == INPUT_HOLD:
            self._input_hold(vehicle)
        else:
            vehicle.say(Severity.WARNING, f"Button {button}: function {function} not available")

    def _gain(self, function: int, vehicle: Pilotable) -> None:
        c = self.config
        if c.gain_steps == 1:
            self.gain = min(max(c.gain_default, c.gain_min), c.gain_max)
        else:
            step = (c.gain_max - c.gain_min) / (c.gain_steps - 1)
            self.gain = min(max(self.gain + (step if function == GAIN_UP else -step),
                                c.gain_min), c.gain_max)
        vehicle.say(Severity.INFO, f"Gain: {self.gain * 100:.0f}%")

    def _input_hold(self, vehicle: Pilotable) -> None:
        x, y, z = self._last_sticks
        was = any(self.hold)

        def kept(value: int) -> int:
            return value if abs(value) > _HOLD_DEADBAND else 0
        self.hold = (kept(x), kept(y), kept(z - 500))
        if any(self.hold):
            vehicle.say(Severity.INFO, "Input Hold Set")
        elif was:
            vehicle.say(Severity.INFO, "Input Hold Disabled")
