"""The autopilot's hull and thrust model (``autopilot.hull_model``) against the simulator's plant,
and the navigation filter's velocity predicted from it against the plant's under a known thrust.

The model's terms are pinned to the plant's matrix form (C, D, g) and its Jacobian to finite
differences; then the real simulator, driven by a scripted thrust in a 0.3 m/s current, sends
its noisy sensors over the real MAVLink link to the estimator, which is told the same thrusts
(:meth:`Estimator.thrust`), and loses its DVL and USBL for 60 s: the velocity it predicts from
the thrust alone is compared with the plant's, model-aided and with the aiding off.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.allocation import ThrustAllocator
from autopilot.estimator import Estimator, EstimatorConfig, NavEstimate
from autopilot.hull_model import HullModel, ThrustLag
from autopilot.sensors import SensorReceiver
from hal.frames import rotation_ned_from_body
from hal.vehicle import load_vehicle
from sim_bridge import sensor_link as sim_link
from sim_bridge.current import SeaCurrent
from sim_bridge.plant import PlantMatrices, PlantParameters
from sim_bridge.sensors import DvlSample, UsblFix
from sim_bridge.simulator import Simulator, SimulatorConfig
from tests.ports import free_udp_port

ORIGIN = (54.5333, 18.5667)
CURRENT = (0.3, 135.0)
BLIND = (40.0, 100.0)
"""Neither DVL nor USBL (simulated s)."""


def _random_motion(rng: np.random.Generator):
    nu = rng.normal(0.0, [0.8, 0.5, 0.3, 0.2, 0.2, 0.6])
    euler = rng.normal(0.0, [0.1, 0.1, 3.0])
    current = rng.normal(0.0, 0.4, 2)
    return nu, euler, current


@pytest.mark.parametrize("frame", ["ukwial", "bluerov2_heavy"])
def test_the_hull_model_is_the_plants_coriolis_damping_and_restoring(frame: str):
    """Plain floats (X, Y, N) against the simulator's matrix form: C(ν_r)ν_r + D(ν_r)ν_r −
    M ν̇_c with ν̇_c = −ω × ν_c, and g(η)'s X, Y rows, for random motion, attitude and
    current."""
    vehicle = load_vehicle(frame)
    hull = HullModel(vehicle)
    matrices = PlantMatrices(PlantParameters.from_vehicle(vehicle))
    mass = np.array(vehicle.rigid_body.mass_matrix_diag)
    rng = np.random.default_rng(7)
    for _ in range(200):
        nu, euler, current = _random_motion(rng)
        rotation_t = rotation_ned_from_body(*euler).T
        nu_c = np.concatenate([rotation_t[:, :2] @ current, np.zeros(3)])
        nu_r = nu - nu_c
        nu_c_dot = np.concatenate([-np.cross(nu[3:], nu_c[:3]), np.zeros(3)])
        expected = (matrices.C(nu_r) @ nu_r + matrices.D(nu_r) @ nu_r - mass * nu_c_dot)
        got = hull.forces(nu.tolist(), rotation_t.tolist(), current.tolist())
        np.testing.assert_allclose(got, expected[[0, 1, 5]], rtol=1e-9, atol=1e-9)
        g = matrices.g(np.concatenate([np.zeros(3), euler]))
        np.testing.assert_allclose(hull.restoring_xy(euler[0], euler[1]), g[:2], atol=1e-9)


def test_the_surge_and_sway_jacobian_is_the_models_derivative():
    """∂(X, Y)/∂(u, v, w, r, c_N, c_E, ψ) against central differences of the model itself."""
    hull = HullModel(load_vehicle("ukwial"))
    rng = np.random.default_rng(3)
    h = 1e-6

    def xy(state: np.ndarray, p: float, q: float, phi: float, theta: float) -> np.ndarray:
        u, v, w, r, c_n, c_e, psi = state
        rotation_t = rotation_ned_from_body(phi, theta, psi).T.tolist()
        return np.array(hull.forces([u, v, w, p, q, r], rotation_t, [c_n, c_e])[:2])

    for _ in range(100):
        nu, euler, current = _random_motion(rng)
        state = np.array([nu[0], nu[1], nu[2], nu[5], current[0], current[1], euler[2]])
        fixed = (nu[3], nu[4], euler[0], euler[1])
        numeric = np.column_stack([(xy(state + h * e, *fixed) - xy(state - h * e, *fixed))
                                   / (2 * h) for e in np.eye(7)])
        rotation_t = rotation_ned_from_body(*euler).T.tolist()
        got = np.array(hull.surge_sway_jacobian(nu.tolist(), rotation_t, current.tolist()))
        np.testing.assert_allclose(got, numeric, rtol=1e-5, atol=1e-5)


def test_the_thrust_lag_is_the_simulated_thrusters():
    """The lag the autopilot models against the simulator's ESCs, thrust ∝ n|n|, every frame of
    a step to full forward and of a reversal through zero (within 0.5 N: the ESC command's
    resolution)."""
    vehicle = load_vehicle("ukwial")
    lag = ThrustLag(vehicle)
    sim = Simulator(vehicle, SimulatorConfig(seed=1, loop_rate_hz=400.0, record_truth=False))
    thrusters = vehicle.thrusters
    for command in ([750.0, -300.0, 100.0, 0.0, 50.0, -750.0],
                    [-400.0, 300.0, -100.0, 200.0, -50.0, 750.0]):
        for _ in range(200):
            sim.step([t.command_for_thrust(f) for t, f in zip(thrusters, command, strict=True)])
            got = lag.step(command, sim.frame_s)
            np.testing.assert_allclose(got, sim.thrusters.thrust_n, atol=0.5)


def _thrust_pattern(t: float, state) -> np.ndarray:
    """τ (N, N·m): surge with a weave and steps, sway, yaw; depth held on the truth near 20 m
    (a script, not the controller)."""
    z, w = state[2], state[8]
    X = 70.0 + 40.0 * math.sin(0.09 * t) + (30.0 if (t // 15) % 2 else -30.0)
    Y = 25.0 * math.sin(0.13 * t)
    Z = 17.0 + 200.0 * (20.0 - z) - 300.0 * w
    N = 10.0 * math.sin(0.05 * t) - 40.0 * state[11]
    return np.array([X, Y, Z, 0.0, 0.0, N])


def _blind_run(aided: bool, model_error: float = 0.0) -> list[tuple[float, tuple, NavEstimate]]:
    """(t, true state, estimate) each frame of 100 s at 50 Hz: the scripted thrust, the real
    sensors over the real link, no DVL or USBL in :data:`BLIND`."""
    vehicle = load_vehicle("ukwial")
    sim = Simulator(vehicle, SimulatorConfig(
        seed=5, eta0=(0.0, 0.0, 20.0, 0.0, 0.0, 0.5), loop_rate_hz=50.0, record_truth=False,
        current=SeaCurrent.constant(*CURRENT), model_error=model_error))
    allocator = ThrustAllocator.from_vehicle(vehicle)
    port = free_udp_port()
    receiver = SensorReceiver(f"udpin:127.0.0.1:{port}", *ORIGIN)
    sender = sim_link.SensorSender(f"udpout:127.0.0.1:{port}")
    estimator = Estimator(EstimatorConfig(model_aided=aided), vehicle)
    n = len(vehicle.thrusters)
    rows = []
    try:
        while sim.t_s < BLIND[1]:
            t, state = sim.t_s, sim.plant.state
            blind = BLIND[0] <= t < BLIND[1]
            sender.send([s for s in sim.sense()
                         if not (blind and isinstance(s, DvlSample | UsblFix))])
            for m in receiver.wait_for_frame(2.0):
                estimator.process(m)
            rows.append((t, state, estimator.estimate()))
            thrusts = allocator.allocate(_thrust_pattern(t, state)).thrust_n
            estimator.thrust(thrusts.tolist(), True, [1.0] * n, [0.0] * n)
            sim.step([th.command_for_thrust(f)
                      for th, f in zip(vehicle.thrusters, thrusts, strict=True)])
    finally:
        sender.close()
        receiver.close()
    return rows


def _errors(rows, start_s: float, end_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal position error (m) and horizontal body velocity error (m/s) over a span."""
    picked = [(s, e) for t, s, e in rows if start_s <= t < end_s]
    position = np.array([math.hypot(e.north_m - s[0], e.east_m - s[1]) for s, e in picked])
    velocity = np.array([math.hypot(e.u_m_s - s[6], e.v_m_s - s[7]) for s, e in picked])
    return position, velocity


