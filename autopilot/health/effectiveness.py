"""Thruster effectiveness: how much of the thrust asked of each thruster it gives (eᵢ ∈ [0, 1]),
estimated online from the vehicle's motion against what the thrusts and the hull model predict.

Imports ``hal`` (the vehicle description, rotations), ``autopilot.params``,
``autopilot.hull_model`` and filterpy; never ``sim_bridge``. Pure: time is the loop's (the
estimate's), nothing here reads a clock.

Why: a fouled or damaged propeller, a rope around it or a weak motor gives eᵢ < 1 of its thrust
while its ESC reports normal rpm and current, so no telemetry rule of the thruster monitor sees
it (the simulator's ``degraded=F`` fault). Omerdic & Roberts (Control Engineering Practice 12,
2004) accommodate such partial faults with a weighted pseudo-inverse; the allocator does the same
with P = diag(e) (``autopilot.allocation``).

**Model** (Fossen, as the simulator's plant; body frame FRD, SI units), per used DOF j:

    M_jj ν̇_j = Σᵢ B_ji eᵢ fᵢ − [C(ν_r)ν_r + D(ν_r)ν_r]_j + M_jj [ν̇_c]_j

with fᵢ the thrust the command asks for after the thruster's own lag (the description's
``time_constant_s`` on the rpm, thrust ∝ n|n|; the hull terms and the lag are
``autopilot.hull_model``'s, shared with the navigation filter), ν_r = ν − ν_c the velocity
through the water and ν_c = [R(Θ)ᵀ c, 0] the water current c = (c_N, c_E) (NED, m/s) seen from
the body, ν̇_c = −ω × ν_c. The navigation filter's velocity is over ground (a bottom-locked DVL),
and the current dominates the damping at an ROV's speeds (0.3 m/s against 0.5 m/s through the
water), so c is estimated here with e: it is what the thrusts hold the vehicle against (the
navigation filter estimates one too, from the thrust as P says: it takes a weak thruster's loss
for current, so the fit keeps its own). Nothing is differentiated: both sides go through the
same first-order filter H(s) = 1/(T s + 1), T = ``_FILTER_S``, so the left side is
M (ν − H[ν]) / T (Slotine & Li's filtered regressor), and the right side the filtered thrust and
hull terms.

**Estimator**: θ = [e of the judged thrusters, c_N, c_E], a recursive least-squares fit with
exponential forgetting (``THR_EFF_FORGET``, per second) written as filterpy's extended Kalman
filter (the current enters through the damping, non-linearly; RLS with forgetting factor λ is
the Kalman filter with P/λ as its prediction). Its noise is the filtered acceleration's and a
share of the hull force (``_HULL_MODEL_SHARE``): the hull model is known less well than the
thrust, so at speed the fit leans on the lock-in below. Every ``_UPDATE_S`` seconds one vector
update on the used DOFs; the thrusts are lagged as the navigation filter's velocity is, per DOF
(``_ESTIMATE_LAG_S``: u, v from the DVL lag, r from the gyro does not).

**Lock-in on the dither**: on a straight leg the thrusts hold still, and one combination of the e's
gives the same τ as the healthy one, so the slow data cannot tell neighbouring thrusters apart (and
what they say is buried in slow model error: damping, current, trim). The vehicle therefore adds a
small thrust dither in the allocation's null space (``autopilot.health.excitation``: no net τ while
P is right); a thruster that gives less than P says turns it into a force at the dither's frequency.
Over each dither period the update's z, H and the known part are demodulated against cos and sin of
the dither's phase (each period's mean and trend taken out) and give one more fit update on those 2
× 3 amplitudes, weighted by the noise its own innovations show and skipped when its innovation is
far outside that (``_LOCKIN_*``): model errors at that frequency are much smaller than the slow
ones, so this tells the thrusters apart on any track. What keeps it honest:

- persistence of excitation: a direction of θ the thrusts have not excited gains no information
  (its variance is not reduced), and forgetting then lets it grow only up to its prior (the
  covariance is bounded at the prior), so a thruster that is not used keeps its estimate and is
  not judged; a thruster is reported, used or failed only once its 1σ is below ``THR_EFF_SIGMA``
  and it has carried at least ``_JUDGE_SHARE`` of its limit in the last ``_USED_S``;
- bounds: e is held in [0, ``_E_MAX``] (above 1 is model error; the allocator never gets more
  than 1), the current in ±``_CURRENT_MAX_M_S``; a threshold counts only when the estimate has
  stayed past it for ``_REPORT_HOLD_S``;
- model error that is common to all thrusters (the damping 10 % off, a thrust curve off, and
  the slowly estimated current, which trades against a common e on a straight leg) moves every
  e together, so what is reported and used is each e relative to the median of the judged
  thrusters that have not failed (with at least three of them: both shipped frames have four).
  A loss common to every thruster is therefore not judged (it cannot be told from model error),
  nor are two of four thrusters losing the same share at once;
- one out: while a judged thruster is out of the allocation (failed here, or by the thruster
  monitor) and no more judged thrusters are at work than the DOFs fitted (Ukwiał's and
  BlueROV2's three horizontal ones left for X, Y and N), the allocation has no null space among
  them, so there is no dither, and on a straight leg the three e's and the current are five
  unknowns in three equations: the fit learns nothing and judges nothing until the thruster is
  back (on disarm). Fitting on, the paper's track with thruster 3 dead settled on "the water
  moves east at 0.7 m/s with the vehicle and thruster 1 gives 35 %" on its first leg and blamed
  the healthy thruster 1. A second fault while one is out is the thruster monitor's to find.

**Single-fault step isolation** (``autopilot.health.fault_isolation``): a sudden partial fault is
one thruster's, and the fit, which spreads a step's residual over every e, took BlueROV2's thruster
3 for its diagonal neighbour 2 (they push the yaw alike) for a quarter of a minute, and with its
thrusters at their limits (no dither) found nothing until the next turn. So every update's residual
against the effectiveness in use also goes to a step test with one hypothesis per judged thruster;
when one thruster's loss alone explains a large step, the fit restarts from its state before the
step with that loss applied (the jump correction of a generalised likelihood-ratio test), and goes
on from there as before: the lock-in and the slow updates confirm it or move it.

**What is identifiable on the shipped frames**: the DOFs used are X, Y and N, whose velocities
u, v, r the navigation filter measures (DVL, gyro). Z has no identifiable thruster on either frame
(the vertical thrusters' Z columns are parallel: the filter sees their sum only), K and M are
dominated by the restoring moments, whose error (trim, metacentric height) is of the size of the
thrust moments. A thruster is judged when its column in X, Y, N is non-zero and parallel to no
other thruster's there (parallel thrusters are given proportional thrusts by the allocator, so
only their sum is seen). Ukwiał: H1–H4 judged (the four askew columns, no two parallel: with the
current, 6 unknowns that the turns and speed changes of a track excite); V1, V2 not judged (no
X, Y, N). BlueROV2 Heavy: M1–M4 judged (vectored, as Ukwiał's); M5–M8 not judged (Z, K, M only).
A thruster not judged keeps e = 1 and is reported with no confidence (σ = NaN).

**Reporting** (:class:`EffectivenessReport`): eᵢ, its 1σ, and events: "Thruster 2 at 55 % of its
thrust" when a judged thruster's estimate, confident, first falls below ``THR_EFF_REPORT``
(again after it has risen back above it by ``_REPORT_HYSTERESIS``), and "Thruster 2 failed: 15 %
of its thrust" when it falls below ``THR_EFF_FAILED``: it then leaves the readiness mask (the
vehicle's mask is the monitor's and this one's). A failure is latched until disarm, as the
monitor's are; :meth:`EffectivenessEstimator.disarmed` forgets the failed thrusters' estimates, so
a thruster that is still weak is found again once it is used.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from autopilot.health.excitation import DITHER_PERIOD_S
from autopilot.health.fault_isolation import Isolation, StepIsolator
from autopilot.hull_model import HullModel, ThrustLag
from autopilot.kalman import ExtendedKalmanFilter
from autopilot.params import ParamDef
from hal.frames import rotation_ned_from_body
from hal.vehicle import VehicleDescription

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("THR_EFF_ENABLE", 1, 0, 1, "", "Thruster effectiveness: 0 off (every thruster at "
             "1, binary readiness, no dither), 1 estimate, report and allocate with it",
             integer=True),
    ParamDef("THR_EFF_FORGET", 0.3, 0.001, 1.0, "1/s", "Forgetting rate of the effectiveness "
             "fit (1/memory time)"),
    ParamDef("THR_EFF_REPORT", 0.8, 0.1, 1.0, "", "A thruster estimated below this share of "
             "its thrust is reported degraded"),
    ParamDef("THR_EFF_FAILED", 0.2, 0.0, 0.9, "", "A thruster estimated below this share of "
             "its thrust counts as failed (leaves the allocation)"),
    ParamDef("THR_EFF_SIGMA", 0.05, 0.005, 0.5, "", "Confidence: an estimate is used and "
             "reported only once its 1 sigma is below this"),
)

_UPDATE_S = 0.05
"""Period (s) of the fit's updates; the filters between them run on every loop step."""
_FILTER_S = 1.0
"""Time constant T (s) of the regressor filter H(s) = 1 / (T s + 1)."""
_CURRENT_FORGET_PER_S = 0.002
"""Forgetting rate (1/s) of the current: a sea current changes over minutes, a thruster at once."""
_ESTIMATE_LAG_S = np.array([0.15, 0.15, 0.0])
"""The navigation filter's velocities u, v lag the vehicle's by about this (s; each a random
walk corrected by a 5 Hz DVL), its yaw rate r (the gyro's, every IMU sample) by nothing to
speak of: for each DOF the thrusts go through the same first-order lag before they are compared
with it. Replaying the closed loop's Ukwiał run (``tests/test_effectiveness.py``
figures), 0.15 s fitted best; 0.2 s let the fit run away on the first acceleration."""
_E_MAX = 1.5
_CURRENT_MAX_M_S = 3.0
_PRIOR_SIGMA_E = 0.3
"""Prior 1σ of each e (and the bound on it: forgetting never makes it larger)."""
_PRIOR_SIGMA_C_M_S = 0.5
"""Prior 1σ of each current component (m/s), the bound likewise."""
_ACCEL_NOISE = 0.1
"""1σ of the filtered acceleration's error (m/s², rad/s²): the measurement noise is M_jj times
this (velocity noise of the navigation filter and unmodelled dynamics)."""
_JUDGE_SHARE = 0.02
"""A thruster is judged only if its filtered thrust reached this share of its limit within the
last ``_USED_S`` (a thruster that is not used is not judged)."""
_USED_S = 30.0
_REPORT_HYSTERESIS = 0.05
_REPORT_HOLD_S = 2.0
"""An estimate must stay below the reporting threshold this long (s) before it is reported."""
_FAIL_HOLD_S = 5.0
"""An estimate must stay below the failed threshold this long (s) before the thruster fails."""

