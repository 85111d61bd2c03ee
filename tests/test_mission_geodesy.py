"""Geodesy: local NED ↔ WGS-84 about an origin, for every supported frame."""

import math

import pymap3d
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hal.mavlink import mavlink2 as mav
from mission.geodesy import (
    DEFAULT_ORIGIN,
    GeodesyError,
    GeodeticOrigin,
    geodetic,
    item_in_frame,
    local_ned,
    local_ned_of_item,
)
from mission.items import MissionError, MissionItem
from sim_bridge.sensors import SensorConfig, SensorSuite

WP = mav.MAV_CMD_NAV_WAYPOINT
FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
          mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_LOCAL_NED)


def test_default_origin_is_the_simulators():
    assert SensorConfig().origin == DEFAULT_ORIGIN == GeodeticOrigin(54.5333, 18.5667, 0.0)


def test_a_millidegree_of_latitude_at_the_equator_is_the_wgs84_meridian_radius():
    origin = GeodeticOrigin(0.0, 0.0)
    north, east, down = local_ned(0.001, 0.0, 0.0, origin)
    meridian_radius_m = 6_378_137.0 * (1 - 0.00669437999014)   # a (1 − e²) at the equator
    assert north == pytest.approx(meridian_radius_m * math.radians(0.001), abs=1e-4)
    assert abs(east) < 1e-9 and down == 0.0


def test_horizontal_is_pymap3ds_tangent_plane_and_depth_is_altitude_difference():
    origin = GeodeticOrigin(54.5, 18.5, 2.0)
    lat, lon = 54.51, 18.52
    n, e, _ = pymap3d.geodetic2ned(lat, lon, 2.0, 54.5, 18.5, 2.0)
    assert local_ned(lat, lon, -3.0, origin) == pytest.approx((n, e, 5.0), abs=1e-9)


def test_the_simulators_usbl_fix_reads_back_at_its_position_within_a_micrometre():
    """The simulator makes its fixes with hal.geodesy as the autopilot reads them: a noiseless
    fix 108 m from the origin comes back where the vehicle was."""
    suite = SensorSuite(SensorConfig(usbl_noise_m=0.0, usbl_depth_noise_m=0.0), seed=1)
    fix = suite._usbl_fix(0, 60.0, 90.0, 5.0)
    north, east, down = local_ned(fix.lat_deg, fix.lon_deg, fix.alt_m, DEFAULT_ORIGIN)
    assert math.hypot(north - 60.0, east - 90.0) < 1e-6 and down == pytest.approx(5.0)


@given(st.floats(-5e4, 5e4), st.floats(-5e4, 5e4), st.floats(-100, 1000),
       st.floats(-80, 80), st.floats(-179, 179))
def test_geodetic_inverts_local_ned_to_a_few_micrometres(north, east, down, lat0, lon0):
    """Within 50 km of the origin the round trip is good to 2 µm (pymap3d's ECEF → geodetic
    iteration stops near 1 µm: hypothesis found 1.02 µm at 18 km north against a 1 µm bound)."""
    origin = GeodeticOrigin(lat0, lon0, 10.0)
    got = local_ned(*geodetic(north, east, down, origin), origin)
    assert math.hypot(got[0] - north, got[1] - east) < 2e-6
    assert got[2] == pytest.approx(down, abs=1e-9)


@pytest.mark.parametrize("frame", FRAMES)
def test_every_frame_converts_to_every_other_and_back_to_the_same_point(frame):
    local = MissionItem(WP, mav.MAV_FRAME_LOCAL_NED, param4=90.0, x=30.0, y=-10.0, z=5.0)
    converted = item_in_frame(local, frame, DEFAULT_ORIGIN)
    assert converted.frame == frame and converted.param4 == 90.0
    n, e, d = local_ned_of_item(converted, DEFAULT_ORIGIN)
    assert (n, e, d) == pytest.approx((30.0, -10.0, 5.0), abs=1e-6)
    back = item_in_frame(converted, mav.MAV_FRAME_LOCAL_NED, DEFAULT_ORIGIN)
    assert (back.x, back.y, back.z) == pytest.approx((30.0, -10.0, 5.0), abs=1e-6)


def test_depth_is_minus_altitude_in_relative_frames_and_below_the_origin_in_absolute_ones():
    origin = GeodeticOrigin(54.5, 18.5, 120.0)   # a lake 120 m above sea level
    rel = MissionItem(WP, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, x=54.5, y=18.5, z=-5.0)
    amsl = MissionItem(WP, mav.MAV_FRAME_GLOBAL, x=54.5, y=18.5, z=115.0)
    assert local_ned_of_item(rel, origin)[2] == pytest.approx(5.0)
    assert local_ned_of_item(amsl, origin)[2] == pytest.approx(5.0)
    assert item_in_frame(rel, mav.MAV_FRAME_GLOBAL, origin).z == pytest.approx(115.0)


def test_items_without_a_position_are_refused_by_local_ned_of_item():
    jump = MissionItem(mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_MISSION, param1=1)
    with pytest.raises(MissionError, match="no position"):
        local_ned_of_item(jump, DEFAULT_ORIGIN)
    assert item_in_frame(jump, mav.MAV_FRAME_LOCAL_NED, DEFAULT_ORIGIN) == jump


@pytest.mark.parametrize("lat, lon, alt", [(91, 0, 0), (0, 181, 0), (math.nan, 0, 0),
                                           (0, 0, math.inf)])
def test_bad_origin_is_refused_with_the_field(lat, lon, alt):
    with pytest.raises(GeodesyError, match="origin (lat_deg|lon_deg|alt_m)"):
        GeodeticOrigin(lat, lon, alt)
