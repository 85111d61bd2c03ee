"""The single-thruster step isolator (``autopilot.health.fault_isolation``) on synthetic residuals.

The columns are BlueROV2 Heavy's horizontal thrusters' as the effectiveness fit saw them on leg 2
of the paper's track (N, N·m in X, Y, N): M2 and M3 push the yaw the same way, so only the
DVL's X and Y tell their losses apart. The residual noise is of the size the fit shows there.
"""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.health.fault_isolation import Isolation, StepIsolator

COLUMNS = np.array([[28.0, 6.5, 17.4, 29.4],
                    [-28.0, 6.5, 17.4, -29.4],
                    [-7.5, 1.7, -4.6, 7.9]])
NOISE_SD = np.array([7.5, 7.5, 0.1])
"""Per update (N, N·m): Δ (a 2 s mean less a 3 s mean) then has 1σ 1.5 N and 0.02 N·m."""
DT_S = 0.05
STEP_AT = 1200
"""Update (60 s in) at which the step comes: var Δ has settled on the noise by then."""


def _run(step: np.ndarray, *, updates: int = 1600, seed: int = 1,
         reference: np.ndarray | None = None) -> list[tuple[int, Isolation]]:
    """Feed ``updates`` updates: noise, plus ``step`` (3,) from :data:`STEP_AT` on (a
    first-order rise over 1 s, as the fit's filtered regressor gives it)."""
    rng = np.random.default_rng(seed)
    isolator = StepIsolator(4, (0.4 * NOISE_SD) ** 2, DT_S)
    ref = np.ones(4) if reference is None else reference
    found = []
    for n in range(updates):
        rise = 1.0 - np.exp(-(n - STEP_AT) * DT_S) if n >= STEP_AT else 0.0
        residual = rng.normal(0.0, NOISE_SD) + rise * step
        isolation = isolator.update(residual, COLUMNS, ref, 0.8)
        if isolation is not None:
            found.append((n, isolation))
    return found


@pytest.mark.parametrize("slot", [1, 2])
def test_half_thrust_on_one_of_two_thrusters_that_yaw_alike_is_told_apart(slot: int):
    found = _run(-0.5 * COLUMNS[:, slot])
    assert len(found) == 1
    n, isolation = found[0]
    assert isolation.slot == slot
    assert abs(isolation.delta + 0.5) <= 0.05
    assert isolation.variance < 0.05 ** 2
    assert (n - STEP_AT) * DT_S <= 5.0                        # committed within 5 s
    began = n - isolation.updates_ago                        # the fit restarts from before it
    assert STEP_AT - round(1.0 / DT_S) <= began <= STEP_AT + 5


def test_noise_alone_isolates_nothing():
    assert _run(np.zeros(3), updates=6000) == []


def test_a_step_no_single_thruster_explains_is_not_isolated():
    # every thruster 10 % down at once: a model error (damping, the thrust curve), not a fault
    assert _run(-0.1 * COLUMNS.sum(axis=1) * 3) == []
    # a step in X alone: a speed change against a damping that is off
    assert _run(np.array([-15.0, 0.0, 0.0])) == []


def test_a_gain_is_not_isolated():
    assert _run(+0.3 * COLUMNS[:, 2]) == []


def test_a_further_loss_is_taken_against_the_reference():
    # thruster 3 already found at 0.5: it drops by 0.3 more (of its nominal thrust)
    found = _run(-0.3 * COLUMNS[:, 2], reference=np.array([1.0, 1.0, 0.5, 1.0]))
    assert [(i.slot, round(i.delta, 1)) for _, i in found] == [(2, -0.3)]


def test_a_small_step_is_left_to_the_fit():
    assert _run(-0.03 * COLUMNS[:, 2]) == []