_LOCKIN_NOISE = 0.005
"""Least 1σ of one update's filtered acceleration error (m/s², rad/s²) at the dither's frequency
(the sensors' noise): the lock-in measurement's noise is M_jj times this over the square root of
half its updates, or what its innovations show, if more (``_LOCKIN_MEMORY``)."""
_LOCKIN_MEMORY = 30
_LOCKIN_START = 100.0
"""The lock-in's noise variance starts at this many times its least (``_LOCKIN_NOISE``) and
follows its innovations from there, each counted up to ``_LOCKIN_OUTLIER`` times the variance in
use: a transient (a turn, the fault itself) raises it a little, not for minutes."""
_LOCKIN_OUTLIER = 9.0
"""Lock-in updates (dither periods) over which each amplitude's mean squared innovation is
taken as its noise: the model errors at the dither's frequency differ by DOF and by frame
(Ukwiał's yaw from the gyro fits to the sensors' noise, the DVL's velocities and BlueROV2's
small hull ten times worse), so each is weighted by what it shows."""

_HULL_MODEL_SHARE = 0.4
"""1σ of the hull model's error as a share of its force: the main update's noise on DOF j is
M_jj ``_ACCEL_NOISE`` and this share of the filtered hull term [C ν_r + D ν_r]_j, whichever the
speed makes larger (the damping coefficients are known to some 10 %, the current's estimate
moves the term further). At speed the slow data then weigh less and the lock-in more; replaying
the closed loop's paper-track runs (``tests/test_effectiveness.py``), 0.4 halved the time to
find thruster 3 on Ukwiał, ended BlueROV2's report of a healthy thruster 2 and kept every
healthy estimate above 0.86 (0.2 and 0.3 did neither on BlueROV2, 1.0 let Ukwiał's healthy
30-minute run fall to 0.85)."""
_LOCKIN_GATE = 50.0
"""A lock-in update whose normalised innovation squared (6 amplitudes; the χ² of a consistent
fit exceeds 22.5 one period in a thousand) is above this is not applied: the period held a
transient, a turn or the fault's own step, whose content at the dither's frequency says nothing
of the dither's response and pushed the fit toward a wrong thruster. Replaying the closed loop's
runs, the gate raised the healthy 30-minute runs' lowest estimates from 0.86 to 0.89 (Ukwiał)
and from 0.91 to 0.95 (BlueROV2) and found thruster 3 on Ukwiał in 4.9 s instead of 6.6."""
_ROLLBACK_S = 2.5
"""How far back (s) the fit goes when the thruster monitor fails a thruster: the ``rpm_held``
window (1 s) and its debounce, with margin. Until then the force that thruster gave was taken for
the one asked of it, and what the fit made of the difference would be blamed on its neighbours."""
_SETTLE_S = 3.0
"""After such a roll-back the fit learns nothing for this long (three of its filters' time
constants): the filtered thrusts still hold the failing thruster's past."""
_COMMON_SIGMA = 0.1
"""1σ (steady state) at which every update's pseudo-measurement holds the mean e of the judged
thrusters that have not failed at 1. A loss common to all of them is not judged (it cannot be told
from model error), and on a straight leg in a strong current a common e trades against the
current: the fit once settled on "the water moves with the vehicle and every thruster gives 10 %"
(e ≈ 0.1, the current 0.5 m/s off, σ 0.02; seeds 9 and 12 of the campaign's fault-free runs in
0.5 m/s) and never left it, and the wrong current then moved the e's apart by ±30 %. One thruster
at 0.5 of four moves the mean by an eighth: 1.25 σ, so a real loss is kept."""
_USED_DOFS = (0, 1, 5)
"""X, Y, N: the DOFs whose velocities (u, v, r) the navigation filter measures."""
_PARALLEL_COS = 0.999


