"""Vehicle descriptions: thrusters (geometry, limits, curve, ESC wiring), rigid body, hydrodynamics,
and the DVL's and the echo sounder's ranges.

One TOML file per frame lives in ``hal/vehicles/``. Both sides read it: the autopilot builds its
configuration matrix from it, the simulator takes it as truth. Everything is validated on load;
a bad file raises :class:`VehicleDescriptionError` naming the file and the field.

Frames and units: positions are metres in the body frame (x forward, y right, z down; origin at
the centre of gravity), directions are unit vectors in that frame (normalised on load), forces are
newtons, moments newton-metres. Degrees of freedom are ordered as Fossen's τ = [X, Y, Z, K, M, N].

Imports nothing of ours outside ``hal`` (the bottom layer); the ESC command scale, ESC index
and node id ranges are ``hal.dronecan_codec``'s (one source, from the DSDL and the spec).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from hal.dronecan_codec import MAX_ESC_INDEX, MAX_REGULAR_NODE_ID, NODE_ID_MIN, RAW_COMMAND_MAX

DOF_NAMES = ("X", "Y", "Z", "K", "M", "N")
"""Names of the six degrees of freedom, in the order of τ (forces N, moments N·m, body frame)."""


class VehicleDescriptionError(ValueError):
    """A vehicle description file is missing a field, has a bad value or an unknown key."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        super().__init__(f"{source}: {field}: {problem}")
        self.source = source
        self.field = field
        self.problem = problem


@dataclass(frozen=True)
class Thruster:
    """One thruster: where it is, which way it pushes, how hard, and how it is wired.

    The thrust curve is the paper's affine-in-n|n| model: a propeller speed n (rpm) gives
    thrust ``max_forward_n·(n/max_rpm)²`` for n ≥ 0 and ``−max_reverse_n·(n/max_rpm)²`` for
    n < 0; the ESC command is proportional to n, full scale ±8191 at ±max_rpm.
    """

    name: str
    position_m: tuple[float, float, float]
    direction: tuple[float, float, float]
    max_forward_n: float
    max_reverse_n: float
    max_rpm: float
    time_constant_s: float
    max_current_a: float
    esc_index: int
    node_id: int

    @property
    def min_thrust_n(self) -> float:
        """Most negative thrust (N) the thruster gives (full reverse)."""
        return -self.max_reverse_n

    @property
    def max_thrust_n(self) -> float:
        """Largest positive thrust (N) the thruster gives (full forward)."""
        return self.max_forward_n

    def rpm_for_thrust(self, thrust_n: float) -> float:
        """Propeller speed (rpm, signed) that gives ``thrust_n`` (N), clamped to the limits."""
        if thrust_n >= 0.0:
            ratio = min(thrust_n / self.max_forward_n, 1.0)
            return self.max_rpm * math.sqrt(ratio)
        ratio = min(-thrust_n / self.max_reverse_n, 1.0)
        return -self.max_rpm * math.sqrt(ratio)

    def thrust_for_rpm(self, rpm: float) -> float:
        """Thrust (N) at propeller speed ``rpm`` (signed); thrust ∝ n|n|, limited to max_rpm."""
        ratio = max(-1.0, min(rpm / self.max_rpm, 1.0))
        if ratio >= 0.0:
            return self.max_forward_n * ratio * ratio
        return -self.max_reverse_n * ratio * ratio

    def command_for_thrust(self, thrust_n: float) -> int:
        """ESC RawCommand value (−8191…8191) for a thrust demand (N)."""
        return round(RAW_COMMAND_MAX * self.rpm_for_thrust(thrust_n) / self.max_rpm)

    def rpm_for_command(self, command: int) -> float:
        """Propeller speed (rpm, signed) an ESC holds for a RawCommand value."""
        clamped = max(-RAW_COMMAND_MAX, min(int(command), RAW_COMMAND_MAX))
        return self.max_rpm * clamped / RAW_COMMAND_MAX

    def thrust_for_command(self, command: int) -> float:
        """Steady-state thrust (N) for a RawCommand value (inverse of ``command_for_thrust``)."""
        return self.thrust_for_rpm(self.rpm_for_command(command))


