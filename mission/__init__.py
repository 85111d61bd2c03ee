"""Missions and ground-station tools: mission items, the MAVLink mission protocol, scenario runs.

Imports no package of ours; it launches ``autopilot`` and ``sim_bridge`` only as processes.
"""
