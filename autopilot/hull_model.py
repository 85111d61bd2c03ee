"""The autopilot's own model of its hull and thrusters, in plain floats: the one copy the
effectiveness fit (``autopilot.health.effectiveness``) and the navigation filter's velocity
prediction (``autopilot.estimator``) both use.

Imports ``hal`` (the vehicle description) and numpy; never ``sim_bridge`` (the simulator's plant
is the truth this model is pinned to by ``tests/test_effectiveness.py``, not a source of it).

Fossen's model, as the simulator's plant (body frame FRD, SI units), on the velocity through
the water ν_r = ν − ν_c with ν_c = [Rᵀ c, 0] for a sea current c = (c_N, c_E) constant in NED:

    M ν̇ = τ − C(ν_r)ν_r − D(ν_r)ν_r − g(η) + M ν̇_c,   ν̇_c = −ω × ν_c

with M, C, D from the description's ``rigid_body`` and ``hydrodynamics`` tables and g's force
rows the net buoyancy B − W (``net_buoyancy_n``). Written out on the DOFs the autopilot uses:
X, Y (N) and N (N·m) for the fit, X and Y for the filter (with its Jacobian).

Plain floats: numpy's cross products on 3-vectors cost more than the whole sum.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from hal.vehicle import VehicleDescription


class HullModel:
    """C(ν_r)ν_r + D(ν_r)ν_r − M ν̇_c and g(η) of a vehicle description (see the module
    docstring). ``mass`` is M's diagonal (kg, kg·m²: rigid body and added mass)."""

    def __init__(self, vehicle: VehicleDescription) -> None:
        rb, hy = vehicle.rigid_body, vehicle.hydrodynamics
        self.mass = [float(m) for m in rb.mass_matrix_diag]
        self._lin = [float(d) for d in hy.linear_damping]
        self._quad = [float(d) for d in hy.quadratic_damping]
        self._a = [float(c) for c in hy.coriolis_translational]
        self._b = [float(c) for c in hy.coriolis_rotational]
        self.net_buoyancy_n = float(rb.net_buoyancy_n)

    def forces(self, nu: Sequence[float], rotation_t: Sequence[Sequence[float]],
               current: Sequence[float]) -> list[float]:
        """[C(ν_r)ν_r + D(ν_r)ν_r − M ν̇_c] on X, Y (N) and N (N·m) for the sea current
        ``current`` (north, east, m/s); ``nu`` is ν over ground (body, m/s and rad/s) and
        ``rotation_t`` Rᵀ (NED → body), both as plain lists."""
        c_n, c_e = current
        u, v, w, p, q, r = nu
        nc = [row[0] * c_n + row[1] * c_e for row in rotation_t]        # ν_c, body (m/s)
        v1x, v1y, v1z = u - nc[0], v - nc[1], w - nc[2]                  # ν_r, translation
        a = self._a
        a1x, a1y, a1z = a[0] * v1x, a[1] * v1y, a[2] * v1z
        b = self._b
        lin, quad, mass = self._lin, self._quad, self.mass
        # ν̇_c = −ω × ν_c (a current fixed in NED, seen from the turning body)
        nc_dot_x, nc_dot_y = -(q * nc[2] - r * nc[1]), -(r * nc[0] - p * nc[2])
        return [
            q * a1z - r * a1y + (lin[0] + quad[0] * abs(v1x)) * v1x - mass[0] * nc_dot_x,
            r * a1x - p * a1z + (lin[1] + quad[1] * abs(v1y)) * v1y - mass[1] * nc_dot_y,
            (v1x * a1y - v1y * a1x + p * b[1] * q - q * b[0] * p
             + (lin[5] + quad[5] * abs(r)) * r),
        ]

    def surge_sway_jacobian(self, nu: Sequence[float], rotation_t: Sequence[Sequence[float]],
                            current: Sequence[float]) -> tuple[list[float], list[float]]:
        """∂/∂(u, v, w, r, c_N, c_E, ψ) of :meth:`forces`' X and Y rows (N per m/s, per rad/s,
        per rad), at the same arguments: the rows the navigation filter's F needs. ψ enters
        through Rᵀ (∂R/∂ψ: row N becomes −row E, row E becomes row N)."""
        c_n, c_e = current
        u, v, w, p, q, r = nu
        rt = rotation_t
        nc = [row[0] * c_n + row[1] * c_e for row in rt]
        dnc_dpsi = [-row[1] * c_n + row[0] * c_e for row in rt]           # ∂ν_c/∂ψ (Rᵀ's columns)
        v1x, v1y = u - nc[0], v - nc[1]
        a, lin, quad, m = self._a, self._lin, self._quad, self.mass
        dx = lin[0] + 2.0 * quad[0] * abs(v1x)
        dy = lin[1] + 2.0 * quad[1] * abs(v1y)
        # ∂X/∂ν_c and ∂Y/∂ν_c (body x, y, z components of the current)
        gx = (-dx, r * a[1] - m[0] * r, m[0] * q - q * a[2])
        gy = (m[1] * r - r * a[0], -dy, a[2] * p - m[1] * p)
        rows = []
        for (du, dv, dw, dr), g in (((dx, -r * a[1], q * a[2], -a[1] * v1y - m[0] * nc[1]), gx),
                                    ((r * a[0], dy, -p * a[2], a[0] * v1x + m[1] * nc[0]), gy)):
            rows.append([du, dv, dw, dr,
                         g[0] * rt[0][0] + g[1] * rt[1][0] + g[2] * rt[2][0],
                         g[0] * rt[0][1] + g[1] * rt[1][1] + g[2] * rt[2][1],
                         g[0] * dnc_dpsi[0] + g[1] * dnc_dpsi[1] + g[2] * dnc_dpsi[2]])
        return rows[0], rows[1]

    def restoring_xy(self, phi: float, theta: float) -> tuple[float, float]:
        """g(η)'s X and Y rows (N): the net buoyancy B − W seen along the tilted body axes,
        (−(B − W) sin θ, (B − W) cos θ sin φ), as the plant's."""
        b = self.net_buoyancy_n
        return -b * math.sin(theta), b * math.cos(theta) * math.sin(phi)


