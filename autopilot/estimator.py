"""The navigation filter: filterpy's extended Kalman filter over the vehicle's horizontal and
vertical position, heading and body velocity, fed by the sensor link's measurements.

Imports ``hal``, ``autopilot.params``, ``autopilot.sensors`` (the measurement types),
``autopilot.attitude``, ``autopilot.hull_model`` and filterpy; never ``sim_bridge``.

State x (11), NED about the origin and body frame FRD, SI units:

====  =============  ==========================================================================
 i    name           meaning
====  =============  ==========================================================================
 0-2  N, E, D        position of the vehicle (m; D = depth, positive down)
 3    ψ              heading (rad, ZYX yaw, wrapped into (−π, π])
 4-6  u, v, w        body velocity over ground (m/s)
 7    r              yaw rate (rad/s, body z)
 8    b_r            gyro z bias (rad/s): the gyro reads r + b_r
 9-10 c_N, c_E       sea current (m/s, NED): the water's velocity over ground, the vehicle's
                     thrust and hull model against the DVL say what it is (see "Current")
====  =============  ==========================================================================

Roll φ and pitch θ come from :class:`autopilot.attitude.AttitudeFilter` (a complementary filter
with its own gyro biases) and enter the EKF as known values of each step.

**EKF, not UKF**: the model is nearly linear over one 2.5 ms step (the non-linear terms are the
rotation R(φ, θ, ψ) in the position kinematics, the heading residual and the hull's quadratic
damping and Coriolis terms, all smooth), so its Jacobian is exact to first order and cheap to
write down; a UKF would need 2n + 1 = 23 sigma points through
the same model at 400 Hz, an order of magnitude more work inside a 300 µs budget for no accuracy
an ROV's slow motion would show.

Model (one step dt, the IMU sample's gyro and the thrusts commanded as inputs): Ṅ, Ė, Ḋ =
R(φ, θ, ψ) [u v w]ᵀ; ψ̇ = (q sin φ + r cos φ) / cos θ; surge and sway predicted from the vehicle
model (``EK3_VEL_AID`` = 1, the default, when the estimator is given the vehicle's description),
Fossen's equation on the velocity through the water ν_r = ν − [Rᵀ c, 0] (``autopilot.hull_model``,
the one copy of the hull model the autopilot has, pinned to the simulator's plant by a test):

    [u̇ v̇] = M⁻¹ (τ − C(ν_r)ν_r − D(ν_r)ν_r − g(η) + M ν̇_c) on X and Y,   ν̇_c = −ω × ν_c,

τ the thrust the thrusters give (:meth:`Estimator.thrust`: each step's commanded thrusts through the
thrusters' own lag, ``autopilot.hull_model.ThrustLag``, times the allocator's P, plus the known
force of a failed thruster that still pushes, through B), the model's error a process noise
(``EK3_MODEL_P_NSE``, m/s²); w and r random walks (``EK3_ACC_P_NSE``, ``EK3_ANGACC_P_NSE``: the
depth sensor and the gyro measure them far better than a model of heave and yaw would predict them),
and with ``EK3_VEL_AID`` = 0 (or no description) u, v too, the filter as it was before (kept for the
side-by-side figure); b_r and c random walks (``EK3_GBIAS_P_NSE``; ``EK3_CURR_P_NSE`` and
``EK3_CURR_R_NSE``, see "Current"). F is the Jacobian of one step (I + A dt; the hull's rows from
:meth:`~autopilot.hull_model.HullModel.surge_sway_jacobian`), Q is diagonal on the driven states;
filterpy's ``predict`` does P = F P Fᵀ + Q after our ``predict_x`` (the non-linear step, as
filterpy's docstring says to override).

**Why the model and not the accelerometer**: the body velocity from the specific force,
ν̇ = f − b_a + Rᵀg − ω × ν, needs roll and pitch to a small fraction of a degree, and the
attitude filter's wander by 0.1–0.5°, i.e. 0.02–0.09 m/s² of false acceleration that a DVL
outage freezes in and the position integrates twice (branch ``ekf``: with accelerometer bias
states, a 60 s DVL outage without USBL in AUTO ended 107 m off, 214 m with the random walk).
The model's prediction has no such error to integrate: it is damped (a velocity error decays
through D within seconds), and its steady error on a leg (the hull 20 % off predicts 10 % too
little speed for the thrust) is taken into the current while the DVL works, so it stays right
through an outage at the same heading and speed. The accelerometer stays out of the velocity
(it still levels the attitude filter).

Updates, each filterpy's EKF update (our leaner copy of its equations, see
:meth:`NavEKF.gated_update`) after a Mahalanobis gate d² = yᵀ S⁻¹ y ≤ gate² (S = H P Hᵀ + R):

- gyro z every IMU sample: z = ω_z, h = r + b_r (σ ``EK3_GYRO_P_NSE``);
- magnetometer (tilt-compensated with φ, θ, plus the declination ``COMPASS_DEC``): z = ψ_mag,
  h = ψ, the residual wrapped into (−π, π] (σ = ``COMPASS_M_NSE`` / horizontal field);
- depth from pressure: z = depth, h = D (σ ``EK3_ALT_M_NSE``);
- DVL: z = body velocity, h = [u v w] at the middle of the DVL's averaging interval (σ from the
  confidence between ``EK3_VIS_VERR_MIN`` and ``EK3_VIS_VERR_MAX``, as ArduPilot maps visual
  odometry quality); below ``VISO_QUAL_MIN`` % (bottom lock lost) it is refused;
- USBL: z = [N E], h = [N E] at the fix's time, ``GPS_DELAY_MS`` before its stamp (its depth,
  when given, is not used: the pressure sensor's is better by two orders of magnitude).

**Latency (the USBL, and the DVL's averaging)**: a short history of the estimated position and
velocity (``_HISTORY_S`` seconds, one entry per predict) gives the estimate at the measurement's
time t_m; the innovation is formed there, y = z − H x(t_m), and applied to the present state with
the present covariance, i.e. the fix is carried forward by the displacement the filter predicts
since t_m (z' = z + H (x_now − x(t_m)), both less the sum of the updates' corrections,
``NavEKF.corrected``: the DVL's first update after an outage moves the position metres, and a
fix carried forward by that jump was gated out). This is the delayed-innovation method: exact
when no other update moved the states between t_m and now, and slightly conservative otherwise
(P now is larger than P then). A full re-run from t_m (EKF3's delayed horizon) would cost 200
predicts per fix. A fix older than the history is refused as implausible.

Rejections, counted per sensor (``imu``, ``mag``, ``depth``, ``dvl``, ``usbl``): non-finite
values; implausible ones (out of range, out of time order or more than 5 s ahead of the filter,
no bottom lock, a DVL repeating the same velocity of 5 cm/s or more to the last bit: stuck);
gated out. A jump of
the sensors' time beyond 5 s is taken once two IMU samples in a row agree on it (an outage
ended, the sender restarted); a single bad time stamp never moves the filter. A state or
covariance that would turn non-finite is never kept. After ``EK3_POS_RST_S`` seconds of USBL fixes
all gated out the position is reset to the fix (the filter, not the USBL, was wrong: EKF3 resets
on its GPS the same way).

**Current**: a bottom-locked DVL (the simulator's, most work-class ROVs') measures the velocity
over ground; the thrust and hull model say the velocity through the water, so with both the current
c is observable (the thrust holds the vehicle against it): reported in
``NavEstimate.current_north_m_s`` / ``current_east_m_s``, which the controllers' drag feed-forward
reads. It also takes the model's own steady error on a leg (the current is "what makes the model
agree with the DVL"). That share is the model's error along the body axes, so a turn rotates it out
of place: the current's random walk (``EK3_CURR_P_NSE``) grows by ``EK3_CURR_R_NSE`` × r more while
the vehicle turns, and the current re-learns the new leg's share in the seconds after the turn
instead of over the whole leg. ``tests/test_dvl_outage_aided.py``'s 60 s outage (the third leg,
after two turns) ended 0.23 / 0.69 / 0.75 m off (seeds 1–3, σ 1.7 m) with both; with the random
walk alone 1.03 / 0.60 / 1.57 m at 0.005 m/s/√s (the sway's share not yet re-learnt) and 0.52 /
1.01 / 0.66 m at 0.01 (σ 3.0 m), which also let the current take a thruster's loss the
effectiveness fit must see (``tests/test_effectiveness.py``: half thrust on H3 estimated 0.601,
0.571 at 0.005, 0.558 with both, 0.548 with the aiding off). With the model aiding off nothing
observes c: it stays at 0, as the velocity bias between DVL and USBL these two states held before
did with a bottom-locked DVL (its 5 mm/s prior, the DVL's own error, never moved); the controllers
then reject the current by integral action alone.

Health (as ArduSub's ``position_ok()``): position_ok once a fix has been taken and the position's 1σ
(the larger principal axis) is within ``EK3_POS_OK_M``; depth_ok, heading_ok, velocity_ok likewise
from their variances and thresholds. Without USBL the position is dead-reckoned on the DVL and its
covariance grows with the velocity and heading uncertainty; without DVL too it grows with the
current's uncertainty (model-aided: about 1.7 m in 60 s on a leg) or as the integral of a random
walk (the aiding off), and position_ok goes false past ``EK3_POS_OK_M``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from autopilot.attitude import AttitudeFilter
from autopilot.hull_model import HullModel, ThrustLag
from autopilot.kalman import ExtendedKalmanFilter
from autopilot.params import ParamDef
from autopilot.sensors import (
    DvlMeasurement,
    ImuMeasurement,
    Measurement,
    UsblMeasurement,
)
from hal.frames import wrap_pi
from hal.vehicle import VehicleDescription

N, E, D, PSI, U, V, W, R_, BR, CN, CE = range(11)
DIM_X = 11
SENSORS = ("imu", "mag", "depth", "dvl", "usbl")
"""The sensors whose measurements the estimator counts."""

_HISTORY_S = 2.0
MODEL_PERIOD_S = 0.01
"""The vehicle model's terms (thrust through the lag, hull forces, their Jacobian) are evaluated
at most this often (100 Hz, as EKF3 predicts on accumulated IMU data while the loop runs at
400 Hz), and held in between: the hull changes little in 10 ms, its time constants are 0.2 s."""
_MAX_PREDICT_S = 0.05
"""A gap between measurements is predicted in steps no longer than this (linearisation)."""
_TIME_SLACK_S = 0.01
"""A measurement may be this much older than the filter's time (same frame, other order)."""
_MAX_TIME_JUMP_S = 5.0
"""A measurement more than this ahead of the filter's time is implausible (a bad time stamp
would otherwise drag the filter into the future, where every true measurement is too old),
unless the IMU confirms the new time (see :meth:`Estimator._time_jump`)."""
_JUMP_CONFIRM_S = 1.0
"""Two IMU samples at most this far apart confirm a jump of the time (the sensors came back
after an outage, or their sender restarted)."""
_MAX_PREDICT_STEPS = 200
"""Most steps one prediction takes: a longer gap is predicted in longer steps."""
_DVL_STUCK_REPEATS = 3
"""A DVL velocity of at least :data:`_DVL_STUCK_MIN_M_S` repeated to the last bit this many times
more is stuck (a hung driver re-sends its last report): a DVL's noise, even at the mm/s
resolution of its output, does not repeat the same three components four times running while
the vehicle moves."""
_DVL_STUCK_MIN_M_S = 0.05
"""Slower than this (on every axis) a repeated velocity is not suspect: a vehicle at rest on the
seabed may well read 0 mm/s again and again."""
_ACCEL_SMOOTHING_S = 0.5
"""Time constant (s) of the smoothed body acceleration ν̇ the attitude filter removes from f."""
_DEPTH_RANGE_M = (-5.0, 11000.0)
_DVL_SPEED_MAX_M_S = 10.0
_POSITION_RANGE_M = 1.0e6
# The gyro z bias starts at 2 mrad/s (0.11°/s), a MEMS gyro's residual after its start-up
# calibration (the simulator's: 0.5 mrad/s): with 10 mrad/s it took the drift of the
# tilt-compensated heading, while roll and pitch converge (×tan 70° of dip at Gdynia), for a
# bias: −0.28°/s 3 s after start against a true −0.03°/s, and the heading ran 1° ahead after a
# fast yaw (bench/bench_pilot_stopping.py).
# The current starts at 0 ± 0.5 m/s (a strong tidal stream is 1 m/s).
_INITIAL_SIGMA = {N: 1.0e3, E: 1.0e3, D: 1.0e2, PSI: math.pi, U: 1.0, V: 1.0, W: 1.0, R_: 0.5,
                  BR: 0.002, CN: 0.5, CE: 0.5}
