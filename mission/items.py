"""Mission items and missions, and the rules an item must follow to be accepted.

A :class:`MissionItem` mirrors MISSION_ITEM_INT in SI-ish units (degrees, metres, seconds); a
:class:`Mission` is a tuple of them with item 0 the home position, as in ArduPilot (ground
stations put home there on upload and read the vehicle's home back there on download).
:func:`validate_item` answers with the MAV_MISSION_RESULT an ArduSub would send for an item and a
short reason; :func:`validate_mission` checks a whole mission the same way. Nothing here converts
coordinates (that is :mod:`mission.geodesy`) or talks MAVLink (that is :mod:`mission.protocol`).

Supported commands (what the vehicle runs in AUTO) and their fields:

==========================  ==============================================================
NAV_WAYPOINT (16)           param1 hold s (≥ 0), param2 acceptance radius m (≥ 0; 0 = the
                            vehicle's default), param4 heading deg to hold (NaN = keep the
                            vehicle's choice), x/y/z the position
NAV_LOITER_UNLIM (17)       param4 heading deg (NaN = keep), x/y/z the position to hold
NAV_LOITER_TIME (19)        param1 time s (≥ 0), x/y/z the position to hold
NAV_RETURN_TO_LAUNCH (20)   no fields
NAV_LAND (21)               surface; x/y the place (lat = lon = 0 in a global frame: where
                            the vehicle is, as ArduPilot), param4 heading deg (NaN = keep)
NAV_DELAY (93)              param1 delay s (≥ 0; time-of-day delays are not supported)
CONDITION_YAW (115)         param1 angle deg, param2 rate deg/s (≥ 0; 0 = default),
                            param3 direction −1 ccw / 0 shortest / 1 cw, param4 0 absolute /
                            1 relative
DO_JUMP (177)               param1 target item (1 … count−1, not itself), param2 repeats
                            (−1 = forever)
DO_CHANGE_SPEED (178)       param1 speed type 0…3, param2 speed m/s (0 < v ≤ 10, −1 no
                            change, −2 back to the default)
==========================  ==============================================================

Frames: GLOBAL (0, z altitude above mean sea level), GLOBAL_RELATIVE_ALT (3, z altitude above
the origin/home; depth = −z, as ArduSub), their ``_INT`` twins (5, 6), and LOCAL_NED (1, x north
m, y east m, z down m from the origin). Commands without a position also accept MAV_FRAME_MISSION
(2), as QGroundControl sends them. Fields a command does not use are not checked (NaN is fine).

Imports ``hal`` only (for the MAVLink enums), nothing else of ours.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

from hal.mavlink import mavlink2 as mav

MAX_ITEMS = 1000
"""Most items a mission may hold, home included (ArduSub on 16 kB of storage keeps about 1000)."""

MAX_DEPTH_M = 1000.0
"""Deepest position accepted, m below the origin's surface (relative and local frames)."""

MAX_HEIGHT_M = 100.0
"""Highest position accepted, m above the origin (a sub surfaces; home may sit above the water)."""

MAX_ABSOLUTE_ALT_M = 10_000.0
"""Largest |altitude| accepted in MAV_FRAME_GLOBAL (above mean sea level), m."""

MAX_LOCAL_RANGE_M = 100_000.0
"""Largest |north| or |east| accepted in MAV_FRAME_LOCAL_NED, m (the tangent plane's reach)."""

MAX_TIME_S = 86_400.0
"""Longest hold, loiter or delay, s."""

MAX_SPEED_M_S = 10.0
"""Fastest speed DO_CHANGE_SPEED may ask for, m/s."""

GLOBAL_FRAMES = frozenset({
    mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
})
"""Frames whose x, y are latitude, longitude in degrees."""

ABSOLUTE_ALT_FRAMES = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})
"""Global frames whose z is altitude above mean sea level (the others: above the origin)."""

POSITION_FRAMES = GLOBAL_FRAMES | {mav.MAV_FRAME_LOCAL_NED}
"""Frames a command with a position may use."""

