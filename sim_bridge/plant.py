"""The 6-DOF plant of the ROV Ukwiał (Garus, Appendix A): M ν̇_r + C(ν_r)ν_r + D(ν_r)ν_r + g(η) = τ.

Imports only numpy and ``hal`` (the shared vehicle description and frames); never ``autopilot``.

State and frames (Fossen's notation):

- η = [x, y, z, φ, θ, ψ]: position of the centre of gravity in NED (m; x north, y east, z down,
  so z is depth below the surface) and ZYX Euler angles roll, pitch, yaw (rad). We use Euler
  angles rather than a quaternion because the paper states η so and an ROV held level by its
  righting moment never comes near the θ = ±90° singularity; :meth:`Plant.step` refuses a state
  there with :class:`PlantError` rather than integrating garbage.
- ν = [u, v, w, p, q, r]: velocity over ground in the body frame (m/s; x forward, y right,
  z down) and body angular rate (rad/s).
- Kinematics η̇ = J(η)ν, with J = diag(R_zyx(φ, θ, ψ), T_zyx(φ, θ)). After each step ψ is
  wrapped into (−π, π] (heading; the trigonometry does not care, readers of η do).

Sea current: ν_c = [R(Θ)ᵀ V_c, 0, 0, 0] is the water velocity in the body frame for a current
V_c (NED, m/s) that is constant in NED over a step (irrotational). The relative velocity is
ν_r = ν − ν_c. The paper gives M and C with rigid-body and added-mass parts lumped. Fossen
(2011, §10.3) writes the added-mass and damping terms on ν_r, and shows that for an irrotational
current constant in NED the rigid-body part is unchanged when written in ν_r as well; so we apply
the whole lumped model to ν_r:

    M ν̇_r = τ − C(ν_r) ν_r − D(ν_r) ν_r − g(η),   ν̇ = ν̇_r + ν̇_c,   ν̇_c = [−ω × ν_c1, 0]

(ν̇_c is the apparent change of a NED-constant current seen from a rotating body). With no
current this is exactly the paper's eq. (2.2).

Terms, from the vehicle description (``hal/vehicles/ukwial.toml`` carries Appendix A):

- M = diag(M₁₁ … M₆₆), rigid body plus added mass (kg, kg·m²).
- C(ν) = [[0, −S(a∘ν₁)], [−S(a∘ν₁), −S(b∘ν₂)]] with a, b the description's Coriolis
  coefficients; skew-symmetric, so νᵀC(ν)ν = 0 (DESIGN.md completes the printed matrix this way).
- D(ν) = diag(D_l) + diag(D_q)·|ν|.
- g(η): the paper prints [−17 sinθ, 17 cosθ sinφ, 17 cosθ cosφ, −279.2 cosθ sinφ,
  −279.2(sinθ + cosθ cosφ), 0]. The force rows are Fossen's restoring forces with
  W − B = −17 N (17 N net buoyancy = the description's ``net_buoyancy_n`` = B − W), so the
  vehicle rises. The printed moment rows would be destabilising under the same sign convention
  (g enters on the left-hand side; a positive K for positive φ rights the vehicle) and contain a
  constant −279.2 N·m pitch moment at level trim, which no neutral-trim vehicle has. We read them
  as Fossen's metacentric moments with BG vertical and the description's ``righting_moment_nm``
  = z_G·W − z_B·B = 279.2 N·m (positive = stable): K = +279.2 cosθ sinφ, M = +279.2 sinθ, N = 0.
- Surface (our addition, not in the paper): above z = 0 the net buoyancy falls off with a
  water-plane stiffness (N/m), so an unpowered vehicle floats at the surface instead of flying.

Integration: classic fixed-step RK4 with τ and the current held over the step. The derivative is
written in scalar arithmetic for speed (a 400 Hz plant must run ≥ 100× real time in CPython);
:class:`PlantMatrices` gives the same model as numpy matrices, and the tests pin the two equal.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from hal.frames import euler_rate_matrix, rotation_ned_from_body, wrap_pi
from hal.vehicle import VehicleDescription

State = tuple[float, ...]
"""Plant state [x, y, z, φ, θ, ψ, u, v, w, p, q, r] (η then ν; m, rad, m/s, rad/s)."""

DEFAULT_WATERPLANE_STIFFNESS_N_M = 5000.0
"""Loss of net buoyancy per metre the centre of gravity is above z = 0 (ρ g A_wp, A_wp ≈ 0.5 m²)."""

_PITCH_LIMIT_RAD = math.radians(89.0)


class PlantError(ValueError):
    """A plant input or state the model cannot handle (bad shape, non-finite, θ at ±90°)."""


@dataclass(frozen=True)
class PlantParameters:
    """Coefficients of the plant, taken from a vehicle description (see the module docstring).

    All tuples are ordered [X, Y, Z, K, M, N] or [u, v, w] / [p, q, r].
    """

    mass_diag: tuple[float, ...]
    linear_damping: tuple[float, ...]
    quadratic_damping: tuple[float, ...]
    coriolis_translational: tuple[float, float, float]
    coriolis_rotational: tuple[float, float, float]
    net_buoyancy_n: float
    righting_moment_nm: float
    waterplane_stiffness_n_m: float = DEFAULT_WATERPLANE_STIFFNESS_N_M

    @classmethod
    def from_vehicle(cls, vehicle: VehicleDescription, *,
                     waterplane_stiffness_n_m: float = DEFAULT_WATERPLANE_STIFFNESS_N_M,
                     ) -> PlantParameters:
        """The plant coefficients of ``vehicle`` (its rigid body and hydrodynamics tables)."""
        if not waterplane_stiffness_n_m >= 0.0:
            raise PlantError(
                f"waterplane_stiffness_n_m must be >= 0, got {waterplane_stiffness_n_m}")
        rb, hy = vehicle.rigid_body, vehicle.hydrodynamics
        return cls(
            mass_diag=rb.mass_matrix_diag,
            linear_damping=hy.linear_damping,
            quadratic_damping=hy.quadratic_damping,
            coriolis_translational=hy.coriolis_translational,
            coriolis_rotational=hy.coriolis_rotational,
            net_buoyancy_n=rb.net_buoyancy_n,
            righting_moment_nm=rb.righting_moment_nm,
            waterplane_stiffness_n_m=waterplane_stiffness_n_m,
        )

    def with_damping_scale(self, scale: float) -> PlantParameters:
        """These coefficients with the linear and quadratic damping times ``scale`` (> 0)."""
        if not (math.isfinite(scale) and scale > 0.0):
            raise PlantError(f"damping scale must be a finite number > 0, got {scale}")
        if scale == 1.0:
            return self
        return dataclasses.replace(
            self, linear_damping=tuple(scale * d for d in self.linear_damping),
            quadratic_damping=tuple(scale * d for d in self.quadratic_damping))


    def with_model_error(self, error: float) -> PlantParameters:
        """These coefficients as a hull that differs from its description by ``error`` (−1 < e
        < 1; 0.2 is 20 %), with a fixed sign pattern: M (rigid body and added mass, which the
        description lumps) and the Coriolis coefficients a, b (built from M) times 1 + e, the
        linear and quadratic damping times 1 − e; restoring terms unchanged. A positive error
        is a heavier, less damped plant than the autopilot's model: it accelerates slower than
        the model predicts and coasts farther."""
        if not (math.isfinite(error) and -1.0 < error < 1.0):
            raise PlantError(f"model error must be a finite number in (-1, 1), got {error}")
        if error == 0.0:
            return self
        more, less = 1.0 + error, 1.0 - error
        return dataclasses.replace(
            self, mass_diag=tuple(more * m for m in self.mass_diag),
            coriolis_translational=_scaled3(self.coriolis_translational, more),
            coriolis_rotational=_scaled3(self.coriolis_rotational, more),
            linear_damping=tuple(less * d for d in self.linear_damping),
            quadratic_damping=tuple(less * d for d in self.quadratic_damping))


def _scaled3(values: tuple[float, float, float], k: float) -> tuple[float, float, float]:
    return k * values[0], k * values[1], k * values[2]


def _skew(k: np.ndarray) -> np.ndarray:
    """S(k) with S(k)x = k × x."""
    return np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])


class PlantMatrices:
    """The plant's terms as numpy matrices, written as in Fossen (reference form, not fast).

    Used by the tests to check properties (skew symmetry, dissipation) and the fast path, and by
    the benchmark as its plain-numpy baseline.
    """

    def __init__(self, params: PlantParameters) -> None:
        self.params = params
        self.M = np.diag(params.mass_diag)
        self.a = np.array(params.coriolis_translational)
        self.b = np.array(params.coriolis_rotational)

    def C(self, nu: np.ndarray) -> np.ndarray:
        """C(ν) = [[0, −S(a∘ν₁)], [−S(a∘ν₁), −S(b∘ν₂)]] (6×6)."""
        s1 = _skew(self.a * nu[:3])
        s2 = _skew(self.b * nu[3:])
        return np.block([[np.zeros((3, 3)), -s1], [-s1, -s2]])

    def D(self, nu: np.ndarray) -> np.ndarray:
        """D(ν) = diag(D_l) + diag(D_q)·|ν| (6×6)."""
        return np.diag(np.array(self.params.linear_damping)
                       + np.array(self.params.quadratic_damping) * np.abs(nu))

    def g(self, eta: np.ndarray) -> np.ndarray:
        """g(η): restoring forces (N) and moments (N·m), body frame, sign convention as above."""
        phi, theta = eta[3], eta[4]
        nb = net_buoyancy_at_depth(self.params, eta[2])
        bg = self.params.righting_moment_nm
        return np.array([
            -nb * math.sin(theta),
            nb * math.cos(theta) * math.sin(phi),
            nb * math.cos(theta) * math.cos(phi),
            bg * math.cos(theta) * math.sin(phi),
            bg * math.sin(theta),
            0.0,
        ])

    @staticmethod
    def J(eta: np.ndarray) -> np.ndarray:
        """J(η) = diag(R_zyx, T_zyx) (6×6): η̇ = J(η)ν."""
        phi, theta, psi = eta[3], eta[4], eta[5]
        J = np.zeros((6, 6))
        J[:3, :3] = rotation_ned_from_body(phi, theta, psi)
        J[3:, 3:] = euler_rate_matrix(phi, theta)
        return J

    def derivative(self, state: np.ndarray, tau: np.ndarray, current_ned: np.ndarray) -> np.ndarray:
        """ẋ = [η̇; ν̇] for state x = [η; ν], thrust τ (body) and current V_c (NED, m/s)."""
        eta, nu = state[:6], state[6:]
        R = rotation_ned_from_body(eta[3], eta[4], eta[5])
        nu_c = np.concatenate([R.T @ current_ned, np.zeros(3)])
        nu_r = nu - nu_c
        nu_r_dot = np.linalg.solve(
            self.M, tau - self.C(nu_r) @ nu_r - self.D(nu_r) @ nu_r - self.g(eta))
        nu_c_dot = np.concatenate([-np.cross(nu[3:], nu_c[:3]), np.zeros(3)])
        return np.concatenate([self.J(eta) @ nu, nu_r_dot + nu_c_dot])

    def rk4_step(self, state: np.ndarray, tau: np.ndarray, current_ned: np.ndarray,
                 dt_s: float) -> np.ndarray:
        """One classic RK4 step of ``derivative`` (numpy reference of :meth:`Plant.step`)."""
        k1 = self.derivative(state, tau, current_ned)
        k2 = self.derivative(state + 0.5 * dt_s * k1, tau, current_ned)
        k3 = self.derivative(state + 0.5 * dt_s * k2, tau, current_ned)
        k4 = self.derivative(state + dt_s * k3, tau, current_ned)
        return state + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def net_buoyancy_at_depth(params: PlantParameters, z_m: float) -> float:
    """B − W (N) with the centre of gravity at depth ``z_m`` (NED z; < 0 is above the surface)."""
    if z_m >= 0.0:
        return params.net_buoyancy_n
    return params.net_buoyancy_n + params.waterplane_stiffness_n_m * z_m


Derivative = Callable[[State, Sequence[float], Sequence[float]], State]


def _make_derivative(params: PlantParameters) -> Derivative:
    """The scalar form of :meth:`PlantMatrices.derivative` (same equations, no numpy).

    R_zyx and T_zyx are written out here rather than called from ``hal.frames``: this is the
    integrator's inner loop (four calls per RK4 step), where the calls would cost more than the
    arithmetic. ``test_fast_derivative_equals_the_matrix_form`` pins it to the matrix form,
    which uses ``hal.frames``.
    """
    m1, m2, m3, m4, m5, m6 = params.mass_diag
    dl1, dl2, dl3, dl4, dl5, dl6 = params.linear_damping
    dq1, dq2, dq3, dq4, dq5, dq6 = params.quadratic_damping
    a1, a2, a3 = params.coriolis_translational
    b1, b2, b3 = params.coriolis_rotational
    nb0 = params.net_buoyancy_n
    k_wp = params.waterplane_stiffness_n_m
    bg = params.righting_moment_nm
    cos, sin = math.cos, math.sin

    def derivative(x: State, tau: Sequence[float], vc: Sequence[float]) -> State:
        """ẋ for state x = [η; ν], thrust τ (body) and current V_c (NED, m/s)."""
        _, _, z, phi, theta, psi, u, v, w, p, q, r = x
        cphi, sphi = cos(phi), sin(phi)
        cth, sth = cos(theta), sin(theta)
        cpsi, spsi = cos(psi), sin(psi)
        # R = R_zyx(φ, θ, ψ), rows
        r11, r12 = cpsi * cth, -spsi * cphi + cpsi * sth * sphi
        r13 = spsi * sphi + cpsi * cphi * sth
        r21, r22 = spsi * cth, cpsi * cphi + sphi * sth * spsi
        r23 = -cpsi * sphi + sth * spsi * cphi
        r31, r32, r33 = -sth, cth * sphi, cth * cphi
        # current in the body frame, ν_c1 = Rᵀ V_c
        vcn, vce, vcd = vc
        uc = r11 * vcn + r21 * vce + r31 * vcd
        vc_b = r12 * vcn + r22 * vce + r32 * vcd
        wc = r13 * vcn + r23 * vce + r33 * vcd
        ur, vr, wr = u - uc, v - vc_b, w - wc
        # C(ν_r)ν_r: top −(a∘ν₁) × ω, bottom −(a∘ν₁) × ν₁ − (b∘ν₂) × ω
        au, av, aw = a1 * ur, a2 * vr, a3 * wr
        bp, bq, br = b1 * p, b2 * q, b3 * r
        c1 = -(av * r - aw * q)
        c2 = -(aw * p - au * r)
        c3 = -(au * q - av * p)
        c4 = -(av * wr - aw * vr) - (bq * r - br * q)
        c5 = -(aw * ur - au * wr) - (br * p - bp * r)
        c6 = -(au * vr - av * ur) - (bp * q - bq * p)
        # g(η)
        nb = nb0 if z >= 0.0 else nb0 + k_wp * z
        g1 = -nb * sth
        g2 = nb * cth * sphi
        g3 = nb * cth * cphi
        g4 = bg * cth * sphi
        g5 = bg * sth
        t1, t2, t3, t4, t5, t6 = tau
        udot = (t1 - c1 - (dl1 + dq1 * abs(ur)) * ur - g1) / m1
        vdot = (t2 - c2 - (dl2 + dq2 * abs(vr)) * vr - g2) / m2
        wdot = (t3 - c3 - (dl3 + dq3 * abs(wr)) * wr - g3) / m3
        pdot = (t4 - c4 - (dl4 + dq4 * abs(p)) * p - g4) / m4
        qdot = (t5 - c5 - (dl5 + dq5 * abs(q)) * q - g5) / m5
        rdot = (t6 - c6 - (dl6 + dq6 * abs(r)) * r) / m6
        # ν̇_c1 = −ω × ν_c1
        udot -= q * wc - r * vc_b
        vdot -= r * uc - p * wc
        wdot -= p * vc_b - q * uc
        tth = sth / cth
        return (
            r11 * u + r12 * v + r13 * w,
            r21 * u + r22 * v + r23 * w,
            r31 * u + r32 * v + r33 * w,
            p + (sphi * q + cphi * r) * tth,
            cphi * q - sphi * r,
            (sphi * q + cphi * r) / cth,
            udot, vdot, wdot, pdot, qdot, rdot,
        )

    return derivative


class Plant:
    """The vehicle's rigid body in the water: state η, ν and a fixed-step RK4 integrator.

    ``step(tau, current_ned, dt_s)`` advances the state by one step with thrust τ (body frame,
    [X, Y, Z] N, [K, M, N] N·m) and the sea current V_c (NED, m/s) held constant over the step.
    """

    def __init__(self, params: PlantParameters, eta: Sequence[float] = (0.0,) * 6,
                 nu: Sequence[float] = (0.0,) * 6) -> None:
        self.params = params
        self.matrices = PlantMatrices(params)
        self._f = _make_derivative(params)
        self.state: State = (0.0,) * 12
        self.set_state(eta, nu)

    @property
    def eta(self) -> State:
        """η = [x, y, z (m, NED), φ, θ, ψ (rad, ZYX Euler)]."""
        return self.state[:6]

    @property
    def nu(self) -> State:
        """ν = [u, v, w (m/s, body, over ground), p, q, r (rad/s, body)]."""
        return self.state[6:]

    def set_state(self, eta: Sequence[float], nu: Sequence[float]) -> None:
        """Put the vehicle at η with velocity ν (6 numbers each; checked)."""
        state = tuple(float(c) for c in _six("eta", eta)) + tuple(float(c) for c in _six("nu", nu))
        _check_state(state)
        self.state = state

    def derivative(self, tau: Sequence[float], current_ned: Sequence[float]) -> State:
        """ẋ = [η̇; ν̇] at the present state (fast scalar path)."""
        return self._f(self.state, tau, current_ned)

    def step(self, tau: Sequence[float], current_ned: Sequence[float], dt_s: float) -> State:
        """Advance one RK4 step of ``dt_s`` seconds; returns the new state."""
        f = self._f
        x = self.state
        h = 0.5 * dt_s
        k1 = f(x, tau, current_ned)
        k2 = f(_axpy(x, h, k1), tau, current_ned)
        k3 = f(_axpy(x, h, k2), tau, current_ned)
        k4 = f(_axpy(x, dt_s, k3), tau, current_ned)
        new = _rk4_combine(x, dt_s / 6.0, k1, k2, k3, k4)
        if not (abs(new[4]) < _PITCH_LIMIT_RAD and math.isfinite(sum(new))):
            raise PlantError(f"plant state left the model's range (θ near ±90° or not finite): "
                             f"{new}")
        if not -math.pi < new[5] <= math.pi:
            new = new[:5] + (wrap_pi(new[5]),) + new[6:]
        self.state = new
        return new


def _axpy(x: State, h: float, k: State) -> State:
    """x + h·k for 12-vectors, unrolled (this is the integrator's inner loop)."""
    x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11 = x
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11 = k
    return (x0 + h * k0, x1 + h * k1, x2 + h * k2, x3 + h * k3, x4 + h * k4, x5 + h * k5,
            x6 + h * k6, x7 + h * k7, x8 + h * k8, x9 + h * k9, x10 + h * k10, x11 + h * k11)


def _rk4_combine(x: State, s: float, k1: State, k2: State, k3: State, k4: State) -> State:
    """x + s·(k1 + 2 k2 + 2 k3 + k4), the RK4 update, unrolled (the integrator's inner loop)."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11 = x
    b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11 = k1
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11 = k2
    d0, d1, d2, d3, d4, d5, d6, d7, d8, d9, d10, d11 = k3
    e0, e1, e2, e3, e4, e5, e6, e7, e8, e9, e10, e11 = k4
    return (a0 + s * (b0 + 2.0 * (c0 + d0) + e0), a1 + s * (b1 + 2.0 * (c1 + d1) + e1),
            a2 + s * (b2 + 2.0 * (c2 + d2) + e2), a3 + s * (b3 + 2.0 * (c3 + d3) + e3),
            a4 + s * (b4 + 2.0 * (c4 + d4) + e4), a5 + s * (b5 + 2.0 * (c5 + d5) + e5),
            a6 + s * (b6 + 2.0 * (c6 + d6) + e6), a7 + s * (b7 + 2.0 * (c7 + d7) + e7),
            a8 + s * (b8 + 2.0 * (c8 + d8) + e8), a9 + s * (b9 + 2.0 * (c9 + d9) + e9),
            a10 + s * (b10 + 2.0 * (c10 + d10) + e10), a11 + s * (b11 + 2.0 * (c11 + d11) + e11))


def _six(name: str, values: Sequence[float]) -> Sequence[float]:
    if len(values) != 6:
        raise PlantError(f"{name} must have 6 entries, got {len(values)}")
    return values


def _check_state(state: State) -> None:
    if not all(math.isfinite(c) for c in state):
        raise PlantError(f"plant state must be finite, got {state}")
    if abs(state[4]) >= _PITCH_LIMIT_RAD:
        raise PlantError(f"pitch θ = {state[4]} rad is at the Euler singularity (±90°)")