GDYNIA_DECLINATION_RAD = math.atan2(0.018, 0.172)
"""Declination of the Earth field at Gdynia (about +6°), the default origin of the simulator and
the autopilot: ``COMPASS_DEC``'s default. Set it for another site."""

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("EK3_VEL_AID", 1, 0, 1, "",
             "Surge and sway velocity prediction: 0 a random walk (EK3_ACC_P_NSE), 1 the vehicle"
             " model from the thrust (EK3_MODEL_P_NSE)", integer=True),
    ParamDef("EK3_MODEL_P_NSE", 0.05, 0.001, 2.0, "m/s/s",
             "Vehicle model error: process noise of surge and sway when EK3_VEL_AID = 1"),
    ParamDef("EK3_ACC_P_NSE", 0.2, 0.01, 2.0, "m/s/s",
             "Unmodelled acceleration: process noise of the velocity random walk (heave; surge"
             " and sway too when EK3_VEL_AID = 0)"),
    ParamDef("EK3_ANGACC_P_NSE", 0.5, 0.01, 5.0, "rad/s/s",
             "Unmodelled angular acceleration: process noise of the yaw rate"),
    ParamDef("EK3_GYRO_P_NSE", 0.005, 0.0001, 0.1, "rad/s", "Gyro z noise (1 sigma)"),
    ParamDef("EK3_GBIAS_P_NSE", 1.0e-4, 1.0e-6, 1.0e-2, "rad/s/s",
             "Process noise of the gyro z bias"),
    ParamDef("EK3_CURR_P_NSE", 0.005, 0.0, 0.1, "m/s/s",
             "Process noise of the sea current (north, east)"),
    ParamDef("EK3_CURR_R_NSE", 0.15, 0.0, 1.0, "m/s/s/(rad/s)",
             "Process noise of the sea current per rad/s of yaw rate: the model error it holds"
             " turns with the vehicle"),
    ParamDef("COMPASS_M_NSE", 0.01, 0.0005, 0.5, "gauss", "Magnetometer noise (1 sigma)"),
    ParamDef("COMPASS_DEC", GDYNIA_DECLINATION_RAD, -math.pi, math.pi, "rad",
             "Magnetic declination, east positive (default: Gdynia's)"),
    ParamDef("EK3_ALT_M_NSE", 0.05, 0.001, 5.0, "m", "Depth (pressure) noise (1 sigma)"),
    ParamDef("EK3_POSNE_M_NSE", 0.5, 0.05, 20.0, "m",
             "USBL horizontal noise (1 sigma); a larger reported accuracy is used instead"),
    ParamDef("EK3_VIS_VERR_MIN", 0.05, 0.001, 1.0, "m/s",
             "DVL velocity noise (1 sigma) at full confidence"),
    ParamDef("EK3_VIS_VERR_MAX", 0.5, 0.01, 5.0, "m/s",
             "DVL velocity noise (1 sigma) at the lowest accepted confidence"),
    ParamDef("VISO_QUAL_MIN", 10, 0, 100, "%",
             "DVL confidence below which it is ignored (bottom lock lost)", integer=True),
    ParamDef("GPS_DELAY_MS", 500, 0, 1500, "ms",
             "USBL latency: a fix describes the position this long before its time stamp",
             integer=True),
    ParamDef("VISO_DELAY_MS", 0, 0, 500, "ms",
             "DVL latency beyond the middle of its averaging interval", integer=True),
    ParamDef("EK3_POS_I_GATE", 500, 100, 1000, "",
             "USBL gate in standard deviations x 100", integer=True),
    ParamDef("EK3_VEL_I_GATE", 500, 100, 1000, "",
             "DVL gate in standard deviations x 100", integer=True),
    ParamDef("EK3_HGT_I_GATE", 500, 100, 1000, "",
             "Depth gate in standard deviations x 100", integer=True),
    ParamDef("EK3_MAG_I_GATE", 500, 100, 1000, "",
             "Magnetometer gate in standard deviations x 100", integer=True),
    ParamDef("EK3_RATE_I_GATE", 500, 100, 1000, "",
             "Gyro z gate in standard deviations x 100", integer=True),
    ParamDef("EK3_POS_RST_S", 10.0, 1.0, 120.0, "s",
             "USBL fixes all gated out for this long reset the position to the fix"),
    ParamDef("EK3_POS_OK_M", 2.0, 0.1, 50.0, "m", "position_ok: largest position 1 sigma"),
    ParamDef("EK3_HGT_OK_M", 0.3, 0.01, 10.0, "m", "depth_ok: depth 1 sigma"),
    ParamDef("EK3_YAW_OK_DEG", 5.0, 0.5, 45.0, "deg", "heading_ok: heading 1 sigma"),
    ParamDef("EK3_VEL_OK_M_S", 0.2, 0.01, 2.0, "m/s", "velocity_ok: largest velocity 1 sigma"),
    ParamDef("AHRS_RP_P", 0.5, 0.01, 5.0, "1/s",
             "Roll/pitch: how fast the accelerometer corrects the gyro (1/time constant)"),
    ParamDef("AHRS_RP_I", 0.02, 0.0, 1.0, "1/s/s", "Roll/pitch gyro bias learning rate"),
)