NON_POSITION_FRAMES = POSITION_FRAMES | {mav.MAV_FRAME_MISSION}
"""Frames a command without a position may use."""

POSITION_COMMANDS = frozenset({
    mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LOITER_TIME,
    mav.MAV_CMD_NAV_LAND,
})
"""Commands whose x, y, z are a position."""

SUPPORTED_COMMANDS = POSITION_COMMANDS | {
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_NAV_DELAY, mav.MAV_CMD_CONDITION_YAW,
    mav.MAV_CMD_DO_JUMP, mav.MAV_CMD_DO_CHANGE_SPEED,
}
"""Commands the vehicle runs in AUTO; any other is answered MAV_MISSION_UNSUPPORTED."""

ACCEPTED = mav.MAV_MISSION_ACCEPTED

FLOAT32_MAX = 3.4028234663852886e38
"""Largest finite float32: params and z travel as float32 (x, y too in MISSION_ITEM)."""

_FIELD_CODES = (
    ("param1", mav.MAV_MISSION_INVALID_PARAM1), ("param2", mav.MAV_MISSION_INVALID_PARAM2),
    ("param3", mav.MAV_MISSION_INVALID_PARAM3), ("param4", mav.MAV_MISSION_INVALID_PARAM4),
    ("x", mav.MAV_MISSION_INVALID_PARAM5_X), ("y", mav.MAV_MISSION_INVALID_PARAM6_Y),
    ("z", mav.MAV_MISSION_INVALID_PARAM7),
)


class MissionError(ValueError):
    """Base of the errors of the ``mission`` package (a bad file, store or mission)."""


@dataclass(frozen=True, eq=False)
class MissionItem:
    """One mission item, as MISSION_ITEM_INT carries it but in floating-point SI-ish units.

    ``x``, ``y`` are latitude, longitude in degrees in the global frames and north, east in
    metres in MAV_FRAME_LOCAL_NED; ``z`` is altitude in metres in the global frames (depth = −z,
    as ArduSub) and down in metres in LOCAL_NED. Fields are coerced to float, int and bool on
    construction (a ``numpy.float32`` or an ``int`` parameter becomes a float). Items compare
    equal field by field with NaN equal to NaN (NaN means "not set" in MAVLink).
    """

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: bool = True

    def __post_init__(self) -> None:
        for name in ("param1", "param2", "param3", "param4", "x", "y", "z"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "command", int(self.command))
        object.__setattr__(self, "frame", int(self.frame))
        object.__setattr__(self, "autocontinue", bool(self.autocontinue))

    def _key(self) -> tuple[object, ...]:
        return tuple("nan" if isinstance(v, float) and math.isnan(v) else v
                     for v in astuple(self))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MissionItem):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


@dataclass(frozen=True)
class Mission:
    """A mission: ``items[0]`` is home, as in ArduPilot; an empty tuple is no mission."""

    items: tuple[MissionItem, ...] = ()

    def __len__(self) -> int:
        return len(self.items)

    @property
    def home(self) -> MissionItem | None:
        """Item 0 (the home position), or None for an empty mission."""
        return self.items[0] if self.items else None

    @property
    def flyable(self) -> bool:
        """True when there is something to fly: an item after home (item 0)."""
        return len(self.items) >= 2


def has_position(item: MissionItem) -> bool:
    """True when the item's x, y, z are a position the vehicle goes to.

    NAV_LAND at latitude = longitude = 0 in a global frame means "surface where you are", as in
    ArduPilot, and has no position.
    """
    if item.command not in POSITION_COMMANDS:
        return False
    return not (item.command == mav.MAV_CMD_NAV_LAND and item.frame in GLOBAL_FRAMES
                and item.x == 0.0 and item.y == 0.0)


def result_name(code: int) -> str:
    """The MAV_MISSION_RESULT name of ``code`` (e.g. ``"MAV_MISSION_INVALID_PARAM2"``)."""
    entry = mav.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT {code}"


def _command_name(command: int) -> str:
    entry = mav.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"command {command}"


def _frame_name(frame: int) -> str:
    entry = mav.enums["MAV_FRAME"].get(frame)
    return entry.name.removeprefix("MAV_FRAME_") if entry is not None else f"frame {frame}"