@dataclass(frozen=True)
class RigidBody:
    """Inertia and restoring forces of the vehicle (Fossen: M and g(η)).

    ``mass_matrix_diag`` is diag(M) including added mass, [kg, kg, kg, kg·m², kg·m², kg·m²].
    ``net_buoyancy_n`` is B − W (N, positive: the vehicle floats up). ``righting_moment_nm`` is
    the metacentric restoring coefficient (z_G·W − z_B·B, N·m); positive is stable.
    """

    mass_matrix_diag: tuple[float, ...]
    net_buoyancy_n: float
    righting_moment_nm: float


@dataclass(frozen=True)
class Hydrodynamics:
    """Damping and Coriolis coefficients (Fossen: D(ν) and C(ν)), on velocity relative to water.

    D(ν) = diag(linear_damping) + diag(quadratic_damping)·|ν|. C(ν) is the skew-symmetric
    form [[0, −S(a∘ν₁)], [−S(a∘ν₁), −S(b∘ν₂)]] with a = ``coriolis_translational`` (for u, v, w)
    and b = ``coriolis_rotational`` (for p, q, r); Ukwiał's Appendix A gives a = (18.5, 28.0, 26.0),
    b = (1.3, 6.8, 5.9).
    """

    linear_damping: tuple[float, ...]
    quadratic_damping: tuple[float, ...]
    coriolis_translational: tuple[float, float, float]
    coriolis_rotational: tuple[float, float, float]


@dataclass(frozen=True)
class Dvl:
    """The Doppler velocity log's bottom lock: it holds between ``min_altitude_m`` and
    ``max_altitude_m`` above the seabed (m) and is lost when the body rate |ω| passes
    ``max_rate_rad_s`` (rad/s: a steep turn smears the beams' Doppler shift)."""

    min_altitude_m: float
    max_altitude_m: float
    max_rate_rad_s: float


@dataclass(frozen=True)
class Rangefinder:
    """A downward echo sounder (Ping-style, on the body z axis): it measures between
    ``min_distance_m`` and ``max_distance_m`` (m) with a beam ``beam_width_rad`` wide (rad)."""

    min_distance_m: float
    max_distance_m: float
    beam_width_rad: float


