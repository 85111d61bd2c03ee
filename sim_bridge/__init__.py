"""The simulated vehicle: Ukwiał 6-DOF plant, thrusters, sensors, simulated ESC nodes, lockstep.

May import ``hal`` (ESC node side, vehicle descriptions); never ``autopilot``.
"""
