"""The navigation estimate as the mode and controller tests hand it over: the real
:class:`autopilot.estimator.NavEstimate`, healthy and at rest at 5 m unless told otherwise.

Not a test module: the unit tests of the modes and the controllers import it.
"""

from __future__ import annotations

from autopilot.estimator import NavEstimate

_AT_REST: dict[str, float | bool] = {
    "time_s": 0.0, "north_m": 0.0, "east_m": 0.0, "depth_m": 5.0,
    "roll_rad": 0.0, "pitch_rad": 0.0, "yaw_rad": 0.0,
    "u_m_s": 0.0, "v_m_s": 0.0, "w_m_s": 0.0, "p_rad_s": 0.0, "q_rad_s": 0.0, "r_rad_s": 0.0,
    "current_north_m_s": 0.0, "current_east_m_s": 0.0,
    "position_ok": True, "depth_ok": True, "heading_ok": True, "velocity_ok": True,
    "position_sigma_m": 0.0, "depth_sigma_m": 0.0, "heading_sigma_rad": 0.0,
    "velocity_sigma_m_s": 0.0,
}


def estimate(**fields: float | bool) -> NavEstimate:
    """A NavEstimate at rest (m, rad, m/s; NED position, body velocity), healthy, with
    ``fields`` changed."""
    return NavEstimate(**{**_AT_REST, **fields})  # type: ignore[arg-type]
