"""Scenario files of the mission tools: a vehicle, a mission, the sea and the faults of one run.

Imports the standard library and ``hal.mavlink`` (ArduSub's mode table) only. A scenario
(``mission/tools/scenarios/NAME.toml``, or any path) names

============== ===================================================================================
description    one line for tables and plots
vehicle        a shipped frame (``ukwial``) or a path to a vehicle description
mission        a shipped mission file (``mission/missions/``) or a path (WPL 110 or ``.plan``);
               not with ``[pilot]``
seed           the simulator's noise seed (``--seed`` overrides)
timeout_s      simulated seconds after which an unfinished mission counts as not complete
thrust_limit_n optional: every thruster's limit (N, both ways) for both the simulator and the
               autopilot, instead of the description's (the ±75 N runs)
loop_rate_hz   optional: the lockstep loop rate (default 400)
[params]       optional: autopilot parameters for the run (``WPNAV_SPEED = 50``)
[pilot]        optional, instead of a mission: a pilot's run: ``mode`` (an ArduSub mode name,
               e.g. ``SURFTRAK``) entered once the estimate is healthy, then armed with the
               sticks held at ``sticks`` (MANUAL_CONTROL x, y, z, r; 500 z neutral) for
               ``duration_s`` simulated seconds; scored after ``settle_s`` (default 5)
[simulator]    the simulator's scenario (start, current, faults, sensor_faults, sensors, seabed):
               see ``python -m sim_bridge --help`` and ``sim_bridge/scenario.py``; passed through
============== ===================================================================================

Errors name the file and the field, as every file reader of ours does.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from hal.mavlink import ARDUSUB_MODE_NUMBERS

SHIPPED = resources.files("mission.tools") / "scenarios"
_KEYS = {"description", "vehicle", "mission", "seed", "timeout_s", "thrust_limit_n",
         "loop_rate_hz", "params", "simulator", "pilot"}
_PILOT_KEYS = {"mode", "sticks", "duration_s", "settle_s"}


FAULT_MODES = ("dead", "esc_offline", "telemetry_lost", "stalled", "propeller_lost",
               "degraded=0.5", "stuck")
"""The simulator's fault modes (``python -m sim_bridge --help``)."""

PARTIAL_FAULTS = ("degraded=0.7", "degraded=0.5", "degraded=0.2")
"""The partial faults a campaign runs on each horizontal thruster (thrust × F, telemetry
normal: found only by the effectiveness estimate)."""

CAMPAIGN_MODES = FAULT_MODES + tuple(m for m in PARTIAL_FAULTS if m not in FAULT_MODES)
"""Every single-thruster fault a campaign knows: the modes on every thruster, the partial faults
not among them on the horizontal thrusters only."""

CAMPAIGN_BASES = ("garus-thruster3-fails", "bluerov2-thruster1-fails")
"""The base scenario of each shipped frame a campaign runs on: the paper's track, its current,
the time of its fault."""


class RunScenarioError(ValueError):
    """A scenario that cannot be read or has a field without meaning; the message names both."""


@dataclass(frozen=True)
class PilotRun:
    """A run flown by a pilot instead of a mission: the mode, the sticks held (MANUAL_CONTROL
    x, y, z, r), how long (simulated s) and from when after arming it is scored (s)."""

    mode: str
    sticks: tuple[int, int, int, int]
    duration_s: float
    settle_s: float = 5.0


@dataclass(frozen=True)
class RunScenario:
    """One run's scenario (see the module doc for the fields)."""

    name: str
    description: str
    vehicle: str
    mission: str
    seed: int
    timeout_s: float
    thrust_limit_n: float | None = None
    loop_rate_hz: float = 400.0
    params: dict[str, float] = field(default_factory=dict)
    simulator: dict[str, Any] = field(default_factory=dict)
    pilot: PilotRun | None = None

    def faults(self) -> list[dict[str, Any]]:
        """The simulator faults of the scenario (``thruster``, ``mode``, ``at_s``)."""
        return list(self.simulator.get("fault", []))


def available_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.name.removesuffix(".toml") for p in SHIPPED.iterdir()
                  if p.name.endswith(".toml"))


