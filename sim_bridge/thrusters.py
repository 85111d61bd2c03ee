"""Simulated thrusters: propeller speed, thrust, τ = B f, and a motor model for ESC telemetry.

Imports ``hal`` (the shared description, the ``EscStatus`` record, Periodic),
``sim_bridge.faults`` and ``sim_bridge.sensors`` (the ``BatterySample`` record); never
``autopilot``.

Per thruster i, each physics step of dt:

- the ESC holds the propeller speed n (rpm) a RawCommand asks for (``Thruster.rpm_for_command``);
  n follows it with first-order dynamics, n ← n + (n_cmd − n)(1 − e^(−dt/T)), T = the
  description's ``time_constant_s`` (exact for a command held over the step);
- thrust f = ``Thruster.thrust_for_rpm(n)`` (∝ n|n|, limited to ±max thrust), held over the
  next plant step;
- τ = B f with B the description's ``configuration_matrix()`` (body frame, N and N·m).

Motor model (our assumptions; the paper has none), updated every ``MotorModel.update_period_s``
(50 Hz, the ESC Status rate; it only feeds telemetry and the supply sag):

- propeller shaft power ∝ |n|³, so I = I_idle + (I_max − I_idle)(|n|/n_max)³ (V_nom/V_bus),
  I_max the description's ``max_current_a``;
- the supply sags as V_bus = V_supply − R_supply ΣI; with a battery of finite capacity its
  open-circuit voltage V_supply falls linearly with the charge used, to
  ``empty_voltage_fraction`` of the nominal voltage when empty (a tether supply: constant);
- the winding temperature is a first-order thermal state, T → T_water + ΔT_full (I/I_max)²
  with time constant τ_th.

Fault signatures (see ``sim_bridge.faults.FaultMode``):

=============== ============ ============ ========================= ==========================
mode            thrust       rpm reported current                   other
=============== ============ ============ ========================= ==========================
dead            0            0            idle (ESC electronics)    error_count rises (desync)
esc_offline     0            —            —                         node offline, no frames
telemetry_lost  as commanded —            —                         NodeStatus on, Status off
stalled         0            0            stall: ∝ command, > I_max error_count rises, heats up
propeller_lost  0            × 1.3 (high) no-load (≈ 5 % of load)   spins up fast (no prop)
degraded        × factor     as commanded as healthy
stuck           as held      as held      as held                   ignores new commands
=============== ============ ============ ========================= ==========================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from hal.dronecan_codec import RAW_COMMAND_MAX, EscStatus
from hal.frames import KELVIN_OFFSET, WATER_TEMPERATURE_C
from hal.timing import Periodic
from hal.vehicle import VehicleDescription
from sim_bridge.faults import FaultMode
from sim_bridge.sensors import BatterySample


@dataclass(frozen=True)
class MotorModel:
    """Electrical and thermal constants shared by all thrusters of a vehicle (our assumptions)."""

    idle_current_a: float = 0.15
    """ESC electronics and magnetising current with the motor enabled (A)."""
    no_load_fraction: float = 0.05
    """Load current without a propeller, as a fraction of the propeller load at the same rpm."""
    stall_current_factor: float = 1.5
    """Current of a jammed rotor at full command, as a multiple of ``max_current_a``."""
    supply_resistance_ohm: float | None = None
    """Source and tether resistance that makes the bus voltage sag with the total current (Ω);
    None: the vehicle description's ``supply_resistance_ohm``."""
    full_load_temperature_rise_k: float = 40.0
    """Steady winding temperature rise above the water at ``max_current_a`` (K)."""
    thermal_time_constant_s: float = 120.0
    """Time constant of the winding temperature (s)."""
    water_temperature_c: float = WATER_TEMPERATURE_C
    """Water temperature, the thermal state's ambient (°C; the sensors' default too)."""
    propeller_lost_speedup: float = 4.0
    """Speed-up of the rpm response without a propeller (its inertia gone)."""
    no_load_overspeed: float = 1.3
    """Without a propeller the motor runs this much faster at the same RawCommand (a raw
    command is a throttle, not an rpm demand; the load that held the speed down is gone)."""
    desync_error_interval_s: float = 0.1
    """While a dead or stalled motor is commanded to turn, one ESC error per this interval (s)."""
    update_period_s: float = 0.02
    """Period of the electrical and thermal update (s)."""
    battery_capacity_mah: float = math.inf
    """Charge of the supply's battery (mAh); inf: a tether supply that never runs down."""
    empty_voltage_fraction: float = 0.8
    """Open-circuit voltage of an empty battery as a fraction of the full (nominal) voltage."""

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if value is None and name == "supply_resistance_ohm":
                continue
            finite = math.isfinite(value) or name == "battery_capacity_mah"
            if not (finite and value >= 0.0):
                raise ValueError(f"MotorModel.{name} must be a finite number >= 0, got {value}")
        if (self.thermal_time_constant_s <= 0.0 or self.update_period_s <= 0.0
                or self.battery_capacity_mah <= 0.0):
            raise ValueError("MotorModel time constants and battery capacity must be > 0")