def _bad(value: float, lo: float, hi: float) -> bool:
    return not (math.isfinite(value) and lo <= value <= hi)


def _check_param(code: int, name: str, value: float, lo: float, hi: float,
                 unit: str) -> tuple[int, str] | None:
    if _bad(value, lo, hi):
        return code, f"{name} {value:g} {unit} not in [{lo:g}, {hi:g}]"
    return None


def _check_heading(value: float) -> tuple[int, str] | None:
    if math.isnan(value):
        return None
    return _check_param(mav.MAV_MISSION_INVALID_PARAM4, "heading", value, -360.0, 360.0, "deg")


def _check_one_of(code: int, name: str, value: float,
                  allowed: tuple[float, ...]) -> tuple[int, str] | None:
    if value not in allowed:
        return code, f"{name} {value:g} not one of {', '.join(f'{a:g}' for a in allowed)}"
    return None


def _check_position(item: MissionItem) -> tuple[int, str] | None:
    x_code, y_code, z_code = (mav.MAV_MISSION_INVALID_PARAM5_X, mav.MAV_MISSION_INVALID_PARAM6_Y,
                              mav.MAV_MISSION_INVALID_PARAM7)
    if item.frame in GLOBAL_FRAMES:
        checks = [(x_code, "latitude", item.x, -90.0, 90.0, "deg"),
                  (y_code, "longitude", item.y, -180.0, 180.0, "deg")]
        if item.frame in ABSOLUTE_ALT_FRAMES:
            checks.append((z_code, "altitude", item.z, -MAX_ABSOLUTE_ALT_M, MAX_ABSOLUTE_ALT_M,
                           "m"))
        else:
            checks.append((z_code, "altitude", item.z, -MAX_DEPTH_M, MAX_HEIGHT_M, "m"))
    else:
        checks = [(x_code, "north", item.x, -MAX_LOCAL_RANGE_M, MAX_LOCAL_RANGE_M, "m"),
                  (y_code, "east", item.y, -MAX_LOCAL_RANGE_M, MAX_LOCAL_RANGE_M, "m"),
                  (z_code, "down", item.z, -MAX_HEIGHT_M, MAX_DEPTH_M, "m")]
    for check in checks:
        bad = _check_param(*check)
        if bad is not None:
            return bad
    return None


def _check_fields(item: MissionItem, seq: int | None,
                  count: int | None) -> tuple[int, str] | None:
    """The per-command field checks; None when every used field is fine."""
    p1, p2, p3, p4 = (mav.MAV_MISSION_INVALID_PARAM1, mav.MAV_MISSION_INVALID_PARAM2,
                      mav.MAV_MISSION_INVALID_PARAM3, mav.MAV_MISSION_INVALID_PARAM4)
    c = item.command
    checks: list[tuple[int, str] | None] = []
    if c == mav.MAV_CMD_NAV_WAYPOINT:
        checks = [_check_param(p1, "hold", item.param1, 0.0, MAX_TIME_S, "s"),
                  _check_param(p2, "acceptance radius", item.param2, 0.0, MAX_LOCAL_RANGE_M,
                               "m"),
                  _check_heading(item.param4)]
    elif c in (mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LAND):
        checks = [_check_heading(item.param4)]
    elif c in (mav.MAV_CMD_NAV_LOITER_TIME, mav.MAV_CMD_NAV_DELAY):
        what = "loiter time" if c == mav.MAV_CMD_NAV_LOITER_TIME else "delay"
        checks = [_check_param(p1, what, item.param1, 0.0, MAX_TIME_S, "s")]
    elif c == mav.MAV_CMD_CONDITION_YAW:
        checks = [_check_param(p1, "yaw angle", item.param1, -360.0, 360.0, "deg"),
                  _check_param(p2, "yaw rate", item.param2, 0.0, 360.0, "deg/s"),
                  _check_one_of(p3, "yaw direction", item.param3, (-1.0, 0.0, 1.0)),
                  _check_one_of(p4, "yaw relative flag", item.param4, (0.0, 1.0))]
    elif c == mav.MAV_CMD_DO_CHANGE_SPEED:
        checks = [_check_one_of(p1, "speed type", item.param1, (0.0, 1.0, 2.0, 3.0))]
        if item.param2 not in (-1.0, -2.0):
            checks.append(_check_param(p2, "speed", item.param2, 1e-3, MAX_SPEED_M_S, "m/s"))
    elif c == mav.MAV_CMD_DO_JUMP:
        checks = [_check_jump(item, seq, count), _check_repeat(item.param2)]
    for bad in checks:
        if bad is not None:
            return bad
    if has_position(item):
        return _check_position(item)
    return None


