"""Mission files as ground stations write them: QGC WPL 110 text and QGroundControl ``.plan`` JSON.

- **QGC WPL 110** (MAVProxy ``wp save``, Mission Planner, QGC export): a ``QGC WPL 110`` line,
  then one tab-separated line per item ``seq current frame command p1 p2 p3 p4 x y z
  autocontinue``; item 0 is home; ``#`` lines are comments. Values are written with Python's
  shortest exact repr (``nan`` for NaN), so a save and a load give back the same floats.
- **.plan** (QGroundControl, file version 1, mission version 2): home is
  ``mission.plannedHomePosition`` ``[lat, lon, alt AMSL]`` and is read as a NAV_WAYPOINT in
  MAV_FRAME_GLOBAL; the items are ``SimpleItem`` objects with ``params`` [p1…p4, x, y, z]
  (``null`` for NaN); DO_JUMP's param1 is the target's ``doJumpId`` in the file and the target's
  sequence number in a :class:`Mission`. Complex items (surveys, corridor scans) are refused.
  A home in MAV_FRAME_LOCAL_NED is written as its geodetic position about ``origin``.

Both formats carry any supported frame (global ones and MAV_FRAME_LOCAL_NED). Every error is a
:class:`MissionFileError` naming the file, the line and the field: ``track.waypoints:4:
param2: acceptance radius -1 m not in [0, 100000] (MAV_MISSION_INVALID_PARAM2)``. Loading
validates the mission with :func:`mission.items.validate_mission` unless told not to. Files are
written atomically.

Imports ``hal`` (MAVLink enums) and the ``mission`` modules only.
"""

from __future__ import annotations

import json
import json.decoder
import json.scanner
import math
import os
from collections.abc import Callable
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

from hal.atomic_file import write_atomically
from hal.mavlink import mavlink2 as mav
from mission.geodesy import DEFAULT_ORIGIN, GeodeticOrigin, geodetic, local_ned_of_item
from mission.items import (
    ABSOLUTE_ALT_FRAMES,
    ACCEPTED,
    GLOBAL_FRAMES,
    MAX_ITEMS,
    Mission,
    MissionError,
    MissionItem,
    result_name,
    validate_item,
)

SHIPPED_MISSIONS = ("paper-track-local.waypoints", "paper-track-global.waypoints",
                    "paper-track-local.plan", "paper-track-global.plan")
"""Mission files shipped in ``mission/missions/`` (see its README.md)."""

WPL_HEADER = "QGC WPL 110"
WPL_FIELDS = ("seq", "current", "frame", "command", "param1", "param2", "param3", "param4",
              "x", "y", "z", "autocontinue")
_PARAM_FIELDS = ("param1", "param2", "param3", "param4", "x", "y", "z")

_FIELD_OF_RESULT = {
    mav.MAV_MISSION_UNSUPPORTED: "command",
    mav.MAV_MISSION_UNSUPPORTED_FRAME: "frame",
    mav.MAV_MISSION_INVALID_PARAM1: "param1",
    mav.MAV_MISSION_INVALID_PARAM2: "param2",
    mav.MAV_MISSION_INVALID_PARAM3: "param3",
    mav.MAV_MISSION_INVALID_PARAM4: "param4",
    mav.MAV_MISSION_INVALID_PARAM5_X: "x",
    mav.MAV_MISSION_INVALID_PARAM6_Y: "y",
    mav.MAV_MISSION_INVALID_PARAM7: "z",
}
"""The field a MAV_MISSION_RESULT from :func:`validate_item` is about."""

_PLAN_PARAM_OF_FIELD = {name: f"params[{i}]" for i, name in enumerate(_PARAM_FIELDS)}


class MissionFileError(MissionError):
    """A mission file cannot be read or written; the message names the file, line and field."""


def shipped_mission_path(name: str) -> Path:
    """Path of a mission file shipped with the package (one of :data:`SHIPPED_MISSIONS`)."""
    if name not in SHIPPED_MISSIONS:
        raise MissionFileError(f"{name}: no such shipped mission; there are "
                               f"{', '.join(SHIPPED_MISSIONS)}")
    return Path(str(resources.files("mission").joinpath("missions", name)))