_MOTOR_STOPPED = (FaultMode.DEAD, FaultMode.ESC_OFFLINE, FaultMode.STALLED)


class ThrusterBank:
    """All thrusters of a vehicle: commands in, τ out, per-ESC telemetry on request.

    Lists are ordered like ``vehicle.thrusters``: ``rpm`` (propeller speed, signed),
    ``thrust_n``, ``command`` (the command in effect, after a stuck ESC), ``current_a``,
    ``temperature_k``, ``error_count``; ``bus_voltage_v`` is the supply after its sag,
    ``supply_voltage_v`` before it, ``consumed_mah`` the charge used; ``B`` is the
    configuration matrix (6×n) that maps the thrusts into τ.
    """

    def __init__(self, vehicle: VehicleDescription, motor: MotorModel | None = None) -> None:
        self.vehicle = vehicle
        self.motor = motor or MotorModel()
        resistance = self.motor.supply_resistance_ohm
        self._supply_resistance_ohm = (vehicle.supply_resistance_ohm if resistance is None
                                       else resistance)
        self.thrusters = vehicle.thrusters
        n = len(self.thrusters)
        B = vehicle.configuration_matrix()
        self.B = B
        columns = [tuple((dof, float(B[dof, i])) for dof in range(6) if B[dof, i] != 0.0)
                   for i in range(n)]
        self._curve = [(t.max_rpm, t.max_forward_n, t.max_reverse_n, columns[i])
                       for i, t in enumerate(self.thrusters)]
        self.rpm = [0.0] * n
        self.thrust_n = [0.0] * n
        self.command = [0] * n
        self._stuck_command: list[int | None] = [None] * n
        self._holding = False
        water_k = self.motor.water_temperature_c + KELVIN_OFFSET
        self.current_a = [0.0] * n
        self.temperature_k = [water_k] * n
        self.error_count = [0] * n
        self._desync_s = [0.0] * n
        self.bus_voltage_v = vehicle.supply_voltage_v
        self.supply_voltage_v = vehicle.supply_voltage_v
        self.consumed_mah = 0.0
        self._plans: dict[float, list[tuple[float, float, float]]] = {}
        self._motor_tick = Periodic(1.0 / self.motor.update_period_s, self.motor.update_period_s)
        self._last_update_s = 0.0

    def _healthy_plan(self, dt_s: float) -> list[tuple[float, float, float]]:
        """Per thruster (rpm per command count, first-order gain over ``dt_s``, thrust factor)
        of a healthy thruster; cached per step length."""
        plan = self._plans.get(dt_s)
        if plan is None:
            plan = [(t.max_rpm / RAW_COMMAND_MAX, 1.0 - math.exp(-dt_s / t.time_constant_s), 1.0)
                    for t in self.thrusters]
            self._plans[dt_s] = plan
        return plan

    def _fault_plan(self, commands: Sequence[int], modes: Sequence[FaultMode],
                    factors: Sequence[float], dt_s: float,
                    ) -> tuple[list[int], list[tuple[float, float, float]]]:
        """The commands the ESCs act on and their plan (as :meth:`_healthy_plan`) under faults:
        a stuck ESC holds its command, a stopped motor aims at 0 rpm (a jammed one at once), a
        lost propeller spins up faster, and thrust is 0 or × factor as the mode says."""
        acted = list(commands)
        plan = list(self._healthy_plan(dt_s))
        for i, mode in enumerate(modes):
            if mode is FaultMode.STUCK:
                stuck = self._stuck_command[i]
                if stuck is None:
                    stuck = self._stuck_command[i] = self.command[i]
                    self._holding = True
                acted[i] = stuck
                continue
            self._stuck_command[i] = None
            scale, alpha, _ = plan[i]
            if mode in _MOTOR_STOPPED:
                plan[i] = (0.0, 1.0 if mode is FaultMode.STALLED else alpha, 0.0)
            elif mode is FaultMode.PROPELLER_LOST:
                m = self.motor
                plan[i] = (scale * m.no_load_overspeed,
                           1.0 - (1.0 - alpha) ** m.propeller_lost_speedup, 0.0)
            elif mode is FaultMode.DEGRADED:
                plan[i] = (scale, alpha, factors[i])
        return acted, plan

    def step(self, commands: Sequence[int], modes: Sequence[FaultMode],
             factors: Sequence[float], dt_s: float, t_s: float) -> tuple[float, ...]:
        """Advance the propellers from simulated time ``t_s`` by ``dt_s`` (s) under ESC
        ``commands`` (−8191…8191, one per thruster) and fault ``modes``/``factors``; returns
        τ = B f (body, N and N·m). The motor model updates on its own grid of simulated time."""
        if len(commands) != len(self.thrusters):
            raise ValueError(f"expected {len(self.thrusters)} ESC commands, got {len(commands)}")
        if any(modes):
            commands, plan = self._fault_plan(commands, modes, factors, dt_s)
        else:
            plan = self._healthy_plan(dt_s)
            if self._holding:
                self._stuck_command = [None] * len(self.thrusters)
                self._holding = False
        tau = [0.0] * 6
        rpm, thrust, held = self.rpm, self.thrust_n, self.command
        for i, (max_rpm, forward_n, reverse_n, column) in enumerate(self._curve):
            cmd = commands[i]
            cmd = -RAW_COMMAND_MAX if cmd < -RAW_COMMAND_MAX else (
                RAW_COMMAND_MAX if cmd > RAW_COMMAND_MAX else int(cmd))
            held[i] = cmd
            rpm_per_count, alpha, factor = plan[i]
            n = rpm[i]
            n += (rpm_per_count * cmd - n) * alpha
            rpm[i] = n
            ratio = n / max_rpm
            square = ratio * ratio
            if square > 1.0:
                square = 1.0
            f = (forward_n if ratio >= 0.0 else -reverse_n) * square * factor
            thrust[i] = f
            if f != 0.0:
                for dof, coefficient in column:
                    tau[dof] += coefficient * f
        end_s = t_s + dt_s
        if self._motor_tick.due(end_s):
            self._update_motors(modes, end_s - self._last_update_s)
            self._last_update_s = end_s
        return tuple(tau)

    def _update_motors(self, modes: Sequence[FaultMode], dt_s: float) -> None:
        """Electrical and thermal state over the last ``dt_s``: currents, bus sag, temperature."""
        m = self.motor
        v_nominal = self.vehicle.supply_voltage_v
        sag = v_nominal / max(self.bus_voltage_v, 0.1 * v_nominal)
        water_k = m.water_temperature_c + KELVIN_OFFSET
        beta = 1.0 - math.exp(-dt_s / m.thermal_time_constant_s)
        for i, t in enumerate(self.thrusters):
            mode = modes[i]
            load = abs(self.rpm[i] / t.max_rpm) ** 3 * (t.max_current_a - m.idle_current_a) * sag
            commanded = self.command[i] != 0
            if mode is FaultMode.ESC_OFFLINE:
                current = 0.0
            elif mode is FaultMode.DEAD:
                current = m.idle_current_a
            elif mode is FaultMode.STALLED:
                current = (m.idle_current_a + m.stall_current_factor * t.max_current_a
                           * abs(self.command[i]) / RAW_COMMAND_MAX)
            elif mode is FaultMode.PROPELLER_LOST:
                current = m.idle_current_a + m.no_load_fraction * load
            else:
                current = m.idle_current_a + load
            self.current_a[i] = current
            if mode in (FaultMode.DEAD, FaultMode.STALLED) and commanded:
                self._desync_s[i] += dt_s
                while self._desync_s[i] >= m.desync_error_interval_s:
                    self._desync_s[i] -= m.desync_error_interval_s
                    self.error_count[i] += 1
            target_k = water_k + m.full_load_temperature_rise_k * (current / t.max_current_a) ** 2
            self.temperature_k[i] += (target_k - self.temperature_k[i]) * beta
        total_a = sum(self.current_a)
        self.consumed_mah += total_a * dt_s / 3.6
        used = min(self.consumed_mah / m.battery_capacity_mah, 1.0)
        self.supply_voltage_v = v_nominal * (1.0 - (1.0 - m.empty_voltage_fraction) * used)
        self.bus_voltage_v = self.supply_voltage_v - self._supply_resistance_ohm * total_a

    def telemetry(self, i: int, mode: FaultMode) -> EscStatus:
        """The ``esc.Status`` thruster ``i``'s ESC would send now, in fault ``mode``."""
        t = self.thrusters[i]
        rpm = 0 if mode in _MOTOR_STOPPED else round(self.rpm[i])
        current = self.current_a[i]
        return EscStatus(t.esc_index, rpm, current, self.bus_voltage_v, self.temperature_k[i],
                         self.error_count[i],
                         max(0, min(127, round(100.0 * current / t.max_current_a))))

    def battery(self, time_us: int) -> BatterySample:
        """The supply as the vehicle's battery monitor reports it at ``time_us`` (µs): bus
        voltage after the sag, total current, charge used, charge left (−1: a tether)."""
        return BatterySample(time_us, self.bus_voltage_v, self.total_current_a, self.consumed_mah,
                             self.remaining_pct)

    @property
    def total_current_a(self) -> float:
        """Sum of all ESC currents (A), what the supply delivers."""
        return sum(self.current_a)

    @property
    def remaining_pct(self) -> float:
        """Battery charge left (%), or −1 for a tether supply (unknown / unlimited)."""
        capacity = self.motor.battery_capacity_mah
        if math.isinf(capacity):
            return -1.0
        return max(0.0, 100.0 * (1.0 - self.consumed_mah / capacity))
