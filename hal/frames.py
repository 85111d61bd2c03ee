"""Shared maths of every side: rotations (ZYX Euler, quaternions), angle wrapping, water physics.

The simulator, the autopilot and the mission tools all read their frames from here, so they agree
on every convention. Imports numpy only, nothing of ours.

Conventions (Fossen): body frame x forward, y right, z down (FRD); earth frame NED;
Θ = (φ, θ, ψ) roll, pitch, yaw in rad, ZYX order: R = R_z(ψ) R_y(θ) R_x(φ) takes a body-frame
vector to NED. Quaternions are [w, x, y, z] (Hamilton, scalar first, as MAVLink's
ATTITUDE_QUATERNION and HIL_STATE_QUATERNION carry them), body to NED.
"""

from __future__ import annotations

import math

import numpy as np

GRAVITY_M_S2 = 9.80665
"""Standard gravity (m/s²)."""

SEAWATER_DENSITY_KG_M3 = 1025.0
"""Density of sea water (kg/m³), ArduSub's default for salt water (its ``SURFACE_DEPTH`` aside)."""

FRESHWATER_DENSITY_KG_M3 = 997.0
"""Density of fresh water (kg/m³), ArduSub's fresh-water figure."""

STANDARD_ATMOSPHERE_HPA = 1013.25
"""Standard atmospheric pressure at the surface (hPa)."""

KELVIN_OFFSET = 273.15
"""0 °C in kelvin (DroneCAN's esc.Status carries temperatures in K)."""

WATER_TEMPERATURE_C = 10.0
"""Default water temperature (°C) of the simulated sea, shared by sensors and motors."""

_TWO_PI = 2.0 * math.pi

Quaternion = tuple[float, float, float, float]
"""[w, x, y, z], body to NED."""


def wrap_pi(angle_rad: float) -> float:
    """``angle_rad`` wrapped into (−π, π]."""
    wrapped = math.fmod(angle_rad + math.pi, _TWO_PI)
    if wrapped <= 0.0:
        wrapped += _TWO_PI
    return wrapped - math.pi


def heading_pair_deg(real_rad: np.ndarray, desired_rad: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Real and desired headings (rad, same length) as degrees to draw on one axis: the real one
    unwrapped (no 360° jumps where it crosses ±180°), the desired one at the real one minus their
    difference wrapped into [−180°, 180°), so the gap between the two lines is the heading
    error; both moved by one multiple of 360° that puts the first real sample in (−180°, 180°].
    NaN stays NaN (a heading not held, or not known yet)."""
    real = np.asarray(real_rad, dtype=float).copy()
    known = np.isfinite(real)
    real[known] = np.unwrap(real[known])
    error = (real - np.asarray(desired_rad, dtype=float) + math.pi) % _TWO_PI - math.pi
    shift = real[known][0] - wrap_pi(float(real[known][0])) if known.any() else 0.0
    return np.degrees(real - shift), np.degrees(real - error - shift)


def rotation_ned_from_body(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_zyx(φ, θ, ψ) (3×3, angles in rad): a body-frame vector v_b is ``R @ v_b`` in NED."""
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cpsi, spsi = math.cos(psi), math.sin(psi)
    return np.array([
        [cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth],
        [spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi],
        [-sth, cth * sphi, cth * cphi],
    ])


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """T(Θ) (3×3): Euler-angle rates Θ̇ = T @ ω for body rates ω = [p, q, r] (rad/s).

    Singular at θ = ±90° (the ZYX parametrisation's gimbal lock).
    """
    cphi, sphi = math.cos(phi), math.sin(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    return np.array([
        [1.0, sphi * tth, cphi * tth],
        [0.0, cphi, -sphi],
        [0.0, sphi / cth, cphi / cth],
    ])


def quaternion_from_euler(phi: float, theta: float, psi: float) -> Quaternion:
    """[w, x, y, z] of the ZYX Euler angles (rad), body to NED."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def euler_from_quaternion(q: Quaternion) -> tuple[float, float, float]:
    """ZYX Euler angles (φ, θ, ψ) in rad of a quaternion [w, x, y, z] (normalised here).

    ψ is in (−π, π]; θ is clamped to ±π/2 where rounding pushes |sin θ| past 1.
    """
    w, x, y, z = q
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not norm > 0.0:
        raise ValueError(f"quaternion {q!r} has no direction (norm {norm})")
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def pressure_at_depth_hpa(depth_m: float, *, density_kg_m3: float = SEAWATER_DENSITY_KG_M3,
                          surface_hpa: float = STANDARD_ATMOSPHERE_HPA) -> float:
    """Absolute pressure (hPa) at ``depth_m`` below the surface (hydrostatic, p = p₀ + ρ g d)."""
    return surface_hpa + density_kg_m3 * GRAVITY_M_S2 * depth_m / 100.0


def depth_from_pressure_m(pressure_hpa: float, *,
                          density_kg_m3: float = SEAWATER_DENSITY_KG_M3,
                          surface_hpa: float = STANDARD_ATMOSPHERE_HPA) -> float:
    """Depth (m, positive down) at absolute pressure ``pressure_hpa``; the inverse of
    :func:`pressure_at_depth_hpa`."""
    return (pressure_hpa - surface_hpa) * 100.0 / (density_kg_m3 * GRAVITY_M_S2)