# ---------------------------------------------------------------- reading


def load_mission_file(path: str | os.PathLike[str], *, validate: bool = True) -> Mission:
    """The mission in a QGC WPL 110 or ``.plan`` file (told apart by their content).

    With ``validate`` every item must pass :func:`mission.items.validate_item`; the first that
    does not raises :class:`MissionFileError` with its line, field and MAV_MISSION_RESULT.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{p}: cannot read: {exc}") from exc
    if text.lstrip().startswith("{"):
        return _parse_plan(text, str(p), validate)
    if text.startswith("QGC WPL"):
        return _parse_wpl(text, str(p), validate)
    raise MissionFileError(f"{p}:1: neither a '{WPL_HEADER}' file nor a QGC .plan (JSON) file")


def _check_items(items: list[MissionItem], where: Callable[[int, str], str]) -> None:
    """Raise for the first item validate_item refuses; ``where(seq, field)`` names the place."""
    if len(items) > MAX_ITEMS:
        raise MissionFileError(f"{where(-1, '')}{len(items)} items, at most {MAX_ITEMS} "
                               f"supported ({result_name(mav.MAV_MISSION_NO_SPACE)})")
    for seq, item in enumerate(items):
        code, reason = validate_item(item, seq=seq, count=len(items))
        if code != ACCEPTED:
            field = _FIELD_OF_RESULT.get(code, "")
            raise MissionFileError(f"{where(seq, field)}{reason} ({result_name(code)})")


def _parse_wpl(text: str, source: str, validate: bool) -> Mission:
    lines = text.splitlines()
    if lines[0].strip() != WPL_HEADER:
        raise MissionFileError(f"{source}:1: header {lines[0].strip()!r}, expected "
                               f"{WPL_HEADER!r}")
    items: list[MissionItem] = []
    line_of_seq: list[int] = []
    for lineno, line in enumerate(lines[1:], start=2):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        values = stripped.split()
        if len(values) != len(WPL_FIELDS):
            raise MissionFileError(f"{source}:{lineno}: {len(values)} values, expected "
                                   f"{len(WPL_FIELDS)} ({' '.join(WPL_FIELDS)})")
        fields = dict(zip(WPL_FIELDS, values, strict=True))
        ints = {name: _wpl_int(fields[name], source, lineno, name)
                for name in ("seq", "current", "frame", "command", "autocontinue")}
        if ints["seq"] != len(items):
            raise MissionFileError(f"{source}:{lineno}: seq: {ints['seq']}, expected "
                                   f"{len(items)} (items are numbered from 0 without gaps)")
        if ints["autocontinue"] not in (0, 1):
            raise MissionFileError(f"{source}:{lineno}: autocontinue: {ints['autocontinue']} "
                                   "is not 0 or 1")
        command = ints["command"]
        if command == 0 and not items:
            command = mav.MAV_CMD_NAV_WAYPOINT   # Mission Planner writes home as command 0
        floats = {name: _wpl_float(fields[name], source, lineno, name) for name in _PARAM_FIELDS}
        items.append(MissionItem(command=command, frame=ints["frame"],
                                 autocontinue=bool(ints["autocontinue"]), **floats))
        line_of_seq.append(lineno)
    if validate:
        def where(seq: int, field: str) -> str:
            if seq < 0:
                return f"{source}: "
            return f"{source}:{line_of_seq[seq]}: {field + ': ' if field else ''}"
        _check_items(items, where)
    return Mission(tuple(items))


def _wpl_int(value: str, source: str, lineno: int, name: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise MissionFileError(f"{source}:{lineno}: {name}: {value!r} is not an integer") from None


def _wpl_float(value: str, source: str, lineno: int, name: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise MissionFileError(f"{source}:{lineno}: {name}: {value!r} is not a number") from None


class _Located(dict[str, Any]):
    """A JSON object that remembers the line it starts on."""

    line = 0


class _LineNumberingDecoder(json.JSONDecoder):
    """A JSON decoder whose objects are :class:`_Located` (so errors can name a line)."""

    def __init__(self) -> None:
        super().__init__()

        def parse_object(s_and_end: tuple[str, int], *args: Any) -> tuple[_Located, int]:
            text, start = s_and_end
            obj, end = json.decoder.JSONObject(s_and_end, *args)  # type: ignore[attr-defined]
            located = _Located(obj)
            located.line = text.count("\n", 0, start) + 1
            return located, end

        self.parse_object = parse_object
        self.scan_once = json.scanner.py_make_scanner(self)  # type: ignore[attr-defined]


def _parse_plan(text: str, source: str, validate: bool) -> Mission:
    try:
        document = json.loads(text, cls=_LineNumberingDecoder)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{source}:{exc.lineno}: not JSON: {exc.msg} "
                               f"(column {exc.colno})") from exc

    def fail(obj: Any, field: str, problem: str) -> MissionFileError:
        line = getattr(obj, "line", 1)
        return MissionFileError(f"{source}:{line}: {field}: {problem}")

    if not isinstance(document, dict) or document.get("fileType") != "Plan":
        raise fail(document, "fileType", "not 'Plan': not a QGroundControl .plan file")
    plan_mission = document.get("mission")
    if not isinstance(plan_mission, dict):
        raise fail(document, "mission", "missing or not an object")
    if plan_mission.get("version") != 2:
        raise fail(plan_mission, "mission.version",
                   f"{plan_mission.get('version')!r}, this reader takes 2")
    home = plan_mission.get("plannedHomePosition")
    if (not isinstance(home, list) or len(home) != 3
            or not all(_is_number(v) for v in home)):
        raise fail(plan_mission, "mission.plannedHomePosition",
                   f"{home!r} is not [latitude, longitude, altitude]")
    raw_items = plan_mission.get("items")
    if not isinstance(raw_items, list):
        raise fail(plan_mission, "mission.items", "missing or not a list")
    items = [MissionItem(mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_FRAME_GLOBAL,
                         x=float(home[0]), y=float(home[1]), z=float(home[2]))]
    seq_of_jump_id: dict[int, int] = {}
    jumps: list[tuple[int, _Located]] = []
    located_items: list[Any] = [plan_mission]
    for index, raw in enumerate(raw_items):
        field = f"mission.items[{index}]"
        item = _plan_item(raw, field, fail)
        seq = len(items)
        jump_id = raw.get("doJumpId")
        if jump_id is not None:
            if not isinstance(jump_id, int) or isinstance(jump_id, bool) or jump_id in \
                    seq_of_jump_id:
                raise fail(raw, f"{field}.doJumpId", f"{jump_id!r} is not a unique integer")
            seq_of_jump_id[jump_id] = seq
        if item.command == mav.MAV_CMD_DO_JUMP:
            jumps.append((seq, raw))
        items.append(item)
        located_items.append(raw)
    for seq, raw in jumps:
        target = items[seq].param1
        if seq_of_jump_id and target.is_integer() and int(target) in seq_of_jump_id:
            items[seq] = replace(items[seq], param1=float(seq_of_jump_id[int(target)]))
        elif seq_of_jump_id:
            raise fail(raw, f"mission.items[{seq - 1}].params[0]",
                       f"DO_JUMP target doJumpId {target:g} is no item's doJumpId")
    if validate:
        def where(seq: int, field: str) -> str:
            if seq < 0:
                return f"{source}: mission.items: "
            if seq == 0:
                return f"{source}:{getattr(plan_mission, 'line', 1)}: mission.plannedHomePosition: "
            name = f"mission.items[{seq - 1}]"
            if field:
                name += "." + _PLAN_PARAM_OF_FIELD.get(field, field)
            return f"{source}:{located_items[seq].line}: {name}: "
        _check_items(items, where)
    return Mission(tuple(items))


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _plan_item(raw: Any, field: str,
               fail: Callable[[Any, str, str], MissionFileError]) -> MissionItem:
    if not isinstance(raw, dict):
        raise fail(raw, field, "not an object")
    kind = raw.get("type")
    if kind != "SimpleItem":
        raise fail(raw, f"{field}.type", f"{kind!r}: only SimpleItem is supported (convert "
                   "surveys and other complex items to waypoints in QGroundControl)")
    for key in ("command", "frame"):
        if not isinstance(raw.get(key), int) or isinstance(raw.get(key), bool):
            raise fail(raw, f"{field}.{key}", f"{raw.get(key)!r} is not an integer")
    if not isinstance(raw.get("autoContinue"), bool):
        raise fail(raw, f"{field}.autoContinue", f"{raw.get('autoContinue')!r} is not a bool")
    params = raw.get("params")
    if not isinstance(params, list) or len(params) != 7:
        raise fail(raw, f"{field}.params", f"{params!r} is not a list of 7 numbers")
    values = []
    for i, value in enumerate(params):
        if value is None:
            values.append(math.nan)
        elif _is_number(value):
            values.append(float(value))
        else:
            raise fail(raw, f"{field}.params[{i}]", f"{value!r} is not a number or null")
    return MissionItem(raw["command"], raw["frame"], autocontinue=raw["autoContinue"],
                       **dict(zip(_PARAM_FIELDS, values, strict=True)))


# ---------------------------------------------------------------- writing


def _number(value: float) -> str:
    return repr(float(value))


def wpl_text(mission: Mission) -> str:
    """The QGC WPL 110 text of ``mission`` (item 0 marked current, as QGC writes home)."""
    lines = [WPL_HEADER]
    for seq, item in enumerate(mission.items):
        values = [str(seq), "1" if seq == 0 else "0", str(item.frame), str(item.command)]
        values += [_number(getattr(item, name)) for name in _PARAM_FIELDS]
        values.append("1" if item.autocontinue else "0")
        lines.append("\t".join(values))
    return "\n".join(lines) + "\n"


def save_wpl(path: str | os.PathLike[str], mission: Mission) -> None:
    """Write ``mission`` as a QGC WPL 110 file, atomically."""
    _write(Path(path), wpl_text(mission))


def plan_document(mission: Mission, origin: GeodeticOrigin = DEFAULT_ORIGIN) -> dict[str, Any]:
    """The QGroundControl ``.plan`` document of ``mission`` (a JSON-ready dict).

    ``plannedHomePosition`` is item 0 (``origin`` for an empty mission), converted to latitude,
    longitude and altitude above mean sea level when it is in a relative or local frame.
    """
    home = mission.home
    if home is None:
        lat, lon, alt = origin.lat_deg, origin.lon_deg, origin.alt_m
    elif home.frame in GLOBAL_FRAMES:
        lat, lon = home.x, home.y
        alt = home.z if home.frame in ABSOLUTE_ALT_FRAMES else origin.alt_m + home.z
    else:
        lat, lon, alt = geodetic(*local_ned_of_item(home, origin), origin)
    items = []
    for seq, item in enumerate(mission.items[1:], start=1):
        params = [None if math.isnan(v) else v
                  for v in (getattr(item, name) for name in _PARAM_FIELDS)]
        items.append({"autoContinue": item.autocontinue, "command": item.command,
                      "doJumpId": seq, "frame": item.frame, "params": params,
                      "type": "SimpleItem"})
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "ukwial",
        "mission": {
            "cruiseSpeed": 1.0,
            "firmwareType": mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
            "hoverSpeed": 0.5,
            "items": items,
            "plannedHomePosition": [lat, lon, alt],
            "vehicleType": mav.MAV_TYPE_SUBMARINE,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def save_plan(path: str | os.PathLike[str], mission: Mission,
              origin: GeodeticOrigin = DEFAULT_ORIGIN) -> None:
    """Write ``mission`` as a QGroundControl ``.plan`` file, atomically (see plan_document)."""
    _write(Path(path), json.dumps(plan_document(mission, origin), indent=4, allow_nan=False)
           + "\n")


def _write(path: Path, text: str) -> None:
    try:
        write_atomically(path, text.encode("utf-8"))
    except OSError as exc:
        raise MissionFileError(f"{path}: cannot write: {exc}") from exc
