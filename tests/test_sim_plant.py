"""The Ukwiał plant (sim_bridge.plant, sim_bridge.current): Appendix A physics as we read it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.vehicle import load_vehicle
from sim_bridge.current import CurrentError, CurrentSegment, SeaCurrent, parse_current
from sim_bridge.plant import Plant, PlantError, PlantMatrices, PlantParameters

DT = 1.0 / 400.0
UKWIAL = load_vehicle("ukwial")
PARAMS = PlantParameters.from_vehicle(UKWIAL)
NO_CURRENT = (0.0, 0.0, 0.0)

finite = st.floats(-2.0, 2.0, allow_nan=False)
angles = st.floats(-1.2, 1.2, allow_nan=False)


def _run(plant: Plant, tau, seconds: float, current=NO_CURRENT) -> None:
    for _ in range(round(seconds / DT)):
        plant.step(tau, current, DT)


def _ned_velocity(plant: Plant) -> np.ndarray:
    eta = plant.eta
    return PlantMatrices.J(np.array(eta))[:3, :3] @ np.array(plant.nu[:3])


def test_at_rest_without_thrust_the_vehicle_only_rises_on_its_buoyancy():
    plant = Plant(PARAMS, eta=(10.0, 10.0, 30.0, 0.0, 0.0, 0.0))
    _run(plant, (0.0,) * 6, 20.0)
    x, y, z, phi, theta, psi = plant.eta
    assert (x, y, phi, theta, psi) == pytest.approx((10.0, 10.0, 0.0, 0.0, 0.0), abs=1e-9)
    # 17 N net buoyancy against heave damping 478.03 w|w| (no linear term): terminal rise speed.
    terminal = -math.sqrt(17.0 / 478.03)
    assert plant.nu[2] == pytest.approx(terminal, rel=0.05)
    assert 30.0 + 20.0 * terminal < z < 30.0 + 12.0 * terminal


def test_an_unpowered_vehicle_floats_at_the_surface():
    plant = Plant(PARAMS, eta=(0.0, 0.0, 0.5, 0.0, 0.0, 0.0))
    _run(plant, (0.0,) * 6, 25.0)
    depths = []
    for _ in range(2000):
        plant.step((0.0,) * 6, NO_CURRENT, DT)
        depths.append(plant.eta[2])
    # It bobs a few millimetres about the depth where the lost buoyancy equals the 17 N surplus.
    assert max(map(abs, depths)) < 0.02
    assert np.mean(depths) == pytest.approx(-17.0 / PARAMS.waterplane_stiffness_n_m, abs=1e-3)


@pytest.mark.parametrize("x_n", [50.0, 200.0, 600.0])
def test_steady_surge_under_constant_x_matches_the_surge_damping(x_n):
    # A 17 N downward heave thrust holds the buoyancy, so the vehicle stays level and only surges.
    plant = Plant(PARAMS, eta=(0.0, 0.0, 20.0, 0.0, 0.0, 0.0))
    _run(plant, (x_n, 0.0, 17.0, 0.0, 0.0, 0.0), 60.0)
    u = plant.nu[0]
    assert 10.0 * u + 227.18 * u * abs(u) == pytest.approx(x_n, rel=1e-3)
    assert plant.nu[1:] == pytest.approx((0.0,) * 5, abs=1e-6)


@pytest.mark.parametrize(("dof", "force", "linear", "quadratic"), [
    (1, 120.0, 0.0, 405.41),   # sway: Y = 405.41 v|v|
    (5, 30.0, 1.603, 12.937),  # yaw: N = 1.603 r + 12.937 r|r|
])
def test_steady_sway_and_yaw_rate_match_their_damping(dof, force, linear, quadratic):
    tau = [0.0, 0.0, 17.0, 0.0, 0.0, 0.0]
    tau[dof] = force
    plant = Plant(PARAMS, eta=(0.0, 0.0, 20.0, 0.0, 0.0, 0.0))
    _run(plant, tau, 60.0)
    speed = plant.nu[dof]
    assert linear * speed + quadratic * speed * abs(speed) == pytest.approx(force, rel=1e-3)


def test_reverse_surge_is_symmetric():
    plant = Plant(PARAMS, eta=(0.0, 0.0, 20.0, 0.0, 0.0, 0.0))
    _run(plant, (-200.0, 0.0, 17.0, 0.0, 0.0, 0.0), 60.0)
    u = plant.nu[0]
    assert u < 0.0
    assert 10.0 * u + 227.18 * u * abs(u) == pytest.approx(-200.0, rel=1e-3)


@settings(max_examples=200, deadline=None)
@given(st.lists(finite, min_size=6, max_size=6))
def test_coriolis_matrix_is_skew_symmetric_and_does_no_work(nu):
    nu = np.array(nu)
    C = PlantMatrices(PARAMS).C(nu)
    np.testing.assert_allclose(C, -C.T, atol=1e-12)
    assert nu @ C @ nu == pytest.approx(0.0, abs=1e-9)


def test_coriolis_matrix_is_the_completed_appendix_a_matrix():
    u, v, w, p, q, r = 0.3, -0.2, 0.1, 0.05, -0.04, 0.07
    C = PlantMatrices(PARAMS).C(np.array([u, v, w, p, q, r]))
    expected = np.array([
        [0, 0, 0, 0, 26.0 * w, -28.0 * v],
        [0, 0, 0, -26.0 * w, 0, 18.5 * u],
        [0, 0, 0, 28.0 * v, -18.5 * u, 0],
        [0, 26.0 * w, -28.0 * v, 0, 5.9 * r, -6.8 * q],
        [-26.0 * w, 0, 18.5 * u, -5.9 * r, 0, 1.3 * p],
        [28.0 * v, -18.5 * u, 0, 6.8 * q, -1.3 * p, 0],
    ])
    np.testing.assert_allclose(C, expected, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(finite, min_size=6, max_size=6).filter(lambda n: max(map(abs, n)) > 1e-3))
def test_damping_takes_energy_out(nu):
    nu = np.array(nu)
    assert nu @ PlantMatrices(PARAMS).D(nu) @ nu > 0.0


def test_kinetic_energy_falls_in_a_free_coast_without_restoring_forces():
    params = dataclasses.replace(PARAMS, net_buoyancy_n=0.0, righting_moment_nm=0.0)
    plant = Plant(params, eta=(0.0, 0.0, 10.0, 0.0, 0.0, 0.0), nu=(1.0, -0.5, 0.3, 0.4, -0.3, 0.6))
    M = PlantMatrices(params).M
    energies = []
    for _ in range(4000):
        plant.step((0.0,) * 6, NO_CURRENT, DT)
        nu = np.array(plant.nu)
        energies.append(0.5 * nu @ M @ nu)
    assert all(b < a for a, b in zip(energies, energies[1:], strict=False))
    assert energies[-1] < 0.05 * energies[0]


def test_restoring_moments_right_a_heeled_vehicle():
    plant = Plant(PARAMS, eta=(0.0, 0.0, 20.0, 0.2, -0.15, 0.0))
    g = PlantMatrices(PARAMS).g(np.array(plant.eta))
    assert g[3] > 0.0 and g[4] < 0.0  # K opposes φ > 0, M opposes θ < 0 (g is on the left)
    assert PlantMatrices(PARAMS).g(np.array([0, 0, 20.0, 0, 0, 0]))[3:] == pytest.approx(0.0)
    _run(plant, (0.0, 0.0, 17.0, 0.0, 0.0, 0.0), 55.0)
    peak_roll = peak_pitch = 0.0
    for _ in range(2000):  # the last 5 s: the lightly damped rocking has died down
        plant.step((0.0, 0.0, 17.0, 0.0, 0.0, 0.0), NO_CURRENT, DT)
        peak_roll = max(peak_roll, abs(plant.eta[3]))
        peak_pitch = max(peak_pitch, abs(plant.eta[4]))
    assert peak_roll < 0.15 * 0.2 and peak_pitch < 0.15 * 0.15


@settings(max_examples=100, deadline=None)
@given(st.lists(finite, min_size=3, max_size=3), st.lists(angles, min_size=3, max_size=3),
       st.lists(finite, min_size=6, max_size=6), st.lists(finite, min_size=6, max_size=6),
       st.lists(st.floats(-0.5, 0.5), min_size=2, max_size=2))
def test_fast_derivative_equals_the_matrix_form(position, attitude, nu, tau, current):
    eta = (position[0], position[1], abs(position[2]) + 1.0, *attitude)
    plant = Plant(PARAMS, eta=eta, nu=nu)
    tau = [100.0 * t for t in tau]
    current_ned = np.array([current[0], current[1], 0.0])
    fast = plant.derivative(tau, tuple(current_ned))
    reference = plant.matrices.derivative(np.array(plant.state), np.array(tau), current_ned)
    np.testing.assert_allclose(fast, reference, rtol=1e-9, atol=1e-9)


def test_fast_rk4_equals_the_numpy_rk4():
    plant = Plant(PARAMS, eta=(1.0, 2.0, 10.0, 0.1, -0.05, 0.4), nu=(0.5, 0.1, -0.1, 0.1, 0, 0.2))
    x = np.array(plant.state)
    tau, current = (150.0, -40.0, 20.0, 3.0, -5.0, 12.0), (0.2, -0.2, 0.0)
    for _ in range(200):
        plant.step(tau, current, DT)
        x = plant.matrices.rk4_step(x, np.array(tau), np.array(current), DT)
    np.testing.assert_allclose(plant.state, x, rtol=1e-9, atol=1e-9)


def test_an_unpowered_vehicle_drifts_with_the_current_at_its_speed_and_direction():
    current = SeaCurrent.constant(0.3, 135.0)
    plant = Plant(PARAMS, eta=(10.0, 10.0, 60.0, 0.0, 0.0, 0.0))
    _run(plant, (0.0, 0.0, 17.0, 0.0, 0.0, 0.0), 90.0, current.velocity_ned(0.0))
    start = np.array(plant.eta[:2])
    _run(plant, (0.0, 0.0, 17.0, 0.0, 0.0, 0.0), 30.0, current.velocity_ned(0.0))
    drift = (np.array(plant.eta[:2]) - start) / 30.0
    velocity = _ned_velocity(plant)[:2]
    for v in (drift, velocity):
        assert np.hypot(*v) == pytest.approx(0.3, abs=0.01)
        assert math.degrees(math.atan2(v[1], v[0])) == pytest.approx(135.0, abs=2.0)


def test_piecewise_current_switches_at_its_start_times():
    current = SeaCurrent([CurrentSegment(0.0, 0.3, 135.0), CurrentSegment(60.0, 0.5, 0.0)])
    assert current.velocity_ned(10.0) == pytest.approx((-0.3 / math.sqrt(2), 0.3 / math.sqrt(2), 0))
    assert current.velocity_ned(60.0) == pytest.approx((0.5, 0.0, 0.0))
    assert SeaCurrent().velocity_ned(5.0) == (0.0, 0.0, 0.0)
    assert parse_current("0.3@135") == CurrentSegment(0.0, 0.3, 135.0)
    assert parse_current("0.5@90@30") == CurrentSegment(30.0, 0.5, 90.0)


@pytest.mark.parametrize("text", ["0.3", "fast@135", "-0.3@135", "0.3@135@1@2"])
def test_bad_current_text_is_refused_with_a_message(text):
    with pytest.raises(CurrentError, match="current"):
        parse_current(text)


def test_unsorted_current_segments_are_refused():
    with pytest.raises(CurrentError, match="increasing"):
        SeaCurrent([CurrentSegment(10.0, 0.1, 0.0), CurrentSegment(5.0, 0.1, 0.0)])


def test_heading_stays_within_plus_minus_pi_while_turning():
    plant = Plant(PARAMS, eta=(0.0, 0.0, 20.0, 0.0, 0.0, 3.0), nu=(0.0,) * 5 + (1.0,))
    headings = []
    for _ in range(4000):
        plant.step((0.0, 0.0, 17.0, 0.0, 0.0, 40.0), NO_CURRENT, DT)
        headings.append(plant.eta[5])
    assert all(-math.pi < h <= math.pi for h in headings)
    assert min(headings) < -3.0  # it went through ±180°


def test_bad_states_are_refused():
    with pytest.raises(PlantError, match="6 entries"):
        Plant(PARAMS, eta=(0.0,) * 5)
    with pytest.raises(PlantError, match="finite"):
        Plant(PARAMS, nu=(math.nan,) + (0.0,) * 5)
    with pytest.raises(PlantError, match="singularity"):
        Plant(PARAMS, eta=(0.0, 0.0, 0.0, 0.0, math.pi / 2, 0.0))
