"""Hardware abstraction layer: vehicle descriptions, the CAN bus and the DroneCAN ESC protocol.

The bottom layer: imports third-party packages only, nothing of ours.

Modules, one responsibility each:

- ``vehicle``: vehicle descriptions (``hal/vehicles/*.toml``) and the thrust curve.
- ``can_bus``: a spec string → python-can bus; ``CanLink`` (health counters, bounded sends,
  reopen after faults).
- ``dsdl_codec``: packers/unpackers generated at import from the DSDL the ``dronecan`` package
  parsed; transfer CRC and frames (bit-exact with ``dronecan``, many times faster).
- ``dronecan_codec``: RawCommand / esc.Status / NodeStatus ↔ frames (through ``dsdl_codec``),
  reassembly, the shared ranges (command scale, ESC index, node id) and the NodeStatus enums;
  counts what cannot be decoded.
- ``esc_command``: autopilot side, thrust (N) → one RawCommand per loop.
- ``esc_telemetry``: autopilot side, latest Status per ESC and NodeStatus per node, counters.
- ``thruster_bus``: autopilot side, the ``Thrusters`` protocol the vehicle loop talks to and
  ``ThrusterBus``, its implementation on a bus named by a spec (the two above, health, log).
- ``esc_node``: ESC side, simulated DroneCAN ESC nodes (simulator, bench emulator).
- ``can_log``: every frame sent and received, in a format ``can.LogReader`` reads.
- ``host_local_multicast``: python-can's ``udp_multicast`` bus kept on this host (the default
  multi-process CAN bus).
- ``node_conflict``: two nodes on one bus with one DroneCAN node ID, noticed at either end.
- ``loop_thread``: the one way a HAL reader or real-time thread starts and stops.
- ``realtime``: real-time scheduling of a loop process on Linux (ArduPilot's Linux HAL's way).
- ``timing``: the one ``Clock`` every timer reads (wall or lockstep) and ``Periodic``.
- ``mavlink``: pymavlink imported once with MAVLink 2 chosen; ``open_connection``.
- ``mavlink_memory``: the in-memory MAVLink link (``memory:NAME``) of one-process runs.
- ``frames``: rotations, angle wrapping and water physics every side shares.
- ``geodesy``: latitude, longitude, altitude ↔ local NED about an origin (pymap3d's WGS-84), the
  default origin; the simulator, the autopilot and the mission tools all convert here.
- ``atomic_file``: files written whole or not at all (every persistent state).
- ``child_process``: children that do not outlive their parent.
- ``cli``: one-line argument errors and checked number types for the command lines.
"""

import os

# pymavlink picks its wire version from MAVLINK20 when it is first imported, and not only
# hal.mavlink imports it: the dronecan package does too (its MAVCAN driver), and hal's codec
# modules import dronecan. Set here, the package's first code, MAVLink 2 is chosen whichever
# hal module a process imports first (a test module that imports the allocator before any
# link had MAVLink 1 chosen, and pymavlink's mission reader then mixed the two).
os.environ.setdefault("MAVLINK20", "1")