@dataclass(frozen=True)
class VehicleDescription:
    """A whole frame: thrusters plus the rigid-body and hydrodynamic data of the hull."""

    name: str
    summary: str
    supply_voltage_v: float
    thrusters: tuple[Thruster, ...]
    rigid_body: RigidBody
    hydrodynamics: Hydrodynamics
    source: str
    supply_resistance_ohm: float = 0.0
    """Resistance of the source, tether or battery leads (Ω): the simulator's bus voltage sags by
    it times the thrusters' total current (optional in the file; 0, an ideal supply, if absent)."""
    dvl: Dvl | None = None
    """The DVL's bottom-lock limits (optional ``[dvl]`` table; None: not described)."""
    rangefinder: Rangefinder | None = None
    """The downward echo sounder (optional ``[rangefinder]`` table; None: the vehicle has none)."""

    @property
    def thrust_limits_n(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-thruster (minimum, maximum) thrust (N) as arrays ordered like ``thrusters``."""
        low = np.array([t.min_thrust_n for t in self.thrusters])
        high = np.array([t.max_thrust_n for t in self.thrusters])
        return low, high

    def configuration_matrix(self) -> np.ndarray:
        """B (6×n): column i is thruster i's unit thrust mapped to τ = [X Y Z K M N] (body frame).

        Column = [d; r × d] with d the unit direction and r the position about the centre of
        gravity, so τ = B f for thrusts f (N).
        """
        columns = []
        for t in self.thrusters:
            d = np.array(t.direction)
            r = np.array(t.position_m)
            columns.append(np.concatenate([d, np.cross(r, d)]))
        return np.array(columns).T


_TOP_KEYS = {"name", "summary", "supply_voltage_v", "supply_resistance_ohm", "rigid_body",
             "hydrodynamics", "thruster_defaults", "thrusters", "dvl", "rangefinder"}
_DVL_KEYS = {"min_altitude_m", "max_altitude_m", "max_rate_deg_s"}
_RANGEFINDER_KEYS = {"min_distance_m", "max_distance_m", "beam_width_deg"}
_THRUSTER_KEYS = {"name", "position_m", "direction", "max_forward_n", "max_reverse_n", "max_rpm",
                  "time_constant_s", "max_current_a", "esc_index", "node_id"}
_RIGID_BODY_KEYS = {"mass_matrix_diag", "net_buoyancy_n", "righting_moment_nm"}
_HYDRO_KEYS = {"linear_damping", "quadratic_damping", "coriolis_translational",
               "coriolis_rotational"}


class _Reader:
    """Validating accessor for one table of a description, naming ``source`` and the field path."""

    def __init__(self, source: str, table: Any, path: str, allowed: set[str]) -> None:
        self.source = source
        self.path = path
        if not isinstance(table, dict):
            raise VehicleDescriptionError(source, path or "(top level)", "must be a table")
        self.table = table
        for key in table:
            if key not in allowed:
                raise VehicleDescriptionError(source, self._name(key), "unknown key")

    def _name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def fail(self, key: str, problem: str) -> VehicleDescriptionError:
        return VehicleDescriptionError(self.source, self._name(key), problem)

    def raw(self, key: str) -> Any:
        if key not in self.table:
            raise self.fail(key, "missing")
        return self.table[key]

    def text(self, key: str) -> str:
        value = self.raw(key)
        if not isinstance(value, str) or not value:
            raise self.fail(key, f"must be a non-empty string, got {value!r}")
        return value

    def number(self, key: str, *, positive: bool = False, non_negative: bool = False) -> float:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {value!r}")
        if positive and value <= 0.0:
            raise self.fail(key, f"must be > 0, got {value!r}")
        if non_negative and value < 0.0:
            raise self.fail(key, f"must be >= 0, got {value!r}")
        return value

    def integer(self, key: str, low: int, high: int) -> int:
        value = self.raw(key)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise self.fail(key, f"must be an integer in {low}..{high}, got {value!r}")
        return value

    def vector(self, key: str, length: int, *, non_negative: bool = False) -> tuple[float, ...]:
        value = self.raw(key)
        if not isinstance(value, list) or len(value) != length:
            raise self.fail(key, f"must be a list of {length} numbers, got {value!r}")
        out = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise self.fail(f"{key}[{i}]", f"must be a number, got {item!r}")
            if not math.isfinite(item):
                raise self.fail(f"{key}[{i}]", f"must be finite, got {item!r}")
            if non_negative and item < 0:
                raise self.fail(f"{key}[{i}]", f"must be >= 0, got {item!r}")
            out.append(float(item))
        return tuple(out)


def _thruster(source: str, table: Any, defaults: dict[str, Any], index: int) -> Thruster:
    path = f"thrusters[{index}]"
    if not isinstance(table, dict):
        raise VehicleDescriptionError(source, path, "must be a table")
    r = _Reader(source, {**defaults, **table}, path, _THRUSTER_KEYS)
    direction = r.vector("direction", 3)
    norm = math.sqrt(sum(c * c for c in direction))
    if norm < 1e-6:
        raise r.fail("direction", "must not be the zero vector")
    position = r.vector("position_m", 3)
    return Thruster(
        name=r.text("name"),
        position_m=(position[0], position[1], position[2]),
        direction=(direction[0] / norm, direction[1] / norm, direction[2] / norm),
        max_forward_n=r.number("max_forward_n", positive=True),
        max_reverse_n=r.number("max_reverse_n", positive=True),
        max_rpm=r.number("max_rpm", positive=True),
        time_constant_s=r.number("time_constant_s", positive=True),
        max_current_a=r.number("max_current_a", positive=True),
        esc_index=r.integer("esc_index", 0, MAX_ESC_INDEX),
        node_id=r.integer("node_id", NODE_ID_MIN, MAX_REGULAR_NODE_ID),
    )


def _span(r: _Reader, low_key: str, high_key: str) -> tuple[float, float]:
    """(low, high) of a sensor's range: low >= 0, high > low."""
    low, high = r.number(low_key, non_negative=True), r.number(high_key, positive=True)
    if high <= low:
        raise r.fail(high_key, f"must be > {low_key} ({low:g}), got {high:g}")
    return low, high


def _dvl(source: str, table: Any) -> Dvl:
    r = _Reader(source, table, "dvl", _DVL_KEYS)
    low, high = _span(r, "min_altitude_m", "max_altitude_m")
    return Dvl(low, high, math.radians(r.number("max_rate_deg_s", positive=True)))


def _rangefinder(source: str, table: Any) -> Rangefinder:
    r = _Reader(source, table, "rangefinder", _RANGEFINDER_KEYS)
    low, high = _span(r, "min_distance_m", "max_distance_m")
    beam = r.number("beam_width_deg", positive=True)
    if beam >= 180.0:
        raise r.fail("beam_width_deg", f"must be < 180, got {beam:g}")
    return Rangefinder(low, high, math.radians(beam))


def parse_vehicle(data: Any, source: str) -> VehicleDescription:
    """Validate a parsed TOML mapping and build a :class:`VehicleDescription`.

    ``source`` names the file in error messages.
    """
    top = _Reader(source, data, "", _TOP_KEYS)
    rb = _Reader(source, top.raw("rigid_body"), "rigid_body", _RIGID_BODY_KEYS)
    mass = rb.vector("mass_matrix_diag", 6)
    if any(m <= 0.0 for m in mass):
        raise rb.fail("mass_matrix_diag", "every entry must be > 0")
    rigid_body = RigidBody(
        mass_matrix_diag=mass,
        net_buoyancy_n=rb.number("net_buoyancy_n"),
        righting_moment_nm=rb.number("righting_moment_nm"),
    )
    hy = _Reader(source, top.raw("hydrodynamics"), "hydrodynamics", _HYDRO_KEYS)
    ct = hy.vector("coriolis_translational", 3)
    cr = hy.vector("coriolis_rotational", 3)
    hydrodynamics = Hydrodynamics(
        linear_damping=hy.vector("linear_damping", 6, non_negative=True),
        quadratic_damping=hy.vector("quadratic_damping", 6, non_negative=True),
        coriolis_translational=(ct[0], ct[1], ct[2]),
        coriolis_rotational=(cr[0], cr[1], cr[2]),
    )
    defaults = top.table.get("thruster_defaults", {})
    if not isinstance(defaults, dict):
        raise top.fail("thruster_defaults", "must be a table")
    for key in defaults:
        if key not in _THRUSTER_KEYS:
            raise VehicleDescriptionError(source, f"thruster_defaults.{key}", "unknown key")
    tables = top.raw("thrusters")
    if not isinstance(tables, list) or not tables:
        raise top.fail("thrusters", "must be a non-empty array of tables")
    thrusters = tuple(_thruster(source, t, defaults, i) for i, t in enumerate(tables))
    for attribute in ("name", "esc_index", "node_id"):
        seen: dict[Any, int] = {}
        for i, t in enumerate(thrusters):
            value = getattr(t, attribute)
            if value in seen:
                raise VehicleDescriptionError(
                    source, f"thrusters[{i}].{attribute}",
                    f"duplicate {value!r} (also thrusters[{seen[value]}])")
            seen[value] = i
    return VehicleDescription(
        name=top.text("name"),
        summary=top.text("summary"),
        supply_voltage_v=top.number("supply_voltage_v", positive=True),
        thrusters=thrusters,
        rigid_body=rigid_body,
        hydrodynamics=hydrodynamics,
        source=source,
        supply_resistance_ohm=(top.number("supply_resistance_ohm", non_negative=True)
                               if "supply_resistance_ohm" in top.table else 0.0),
        dvl=_dvl(source, top.table["dvl"]) if "dvl" in top.table else None,
        rangefinder=(_rangefinder(source, top.table["rangefinder"])
                     if "rangefinder" in top.table else None),
    )


def load_vehicle_file(path: str | Path) -> VehicleDescription:
    """Read and validate a vehicle description TOML file at ``path``."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise VehicleDescriptionError(str(path), "(syntax)", str(exc)) from exc
    except IsADirectoryError:
        raise VehicleDescriptionError(
            str(path), "(file)", "is a folder; expected a vehicle description .toml file or a "
            f"shipped frame ({', '.join(available_vehicles())})") from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise VehicleDescriptionError(
            str(path), "(file)", f"cannot read: {reason}; expected a vehicle description .toml "
            f"file or a shipped frame ({', '.join(available_vehicles())})") from None
    return parse_vehicle(data, str(path))


def available_vehicles() -> list[str]:
    """Names of the frames shipped in ``hal/vehicles/``."""
    folder = resources.files(__package__).joinpath("vehicles")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_vehicle(name_or_path: str | Path) -> VehicleDescription:
    """Load a shipped frame by name (``"ukwial"``, ``"bluerov2_heavy"``) or a file by path."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        return load_vehicle_file(candidate)
    name = str(name_or_path)
    if name not in available_vehicles():
        raise VehicleDescriptionError(
            name, "(name)", f"no such vehicle; shipped frames: {', '.join(available_vehicles())}")
    resource = resources.files(__package__).joinpath("vehicles", f"{name}.toml")
    with resources.as_file(resource) as path:
        return load_vehicle_file(path)
