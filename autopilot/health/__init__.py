"""Thruster health: what each thruster can still give, from its telemetry and from the motion.

- ``thruster_monitor``: fault detection from ESC telemetry (Status, NodeStatus) → readiness;
- ``effectiveness``: each thruster's share of its thrust eᵢ, estimated from the motion;
- ``fault_isolation``: the step test that names the one thruster a sudden partial loss is on;
- ``excitation``: the null-space thrust dither that makes the motion tell thrusters apart;
- ``state``: one thruster's state, the one type every part reads;
- ``merge``: the monitor's verdicts and the fit merged into one state per thruster and into the
  allocator's mask (``ThrusterHealth``).

Imports ``hal`` and ``autopilot.params`` (``merge`` also ``autopilot.allocation`` and
``autopilot.events``); nothing else of the vehicle process.
"""