def _check_jump(item: MissionItem, seq: int | None, count: int | None) -> tuple[int, str] | None:
    target = item.param1
    code = mav.MAV_MISSION_INVALID_PARAM1
    last = (count - 1) if count is not None else MAX_ITEMS - 1
    if not (math.isfinite(target) and target.is_integer() and 1 <= target <= last):
        return code, f"jump target {target:g} not an item in 1…{last}"
    if seq is not None and int(target) == seq:
        return code, f"jump target {target:g} is the jump itself"
    return None


def _check_repeat(repeat: float) -> tuple[int, str] | None:
    if math.isfinite(repeat) and repeat.is_integer() and repeat >= -1.0:
        return None
    return mav.MAV_MISSION_INVALID_PARAM2, f"jump repeat count {repeat:g} is not an integer ≥ -1"


def validate_item(item: MissionItem, *, seq: int | None = None,
                  count: int | None = None) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason) for one item; ``(MAV_MISSION_ACCEPTED, "")`` when it is fine.

    ``seq`` is the item's index in its mission and ``count`` the mission's length, when known:
    item 0 (home) must be a NAV_WAYPOINT, and a DO_JUMP must not target itself nor an item past
    the end. Codes: MAV_MISSION_UNSUPPORTED (command), MAV_MISSION_UNSUPPORTED_FRAME,
    MAV_MISSION_INVALID_PARAM1…4 (the first bad parameter), MAV_MISSION_INVALID_PARAM5_X /
    PARAM6_Y / PARAM7 (latitude or north / longitude or east / altitude or down). Any field, used
    or not, must fit the float32 it travels in.
    """
    if item.command not in SUPPORTED_COMMANDS:
        return mav.MAV_MISSION_UNSUPPORTED, f"{_command_name(item.command)} not supported"
    if seq == 0 and item.command != mav.MAV_CMD_NAV_WAYPOINT:
        return (mav.MAV_MISSION_UNSUPPORTED,
                f"item 0 is home, must be NAV_WAYPOINT, not {_command_name(item.command)}")
    frames = POSITION_FRAMES if item.command in POSITION_COMMANDS else NON_POSITION_FRAMES
    if item.frame not in frames:
        return (mav.MAV_MISSION_UNSUPPORTED_FRAME,
                f"frame {_frame_name(item.frame)} not supported for {_command_name(item.command)}")
    for name, code in _FIELD_CODES:
        value = getattr(item, name)
        if math.isfinite(value) and abs(value) > FLOAT32_MAX:
            return code, f"{name} {value:g} does not fit a float32"
    bad = _check_fields(item, seq, count)
    if bad is not None:
        return bad
    return ACCEPTED, ""


def validate_mission(mission: Mission) -> tuple[int, str, int]:
    """(MAV_MISSION_RESULT, reason, index of the first bad item) for a whole mission.

    ``(MAV_MISSION_ACCEPTED, "", -1)`` when it is fine; MAV_MISSION_NO_SPACE (index −1) when it
    has more than :data:`MAX_ITEMS` items.
    """
    count = len(mission.items)
    if count > MAX_ITEMS:
        return mav.MAV_MISSION_NO_SPACE, f"{count} items, at most {MAX_ITEMS} supported", -1
    for seq, item in enumerate(mission.items):
        code, reason = validate_item(item, seq=seq, count=count)
        if code != ACCEPTED:
            return code, reason, seq
    return ACCEPTED, "", -1
