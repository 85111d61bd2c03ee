"""Small controller objects: PID with anti-windup, cascaded hold loops, the vehicle's controllers
(depth, heading, pitch, roll, horizontal velocity and position) and track-keeping guidance.

Imports ``hal`` and ``autopilot.params``; never the modes, the loop or ``sim_bridge``.
"""