@dataclass(frozen=True)
class EffectivenessConfig:
    """The ``THR_EFF_*`` parameters (see :data:`PARAMETERS`)."""

    enable: bool = True
    forget_per_s: float = 0.3
    report_below: float = 0.8
    failed_below: float = 0.2
    sigma_max: float = 0.05

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> EffectivenessConfig:
        """From parameter values by name (missing names take their defaults)."""
        v = {p.name: float(p.check(values.get(p.name, p.default))) for p in PARAMETERS}
        return cls(enable=bool(v["THR_EFF_ENABLE"]), forget_per_s=v["THR_EFF_FORGET"],
                   report_below=v["THR_EFF_REPORT"], failed_below=v["THR_EFF_FAILED"],
                   sigma_max=v["THR_EFF_SIGMA"])


@dataclass(frozen=True)
class EffectivenessEvent:
    """Thruster ``thruster`` (0-based; 1-based in ``text``) found degraded or failed at ``time_s``
    (s); ``failed`` True when it left the mask; ``text`` fits one STATUSTEXT."""

    time_s: float
    thruster: int
    failed: bool
    effectiveness: float
    text: str


@dataclass(frozen=True)
class EffectivenessReport:
    """One update's answer: per thruster (vehicle order) the estimate e (1 where not judged),
    its 1σ (NaN where not judged or never excited), the effectiveness the allocator should use
    (the last confident estimate, clipped to [0, 1]), the readiness this estimator allows
    (False once failed), and the events of this call."""

    effectiveness: tuple[float, ...]
    sigma: tuple[float, ...]
    allocate: tuple[float, ...]
    ready: tuple[bool, ...]
    current_ned_m_s: tuple[float, float]
    events: tuple[EffectivenessEvent, ...]


