"""Simulator scenario files (TOML): start pose, sea current, buoyancy offset, model error,
seabed, faults, sensor faults, sensor settings, seed.

Imports ``sim_bridge`` model modules only; never ``autopilot``. Every key is checked: an unknown
key or a bad value raises :class:`SimulatorScenarioError` naming the file and the key. Example::

    seed = 7
    duration_s = 600.0
    damping_scale = 1.1      # the plant's damping × this (default 1): a mis-calibrated model
    model_error = 0.2        # mass, added mass × 1.2 and damping × 0.8 (default 0): see
                             # sim_bridge.plant.PlantParameters.with_model_error

    [start]                  # NED metres, heading in degrees from north
    x_m = 10.0
    y_m = 10.0
    z_m = 5.0
    heading_deg = 0.0

    [[current]]              # piecewise constant; flows toward direction_deg
    speed_m_s = 0.3
    direction_deg = 135.0
    start_s = 0.0

    [[buoyancy]]             # SIM_BUOYANCY: N up beyond the description's (steps)
    offset_n = -10.0
    start_s = 0.0

    [[fault]]                # thruster numbered from 1, as the paper's "thruster 3"
    thruster = 3
    mode = "dead"            # ok dead esc_offline telemetry_lost stalled propeller_lost
    at_s = 120.0             # degraded (with factor = 0..1) stuck
    # factor = 0.5

    sensor_faults = ["dvl:lost@300-360", "usbl:outage@20"]   # sim_bridge.sensor_faults'
                             # text form; --sensor-fault adds to these

    [seabed]                 # sim_bridge.seabed: depth_m alone is flat; with grade and
    depth_m = 12.0           # toward_deg a slope (m per m, deepening toward that heading);
    grade = 0.05             # or file = "bed.csv" (a depth grid, relative to this file)
    toward_deg = 0.0

    [sensors]                # any field of sim_bridge.sensors.SensorConfig
    usbl_noise_m = 0.5
    leak_at_s = 300.0

Shipped scenarios live in ``sim_bridge/scenarios/`` (the paper's section 5 with all thrusters,
with thruster 3 failed, and with thruster 3 failing midway); :func:`load_scenario` takes their
name or any path.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from sim_bridge.buoyancy import BuoyancyError, BuoyancyStep
from sim_bridge.current import CurrentError, CurrentSegment
from sim_bridge.faults import Fault, FaultError, parse_fault
from sim_bridge.seabed import FlatSeabed, GridSeabed, Seabed, SeabedError, SlopedSeabed
from sim_bridge.sensor_faults import SensorFault, SensorFaultError, parse_sensor_fault
from sim_bridge.sensors import SensorConfig


class SimulatorScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class Scenario:
    """What a scenario file says; absent parts are None or empty."""

    seed: int | None = None
    duration_s: float | None = None
    eta0: tuple[float, ...] | None = None
    current: tuple[CurrentSegment, ...] = ()
    faults: tuple[Fault, ...] = ()
    sensor_overrides: dict[str, Any] = field(default_factory=dict)
    damping_scale: float | None = None
    buoyancy: tuple[BuoyancyStep, ...] = ()
    model_error: float | None = None
    seabed: Seabed | None = None
    sensor_faults: tuple[SensorFault, ...] = ()

    def sensors(self, base: SensorConfig | None = None) -> SensorConfig:
        """``base`` (default settings) with this scenario's ``[sensors]`` values."""
        return dataclasses.replace(base or SensorConfig(), **self.sensor_overrides)


_TOP = {"seed", "duration_s", "start", "current", "fault", "sensors", "damping_scale",
        "buoyancy", "model_error", "seabed", "sensor_faults"}
T = TypeVar("T")

_BUOYANCY = {"offset_n", "start_s"}
_START = {"x_m", "y_m", "z_m", "heading_deg"}
_SEABED = {"depth_m", "grade", "toward_deg", "file"}
_CURRENT = {"speed_m_s", "direction_deg", "start_s"}
_FAULT = {"thruster", "mode", "at_s", "factor"}
_SENSOR_FIELDS = {f.name: f for f in dataclasses.fields(SensorConfig)}


