"""The simulated vehicle: Ukwiał 6-DOF plant, thrusters, sensors, simulated ESC nodes, lockstep.

May import ``hal`` (ESC node side, vehicle descriptions); never ``autopilot``.

Modules, one responsibility each:

- ``plant``: M ν̇_r + C(ν_r)ν_r + D(ν_r)ν_r + g(η) = τ, ZYX Euler kinematics, RK4 (sign
  conventions in its docstring);
- ``current``: sea current, constant or piecewise, NED;
- ``thrusters``: propeller speed, thrust, τ = B f, motor model (current, voltage, temperature);
- ``faults``: fault modes, their text form (``3:dead@120``) and schedule;
- ``sensors``: IMU, magnetometer, pressure, DVL, USBL, battery, leak with seeded noise;
- ``sensor_faults``: sensor fault modes (``usbl:outlier=30@40-45``: outages, outliers, a lost or
  stuck DVL, a magnetometer step, depth spikes, NaN and inf) and when each is active;
- ``sensor_link``: the samples as MAVLink 2 messages; the true state as HIL_STATE_QUATERNION;
- ``truth``: ground truth per step to ``.npz``;
- ``simulator``: all of the above as one :class:`~sim_bridge.simulator.Simulator`;
- ``esc_bus``: one HAL ESC node per thruster;
- ``drivers``: lockstep and real-time clocks over the links;
- ``control``: run-time commands (faults, leak) over local UDP;
- ``scenario``: scenario TOML files (``scenarios/``: the paper's section 5);
- ``trivial_controller``: a stand-in autopilot for tests and benchmarks;
- ``__main__``: the command line, ``python -m sim_bridge --help``.
"""