def test_the_velocity_predicted_from_a_known_thrust_follows_the_plant_without_dvl():
    aided = _blind_run(aided=True)
    unaided = _blind_run(aided=False)
    cn, ce = (CURRENT[0] * f(math.radians(CURRENT[1])) for f in (math.cos, math.sin))
    learnt = [e for t, _, e in aided if t < BLIND[0]][-1]
    assert math.hypot(learnt.current_north_m_s - cn, learnt.current_east_m_s - ce) < 0.05
    position, velocity = _errors(aided, *BLIND)
    position_off, velocity_off = _errors(unaided, *BLIND)
    speeds = [math.hypot(s[6], s[7]) for t, s, _ in aided if BLIND[0] <= t < BLIND[1]]
    print(f"\n60 s on the thrust alone (speed {min(speeds):.2f}–{max(speeds):.2f} m/s): "
          f"velocity error ≤ {velocity.max():.3f} m/s, position {position[-1]:.2f} m at the "
          f"end model-aided; {velocity_off.max():.3f} m/s, {position_off[-1]:.2f} m unaided")
    assert max(speeds) - min(speeds) > 0.3          # the thrust really changes the speed
    assert velocity.max() < 0.08
    assert position[-1] < 1.5
    assert velocity_off.max() > 3.0 * velocity.max()
    assert position_off[-1] > 3.0 * position[-1]
