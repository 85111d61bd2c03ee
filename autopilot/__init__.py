"""The vehicle process: loop and clock, estimator, modes, control, thrust allocation, links.

May import ``hal`` and ``mission``; never ``sim_bridge``.
"""