class ThrustLag:
    """The thrust each thruster gives for the thrusts (N) commanded: the ESC's rpm follows the
    command's rpm with the description's first-order ``time_constant_s``, thrust ∝ n|n|
    (``hal.vehicle.Thruster``'s curve), as the simulator's thrusters do.

    Plain floats over the thrusters (numpy's calls on six numbers cost five times more)."""

    def __init__(self, vehicle: VehicleDescription) -> None:
        thrusters = vehicle.thrusters
        self._max_rpm = [float(t.max_rpm) for t in thrusters]
        self._forward = [float(t.max_forward_n) for t in thrusters]
        self._reverse = [float(t.max_reverse_n) for t in thrusters]
        self._time_constant = [float(t.time_constant_s) for t in thrusters]
        self._rpm = [0.0] * len(thrusters)
        self._gain_dt = math.nan
        self._gain = [0.0] * len(thrusters)

    def step(self, command_n: Sequence[float], dt: float) -> list[float]:
        """The thrusts (N) after ``dt`` s more of ``command_n`` (N, thruster order)."""
        if dt != self._gain_dt:
            self._gain_dt = dt
            self._gain = [1.0 - math.exp(-dt / tc) for tc in self._time_constant]
        rpm, out = self._rpm, []
        for i, (f, forward, reverse, top, gain) in enumerate(zip(
                command_n, self._forward, self._reverse, self._max_rpm, self._gain,
                strict=True)):
            share = min(abs(f) / (forward if f >= 0.0 else reverse), 1.0)
            target = math.copysign(math.sqrt(share) * top, f)
            n = rpm[i] = rpm[i] + (target - rpm[i]) * gain
            ratio = max(-1.0, min(1.0, n / top))
            out.append((forward if ratio >= 0.0 else reverse) * ratio * abs(ratio))
        return out