def judged_thrusters(vehicle: VehicleDescription) -> tuple[int, ...]:
    """The thrusters whose effectiveness the motion in X, Y, N identifies (module docstring)."""
    columns = vehicle.configuration_matrix()[list(_USED_DOFS)]
    norms = np.linalg.norm(columns, axis=0)
    judged = []
    for i in range(columns.shape[1]):
        if norms[i] < 1e-6:
            continue
        parallel = any(abs(float(columns[:, i] @ columns[:, j])) >= _PARALLEL_COS * norms[i]
                       * norms[j] for j in range(columns.shape[1]) if j != i and norms[j] >= 1e-6)
        if not parallel:
            judged.append(i)
    return tuple(judged)


def _bounded(P: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """P with rows and columns scaled so no variance exceeds its prior (stays positive definite):
    forgetting without excitation raises the variance to the prior, never past it."""
    scale = np.sqrt(np.minimum(1.0, prior / np.maximum(np.diag(P), 1e-300)))
    return np.asarray(P * scale[:, None] * scale[None, :])


class _Fit(ExtendedKalmanFilter):  # type: ignore[misc]  # filterpy ships no type hints
    """filterpy's EKF with a constant-parameter model: the prediction is forgetting, P / λ."""

    def predict_x(self, u: object = 0) -> None:
        """θ is constant between updates: nothing to do (the model is F = I)."""


class EffectivenessEstimator:
    """Estimates each thruster's effectiveness from the motion (see the module docstring).

    Call :meth:`update` every loop iteration with the navigation estimate and the thrusts (N)
    commanded over the interval that ends now; it returns an :class:`EffectivenessReport`.
    """

    def __init__(self, vehicle: VehicleDescription, config: EffectivenessConfig) -> None:
        self.vehicle = vehicle
        self.config = config
        thrusters = vehicle.thrusters
        n = len(thrusters)
        self._n = n
        self.judged = judged_thrusters(vehicle)
        self._B = vehicle.configuration_matrix()[list(_USED_DOFS)]       # 3 × n
        self._mass = np.array(vehicle.rigid_body.mass_matrix_diag)
        self.hull = HullModel(vehicle)
        self._lag = ThrustLag(vehicle)
        self._limit = np.array([max(t.max_forward_n, t.max_reverse_n) for t in thrusters])
        self._R = np.diag((_ACCEL_NOISE * self._mass[list(_USED_DOFS)]) ** 2)
        k = len(self.judged)
        self._k = k
        self._isolator = StepIsolator(k, np.diag(self._R), _UPDATE_S)
        self._reference = np.ones(k)
        """The judged thrusters' effectiveness the isolator's residual is taken against: 1, less
        the losses it has isolated."""
        self._snapshots: deque[tuple[np.ndarray, np.ndarray]] = deque(
            maxlen=self._isolator.window)
        self._prior = np.array([_PRIOR_SIGMA_E ** 2] * k + [_PRIOR_SIGMA_C_M_S ** 2] * 2)
        self.fit = _Fit(dim_x=k + 2, dim_z=len(_USED_DOFS))
        """θ = [e of the judged thrusters (``judged`` order), c_N, c_E (m/s)]."""
        self.fit.x = np.vstack([np.ones((k, 1)), np.zeros((2, 1))])
        self.fit.P = np.diag(self._prior)
        self.fit.R = self._R
        self.updates = 0
        """Fit updates made."""
        self._below_since = np.full(n, math.nan)
        self._thrust_sum = np.zeros(n)
        self._sum_s = 0.0
        self._last_s: float | None = None
        self._next_update_s: float | None = None
        self._hold_until_s = -math.inf
        self._nu_f: np.ndarray | None = None
        self._f_f = np.zeros((len(_USED_DOFS), n))
        self._thrust_lagged = np.zeros((len(_USED_DOFS), n))
        self._g_f = np.zeros(len(_USED_DOFS))
        self._jg_f = np.zeros((len(_USED_DOFS), 2))
        self._used_until = np.full(n, -math.inf)
        self._lock_window: int | None = None
        self._lock_samples: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self._lock_variance: np.ndarray | None = None
        self._allocate = np.ones(n)
        self._reported = np.zeros(n, dtype=bool)
        self._failed = np.zeros(n, dtype=bool)
        self._ready = np.ones(n, dtype=bool)
        """The readiness the last update's thrusts were allocated with: a thruster the monitor
        failed is out of the allocation, gives no force and tells the fit nothing of its e."""
        self._report = self._make_report(())
        self._disabled = EffectivenessReport((1.0,) * n, (math.nan,) * n, (1.0,) * n,
                                             (True,) * n, (math.nan, math.nan), ())
        """The report while ``THR_EFF_ENABLE`` is 0: every thruster at 1, nothing judged."""

    @property
    def report(self) -> EffectivenessReport:
        """The latest report (without its events)."""
        return self._report if self.config.enable else self._disabled

    def update(self, now_s: float, estimate: object, thrusts_n: Sequence[float],
               ready: Sequence[bool], known_n: Sequence[float] | None = None,
               hold: bool = False) -> EffectivenessReport:
        """One loop iteration at ``now_s`` (s): ``estimate`` a NavEstimate (body velocity over
        ground u, v, w, rates p, q, r, attitude), ``thrusts_n`` the thrusts commanded over the
        interval ending now (0 while disarmed), ``ready`` the readiness they were allocated with,
        ``known_n`` the force (N) of each failed thruster that still pushes (a stuck one; 0 for
        the others: a failed thruster gives none), ``hold`` True while some thruster's force is
        in doubt (the monitor sees an anomaly on it, or it failed with an unknown force): then
        the fit learns nothing and judges nothing, so no healthy thruster takes the blame. Nor
        does it while no more judged thrusters are at work than the DOFs it fits (X, Y, N; see
        "one out" in the module docstring), or while the navigation filter's velocity or
        heading is not healthy: a lockstep run
        of the paper's track in 0.5 m/s current learnt "every thruster at 10 %" in the second
        the estimate was unhealthy after the start.
        """
        if not self.config.enable:
            return self._disabled
        last = self._last_s
        self._last_s = now_s
        if last is None:
            self._next_update_s = now_s + _UPDATE_S
            return self._report
        dt = now_s - last
        if not dt > 0.0:
            return self._report
        thrusts = np.asarray(thrusts_n, dtype=float)
        self._thrust_sum += thrusts * dt
        self._sum_s += dt
        assert self._next_update_s is not None
        if now_s + 1e-9 < self._next_update_s:
            return self._report
        self._next_update_s = now_s + _UPDATE_S
        known = np.zeros(self._n) if known_n is None else np.asarray(known_n, dtype=float)
        navigation_ok = bool(estimate.velocity_ok and estimate.heading_ok)  # type: ignore[attr-defined]
        self._ready = np.asarray(ready, dtype=bool)
        identifiable = np.count_nonzero(self._working()) > len(_USED_DOFS)
        events = self._step(self._sum_s, self._thrust_sum / self._sum_s, estimate, now_s,
                            self._ready, known, hold or not navigation_ok or not identifiable
                            or now_s < self._hold_until_s)
        self._thrust_sum[:] = 0.0
        self._sum_s = 0.0
        report = self._make_report(events)
        self._report = dataclasses.replace(report, events=())
        return report

    def _step(self, dt: float, command_n: np.ndarray, e: object, now_s: float,
              ready: np.ndarray, known_n: np.ndarray,
              hold: bool) -> tuple[EffectivenessEvent, ...]:
        """Advance the filters by ``dt`` with the mean commanded thrusts (a failed thruster's
        known force instead of its command), then one fit update unless ``hold``."""
        nu = np.array([e.u_m_s, e.v_m_s, e.w_m_s, e.p_rad_s, e.q_rad_s,  # type: ignore[attr-defined]
                       e.r_rad_s])                                         # type: ignore[attr-defined]
        thrust = np.array(self._lag.step(np.where(ready, command_n, 0.0).tolist(), dt))
        thrust = np.where(ready | (known_n == 0.0), thrust, known_n)
        rotation_t = rotation_ned_from_body(e.roll_rad, e.pitch_rad, e.yaw_rad).T.tolist()  # type: ignore[attr-defined]
        fit = self.fit
        current = fit.x[self._k:, 0].copy()
        nu_list, (c_n, c_e) = nu.tolist(), current.tolist()
        at = self.hull.forces(nu_list, rotation_t, (c_n, c_e))
        step = 1e-3
        north = self.hull.forces(nu_list, rotation_t, (c_n + step, c_e))
        east = self.hull.forces(nu_list, rotation_t, (c_n, c_e + step))
        hull = np.array(at)
        jacobian = np.array([[(n - h) / step, (e_ - h) / step]
                             for h, n, e_ in zip(at, north, east, strict=True)])
        alpha = 1.0 - math.exp(-dt / _FILTER_S)
        if self._nu_f is None:
            self._nu_f = nu.copy()
            self._f_f[:] = thrust
            self._thrust_lagged[:] = thrust
            self._g_f[:] = hull
            self._jg_f[:] = jacobian
            return ()
        self._nu_f += alpha * (nu - self._nu_f)
        self._thrust_lagged += ((1.0 - np.exp(-dt / np.maximum(_ESTIMATE_LAG_S, 1e-9)))[:, None]
                                * (thrust[None, :] - self._thrust_lagged))
        self._f_f += alpha * (self._thrust_lagged - self._f_f)
        self._g_f += alpha * (hull - self._g_f)
        self._jg_f += alpha * (jacobian - self._jg_f)
        used = np.abs(self._f_f[0]) >= _JUDGE_SHARE * self._limit
        self._used_until[used] = now_s + _USED_S
        z = (self._mass[list(_USED_DOFS)] * (nu - self._nu_f)[list(_USED_DOFS)] / _FILTER_S)
        judged = list(self.judged)
        known = np.ones(self._n, dtype=bool)
        known[judged] = False
        inputs = self._B * self._f_f                                      # 3 × n
        offset = inputs[:, known].sum(axis=1) - self._g_f              # N, N·m
        judged_inputs = inputs[:, judged]
        H = np.hstack([judged_inputs, -self._jg_f])
        self._snapshots.append((fit.x.copy(), fit.P.copy()))
        if hold:
            self._isolator.reset()
            self._lock_samples = []
            return ()
        isolation = self._isolator.update(z - judged_inputs @ self._reference - offset,
                                          judged_inputs, self._reference,
                                          self.config.report_below)
        if isolation is not None:
            self._restart(isolation)

        def jac(_: np.ndarray) -> np.ndarray:
            return H

        def hx(x: np.ndarray) -> np.ndarray:
            return np.asarray(H[:, :self._k] @ x[:self._k] + offset[:, None]
                              - self._jg_f @ (x[self._k:] - current[:, None]))

        forget = np.array([self.config.forget_per_s] * self._k + [_CURRENT_FORGET_PER_S] * 2)
        keep = np.sqrt(np.exp(forget * dt))
        fit.P = _bounded(fit.P * keep[:, None] * keep[None, :], self._prior)
        self.updates += 1
        fit.R = self._R + np.diag((_HULL_MODEL_SHARE * self._g_f) ** 2)
        fit.update(z[:, None], jac, hx)
        self._anchor_common_mode(dt)
        self._clip()
        self._lock_in(now_s, z, H, offset + self._jg_f @ current)
        return self._judge(now_s)

    def _anchor_common_mode(self, dt: float) -> None:
        """One pseudo-measurement: the mean e of the judged thrusters at work is 1, with the
        noise that holds it at ``_COMMON_SIGMA`` against the fit's forgetting over ``dt``."""
        working = self._working()
        if not working.any():
            return
        row = np.zeros((1, self._k + 2))
        row[0, :self._k] = working / working.sum()
        variance = _COMMON_SIGMA ** 2 / (self.config.forget_per_s * dt)

        def jac(_: np.ndarray) -> np.ndarray:
            return row

        def hx(x: np.ndarray) -> np.ndarray:
            return np.asarray(row @ x)

        self.fit.update(np.ones((1, 1)), jac, hx, R=np.array([[variance]]))
        self._clip()

    def _restart(self, isolation: Isolation) -> None:
        """The isolator found one thruster's loss (``autopilot.health.fault_isolation``): the fit
        restarts from its state before the step with that loss applied and that thruster's
        variance the step's (the jump correction; what the fit made of the step is dropped)."""
        x, P = (a.copy() for a in self._snapshots[-isolation.updates_ago])
        slot = isolation.slot
        x[slot, 0] += isolation.delta
        _set_alone(P, slot, min(isolation.variance, self._prior[slot]))
        self.fit.x, self.fit.P = x, P
        self._reference[slot] += isolation.delta
        self._lock_samples = []
        self._clip()

    def _clip(self) -> None:
        fit = self.fit
        fit.x[:self._k, 0] = np.clip(fit.x[:self._k, 0], 0.0, _E_MAX)
        fit.x[self._k:, 0] = np.clip(fit.x[self._k:, 0], -_CURRENT_MAX_M_S, _CURRENT_MAX_M_S)

    def _lock_in(self, now_s: float, z: np.ndarray, H: np.ndarray, b: np.ndarray) -> None:
        """The dither's share of the update's measurement z ≈ H θ + b, demodulated (a lock-in at
        the dither's frequency, ``autopilot.health.excitation``): over each dither period z, H and b
        against cos and sin of its phase, with each period's mean and trend taken out; at the
        period's end one more fit update on those 2 × 3 amplitudes. Only what moves at that
        frequency is in them — the dither's response, which tells the thrusters apart on a
        straight leg — not the slow model errors the main update's noise allows for, so its
        noise is the sensors' (``_LOCKIN_NOISE``)."""
        window = math.floor(now_s / DITHER_PERIOD_S)
        if self._lock_window is not None and window != self._lock_window:
            if len(self._lock_samples) >= 8:
                self._lock_in_update()
            self._lock_samples = []
        self._lock_window = window
        self._lock_samples.append((now_s, z, H, b))

    def _lock_in_update(self) -> None:
        t = np.array([s[0] for s in self._lock_samples])
        z = np.array([s[1] for s in self._lock_samples])                 # N × 3
        H = np.array([s[2] for s in self._lock_samples])                 # N × 3 × (k + 2)
        b = np.array([s[3] for s in self._lock_samples])                 # N × 3
        phase = 2.0 * math.pi * t / DITHER_PERIOD_S
        weights = np.column_stack([np.cos(phase), np.sin(phase)])       # N × 2
        trend = np.column_stack([np.ones_like(t), t - t.mean()])
        weights -= trend @ np.linalg.lstsq(trend, weights, rcond=None)[0]
        scale = 2.0 / t.size
        zl = scale * (weights.T @ z).reshape(-1)                          # [cos X Y N, sin X Y N]
        Hl: np.ndarray = scale * np.einsum("nw,nij->wij", weights, H).reshape(-1, H.shape[2])
        bl = scale * (weights.T @ b).reshape(-1)
        floor = (np.tile(_LOCKIN_NOISE * self._mass[list(_USED_DOFS)], 2) ** 2
                 * np.repeat(scale ** 2 * (weights ** 2).sum(axis=0), len(_USED_DOFS)))
        innovation = zl - (Hl @ self.fit.x[:, 0] + bl)
        if self._lock_variance is None:
            self._lock_variance = _LOCKIN_START * floor
        noise = np.maximum(floor, self._lock_variance)
        self._lock_variance += (np.minimum(innovation ** 2, _LOCKIN_OUTLIER * noise)
                                - self._lock_variance) / _LOCKIN_MEMORY

        def jac(_: np.ndarray) -> np.ndarray:
            return Hl

        def hx(x: np.ndarray) -> np.ndarray:
            return np.asarray(Hl @ x + bl[:, None])

        S = Hl @ self.fit.P @ Hl.T + np.diag(noise)
        if float(innovation @ np.linalg.solve(S, innovation)) > _LOCKIN_GATE:
            return
        self.fit.update(zl[:, None], jac, hx, R=np.diag(noise))
        self._clip()

    def _judge(self, now_s: float) -> tuple[EffectivenessEvent, ...]:
        """Confidence, the effectiveness to allocate with, and the events of this update.

        The allocator gets a thruster's estimate (clipped to 1) once it is reported degraded,
        and 1 otherwise: the estimate's wander on a healthy thruster does not reshape the
        allocation. A fault is taken to come one thruster at a time (the single-fault signature
        that isolates it): a thruster is reported only while every other judged thruster is
        above the reporting threshold and none is reported or failed, and failed only while
        every other one not failed is above the reporting threshold and it has stayed below the
        failed one for ``_FAIL_HOLD_S`` — a trade of e between thrusters that the motion cannot
        tell apart (front against rear on a straight leg) then neither reports nor takes out a
        healthy thruster."""
        c = self.config
        events = []
        relative, sigma = self._relative()
        working = self._working()
        for slot, i in enumerate(self.judged):
            value = float(relative[slot])
            confident = sigma[slot] <= c.sigma_max and now_s <= self._used_until[i]
            if not confident or not working[slot]:
                continue
            if value >= c.report_below:
                self._below_since[i] = math.nan
                if value >= c.report_below + _REPORT_HYSTERESIS and self._reported[i]:
                    self._reported[i] = False
                    self._allocate[i] = 1.0
                continue
            if math.isnan(self._below_since[i]):
                self._below_since[i] = now_s
            below_s = now_s - self._below_since[i]
            if below_s < _REPORT_HOLD_S - 1e-9:
                continue
            share = round(100.0 * value)
            others = [float(v) for j, (v, w) in enumerate(zip(relative, working, strict=True))
                      if j != slot and w]
            if (value < c.failed_below and below_s >= _FAIL_HOLD_S - 1e-9
                    and all(v >= c.report_below for v in others)):
                self._failed[i] = True
                self._allocate[i] = 0.0
                events.append(EffectivenessEvent(now_s, i, True, value,
                                                 f"Thruster {i + 1} failed: {share} % of its "
                                                 "thrust"))
                continue
            if not self._reported[i]:
                if (self._reported.any() or self._failed.any()
                        or not all(v >= c.report_below for v in others)):
                    continue
                self._reported[i] = True
                events.append(EffectivenessEvent(now_s, i, False, value,
                                                 f"Thruster {i + 1} at {share} % of its thrust"))
            self._allocate[i] = max(value, c.failed_below)
        return tuple(events)

    def _working(self) -> np.ndarray:
        """Per judged thruster (``judged`` order), True while it is at work: not failed here and
        ready (the thruster monitor has not failed it). A thruster out of the allocation gives
        no force, so the motion says nothing of its e: counted in the common mode's mean or the
        median, its unobserved e would be free to carry the common mode, and the common mode
        trades against the current (a dead thruster 3 let the fit settle on "the water moves
        east with the vehicle at 0.75 m/s and thruster 1 gives 12 %" on the paper's first leg)."""
        return np.asarray(~(self._failed | ~self._ready)[list(self.judged)])

    def _relative(self) -> tuple[np.ndarray, np.ndarray]:
        """The judged thrusters' e and 1σ relative to the median of those at work (when at
        least three are): a model error common to all thrusters (damping, thrust curve, the
        current's slow estimate) cancels, one thruster's loss does not."""
        e = self.fit.x[:self._k, 0]
        sigma = np.sqrt(np.diag(self.fit.P)[:self._k])
        healthy = e[self._working()]
        scale = float(np.median(healthy)) if healthy.size >= 3 else 1.0
        if not scale > 0.2:
            scale = 1.0
        return e / scale, sigma / scale

    def _make_report(self, events: Sequence[EffectivenessEvent]) -> EffectivenessReport:
        e = [1.0] * self._n
        sigma = [math.nan] * self._n
        relative, relative_sigma = self._relative()
        for slot, i in enumerate(self.judged):
            e[i] = float(relative[slot])
            sigma[i] = float(relative_sigma[slot])
        c = self.fit.x[self._k:, 0]
        return EffectivenessReport(tuple(e), tuple(sigma), tuple(self._allocate.tolist()),
                                   tuple(not f for f in self._failed.tolist()),
                                   (float(c[0]), float(c[1])), tuple(events))

    def forget_recent(self, now_s: float) -> None:
        """The thruster monitor failed a thruster at ``now_s``: the fit goes back to its state
        ``_ROLLBACK_S`` before (what it learnt while that thruster was failing unseen is
        dropped), the step test starts afresh, and nothing is learnt for ``_SETTLE_S``."""
        if not self._snapshots:
            return
        back = min(len(self._snapshots), round(_ROLLBACK_S / _UPDATE_S))
        x, P = self._snapshots[-back]
        self.fit.x, self.fit.P = x.copy(), P.copy()
        self._snapshots.clear()
        self._isolator.reset()
        self._lock_samples = []
        self._below_since[:] = math.nan
        self._hold_until_s = now_s + _SETTLE_S
        self._clip()

    def disarmed(self) -> None:
        """The vehicle disarmed: a failed thruster's estimate is forgotten (e = 1 at its prior
        variance) and it is ready again; a weakness still there is found again once it is used.
        """
        for slot, i in enumerate(self.judged):
            if not self._failed[i]:
                continue
            self._failed[i] = False
            self._reported[i] = False
            self._allocate[i] = 1.0
            self.fit.x[slot, 0] = 1.0
            _set_alone(self.fit.P, slot, self._prior[slot])
            self._reference[slot] = 1.0
            self._below_since[i] = math.nan
        self._isolator.reset()
        self._report = self._make_report(())


def _set_alone(P: np.ndarray, slot: int, variance: float) -> None:
    """Make θ[slot] uncorrelated with the rest of the fit's state, at ``variance``: its row and
    column of P zero but the diagonal (an estimate restarted, not learnt from the others)."""
    P[slot, :] = 0.0
    P[:, slot] = 0.0
    P[slot, slot] = variance
