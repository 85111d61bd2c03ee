"""Excitation for the effectiveness estimate: a small thrust dither in the allocation's null space.

Imports ``autopilot.params`` and numpy; pure (the time is the loop's).

Why: on a straight leg the thrusts hold still, and then one combination of the thrusters' e's
gives the same τ as the healthy one (front against rear): the motion tells neighbouring
thrusters apart only at the next turn (``autopilot.health.effectiveness``). A dither s(t)·d with
B P d = 0 (``ThrustAllocator.null_space``) changes no τ while the allocator's P is right, so
it does not disturb the track; a thruster that gives less than P says turns it into a force
Σᵢ (eᵢ/pᵢ − 1) pᵢ dᵢ Bᵢ s(t), which the fit sees through the commanded thrusts it already takes
(the dither is part of them). With dᵢ ≠ 0 on every judged thruster, the X, Y and N of that
response fix the e's up to one common factor — the one the estimate's relative form divides out
— on any track, straight or not.

Direction: the null-space vector with the most weight on the judged thrusters. Ukwiał: its one
null-space vector, the four horizontal thrusters alike ([1 1 1 1]/2: X, Y and N cancel);
BlueROV2 Heavy: M1–M4 alike, the vertical ones still (its other null-space vector moves the
vertical thrusters, which are not judged). Amplitude: ``THR_EFF_DITHER`` times the smallest
thrust limit of the judged thrusters (N) on the smallest |dᵢ| among them (a weak thruster, whose
P is smaller, moves further), a sine of period
``DITHER_PERIOD_S``, scaled down where a thruster would pass a limit (none at all in the direction a
thruster is at its limit): the allocation's thrusts stay within the limits and its τ is kept.
None while no judged thruster carries as much as the dither's amplitude (diving, or holding
still in slack water): near zero thrust the propellers' curve is least like the model's, and
a thruster that is not used is not judged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from autopilot.params import ParamDef

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("THR_EFF_DITHER", 0.05, 0.0, 0.2, "", "Thrust dither for the effectiveness "
             "estimate, a share of the thrust limit on each horizontal thruster, in the "
             "allocation's null space (no net force or moment); 0 off. Only with THR_EFF_ENABLE"),
)

DITHER_PERIOD_S = 2.0
"""Period (s) of the dither: slow against the thrusters' lag and the navigation filter's (so
they shape every thruster's share alike), fast against the track (a 0.5 Hz force on a hull of
100 kg moves it by millimetres)."""

FloatArray = npt.NDArray[np.float64]


def dither_share(values: Mapping[str, float], enabled: bool) -> float:
    """``THR_EFF_DITHER`` from parameter values by name; 0 unless the effectiveness estimate is
    ``enabled`` (``EffectivenessConfig.enable``: the dither serves the estimate only)."""
    if not enabled:
        return 0.0
    return float(PARAMETERS[0].check(values.get("THR_EFF_DITHER", PARAMETERS[0].default)))


class NullSpaceDither:
    """Adds the dither (module docstring) to the allocation's thrusts.

    ``judged``: the thrusters the effectiveness estimate judges (indices, vehicle order);
    ``low_n``/``high_n``: the thrust limits (N); ``share``: ``THR_EFF_DITHER``.
    """

    def __init__(self, judged: Sequence[int], low_n: FloatArray, high_n: FloatArray,
                 share: float) -> None:
        self.judged = list(judged)
        self.low_n = np.asarray(low_n, dtype=float)
        self.high_n = np.asarray(high_n, dtype=float)
        self.share = share
        limits = np.minimum(self.high_n, -self.low_n)[self.judged]
        self._unit_n = float(limits.min()) if self.judged else 0.0
        self._basis: FloatArray | None = None
        self._direction = [0.0] * self.low_n.size
        self._low_list, self._high_list = self.low_n.tolist(), self.high_n.tolist()

    def direction(self, null_space: FloatArray) -> FloatArray:
        """The dither's shape d (n thrusters) in ``null_space`` (n×r, orthonormal columns):
        the vector there with the most weight on the judged thrusters, scaled so its smallest
        |dᵢ| among them is 1 (zeros when the null space does not reach one of them)."""
        n = null_space.shape[0]
        if null_space.shape[1] == 0 or not self.judged:
            return np.zeros(n)
        _, sigma, vt = np.linalg.svd(null_space[self.judged])
        if sigma[0] < 1e-6:
            return np.zeros(n)
        d = null_space @ vt[0]
        on_judged = d[self.judged]
        least = on_judged[np.argmin(np.abs(on_judged))]
        if abs(least) < 1e-6:
            return np.zeros(n)
        return np.asarray(d / least)

    def apply(self, now_s: float, thrusts_n: FloatArray, null_space: FloatArray) -> FloatArray:
        """``thrusts_n`` (N) plus the dither at ``now_s`` (s) along :meth:`direction`, kept
        within the limits: the same τ for the P whose ``null_space`` it is.

        Plain floats over the n thrusters (every loop iteration; numpy's calls on six numbers
        cost more than the sums)."""
        thrusts = np.asarray(thrusts_n, dtype=float)
        size = self.share * self._unit_n
        values = thrusts.tolist()
        if not self.judged or max(abs(values[i]) for i in self.judged) < size:
            return thrusts
        amplitude = size * math.sin(2.0 * math.pi * now_s / DITHER_PERIOD_S)
        if amplitude == 0.0:
            return thrusts
        if null_space is not self._basis:                # a new P: the allocator's new array
            self._basis, self._direction = null_space, self.direction(null_space).tolist()
        steps = [amplitude * d for d in self._direction]
        fit, moving = 1.0, False
        for value, step, low, high in zip(values, steps, self._low_list, self._high_list,
                                          strict=True):
            if step > 1e-12:
                fit, moving = min(fit, max(high - value, 0.0) / step), True
            elif step < -1e-12:
                fit, moving = min(fit, max(value - low, 0.0) / -step), True
        if not moving:
            return thrusts
        return np.array([value + fit * step for value, step in zip(values, steps, strict=True)])
