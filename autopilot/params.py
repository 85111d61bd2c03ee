"""The parameter registry: one typed table of every tunable, persisted atomically.

Imports ``hal.atomic_file`` only (the vehicle process builds the registry and gives each module
the values it declared). Never imports ``sim_bridge``.

Every module with tunables declares them as a module-level ``PARAMETERS: tuple[ParamDef, ...]``
and builds its typed config with ``XConfig.from_params(values)``. The vehicle process collects
those tuples into one :class:`ParamRegistry`; the MAVLink layer serves it over PARAM_* (the
index of a parameter is its place in :meth:`ParamRegistry.names`, sorted by name as ArduPilot
lists them).

Names follow ArduSub where ArduSub has the parameter (``FS_GCS_ENABLE``, ``WPNAV_SPEED``,
``JS_GAIN_DEFAULT``, …): at most 16 characters (MAVLink's ``param_id``), upper case, digits and
``_``. A parameter is an integer (MAV_PARAM_TYPE_INT32) or a real (REAL32) with a range.

Persistence: the file holds one ``NAME VALUE`` line per parameter whose value differs from its
default (the format of MAVProxy's ``param save`` and Mission Planner's ``.parm``; ``#`` starts a
comment). Only changed values are stored, as ArduPilot stores only what was set, so a better
default in a new release reaches everyone who never changed it. Each change rewrites the whole
file atomically (temporary file in the same folder, fsync, rename, fsync of the folder): a kill
at any moment leaves the old file or the new one, never half of one.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from hal.atomic_file import write_atomically

log = logging.getLogger("autopilot.params")

NAME_MAX_CHARS = 16
"""MAVLink's ``param_id`` is 16 characters."""

_NAME_RE = re.compile(r"^[A-Z][A-Z0-9_]*$")


class ParamError(ValueError):
    """A parameter name, value or file the registry refuses (the message says why)."""


