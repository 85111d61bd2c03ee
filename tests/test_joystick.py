"""The joystick's buttons as ArduSub's (issue 24 item 3): the default map, shift, edge-triggered
presses, gain steps, input hold; on their own against a recording stand-in for the vehicle, and
from a real pymavlink MANUAL_CONTROL through the real autopilot and simulator processes."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from autopilot.build import all_parameters
from autopilot.joystick import DEFAULT_MAP, Joystick, JoystickConfig
from autopilot.params import ParamError, ParamRegistry
from hal.mavlink import mavlink2, mavutil
from mission.tools.ground import GroundStationError
from tests.stack import Stack

B = {i: 1 << i for i in range(32)}


class Recorder:
    """The vehicle seam, recording what the buttons asked."""

    def __init__(self, refusal: str | None = None) -> None:
        self.armed = False
        self.refusal = refusal
        self.calls: list[str] = []
        self.said: list[str] = []

    def arm(self, force: bool = False) -> object:
        self.calls.append("arm")
        self.armed = self.refusal is None
        return None

    def arming_refusal(self) -> str | None:
        return self.refusal

    def disarm(self, force: bool = False) -> object:
        self.calls.append("disarm")
        self.armed = False
        return None

    def set_mode(self, mode: int | str) -> object:
        self.calls.append(f"mode {mode}")
        return None

    def say(self, severity: int, text: str) -> None:
        self.said.append(text)


def _joystick(**params: float) -> Joystick:
    return Joystick(JoystickConfig.from_params(params))


def test_the_default_map_is_ardusubs_and_a_press_acts_once() -> None:
    assert DEFAULT_MAP[1:7] == ((5, 0), (7, 0), (6, 0), (4, 0), (1, 0), (3, 0))
    js, v = _joystick(), Recorder()
    for buttons in (B[2], B[2], B[2], 0, B[2]):      # held down three messages, then again
        js.update(buttons, 0, 0, 500, v)
    assert v.calls == ["mode ALT_HOLD", "mode ALT_HOLD"]
    for buttons in (B[6], 0, B[1], B[3], B[4]):
        js.update(buttons, 0, 0, 500, v)
    assert v.calls[2:] == ["arm", "mode MANUAL", "mode STABILIZE", "disarm"]


def test_buttons_16_to_31_of_buttons2_take_their_btn_parameters_and_shift() -> None:
    """Buttons 16…31 (MANUAL_CONTROL's buttons2, bit i − 16) have ArduSub's BTN16…31
    parameters, no function by default; set, they act as the first sixteen do."""
    js, v = _joystick(), Recorder()
    js.update(B[16] | B[31], 0, 0, 500, v)
    assert v.calls == [] and v.said == []
    js = _joystick(BTN20_FUNCTION=8, BTN31_FUNCTION=1, BTN20_SFUNCTION=6)
    js.update(B[20], 0, 0, 500, v)
    js.update(0, 0, 0, 500, v)
    js.update(B[31] | B[20], 0, 0, 500, v)           # button 31 is a shift button now
    assert v.calls == ["mode POSHOLD", "mode STABILIZE"]


def test_gain_steps_between_js_gain_min_and_max_and_says_so() -> None:
    js = _joystick(JS_GAIN_DEFAULT=0.5, JS_GAIN_MIN=0.25, JS_GAIN_MAX=1.0, JS_GAIN_STEPS=4)
    v = Recorder()
    for _ in range(3):
        js.update(B[11], 0, 0, 500, v)
        js.update(0, 0, 0, 500, v)
    assert js.gain == pytest.approx(1.0) and v.said == ["Gain: 75%", "Gain: 100%", "Gain: 100%"]
    for _ in range(4):
        js.update(B[12], 0, 0, 500, v)
        js.update(0, 0, 0, 500, v)
    assert js.gain == pytest.approx(0.25) and v.said[-1] == "Gain: 25%"


def test_shift_selects_the_shift_functions_and_unavailable_ones_say_so() -> None:
    js, v = _joystick(BTN2_SFUNCTION=8), Recorder()
    js.update(B[5], 0, 0, 500, v)                    # shift alone does nothing
    js.update(B[5] | B[2], 0, 0, 500, v)             # shift + button 2: its SFUNCTION
    js.update(B[5] | B[2] | B[11], 0, 0, 500, v)     # shift + button 11: trim pitch dec (47)
    assert v.calls == ["mode POSHOLD"]
    assert v.said == ["Button 11: function 47 not available"]


def test_input_hold_keeps_the_sticks_and_a_second_press_at_centre_drops_it() -> None:
    js, v = _joystick(), Recorder()
    js.update(B[8], 300, -20, 700, v)
    assert js.sticks(0, 0, 500) == (300, 0, 700) and v.said == ["Input Hold Set"]
    js.update(0, 0, 0, 500, v)
    js.update(B[8], 0, 0, 500, v)
    assert js.sticks(0, 0, 500) == (0, 0, 500) and v.said[-1] == "Input Hold Disabled"


def test_arming_from_a_button_is_refused_with_the_commands_prearm_text() -> None:
    js, v = _joystick(), Recorder("Thruster 3 failed: dead")
    js.update(B[6], 0, 0, 500, v)
    assert not v.armed and v.said == ["PreArm: Thruster 3 failed: dead"]


def test_a_button_function_outside_ardusubs_numbers_is_refused_as_a_parameter(
        tmp_path: Path) -> None:
    registry = ParamRegistry(all_parameters(), tmp_path / "p.parm")
    with pytest.raises(ParamError, match="BTN3_FUNCTION"):
        registry.set("BTN3_FUNCTION", 200)


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[Stack]:
    s = Stack(tmp_path)
    yield s
    s.close()


def test_buttons_from_a_pymavlink_manual_control_change_mode_arm_gain_and_disarm(
        stack: Stack) -> None:
    gcs = stack.gcs

    def press(buttons: int, messages: int = 5) -> None:
        for _ in range(messages):
            gcs.conn.mav.manual_control_send(gcs.target_system, 0, 0, 500, 0, buttons)
            gcs.pump(0.05)
        gcs.conn.mav.manual_control_send(gcs.target_system, 0, 0, 500, 0, 0)

    def beat(condition: object) -> bool:
        return gcs.wait(("HEARTBEAT",), 20.0, lambda m: m.type == mavlink2.MAV_TYPE_SUBMARINE
                        and condition(m)) is not None  # type: ignore[operator]

    def armed(m: object) -> bool:
        return bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)  # type: ignore[attr-defined]

    press(B[3])                                        # STABILIZE
    assert beat(lambda m: mavutil.mode_string_v10(m) == "STABILIZE")
    press(B[6])                                        # arm
    assert beat(armed)
    stack.received.clear()
    press(B[11], messages=10)                          # gain up, held for ten messages
    gcs.pump(1.0)
    gains = [m.text for m in stack.of("STATUSTEXT") if m.text.startswith("Gain:")]
    assert gains == ["Gain: 75%"]
    press(B[4])                                        # disarm
    assert beat(lambda m: not armed(m))
    assert stack.fault("3:esc_offline").startswith("ok")      # pre-arm fails: no ESC 3
    failed = gcs.wait(("STATUSTEXT",), 20.0, lambda m: m.text.startswith("Thruster 3"))
    assert failed is not None
    with pytest.raises(GroundStationError) as refused:
        gcs.arm()
    stack.received.clear()
    press(B[6])
    gcs.pump(1.0)
    texts = [m.text for m in stack.of("STATUSTEXT")]
    prearm = [t for t in texts if t.startswith("PreArm:")]
    assert prearm and prearm[0] in str(refused.value)
    assert beat(lambda m: not armed(m))


def test_buttons2_and_the_pitch_axis_s_from_a_pymavlink_manual_control(stack: Stack) -> None:
    """With BTN16_FUNCTION set to 7 from the ground station, button 16 (buttons2 bit 0)
    changes the mode to ALT_HOLD; in MANUAL, armed, s = 40 (a tenth of full pitch: at full
    stick Ukwiał's 525 N·m of pitch beat its 279 N·m of righting and flip it) with
    enabled_extensions bit 0 drives the vertical thrusters V1 and V2 apart, a pitch moment;
    the same s without the bit, or t (roll, which Ukwiał's thrusters cannot give) with its
    bit, drives nothing."""
    gcs = stack.gcs
    assert gcs.param_set("BTN16_FUNCTION", 7) == 7

    def send(buttons2: int = 0, extensions: int = 0, s: int = 0, t: int = 0,
             messages: int = 10) -> None:
        for _ in range(messages):
            gcs.conn.mav.manual_control_send(gcs.target_system, 0, 0, 500, 0, 0, buttons2,
                                             extensions, s, t)
            gcs.pump(0.05)

    send(buttons2=1, messages=5)
    send(messages=1)
    beat = gcs.wait(("HEARTBEAT",), 20.0, lambda m: m.type == mavlink2.MAV_TYPE_SUBMARINE
                    and mavutil.mode_string_v10(m) == "ALT_HOLD")
    assert beat is not None
    gcs.set_mode("MANUAL")
    gcs.arm()

    def vertical(extensions: int, s: int = 0, t: int = 0) -> tuple[int, int]:
        send(extensions=extensions, s=s, t=t)
        gcs.wait(("SERVO_OUTPUT_RAW",), 5.0)                  # one that may predate the sticks
        last = gcs.wait(("SERVO_OUTPUT_RAW",), 5.0)
        assert last is not None
        return last.servo5_raw, last.servo6_raw               # V1 (bow), V2 (stern)

    assert vertical(0, s=40) == (1500, 1500)
    assert vertical(2, t=400) == (1500, 1500)
    bow, stern = vertical(1, s=40)
    assert bow - 1500 == -(stern - 1500) and abs(bow - 1500) > 20