@dataclass(frozen=True)
class EstimatorConfig:
    """The filter's tunables in SI units (see :data:`PARAMETERS` for names and meaning)."""

    model_aided: bool = True
    model_noise_m_s2: float = 0.05
    accel_noise_m_s2: float = 0.2
    angular_accel_noise_rad_s2: float = 0.5
    gyro_noise_rad_s: float = 0.005
    gyro_bias_noise_rad_s2: float = 1.0e-4
    current_noise_m_s2: float = 0.005
    current_yaw_noise_m_s2_rad_s: float = 0.15
    mag_noise_gauss: float = 0.01
    declination_rad: float = GDYNIA_DECLINATION_RAD
    depth_noise_m: float = 0.05
    usbl_noise_m: float = 0.5
    dvl_noise_min_m_s: float = 0.05
    dvl_noise_max_m_s: float = 0.5
    dvl_confidence_min: float = 0.1
    usbl_latency_s: float = 0.5
    dvl_latency_s: float = 0.0
    usbl_gate_sigma: float = 5.0
    dvl_gate_sigma: float = 5.0
    depth_gate_sigma: float = 5.0
    mag_gate_sigma: float = 5.0
    rate_gate_sigma: float = 5.0
    position_reset_s: float = 10.0
    position_ok_m: float = 2.0
    depth_ok_m: float = 0.3
    heading_ok_rad: float = math.radians(5.0)
    velocity_ok_m_s: float = 0.2
    attitude_k_p: float = 0.5
    attitude_k_i: float = 0.02

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> EstimatorConfig:
        """From parameter values (missing names take their defaults; see :data:`PARAMETERS`)."""
        v = {p.name: float(values.get(p.name, p.default)) for p in PARAMETERS}
        return cls(
            model_aided=v["EK3_VEL_AID"] >= 1.0, model_noise_m_s2=v["EK3_MODEL_P_NSE"],
            accel_noise_m_s2=v["EK3_ACC_P_NSE"], angular_accel_noise_rad_s2=v["EK3_ANGACC_P_NSE"],
            gyro_noise_rad_s=v["EK3_GYRO_P_NSE"], gyro_bias_noise_rad_s2=v["EK3_GBIAS_P_NSE"],
            current_noise_m_s2=v["EK3_CURR_P_NSE"],
            current_yaw_noise_m_s2_rad_s=v["EK3_CURR_R_NSE"], mag_noise_gauss=v["COMPASS_M_NSE"],
            declination_rad=v["COMPASS_DEC"], depth_noise_m=v["EK3_ALT_M_NSE"],
            usbl_noise_m=v["EK3_POSNE_M_NSE"], dvl_noise_min_m_s=v["EK3_VIS_VERR_MIN"],
            dvl_noise_max_m_s=max(v["EK3_VIS_VERR_MAX"], v["EK3_VIS_VERR_MIN"]),
            dvl_confidence_min=v["VISO_QUAL_MIN"] / 100.0,
            usbl_latency_s=v["GPS_DELAY_MS"] / 1000.0, dvl_latency_s=v["VISO_DELAY_MS"] / 1000.0,
            usbl_gate_sigma=v["EK3_POS_I_GATE"] / 100.0, dvl_gate_sigma=v["EK3_VEL_I_GATE"] / 100.0,
            depth_gate_sigma=v["EK3_HGT_I_GATE"] / 100.0,
            mag_gate_sigma=v["EK3_MAG_I_GATE"] / 100.0,
            rate_gate_sigma=v["EK3_RATE_I_GATE"] / 100.0, position_reset_s=v["EK3_POS_RST_S"],
            position_ok_m=v["EK3_POS_OK_M"], depth_ok_m=v["EK3_HGT_OK_M"],
            heading_ok_rad=math.radians(v["EK3_YAW_OK_DEG"]),
            velocity_ok_m_s=v["EK3_VEL_OK_M_S"], attitude_k_p=v["AHRS_RP_P"],
            attitude_k_i=v["AHRS_RP_I"])