@dataclass(frozen=True)
class ParamDef:
    """One parameter: name (≤ 16 chars), default and range (in ``units``), and its type."""

    name: str
    default: float
    minimum: float
    maximum: float
    units: str = ""
    description: str = ""
    integer: bool = False

    def __post_init__(self) -> None:
        if len(self.name) > NAME_MAX_CHARS or not _NAME_RE.match(self.name):
            raise ParamError(f"parameter name {self.name!r}: must be 1..{NAME_MAX_CHARS} "
                             "characters of A-Z, 0-9 and _, starting with a letter")
        for field in ("default", "minimum", "maximum"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ParamError(f"{self.name}.{field}: must be a finite number, got {value!r}")
        if not self.minimum <= self.default <= self.maximum:
            raise ParamError(f"{self.name}: default {self.default} is outside "
                             f"{self.minimum}..{self.maximum}")
        if self.integer and any(float(getattr(self, f)) != int(getattr(self, f))
                                for f in ("default", "minimum", "maximum")):
            raise ParamError(f"{self.name}: an integer parameter needs integer default and range")

    def check(self, value: object) -> float:
        """``value`` as this parameter stores it (float), or :class:`ParamError` saying why not."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(f"{self.name}: value {value!r} is not a number")
        number = float(value)
        if not math.isfinite(number):
            raise ParamError(f"{self.name}: value {value!r} is not finite")
        if self.integer and number != int(number):
            raise ParamError(f"{self.name}: value {value!r} is not an integer")
        if not self.minimum <= number <= self.maximum:
            raise ParamError(f"{self.name}: value {_text(number)} is outside "
                             f"{_text(self.minimum)}..{_text(self.maximum)}"
                             f"{' ' + self.units if self.units else ''}")
        return number


def _text(value: float) -> str:
    """A value as the file and messages show it (integers without a decimal point)."""
    return str(int(value)) if value == int(value) and abs(value) < 1e15 else repr(value)


Listener = Callable[[str, float], None]
"""Called with (name, new value) after a change has been stored."""


class ParamRegistry(Mapping[str, float]):
    """Every parameter of the vehicle: definitions, current values, and the file they live in.

    A read-only mapping name → value (so ``XConfig.from_params(registry)`` works directly);
    change values with :meth:`set`. ``path`` is the parameter file (None: in memory only). It is
    read by :meth:`load` (the vehicle process calls it once at start) and rewritten atomically
    after every accepted change.
    """

    def __init__(self, definitions: Iterable[ParamDef], path: str | Path | None = None) -> None:
        defs: dict[str, ParamDef] = {}
        for d in definitions:
            if d.name in defs and defs[d.name] != d:
                raise ParamError(f"parameter {d.name} declared twice with different definitions")
            defs[d.name] = d
        self._defs = dict(sorted(defs.items()))
        self._values = {name: float(d.default) for name, d in self._defs.items()}
        self._names = tuple(self._defs)
        self._index = {name: i for i, name in enumerate(self._names)}
        self.path = Path(path) if path is not None else None
        self._listeners: list[Listener] = []

    # --- Mapping
    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    # --- definitions
    def names(self) -> tuple[str, ...]:
        """All names, sorted; a name's position is its PARAM_VALUE ``param_index``."""
        return self._names

    def index(self, name: str) -> int:
        """The ``param_index`` of ``name`` (:class:`ParamError` for an unknown name)."""
        self.definition(name)
        return self._index[name]

    def definition(self, name: str) -> ParamDef:
        """The definition of ``name``; :class:`ParamError` for an unknown name."""
        try:
            return self._defs[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def on_change(self, listener: Listener) -> None:
        """Call ``listener(name, value)`` after every accepted change."""
        self._listeners.append(listener)

    # --- changes
    def set(self, name: str, value: object) -> float:
        """Set ``name`` to ``value`` and store the file; returns the value stored.

        An unknown name, a non-number, a non-integer for an integer parameter or a value out of
        range raises :class:`ParamError` with the reason and changes nothing. If the file cannot
        be written the value is not changed either (the error is raised as ``OSError``).
        """
        number = self.definition(name).check(value)
        if self._values[name] == number:
            return number
        old = self._values[name]
        self._values[name] = number
        try:
            self.save()
        except OSError:
            self._values[name] = old
            raise
        for listener in self._listeners:
            listener(name, number)
        return number

    def reset(self, name: str) -> float:
        """Set ``name`` back to its default (stored)."""
        return self.set(name, self.definition(name).default)

    def changed(self) -> dict[str, float]:
        """The values that differ from their defaults (what the file holds)."""
        return {n: v for n, v in self._values.items() if v != self._defs[n].default}

    # --- file
    def load(self) -> list[str]:
        """Read the parameter file (a missing file is an empty one); returns its problems.

        Each line that names an unknown parameter or holds a value the definition refuses is
        skipped (that parameter keeps its default) and reported in the returned list, one
        message per line, so a file from another version never stops the vehicle starting.
        """
        if self.path is None or not self.path.exists():
            return []
        problems: list[str] = []
        text = self.path.read_text(encoding="utf-8")
        for number, raw in enumerate(text.splitlines(), start=1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            fields = line.replace(",", " ").split()
            where = f"{self.path}:{number}"
            if len(fields) != 2:
                problems.append(f"{where}: expected 'NAME VALUE', got {raw.strip()!r}")
                continue
            name, value_text = fields
            try:
                value = float(value_text)
                self._values[name] = self.definition(name).check(value)
            except ValueError as exc:
                problems.append(f"{where}: {exc}")
        for problem in problems:
            log.warning("parameter file: %s", problem)
        return problems

    def save(self) -> None:
        """Write the changed values to the file atomically (:mod:`hal.atomic_file`)."""
        if self.path is None:
            return
        lines = ["# Ukwiał autopilot parameters: NAME VALUE, values that differ from defaults"]
        lines += [f"{name} {_text(value)}" for name, value in self.changed().items()]
        write_atomically(self.path, ("\n".join(lines) + "\n").encode("utf-8"))


def values_for(definitions: Iterable[ParamDef], values: Mapping[str, float]) -> dict[str, float]:
    """The value of each parameter in ``definitions``: from ``values``, else its default."""
    return {d.name: float(values.get(d.name, d.default)) for d in definitions}
