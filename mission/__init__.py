"""Missions: the library the vehicle and the ground station share, and the ground-station tools.

Imports ``hal`` only; it launches ``autopilot`` and ``sim_bridge`` only as processes.

The mission library (what the autopilot imports):

- ``items``: mission items and missions, their validation and MAVLink result names;
- ``files``: QGC WPL 110 ``.waypoints`` and QGC ``.plan`` files; the shipped missions
  (``missions/``);
- ``geodesy``: items' positions in local NED and the other frames (``hal.geodesy``'s conversions);
- ``protocol``: the MAVLink mission protocol, the vehicle side as a pure state machine;
- ``store``: the vehicle's mission store, written atomically.

The ground-station tools, in :mod:`mission.tools` (``python -m mission``), over the library and
never imported by it (an import-linter contract, ``setup.cfg``).
"""