@dataclass(frozen=True)
class NavEstimate:
    """The estimate at ``time_s``: position (m, NED about the origin; depth positive down), ZYX
    attitude (rad, yaw in (−π, π]), body velocity over ground (m/s), bias-corrected body rates
    (rad/s), the sea current (m/s, NED; see the module docstring), health
    flags and the 1σ behind them."""

    time_s: float
    north_m: float
    east_m: float
    depth_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    u_m_s: float
    v_m_s: float
    w_m_s: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float
    current_north_m_s: float
    current_east_m_s: float
    position_ok: bool
    depth_ok: bool
    heading_ok: bool
    velocity_ok: bool
    position_sigma_m: float
    depth_sigma_m: float
    heading_sigma_rad: float
    velocity_sigma_m_s: float


@dataclass(frozen=True)
class SensorCounters:
    """What became of one sensor's measurements."""

    accepted: int = 0
    rejected_nonfinite: int = 0
    rejected_implausible: int = 0
    rejected_gate: int = 0


class _Counts:
    """Mutable counters of one sensor (snapshotted into :class:`SensorCounters`)."""

    __slots__ = ("accepted", "rejected_nonfinite", "rejected_implausible", "rejected_gate")

    def __init__(self) -> None:
        self.accepted = 0
        self.rejected_nonfinite = 0
        self.rejected_implausible = 0
        self.rejected_gate = 0

    def snapshot(self) -> SensorCounters:
        return SensorCounters(self.accepted, self.rejected_nonfinite, self.rejected_implausible,
                              self.rejected_gate)


