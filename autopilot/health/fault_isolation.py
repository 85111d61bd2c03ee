"""Single-thruster fault isolation: which one thruster's loss explains a step in the motion's
residual, and by how much (a generalised likelihood-ratio test of Willsky & Jones's kind, with
one hypothesis per thruster).

Imports numpy only; pure (no clock: one call per update of the effectiveness fit).

Why: the effectiveness fit (``autopilot.health.effectiveness``) estimates every e at once. At the
step a partial fault gives, that fit spreads the loss over all thrusters (its update is the smallest
change that explains the step), and on BlueROV2 Heavy, whose M2 and M3 push the yaw the same way, it
took the step for thruster 2's for a quarter of a minute. A sudden partial fault is one thruster's,
so test that: per update the fit's residual against the effectiveness in use, r = z − h(e_ref, c)
(N, N·m, body frame, DOFs X, Y, N), and the regressor column of each judged thruster (its lagged,
filtered thrust through the configuration matrix). Over a sliding window the step Δ = mean(r, last
``_POST_S``) − mean(r, the ``_PRE_S`` before a ``_GAP_S`` gap) is compared with what a change δᵢ of
thruster i's effectiveness alone would give, δᵢ h̄ᵢ:

    δᵢ = h̄ᵢᵀ W Δ / h̄ᵢᵀ W h̄ᵢ,   εᵢ = ‖Δ − δᵢ h̄ᵢ‖²_W,   D = ‖Δ‖²_W,   W = diag(1 / var Δ)

with var Δ per DOF what Δ shows on this vehicle when no step is seen (a running mean of Δ², each
counted up to ``_OUTLIER`` times the variance, over the updates with D ≤ ``_DETECT``: learning
from the step itself would raise var Δ while the step rises, and D would peak before the step
has). Thruster i is isolated when the step is large (D > ``_DETECT``), i alone explains it (εᵢ
below ``_EXPLAIN`` D and below ``_CONSISTENT``), its e after the step is a loss within
[0, ``report_below``), and every other thruster whose e would stay in [0, 1] explains it worse
by ``_MARGIN``. The yaw rate from the gyro pins each δᵢ; the DVL's X and Y then tell apart the
thrusters that push the yaw alike, with the step's whole size rather than the dither's.

An isolation held for ``_HOLD`` updates is committed at the update where D peaked (the post window
then holds the fault's settled response, the pre window none of it): :class:`Isolation` gives the
thruster, δ and its variance, and how many updates ago the step began, so the fit can restart
from its state before the step with the loss applied (the GLR's jump correction).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_PRE_S = 3.0
"""Length (s) of the window before the step (its baseline: the slow model error)."""
_GAP_S = 2.0
"""Length (s) left out between the windows: the fault's transient (thrust lag, the fit's 1 s
regressor filter: after 2 s the step has risen to 86 %, so the post window sees 94 % of it on
average; a 1 s gap saw 83 % and put a 50 % loss at 42 %)."""
_POST_S = 2.0
"""Length (s) of the window after the step."""
_NOISE_MEMORY = 400
"""Updates (20 s at the fit's 20 Hz) over which var Δ follows Δ²."""
_OUTLIER = 9.0
"""A Δ² counts in var Δ up to this many times the variance in use."""
_DETECT = 100.0
"""Least D (normalised squared step) to look at. Replaying the closed loop's runs (the fit's
inputs recorded): the healthy 30-minute runs and the 10 %-damping runs reach D = 1 560 in turns,
but never with one thruster's loss explaining it; a 50 % loss on thruster 3 peaks at D = 339
(Ukwiał ±75 N) to 27 800 (BlueROV2 Heavy)."""
_EXPLAIN = 0.1
"""Share of D the isolated thruster may leave unexplained (the faults replayed leave ≤ 8 %)."""
_CONSISTENT = 20.0
"""Most ε the isolated thruster may leave: what it does not explain must look like var Δ (ε is
then χ² with 2 degrees of freedom, above 20 once in 20 000; the faults replayed leave ≤ 10). D is
mostly the gyro's yaw, so the share alone would let a thruster that matches the yaw and not X, Y
through."""
_MARGIN = 25.0
"""How much worse (in ε) every other plausible thruster must explain the step (the faults
replayed: 75–350 at the peak; in the healthy runs no thruster's loss passes the two tests above,
and a first version that learned var Δ from the steps too had its best healthy margin at 11)."""
_HOLD = 10
"""Updates (0.5 s) an isolation must hold before it is committed."""


@dataclass(frozen=True)
class Isolation:
    """Judged thruster ``slot`` lost ``-delta`` of its effectiveness (``delta`` < 0, variance
    ``variance``); the step began ``updates_ago`` updates before this one."""

    slot: int
    delta: float
    variance: float
    updates_ago: int


@dataclass
class _Candidate:
    slot: int
    held: int
    peak: float
    delta: float
    variance: float
    since_peak: int


class StepIsolator:
    """The single-fault step test of the module docstring, fed once per fit update.

    ``noise`` is the starting var Δ per DOF ((N, N·m)²), ``dt_s`` the updates' period (s).
    """

    def __init__(self, thrusters: int, noise: np.ndarray, dt_s: float) -> None:
        self._pre, self._gap, self._post = (round(s / dt_s) for s in (_PRE_S, _GAP_S, _POST_S))
        self.window = self._pre + self._gap + self._post
        """Updates the test looks back over (its buffers' length)."""
        self._variance = np.array(noise, dtype=float)
        self._residuals = np.zeros((self.window, 3))
        self._columns = np.zeros((self.window, 3, thrusters))
        self._pre_sum = np.zeros(3)
        self._post_sum = np.zeros(3)
        self._columns_sum = np.zeros((3, thrusters))
        self._count = 0
        self._candidate: _Candidate | None = None

    def reset(self) -> None:
        """Forget the windows (after a commit, or when the reference changed); var Δ stays."""
        self._pre_sum[:] = 0.0
        self._post_sum[:] = 0.0
        self._columns_sum[:] = 0.0
        self._count = 0
        self._candidate = None

    def _push(self, residual: np.ndarray, columns: np.ndarray) -> None:
        """Append one update to the ring, keeping the windows' sums (O(1) a call)."""
        n, w, r, h = self._count, self.window, self._residuals, self._columns
        i = n % w
        if n >= w:                                       # the oldest leaves the pre window
            self._pre_sum -= r[i]
        if n >= self._post:                              # and one leaves the post window
            j = (n - self._post) % w
            self._post_sum -= r[j]
            self._columns_sum -= h[j]
        r[i], h[i] = residual, columns
        self._post_sum += r[i]
        self._columns_sum += h[i]
        if n - w + self._pre >= 0:                       # one enters the pre window
            self._pre_sum += r[(n - w + self._pre) % w]
        self._count = n + 1

    def update(self, residual: np.ndarray, columns: np.ndarray, reference: np.ndarray,
               report_below: float) -> Isolation | None:
        """One fit update: ``residual`` r (3,), ``columns`` the judged thrusters' regressor
        columns (3 × k), ``reference`` their effectiveness r is taken against (k,). Returns the
        isolation committed at this update, if any."""
        self._push(residual, columns)
        if self._count < self.window:
            return None
        step = self._post_sum / self._post - self._pre_sum / self._pre
        h = self._columns_sum / self._post                                  # 3 × k
        weight = 1.0 / self._variance
        information = (h ** 2 * weight[:, None]).sum(axis=0)
        delta = (h * (weight * step)[:, None]).sum(axis=0) / np.maximum(information, 1e-300)
        unexplained = (((step[:, None] - h * delta[None, :]) ** 2) * weight[:, None]).sum(axis=0)
        size = float((step ** 2 * weight).sum())
        if size <= _DETECT:
            self._variance += (np.minimum(step ** 2, _OUTLIER * self._variance)
                               - self._variance) / _NOISE_MEMORY
        after = reference + delta
        plausible = (after >= 0.0) & (after <= 1.0)
        slot = self._isolated(size, unexplained, after, plausible, report_below)
        return self._commit(slot, size, delta, information)

    def _isolated(self, size: float, unexplained: np.ndarray, after: np.ndarray,
                  plausible: np.ndarray, report_below: float) -> int | None:
        if size <= _DETECT or not plausible.any():
            return None
        best = int(np.argmin(np.where(plausible, unexplained, np.inf)))
        if not (after[best] < report_below and unexplained[best] < _EXPLAIN * size
                and unexplained[best] < _CONSISTENT):
            return None
        others = plausible.copy()
        others[best] = False
        if np.any(unexplained[others] - unexplained[best] <= _MARGIN):
            return None
        return best

    def _commit(self, slot: int | None, size: float, delta: np.ndarray,
                information: np.ndarray) -> Isolation | None:
        if slot is None:
            self._candidate = None
            return None
        c = self._candidate
        if c is None or c.slot != slot:
            c = self._candidate = _Candidate(slot, 0, -np.inf, 0.0, 0.0, 0)
        c.held += 1
        if size >= c.peak:
            c.peak, c.delta, c.variance, c.since_peak = (size, float(delta[slot]),
                                                         1.0 / float(information[slot]), 0)
            return None
        c.since_peak += 1
        if c.held < _HOLD:
            return None
        isolation = Isolation(c.slot, c.delta, c.variance,
                              self._post + self._gap + c.since_peak)
        self.reset()
        return isolation
