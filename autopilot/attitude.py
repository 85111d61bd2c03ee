"""Roll and pitch from the IMU: a complementary filter with gyro bias (the estimator's helper).

Imports nothing of ours but ``hal.frames``; never ``sim_bridge``. Pure: the estimator owns one
and calls :meth:`AttitudeFilter.update` once per IMU sample.

Why a complementary filter and not roll/pitch inside the Kalman filter: an ROV is held level by
its righting moment and accelerates gently, so gravity seen by the accelerometer is a good
long-term reference and the gyro a good short-term one; the filter below costs a few µs in
scalar Python where two more EKF states would cost a 13×13 predict at 400 Hz. Heading and the
gyro's z bias, which the accelerometer cannot see, live in the EKF (``autopilot.estimator``).

Per sample (Mahony's filter written on ZYX Euler angles, valid away from θ = ±90°):

- Euler rates from the bias-corrected gyro ω − b: φ̇ = p + (q sin φ + r cos φ) tan θ,
  θ̇ = q cos φ − r sin φ;
- the gravity direction from the specific force f with the vehicle's own acceleration
  ν̇ + ω × ν removed (ν and ν̇ the estimator's body velocity and its smoothed rate):
  φ_a = atan2(−f_y, −f_z), θ_a = atan2(f_x, √(f_y² + f_z²));
  it is trusted only while |f| is within ``accel_trust_m_s2`` of g (no large manoeuvre);
- correction: φ += k_P (φ_a − φ) dt, θ += k_P (θ_a − θ) dt, and the integral term moves the
  roll/pitch gyro biases: b_p −= k_I (φ_a − φ) dt, b_q −= k_I (θ_a − θ) dt.
"""

from __future__ import annotations

import math

from hal.frames import GRAVITY_M_S2, wrap_pi


class AttitudeFilter:
    """Roll φ and pitch θ (rad, ZYX) with roll/pitch gyro biases (rad/s); see the module docstring.

    ``k_p`` (1/s) sets how fast the accelerometer pulls the angles (time constant 1/k_p);
    ``k_i`` (1/s²) how fast the gyro biases follow.
    """

    def __init__(self, k_p: float, k_i: float, accel_trust_m_s2: float = 0.1 * GRAVITY_M_S2,
                 ) -> None:
        self.k_p = k_p
        self.k_i = k_i
        self.accel_trust_m_s2 = accel_trust_m_s2
        self.phi = 0.0
        self.theta = 0.0
        self.bias_p = 0.0
        self.bias_q = 0.0
        self.aligned = False

    def update(self, dt_s: float, gyro_rad_s: tuple[float, float, float],
               accel_m_s2: tuple[float, float, float], yaw_rate_rad_s: float,
               velocity_m_s: tuple[float, float, float],
               velocity_rate_m_s2: tuple[float, float, float]) -> tuple[float, float]:
        """One IMU sample ``dt_s`` after the previous: gyro (rad/s, body), specific force (m/s²,
        body), the bias-corrected yaw rate r (rad/s), the body velocity ν (m/s) and its rate ν̇
        (m/s², body) from the estimator. Returns the bias-corrected (p, q) (rad/s)."""
        p = gyro_rad_s[0] - self.bias_p
        q = gyro_rad_s[1] - self.bias_q
        r = yaw_rate_rad_s
        u, v, w = velocity_m_s
        # gravity seen by the accelerometer: f − (ν̇ + ω × ν)
        fx = accel_m_s2[0] - velocity_rate_m_s2[0] - (q * w - r * v)
        fy = accel_m_s2[1] - velocity_rate_m_s2[1] - (r * u - p * w)
        fz = accel_m_s2[2] - velocity_rate_m_s2[2] - (p * v - q * u)
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        phi_a = math.atan2(-fy, -fz)
        theta_a = math.atan2(fx, math.sqrt(fy * fy + fz * fz))
        if not self.aligned:
            self.phi, self.theta, self.aligned = phi_a, theta_a, True
            return p, q
        sphi, cphi = math.sin(self.phi), math.cos(self.phi)
        self.phi = wrap_pi(self.phi + dt_s * (p + (q * sphi + r * cphi) * math.tan(self.theta)))
        self.theta += dt_s * (q * cphi - r * sphi)
        if abs(norm - GRAVITY_M_S2) < self.accel_trust_m_s2:
            e_phi = wrap_pi(phi_a - self.phi)
            e_theta = theta_a - self.theta
            self.phi = wrap_pi(self.phi + self.k_p * e_phi * dt_s)
            self.theta += self.k_p * e_theta * dt_s
            self.bias_p -= self.k_i * e_phi * dt_s
            self.bias_q -= self.k_i * e_theta * dt_s
        return p, q