def _heading_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z − h(x) for a heading, wrapped into (−π, π]."""
    return np.array([[wrap_pi(float(a[0, 0]) - float(b[0, 0]))]])


def _selection(*indices: int) -> np.ndarray:
    H = np.zeros((len(indices), DIM_X))
    for row, index in enumerate(indices):
        H[row, index] = 1.0
    return H


class NavEKF(ExtendedKalmanFilter):  # type: ignore[misc]  # filterpy ships no type hints
    """filterpy's EKF with this model's non-linear step (:meth:`predict_x`) and a gated update.

    ``phi``, ``theta`` (rad) and ``p``, ``q`` (rad/s) are the attitude filter's values for the
    step; ``dt`` (s) its length; ``hull`` the vehicle model that predicts surge and sway (None:
    random walks) and ``tau_xy`` the thrust's X, Y (N, body) over the step. F, Q are rebuilt by
    :meth:`set_step` before each ``predict``. ``corrected`` sums what the updates moved each
    state (x⁺ − x⁻), so x − ``corrected`` changes by the predictions alone.
    """

    x: np.ndarray
    P: np.ndarray
    F: np.ndarray
    Q: np.ndarray
    _I: np.ndarray

    def __init__(self) -> None:
        super().__init__(dim_x=DIM_X, dim_z=1)
        self.phi = 0.0
        self.theta = 0.0
        self.p = 0.0
        self.q = 0.0
        self.dt = 0.0
        self.q_diag = np.zeros(DIM_X)
        self.hull: HullModel | None = None
        self.current_yaw_noise = 0.0
        """Process noise of the current per rad/s of yaw rate (m/s/s per rad/s)."""
        self.corrected = np.zeros(DIM_X)
        self.tau_xy = (0.0, 0.0)
        self._accel_uv = (0.0, 0.0)
        self._model_rows = np.zeros((2, DIM_X))
        """∂(u̇, v̇)/∂x of the model's last evaluation (1/s and so on)."""
        self._model_age_s = 0.0

    def set_step(self, dt: float) -> None:
        """F (Jacobian of one step of ``dt`` s at the present x) and Q for the next predict."""
        x = self.x
        psi = float(x[PSI, 0])
        u, v, w = float(x[U, 0]), float(x[V, 0]), float(x[W, 0])
        cphi, sphi = math.cos(self.phi), math.sin(self.phi)
        cth, sth = math.cos(self.theta), math.sin(self.theta)
        cpsi, spsi = math.cos(psi), math.sin(psi)
        # rows N, E of R(φ, θ, ψ); row D does not depend on ψ
        a, b, c = cth, sth * sphi, sth * cphi
        F = self.F
        F[:] = self._I
        r11, r12, r13 = cpsi * a, -spsi * cphi + cpsi * b, spsi * sphi + cpsi * c
        r21, r22, r23 = spsi * a, cpsi * cphi + spsi * b, -cpsi * sphi + spsi * c
        F[N, PSI] = -dt * (r21 * u + r22 * v + r23 * w)  # ∂R/∂ψ: row N is −row E, row E is row N
        F[E, PSI] = dt * (r11 * u + r12 * v + r13 * w)
        F[N, U], F[N, V], F[N, W] = dt * r11, dt * r12, dt * r13
        F[E, U], F[E, V], F[E, W] = dt * r21, dt * r22, dt * r23
        r31, r32, r33 = -sth, cth * sphi, cth * cphi
        F[D, U], F[D, V], F[D, W] = dt * r31, dt * r32, dt * r33
        F[PSI, R_] = dt * cphi / cth
        hull = self.hull
        if hull is not None:
            if self._model_age_s <= 1e-9:      # the model at MODEL_PERIOD_S, as EKF3's predict
                nu = (u, v, w, self.p, self.q, float(x[R_, 0]))
                rotation_t = ((r11, r21, r31), (r12, r22, r32), (r13, r23, r33))
                current = (float(x[CN, 0]), float(x[CE, 0]))
                fx, fy, _ = hull.forces(nu, rotation_t, current)
                gx, gy = hull.restoring_xy(self.phi, self.theta)
                mu, mv = hull.mass[0], hull.mass[1]
                tx, ty = self.tau_xy
                self._accel_uv = ((tx - fx - gx) / mu, (ty - fy - gy) / mv)
                jx, jy = hull.surge_sway_jacobian(nu, rotation_t, current)
                self._model_rows[0, _MODEL_COLUMNS] = np.array(jx) * (-1.0 / mu)
                self._model_rows[1, _MODEL_COLUMNS] = np.array(jy) * (-1.0 / mv)
                self._model_age_s = MODEL_PERIOD_S
            self._model_age_s -= dt
            F[U:V + 1] += dt * self._model_rows
        self.dt = dt
        np.multiply(self.q_diag, dt, out=self.Q.reshape(-1)[:: DIM_X + 1])
        if hull is not None:    # the model's error the current holds turns with the body
            turning = self.current_yaw_noise * float(x[R_, 0])
            self.Q[CN, CN] += turning * turning * dt
            self.Q[CE, CE] += turning * turning * dt

    def predict_x(self, u: object = 0) -> None:
        """The non-linear step: position by the rotated body velocity, heading by the Euler yaw
        rate, surge and sway by the vehicle model (the acceleration :meth:`set_step` found;
        random walks without a model); the other states are random walks."""
        x, dt = self.x, self.dt
        F = self.F
        cphi, cth = math.cos(self.phi), math.cos(self.theta)
        vel = x[U:W + 1, 0]
        # F's velocity columns hold dt · R, so dt · R ν is one small product
        x[N:D + 1, 0] += F[N:D + 1, U:W + 1] @ vel
        if self.hull is not None:
            x[U, 0] += dt * self._accel_uv[0]
            x[V, 0] += dt * self._accel_uv[1]
        psi_rate = (self.q * math.sin(self.phi) + float(x[R_, 0]) * cphi) / cth
        x[PSI, 0] = wrap_pi(float(x[PSI, 0]) + dt * psi_rate)

    def gated_update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate_sigma: float,
                     residual: Callable[[np.ndarray, np.ndarray], np.ndarray] = np.subtract,
                     ) -> bool:
        """The EKF update for a linear h = H x (filterpy's ``update`` equations, Joseph form:
        S = H P Hᵀ + R, K = P Hᵀ S⁻¹, x += K y, P = (I − K H) P (I − K H)ᵀ + K R Kᵀ), if the
        innovation's Mahalanobis distance √(yᵀ S⁻¹ y) is within ``gate_sigma``; False (and
        nothing changed) if it is not, or if the result would not be finite.

        Why not ``ExtendedKalmanFilter.update`` itself: it computes S only after we need it for
        the gate (so S and its inverse twice), inverts a 1×1 S through scipy's checked ``inv``,
        ``deepcopy``s z and calls Jacobian callbacks. Replaying the tests' run, a 400 Hz frame
        (predict, gyro update, and the mag/depth/DVL/USBL updates due) took 61 µs at the median
        with the gate plus filterpy's ``update``, 38 µs with this; ``bench/bench_autopilot.py``
        prints both. Same equations and attributes (``y``, ``S``, ``SI``, ``K``, ``x_post``,
        ``P_post``).
        """
        x, P = self.x, self.P
        y = residual(z, H @ x)
        PHT = P @ H.T
        S = H @ PHT + R
        if S.shape == (1, 1):
            s = S[0, 0]
            if not s > 0.0:
                return False
            SI = np.array([[1.0 / s]])
        else:
            try:
                SI = np.linalg.inv(S)
            except np.linalg.LinAlgError:
                return False
        d2 = (y.T @ SI @ y).item()
        if not d2 <= gate_sigma * gate_sigma:
            return False
        K = PHT @ SI
        x_new = x + K @ y
        I_KH = self._I - K @ H
        P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
        if not (np.isfinite(x_new).all() and np.isfinite(P_new).all()):
            return False
        x_new[PSI, 0] = wrap_pi(float(x_new[PSI, 0]))
        self.y, self.S, self.SI, self.K, self.R = y, S, SI, K, R
        self.corrected += (x_new - x)[:, 0]
        self.x = self.x_post = x_new
        self.P = self.P_post = P_new
        self._mahalanobis = math.sqrt(d2)
        return True