def _number(source: str, key: str, value: Any, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RunScenarioError(f"{source}: {key}: must be a number, got {value!r}")
    if positive and value <= 0:
        raise RunScenarioError(f"{source}: {key}: must be > 0, got {value!r}")
    return float(value)


def parse_scenario(data: dict[str, Any], name: str, source: str) -> RunScenario:
    """A :class:`RunScenario` from parsed TOML ``data`` (``source`` names it in errors)."""
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise RunScenarioError(f"{source}: unknown field(s) {', '.join(unknown)} "
                               f"(allowed: {', '.join(sorted(_KEYS))})")
    pilot = _pilot(source, data["pilot"]) if "pilot" in data else None
    if pilot is not None and "mission" in data:
        raise RunScenarioError(f"{source}: mission: a [pilot] run flies no mission")
    for key in ("vehicle",) if pilot is not None else ("vehicle", "mission"):
        if not isinstance(data.get(key), str) or not data[key]:
            raise RunScenarioError(f"{source}: {key}: must name a {key} (a text), got "
                                   f"{data.get(key)!r}")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise RunScenarioError(f"{source}: seed: must be an integer ≥ 0, got {seed!r}")
    limit = data.get("thrust_limit_n")
    params = data.get("params", {})
    if not isinstance(params, dict):
        raise RunScenarioError(f"{source}: params: must be a table of NAME = value")
    simulator = data.get("simulator", {})
    if not isinstance(simulator, dict):
        raise RunScenarioError(f"{source}: simulator: must be a table")
    return RunScenario(
        name=name,
        description=str(data.get("description", name)),
        vehicle=data["vehicle"],
        mission=data.get("mission", ""),
        seed=seed,
        timeout_s=_number(source, "timeout_s", data.get("timeout_s", 1800.0)),
        thrust_limit_n=None if limit is None else _number(source, "thrust_limit_n", limit),
        loop_rate_hz=_number(source, "loop_rate_hz", data.get("loop_rate_hz", 400.0)),
        params={str(k): _number(source, f"params.{k}", v, positive=False)
                for k, v in params.items()},
        simulator=simulator,
        pilot=pilot,
    )


def _pilot(source: str, table: Any) -> PilotRun:
    """The ``[pilot]`` table (see the module doc)."""
    if not isinstance(table, dict) or set(table) - _PILOT_KEYS:
        raise RunScenarioError(f"{source}: pilot: must be a table of "
                               f"{', '.join(sorted(_PILOT_KEYS))}")
    mode, sticks = table.get("mode"), table.get("sticks")
    if not isinstance(mode, str) or mode.upper() not in ARDUSUB_MODE_NUMBERS:
        raise RunScenarioError(f"{source}: pilot.mode: must name an ArduSub mode "
                               f"({', '.join(sorted(ARDUSUB_MODE_NUMBERS))}), got {mode!r}")
    if (not isinstance(sticks, list) or len(sticks) != 4
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in sticks)
            or not all(-1000 <= v <= 1000 for v in sticks) or not 0 <= sticks[2] <= 1000):
        raise RunScenarioError(f"{source}: pilot.sticks: must be MANUAL_CONTROL [x, y, z, r] "
                               f"(x, y, r -1000..1000, z 0..1000), got {sticks!r}")
    return PilotRun(mode.upper(), (sticks[0], sticks[1], sticks[2], sticks[3]),
                    _number(source, "pilot.duration_s", table.get("duration_s")),
                    _number(source, "pilot.settle_s", table.get("settle_s", 5.0), positive=False))


def load_scenario(name_or_path: str | Path) -> RunScenario:
    """A shipped scenario by name, or a scenario file by path; :class:`RunScenarioError` if not."""
    text_name = str(name_or_path)
    path = Path(text_name)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise RunScenarioError(f"scenario {text_name!r}: no such file")
        source, name, raw = str(path), path.stem, path.read_bytes()
    else:
        shipped = SHIPPED / f"{text_name}.toml"
        if not shipped.is_file():
            raise RunScenarioError(f"unknown scenario {text_name!r}; shipped: "
                                   f"{', '.join(available_scenarios())} (or give a .toml path)")
        source, name, raw = f"{text_name}.toml", text_name, shipped.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RunScenarioError(f"{source}: not valid TOML: {exc}") from None
    return parse_scenario(data, name, source)