def _number(source: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise SimulatorScenarioError(f"{source}: {key}: must be a number, got {value!r}")
    return float(value)


def _table(source: str, key: str, value: Any, allowed: set[str]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise SimulatorScenarioError(f"{source}: {key}: must be a table")
    for name in value:
        if name not in allowed:
            raise SimulatorScenarioError(f"{source}: {key}.{name}: unknown key; known: "
                                         f"{', '.join(sorted(allowed))}")
    return value


def _seabed(source: str, value: Any) -> Seabed:
    """The ``[seabed]`` table: ``file`` (relative to the scenario's folder), or ``depth_m`` with
    ``grade`` and ``toward_deg`` for a slope."""
    table = _table(source, "seabed", value, _SEABED)
    try:
        if "file" in table:
            if set(table) != {"file"} or not isinstance(table["file"], str):
                raise SimulatorScenarioError(f"{source}: seabed.file: must be a path (text), "
                                             f"alone in the table")
            return GridSeabed.from_csv(Path(source).parent / table["file"])
        depth = _number(source, "seabed.depth_m", table.get("depth_m"))
        if "grade" not in table and "toward_deg" not in table:
            return FlatSeabed(depth)
        return SlopedSeabed(depth, _number(source, "seabed.grade", table.get("grade", 0.0)),
                            _number(source, "seabed.toward_deg", table.get("toward_deg", 0.0)))
    except SeabedError as exc:
        raise SimulatorScenarioError(f"{source}: seabed: {exc}") from exc


def parse_scenario(data: dict[str, Any], source: str, thruster_count: int) -> Scenario:
    """Validate a parsed TOML mapping; ``thruster_count`` bounds the fault thruster numbers."""
    _table(source, "(top level)", data, _TOP)
    seed = data.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise SimulatorScenarioError(f"{source}: seed: must be an integer >= 0, got {seed!r}")
    duration = data.get("duration_s")
    if duration is not None:
        duration = _number(source, "duration_s", duration)
        if duration <= 0.0:
            raise SimulatorScenarioError(f"{source}: duration_s: must be > 0, got {duration}")
    damping = data.get("damping_scale")
    if damping is not None:
        damping = _number(source, "damping_scale", damping)
        if not (math.isfinite(damping) and damping > 0.0):
            raise SimulatorScenarioError(f"{source}: damping_scale: must be a finite number > 0, "
                                         f"got {damping}")
    model_error = data.get("model_error")
    if model_error is not None:
        model_error = _number(source, "model_error", model_error)
        if not -1.0 < model_error < 1.0:
            raise SimulatorScenarioError(f"{source}: model_error: must be in (-1, 1), got "
                                         f"{model_error}")
    eta0 = None
    if "start" in data:
        start = _table(source, "start", data["start"], _START)
        x, y, z, heading = (_number(source, f"start.{k}", start.get(k, 0.0))
                            for k in ("x_m", "y_m", "z_m", "heading_deg"))
        eta0 = (x, y, z, 0.0, 0.0, math.radians(heading))
    segments = _steps(source, data, "current", _CURRENT, CurrentError,
                      lambda number: CurrentSegment(number("start_s", 0.0), number("speed_m_s"),
                                                    number("direction_deg")))
    buoyancy = _steps(source, data, "buoyancy", _BUOYANCY, BuoyancyError,
                      lambda number: BuoyancyStep(number("start_s", 0.0), number("offset_n")))
    faults = []
    for i, entry in enumerate(_list(source, "fault", data.get("fault", []))):
        entry = _table(source, f"fault[{i}]", entry, _FAULT)
        text = f"{entry.get('thruster')}:{entry.get('mode')}"
        if "factor" in entry:
            text += f"={_number(source, f'fault[{i}].factor', entry['factor'])}"
        text += f"@{_number(source, f'fault[{i}].at_s', entry.get('at_s', 0.0))}"
        try:
            faults.append(parse_fault(text, thruster_count))
        except FaultError as exc:
            raise SimulatorScenarioError(f"{source}: fault[{i}]: {exc}") from exc
    overrides = dict(_table(source, "sensors", data.get("sensors", {}), set(_SENSOR_FIELDS)))
    for key, value in overrides.items():
        if isinstance(_SENSOR_FIELDS[key].default, tuple):
            if not isinstance(value, list) or len(value) != 3:
                raise SimulatorScenarioError(
                    f"{source}: sensors.{key}: must be a list of 3 numbers")
            overrides[key] = tuple(_number(source, f"sensors.{key}", v) for v in value)
        elif key.startswith("gps_start"):
            overrides[key] = int(_number(source, f"sensors.{key}", value))
        else:
            overrides[key] = _number(source, f"sensors.{key}", value)
    try:
        SensorConfig(**overrides)
    except (TypeError, ValueError) as exc:
        raise SimulatorScenarioError(f"{source}: sensors: {exc}") from exc
    return Scenario(seed, duration, eta0, tuple(segments), tuple(faults), overrides, damping,
                    tuple(sorted(buoyancy, key=lambda b: b.start_s)), model_error,
                    _seabed(source, data["seabed"]) if "seabed" in data else None,
                    _sensor_faults(source, data.get("sensor_faults", [])))


def _sensor_faults(source: str, value: Any) -> tuple[SensorFault, ...]:
    """``sensor_faults``: a list of texts in :mod:`sim_bridge.sensor_faults`' form."""
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise SimulatorScenarioError(f"{source}: sensor_faults: must be a list of texts such as "
                                     f"\"dvl:lost@300-360\"")
    try:
        return tuple(parse_sensor_fault(text) for text in value)
    except SensorFaultError as exc:
        raise SimulatorScenarioError(f"{source}: sensor_faults: {exc}") from exc


def _steps(source: str, data: dict[str, Any], key: str, allowed: set[str],
           error: type[ValueError], build: Callable[[Callable[..., float]], T]) -> list[T]:
    """The array of tables ``key`` (``[[current]]``, ``[[buoyancy]]``), each built by ``build``
    from its numbers (``number(name, default)``); a bad entry is a SimulatorScenarioError naming
    it."""
    out = []
    for i, entry in enumerate(_list(source, key, data.get(key, []))):
        table = _table(source, f"{key}[{i}]", entry, allowed)

        def number(name: str, default: float | None = None,
                   i: int = i, table: dict[str, Any] = table) -> float:
            return _number(source, f"{key}[{i}].{name}", table.get(name, default))

        try:
            out.append(build(number))
        except error as exc:
            raise SimulatorScenarioError(f"{source}: {key}[{i}]: {exc}") from exc
    return out


def _list(source: str, key: str, value: Any) -> list[Any]:
    if not isinstance(value, list):
        raise SimulatorScenarioError(f"{source}: {key}: must be an array of tables ([[{key}]])")
    return value


def available_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``sim_bridge/scenarios/``."""
    folder = resources.files(__package__).joinpath("scenarios")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path, thruster_count: int) -> Scenario:
    """Read and validate a shipped scenario by name or the scenario file at a path."""
    path = Path(name_or_path)
    shipped = available_scenarios()
    if not path.exists():
        if str(name_or_path) in shipped:
            path = Path(str(resources.files(__package__).joinpath("scenarios",
                                                                  f"{name_or_path}.toml")))
        elif path.suffix != ".toml":
            raise SimulatorScenarioError(f"{name_or_path}: no such scenario; shipped scenarios: "
                                         f"{', '.join(shipped)} (or a path to a .toml file)")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except IsADirectoryError:
        raise SimulatorScenarioError(f"{path}: is a folder; expected a scenario .toml file or a "
                                     f"shipped scenario ({', '.join(shipped)})") from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise SimulatorScenarioError(f"{path}: cannot read: {reason}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SimulatorScenarioError(f"{path}: TOML syntax: {exc}") from exc
    return parse_scenario(data, str(path), thruster_count)