_MODEL_COLUMNS = np.array([U, V, W, R_, CN, CE, PSI])
"""The states the hull's X and Y depend on, in the order of ``HullModel.surge_sway_jacobian``."""
_H_RATE = _selection(R_) + _selection(BR)
_H_HEADING = _selection(PSI)
_H_DEPTH = _selection(D)
_H_DVL = _selection(U, V, W)
_H_USBL = _selection(N, E)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class Estimator:
    """The vehicle's navigation estimate from its sensors (see the module docstring).

    :meth:`process` takes measurements in time order (as the sensor link delivers them);
    :meth:`thrust` the thrusts commanded, once a loop step; :meth:`estimate` reads the present
    state. Nothing here reads a clock: time is the measurements' own. ``vehicle``: the
    description whose hull and thrusters predict surge and sway (with ``EK3_VEL_AID`` = 1);
    None, or the parameter 0: random walks.
    """

    def __init__(self, config: EstimatorConfig | None = None,
                 vehicle: VehicleDescription | None = None) -> None:
        self.config = c = config or EstimatorConfig()
        self.kf = kf = NavEKF()
        kf.P = np.diag([_INITIAL_SIGMA[i] ** 2 for i in range(DIM_X)])
        kf.q_diag = np.zeros(DIM_X)
        kf.q_diag[[U, V, W]] = c.accel_noise_m_s2 ** 2
        self._lag: ThrustLag | None = None
        self._lag_s = 0.0
        if vehicle is not None and c.model_aided:
            kf.hull = HullModel(vehicle)
            kf.q_diag[[U, V]] = c.model_noise_m_s2 ** 2
            kf.current_yaw_noise = c.current_yaw_noise_m_s2_rad_s
            self._lag = ThrustLag(vehicle)
            self._B_x, self._B_y = vehicle.configuration_matrix()[:2].tolist()
        zeros = [0.0] * (0 if vehicle is None else len(vehicle.thrusters))
        self._command: tuple[list[float], list[float], list[float]] = (zeros, zeros, zeros)
        kf.q_diag[R_] = c.angular_accel_noise_rad_s2 ** 2
        kf.q_diag[BR] = c.gyro_bias_noise_rad_s2 ** 2
        kf.q_diag[[CN, CE]] = c.current_noise_m_s2 ** 2
        self.attitude = AttitudeFilter(c.attitude_k_p, c.attitude_k_i)
        self.time_s: float | None = None
        self.p_rad_s = 0.0
        self.q_rad_s = 0.0
        self._velocity = (0.0, 0.0, 0.0)
        self._velocity_rate = (0.0, 0.0, 0.0)
        self._R_rate = np.array([[c.gyro_noise_rad_s ** 2]])
        self._R_depth = np.array([[c.depth_noise_m ** 2]])
        self._counts = {name: _Counts() for name in SENSORS}
        self._have_heading = False
        self._have_depth = False
        self._have_position = False
        self._usbl_rejected_since_s: float | None = None
        self._hist_t: list[float] = []
        self._hist_x: list[tuple[float, ...]] = []
        self._jump_s: float | None = None
        self._dvl_last: tuple[float, float, float] | None = None
        self._dvl_repeats = 0

    # ----------------------------------------------------------------------------- time update

    def _predict_to(self, t_s: float) -> None:
        kf = self.kf
        if self.time_s is None:
            self.time_s = t_s
            self._remember()
            return
        remaining = t_s - self.time_s
        if self._lag is not None and remaining > 1e-9:
            self._lag_s += remaining
            if self._lag_s >= MODEL_PERIOD_S - 1e-9:    # at MODEL_PERIOD_S, the interval's
                command, p_diag, known = self._command    # latest command over it
                force = [p * f + k for p, f, k in zip(
                    p_diag, self._lag.step(command, self._lag_s), known, strict=True)]
                kf.tau_xy = (sum(b * f for b, f in zip(self._B_x, force, strict=True)),
                             sum(b * f for b, f in zip(self._B_y, force, strict=True)))
                self._lag_s = 0.0
        longest = max(_MAX_PREDICT_S, remaining / _MAX_PREDICT_STEPS)
        while remaining > 1e-9:
            dt = min(remaining, longest)
            kf.set_step(dt)
            kf.predict()
            remaining -= dt
        self.time_s = t_s
        self._remember()

    def thrust(self, thrusts_n: Sequence[float], driven: bool, p_diag: Sequence[float],
               known_n: Sequence[float]) -> None:
        """The thrusts (N, thruster order) commanded from now until the next call and whether
        they are driven (else every ESC is at neutral), the allocator's P (readiness ×
        effectiveness: the share of its command each thruster gives) and the force (N) of each
        failed thruster that still pushes: the τ the model predicts the velocity with (the
        thrusters' lag is this estimator's own, :class:`~autopilot.hull_model.ThrustLag`).
        Ignored without a model."""
        if self._lag is not None:
            self._command = ([float(f) for f in thrusts_n] if driven else [0.0] * len(thrusts_n),
                             [float(p) for p in p_diag], [float(k) for k in known_n])

    def _not_before(self, t_s: float) -> float:
        """``t_s``, or the filter's time if ``t_s`` is (slightly) older: time never goes back."""
        return t_s if self.time_s is None else max(t_s, self.time_s)

    def _predicted(self) -> tuple[float, float, float, float, float]:
        """(N, E, u, v, w) less every update's correction: between two times it changes by the
        predicted motion alone, so a delayed measurement is carried forward by that and not by
        the corrections made since (after an outage the first ones are large)."""
        x, c = self.kf.x, self.kf.corrected
        return (float(x[N, 0] - c[N]), float(x[E, 0] - c[E]), float(x[U, 0] - c[U]),
                float(x[V, 0] - c[V]), float(x[W, 0] - c[W]))

    def _remember(self) -> None:
        t, hx = self._hist_t, self._hist_x
        t.append(self.time_s or 0.0)
        hx.append(self._predicted())
        if t[-1] - t[0] > 2.0 * _HISTORY_S:
            cut = bisect.bisect_left(t, t[-1] - _HISTORY_S)
            del t[:cut]
            del hx[:cut]

    def _past(self, t_s: float) -> tuple[float, ...] | None:
        """The remembered (N, E, u, v, w) at ``t_s`` (linear between entries), None if older
        than the history."""
        t, hx = self._hist_t, self._hist_x
        if not t or t_s < t[0] - 1e-9:
            return None
        i = bisect.bisect_left(t, t_s)
        if i >= len(t):
            return hx[-1]
        if i == 0 or t[i] - t_s < 1e-9:
            return hx[i]
        a = (t_s - t[i - 1]) / (t[i] - t[i - 1])
        return tuple(p + a * (q - p) for p, q in zip(hx[i - 1], hx[i], strict=True))

    # ---------------------------------------------------------------------------- measurements

    def process(self, m: Measurement) -> bool:
        """Predict to ``m.time_s``, then update with ``m``. False if it was rejected (counted
        per sensor). Measurements the filter does not use (battery, leak) are ignored: True."""
        if isinstance(m, ImuMeasurement):
            return self._imu(m)
        if isinstance(m, DvlMeasurement):
            return self._dvl(m)
        if isinstance(m, UsblMeasurement):
            return self._usbl(m)
        return True

    def _in_time(self, count: _Counts, t_s: float) -> bool:
        if not math.isfinite(t_s):
            count.rejected_nonfinite += 1
            return False
        if self.time_s is not None and not (self.time_s - _TIME_SLACK_S <= t_s
                                            <= self.time_s + _MAX_TIME_JUMP_S):
            count.rejected_implausible += 1
            return False
        return True

    def _time_jump(self, t_s: float) -> None:
        """An IMU sample at ``t_s``, beyond the time window of :meth:`_in_time`: the second
        such sample in a row within :data:`_JUMP_CONFIRM_S` of the first says the sensors' time
        really moved (an outage longer than the window, a restarted sender). The filter then
        goes there: forward by predicting across the gap, backward by taking the new time (its
        history, on the old time, is dropped)."""
        first, self._jump_s = self._jump_s, t_s
        if first is None or not 0.0 < t_s - first <= _JUMP_CONFIRM_S:
            return
        self._jump_s = None
        assert self.time_s is not None
        if first > self.time_s:
            self._predict_to(first)
        else:
            self.time_s = first
            self._hist_t.clear()
            self._hist_x.clear()
            self._remember()

    def _imu(self, m: ImuMeasurement) -> bool:
        count = self._counts["imu"]
        if not _finite(*m.accel_m_s2, *m.gyro_rad_s):
            count.rejected_nonfinite += 1
            return False
        if not self._in_time(count, m.time_s):
            if math.isfinite(m.time_s):
                self._time_jump(m.time_s)
            return False
        self._jump_s = None
        kf, x = self.kf, self.kf.x
        dt = 0.0 if self.time_s is None else max(0.0, m.time_s - self.time_s)
        r = float(x[R_, 0])
        velocity = (float(x[U, 0]), float(x[V, 0]), float(x[W, 0]))
        if dt > 0.0:  # ν̇ for the attitude filter: the estimate's velocity change, smoothed
            a = min(1.0, dt / _ACCEL_SMOOTHING_S)
            (ru, rv, rw), (u0, v0, w0) = self._velocity_rate, self._velocity
            self._velocity_rate = (ru + a * ((velocity[0] - u0) / dt - ru),
                                   rv + a * ((velocity[1] - v0) / dt - rv),
                                   rw + a * ((velocity[2] - w0) / dt - rw))
        self._velocity = velocity
        p, q = self.attitude.update(dt, m.gyro_rad_s, m.accel_m_s2, r, velocity,
                                    self._velocity_rate)
        kf.phi, kf.theta, kf.p, kf.q = self.attitude.phi, self.attitude.theta, p, q
        self.p_rad_s, self.q_rad_s = p, q
        self._predict_to(self._not_before(m.time_s))
        gz = m.gyro_rad_s[2]
        if kf.gated_update(np.array([[gz]]), _H_RATE, self._R_rate, self.config.rate_gate_sigma):
            count.accepted += 1
        else:
            count.rejected_gate += 1
        if m.mag_gauss is not None:
            self._mag(m.mag_gauss)
        if m.depth_m is not None:
            self._depth(m.depth_m)
        return True

    def _mag(self, mag: tuple[float, float, float]) -> None:
        count = self._counts["mag"]
        if not _finite(*mag):
            count.rejected_nonfinite += 1
            return
        mx, my, mz = mag
        phi, theta = self.attitude.phi, self.attitude.theta
        cphi, sphi = math.cos(phi), math.sin(phi)
        # the field levelled by roll and pitch (R_y(θ) R_x(φ) m): its heading is ψ − declination
        hx = mx * math.cos(theta) + (my * sphi + mz * cphi) * math.sin(theta)
        hy = my * cphi - mz * sphi
        horizontal = math.hypot(hx, hy)
        if horizontal < 1e-3:
            count.rejected_implausible += 1
            return
        heading = wrap_pi(math.atan2(-hy, hx) + self.config.declination_rad)
        sigma = self.config.mag_noise_gauss / horizontal
        kf = self.kf
        if not self._have_heading:
            self._reset(PSI, heading, sigma)
            self._have_heading = True
            count.accepted += 1
            return
        if kf.gated_update(np.array([[heading]]), _H_HEADING, np.array([[sigma * sigma]]),
                           self.config.mag_gate_sigma, residual=_heading_residual):
            count.accepted += 1
        else:
            count.rejected_gate += 1

    def _depth(self, depth_m: float) -> None:
        count = self._counts["depth"]
        if not math.isfinite(depth_m):
            count.rejected_nonfinite += 1
            return
        if not _DEPTH_RANGE_M[0] <= depth_m <= _DEPTH_RANGE_M[1]:
            count.rejected_implausible += 1
            return
        if not self._have_depth:
            self._reset(D, depth_m, self.config.depth_noise_m)
            self._have_depth = True
            count.accepted += 1
            return
        if self.kf.gated_update(np.array([[depth_m]]), _H_DEPTH, self._R_depth,
                                self.config.depth_gate_sigma):
            count.accepted += 1
        else:
            count.rejected_gate += 1

    def _dvl(self, m: DvlMeasurement) -> bool:
        count = self._counts["dvl"]
        c = self.config
        if not _finite(*m.velocity_m_s, m.dt_s, m.confidence):
            count.rejected_nonfinite += 1
            return False
        if not self._in_time(count, m.time_s):
            return False
        if (not 0.0 < m.dt_s <= 10.0 or not c.dvl_confidence_min <= m.confidence <= 1.0
                or max(abs(v) for v in m.velocity_m_s) > _DVL_SPEED_MAX_M_S):
            count.rejected_implausible += 1
            return False
        if m.velocity_m_s == self._dvl_last:
            self._dvl_repeats += 1
        else:
            self._dvl_last, self._dvl_repeats = m.velocity_m_s, 0
        if (self._dvl_repeats >= _DVL_STUCK_REPEATS
                and max(abs(v) for v in m.velocity_m_s) >= _DVL_STUCK_MIN_M_S):
            count.rejected_implausible += 1
            return False
        self._predict_to(self._not_before(m.time_s))
        past = self._past(m.time_s - 0.5 * m.dt_s - c.dvl_latency_s)
        if past is None:
            count.rejected_implausible += 1
            return False
        quality = (m.confidence - c.dvl_confidence_min) / max(1e-9, 1.0 - c.dvl_confidence_min)
        sigma = c.dvl_noise_max_m_s + (c.dvl_noise_min_m_s - c.dvl_noise_max_m_s) * quality
        kf = self.kf
        now = self._predicted()
        # carry the velocity seen at the interval's middle forward by the predicted change since
        z = np.array([[m.velocity_m_s[0] + now[2] - past[2]],
                      [m.velocity_m_s[1] + now[3] - past[3]],
                      [m.velocity_m_s[2] + now[4] - past[4]]])
        if kf.gated_update(z, _H_DVL, np.eye(3) * sigma * sigma, c.dvl_gate_sigma):
            count.accepted += 1
            return True
        count.rejected_gate += 1
        return False

    def _usbl(self, m: UsblMeasurement) -> bool:
        count = self._counts["usbl"]
        c = self.config
        if not _finite(m.north_m, m.east_m, m.horizontal_accuracy_m):
            count.rejected_nonfinite += 1
            return False
        if not self._in_time(count, m.time_s):
            return False
        if (max(abs(m.north_m), abs(m.east_m)) > _POSITION_RANGE_M
                or m.horizontal_accuracy_m < 0.0):
            count.rejected_implausible += 1
            return False
        self._predict_to(self._not_before(m.time_s))
        sigma = max(m.horizontal_accuracy_m, c.usbl_noise_m)
        past = self._past(m.time_s - c.usbl_latency_s)
        if past is None:
            count.rejected_implausible += 1
            return False
        kf = self.kf
        now = self._predicted()
        # the fix carried forward by the displacement predicted since its time
        z = np.array([[m.north_m + now[0] - past[0]],
                      [m.east_m + now[1] - past[1]]])
        if not self._have_position:
            self._reset(N, float(z[0, 0]), sigma)
            self._reset(E, float(z[1, 0]), sigma)
            self._have_position = True
            count.accepted += 1
            return True
        if kf.gated_update(z, _H_USBL, np.eye(2) * sigma * sigma, c.usbl_gate_sigma):
            self._usbl_rejected_since_s = None
            count.accepted += 1
            return True
        count.rejected_gate += 1
        if self._usbl_rejected_since_s is None:
            self._usbl_rejected_since_s = m.time_s
        elif m.time_s - self._usbl_rejected_since_s >= c.position_reset_s:
            self._reset(N, float(z[0, 0]), sigma)
            self._reset(E, float(z[1, 0]), sigma)
            self._usbl_rejected_since_s = None
        return False

    def _reset(self, index: int, value: float, sigma: float) -> None:
        """Set one state to a measured value with its variance, uncorrelated with the rest."""
        kf = self.kf
        kf.corrected[index] += value - float(kf.x[index, 0])
        kf.x[index, 0] = value
        kf.P[index, :] = 0.0
        kf.P[:, index] = 0.0
        kf.P[index, index] = sigma * sigma

    # ----------------------------------------------------------------------------------- output

    def estimate(self) -> NavEstimate:
        """The present estimate and its health (see the module docstring)."""
        c = self.config
        x, P = self.kf.x[:, 0], self.kf.P
        a, b, d = P[N, N], P[N, E], P[E, E]
        position_sigma = math.sqrt(max(0.0, 0.5 * (a + d) + math.hypot(0.5 * (a - d), b)))
        depth_sigma = math.sqrt(max(0.0, P[D, D]))
        heading_sigma = math.sqrt(max(0.0, P[PSI, PSI]))
        velocity_sigma = math.sqrt(max(0.0, P[U, U], P[V, V], P[W, W]))
        return NavEstimate(
            time_s=self.time_s or 0.0, north_m=float(x[N]), east_m=float(x[E]),
            depth_m=float(x[D]), roll_rad=self.attitude.phi, pitch_rad=self.attitude.theta,
            yaw_rad=float(x[PSI]), u_m_s=float(x[U]), v_m_s=float(x[V]), w_m_s=float(x[W]),
            p_rad_s=self.p_rad_s, q_rad_s=self.q_rad_s, r_rad_s=float(x[R_]),
            current_north_m_s=float(x[CN]), current_east_m_s=float(x[CE]),
            position_ok=self._have_position and position_sigma <= c.position_ok_m,
            depth_ok=self._have_depth and depth_sigma <= c.depth_ok_m,
            heading_ok=self._have_heading and heading_sigma <= c.heading_ok_rad,
            velocity_ok=velocity_sigma <= c.velocity_ok_m_s,
            position_sigma_m=position_sigma, depth_sigma_m=depth_sigma,
            heading_sigma_rad=heading_sigma, velocity_sigma_m_s=velocity_sigma)

    def counters(self) -> dict[str, SensorCounters]:
        """Per sensor (:data:`SENSORS`): accepted and rejected measurements by reason."""
        return {name: count.snapshot() for name, count in self._counts.items()}
