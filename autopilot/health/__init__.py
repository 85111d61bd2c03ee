"""Thruster health: what each thruster can still give, from its telemetry and from the motion.

- ``thruster_monitor``: fault detection from ESC telemetry (Status, NodeStatus) → readiness;
- ``effectiveness``: each thruster's share of its thrust eᵢ, estimated from the motion;
- ``fault_isolation``: the step test that names the one thruster a sudden partial loss is on;
- ``excitation``: the null-space thrust dither that makes the motion tell thrusters apart.

Imports ``hal`` and ``autopilot.params``; nothing else of the vehicle process.
"""
