"""The vehicle's stored mission: one JSON file, written atomically, read whole or not at all.

Format (version 1), readable and versioned::

    {"format": "ukwial-mission", "version": 1,
     "items": [{"command": 16, "frame": 1, "param1": 0.0, "param2": 1.0, "param3": 0.0,
                "param4": null, "x": 10.0, "y": 10.0, "z": 5.0, "autocontinue": true}, ...]}

``null`` stands for NaN (JSON has none). A missing file is the empty mission; a file that is
not this format, or holds an item that :func:`mission.items.validate_mission` refuses, raises
:class:`MissionStoreError` naming the file and the field, never a half mission. :meth:`save`
writes a temporary file beside the target, fsyncs it, renames it over the target and fsyncs the
folder (``hal.atomic_file``), so a kill at any moment leaves the old mission or the new one.

Imports ``hal`` and :mod:`mission.items` only.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import fields
from pathlib import Path
from typing import Any

from hal.atomic_file import write_atomically
from mission.items import (
    ACCEPTED,
    Mission,
    MissionError,
    MissionItem,
    result_name,
    validate_mission,
)

FORMAT_NAME = "ukwial-mission"
FORMAT_VERSION = 1

_FLOAT_FIELDS = ("param1", "param2", "param3", "param4", "x", "y", "z")
_INT_FIELDS = ("command", "frame")
_ITEM_KEYS = frozenset(f.name for f in fields(MissionItem))


class MissionStoreError(MissionError):
    """The stored mission file cannot be read (corrupt, another format) or written."""


def item_to_json(item: MissionItem) -> dict[str, Any]:
    """A JSON-ready dict of one item (NaN → None)."""
    out: dict[str, Any] = {name: int(getattr(item, name)) for name in _INT_FIELDS}
    for name in _FLOAT_FIELDS:
        value = float(getattr(item, name))
        out[name] = None if math.isnan(value) else value
    out["autocontinue"] = bool(item.autocontinue)
    return out


def item_from_json(data: object, where: str) -> MissionItem:
    """The item a dict from :func:`item_to_json` describes; ``where`` prefixes every error."""
    if not isinstance(data, dict):
        raise MissionStoreError(f"{where}: expected an object, got {type(data).__name__}")
    unknown = set(data) - _ITEM_KEYS
    missing = _ITEM_KEYS - set(data)
    if unknown:
        raise MissionStoreError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    if missing:
        raise MissionStoreError(f"{where}: missing field(s) {', '.join(sorted(missing))}")
    values: dict[str, Any] = {}
    for name in _INT_FIELDS:
        v = data[name]
        if isinstance(v, bool) or not isinstance(v, int):
            raise MissionStoreError(f"{where}.{name}: {v!r} is not an integer")
        values[name] = v
    for name in _FLOAT_FIELDS:
        v = data[name]
        if v is None:
            values[name] = math.nan
        elif isinstance(v, bool) or not isinstance(v, int | float):
            raise MissionStoreError(f"{where}.{name}: {v!r} is not a number or null")
        else:
            values[name] = float(v)
    if not isinstance(data["autocontinue"], bool):
        raise MissionStoreError(f"{where}.autocontinue: {data['autocontinue']!r} is not a bool")
    values["autocontinue"] = data["autocontinue"]
    return MissionItem(**values)


class MissionStore:
    """The mission kept at ``path`` across restarts (see the module docstring for the format)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def load(self) -> Mission:
        """The stored mission; the empty mission when the file does not exist.

        Raises :class:`MissionStoreError` (naming the file and field) for anything else wrong.
        """
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return Mission()
        except (OSError, UnicodeDecodeError) as exc:
            raise MissionStoreError(f"{self.path}: cannot read: {exc}") from exc
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise MissionStoreError(f"{self.path}: line {exc.lineno}: not JSON: {exc.msg}") from exc
        if not isinstance(data, dict):
            raise MissionStoreError(f"{self.path}: expected a JSON object")
        if data.get("format") != FORMAT_NAME:
            raise MissionStoreError(
                f"{self.path}: format: {data.get('format')!r}, expected {FORMAT_NAME!r}")
        if data.get("version") != FORMAT_VERSION:
            raise MissionStoreError(
                f"{self.path}: version: {data.get('version')!r}, this build reads "
                f"{FORMAT_VERSION}")
        items = data.get("items")
        if not isinstance(items, list):
            raise MissionStoreError(f"{self.path}: items: expected a list")
        mission = Mission(tuple(item_from_json(entry, f"{self.path}: items[{i}]")
                                for i, entry in enumerate(items)))
        code, reason, index = validate_mission(mission)
        if code != ACCEPTED:
            raise MissionStoreError(f"{self.path}: items[{index}]: {result_name(code)}: {reason}")
        return mission

    def save(self, mission: Mission) -> None:
        """Replace the stored mission with ``mission``, atomically.

        Raises :class:`MissionStoreError` for a mission :func:`validate_mission` refuses (the
        store never holds one) or when the file cannot be written; the old mission then stays.
        """
        code, reason, index = validate_mission(mission)
        if code != ACCEPTED:
            raise MissionStoreError(
                f"{self.path}: refusing to store: item {index}: {result_name(code)}: {reason}")
        document = {"format": FORMAT_NAME, "version": FORMAT_VERSION,
                    "items": [item_to_json(item) for item in mission.items]}
        text = json.dumps(document, indent=1, allow_nan=False) + "\n"
        try:
            write_atomically(self.path, text.encode("utf-8"))
        except OSError as exc:
            raise MissionStoreError(f"{self.path}: cannot write: {exc}") from exc

