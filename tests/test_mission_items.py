"""Mission items: every supported command accepted, every bad field its own MAV_MISSION_RESULT."""

import math
from dataclasses import replace

import pytest

from hal.mavlink import mavlink2 as mav
from mission.items import (
    ACCEPTED,
    MAX_ITEMS,
    Mission,
    MissionItem,
    has_position,
    result_name,
    validate_item,
    validate_mission,
)

NAN = math.nan
LOCAL = mav.MAV_FRAME_LOCAL_NED
REL_INT = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def wp(**kw):
    base = dict(command=mav.MAV_CMD_NAV_WAYPOINT, frame=REL_INT, x=54.5, y=18.5, z=-5.0)
    base.update(kw)
    return MissionItem(**base)


GOOD_ITEMS = [
    wp(),
    wp(param1=3.0, param2=1.5, param4=270.0),
    wp(param4=NAN),
    wp(frame=mav.MAV_FRAME_GLOBAL, z=-20.0),
    wp(frame=mav.MAV_FRAME_GLOBAL_INT),
    wp(frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT),
    wp(frame=LOCAL, x=10.0, y=90.0, z=5.0),
    MissionItem(mav.MAV_CMD_NAV_LOITER_UNLIM, LOCAL, param4=NAN, x=1, y=2, z=3),
    MissionItem(mav.MAV_CMD_NAV_LOITER_TIME, REL_INT, param1=30.0, x=54.5, y=18.5, z=-2.0),
    MissionItem(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_FRAME_MISSION, x=NAN, y=NAN, z=NAN),
    MissionItem(mav.MAV_CMD_NAV_LAND, REL_INT),
    MissionItem(mav.MAV_CMD_NAV_DELAY, mav.MAV_FRAME_MISSION, param1=10.0),
    MissionItem(mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_FRAME_MISSION, param1=1, param2=0.8),
    MissionItem(mav.MAV_CMD_DO_CHANGE_SPEED, REL_INT, param1=0, param2=-1),
    MissionItem(mav.MAV_CMD_CONDITION_YAW, LOCAL, param1=90, param2=10, param3=1, param4=0),
    MissionItem(mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_MISSION, param1=1, param2=-1),
]


@pytest.mark.parametrize("item", GOOD_ITEMS)
def test_supported_items_are_accepted(item):
    assert validate_item(item) == (ACCEPTED, "")


BAD_ITEMS = [
    (MissionItem(mav.MAV_CMD_NAV_TAKEOFF, REL_INT), mav.MAV_MISSION_UNSUPPORTED, "TAKEOFF"),
    (MissionItem(mav.MAV_CMD_DO_SET_SERVO, REL_INT), mav.MAV_MISSION_UNSUPPORTED, "SET_SERVO"),
    (MissionItem(9999, REL_INT), mav.MAV_MISSION_UNSUPPORTED, "command 9999"),
    (wp(frame=mav.MAV_FRAME_BODY_FRD), mav.MAV_MISSION_UNSUPPORTED_FRAME, "BODY_FRD"),
    (wp(frame=mav.MAV_FRAME_MISSION), mav.MAV_MISSION_UNSUPPORTED_FRAME, "MISSION"),
    (wp(frame=mav.MAV_FRAME_GLOBAL_TERRAIN_ALT), mav.MAV_MISSION_UNSUPPORTED_FRAME, "TERRAIN"),
    (MissionItem(mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_BODY_NED, param1=1),
     mav.MAV_MISSION_UNSUPPORTED_FRAME, "BODY_NED"),
    (wp(param1=-1.0), mav.MAV_MISSION_INVALID_PARAM1, "hold -1 s"),
    (wp(param1=NAN), mav.MAV_MISSION_INVALID_PARAM1, "hold nan"),
    (wp(param2=-0.5), mav.MAV_MISSION_INVALID_PARAM2, "acceptance radius -0.5 m"),
    (wp(param2=math.inf), mav.MAV_MISSION_INVALID_PARAM2, "acceptance radius inf"),
    (wp(param4=math.inf), mav.MAV_MISSION_INVALID_PARAM4, "heading inf"),
    (wp(param4=400.0), mav.MAV_MISSION_INVALID_PARAM4, "heading 400"),
    (wp(x=91.0), mav.MAV_MISSION_INVALID_PARAM5_X, "latitude 91"),
    (wp(x=NAN), mav.MAV_MISSION_INVALID_PARAM5_X, "latitude nan"),
    (wp(y=-180.5), mav.MAV_MISSION_INVALID_PARAM6_Y, "longitude -180.5"),
    (wp(z=-1500.0), mav.MAV_MISSION_INVALID_PARAM7, "altitude -1500"),
    (wp(z=math.inf), mav.MAV_MISSION_INVALID_PARAM7, "altitude inf"),
    (wp(frame=mav.MAV_FRAME_GLOBAL, z=20000.0), mav.MAV_MISSION_INVALID_PARAM7, "altitude 20000"),
    (wp(frame=LOCAL, x=2e5, y=0, z=5), mav.MAV_MISSION_INVALID_PARAM5_X, "north 200000"),
    (wp(frame=LOCAL, x=0, y=NAN, z=5), mav.MAV_MISSION_INVALID_PARAM6_Y, "east nan"),
    (wp(frame=LOCAL, x=0, y=0, z=2000), mav.MAV_MISSION_INVALID_PARAM7, "down 2000"),
    (MissionItem(mav.MAV_CMD_NAV_LOITER_TIME, LOCAL, param1=-5), mav.MAV_MISSION_INVALID_PARAM1,
     "loiter time -5"),
    (MissionItem(mav.MAV_CMD_NAV_LOITER_UNLIM, LOCAL, param4=math.inf),
     mav.MAV_MISSION_INVALID_PARAM4, "heading inf"),
    (MissionItem(mav.MAV_CMD_NAV_DELAY, mav.MAV_FRAME_MISSION, param1=-1),
     mav.MAV_MISSION_INVALID_PARAM1, "delay -1"),
    (MissionItem(mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_FRAME_MISSION, param1=7, param2=1),
     mav.MAV_MISSION_INVALID_PARAM1, "speed type 7"),
    (MissionItem(mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_FRAME_MISSION, param1=1, param2=50),
     mav.MAV_MISSION_INVALID_PARAM2, "speed 50"),
    (MissionItem(mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_FRAME_MISSION, param1=1, param2=0),
     mav.MAV_MISSION_INVALID_PARAM2, "speed 0"),
    (MissionItem(mav.MAV_CMD_CONDITION_YAW, LOCAL, param1=NAN), mav.MAV_MISSION_INVALID_PARAM1,
     "yaw angle nan"),
    (MissionItem(mav.MAV_CMD_CONDITION_YAW, LOCAL, param2=-3), mav.MAV_MISSION_INVALID_PARAM2,
     "yaw rate -3"),
    (MissionItem(mav.MAV_CMD_CONDITION_YAW, LOCAL, param3=2), mav.MAV_MISSION_INVALID_PARAM3,
     "yaw direction 2"),
    (MissionItem(mav.MAV_CMD_CONDITION_YAW, LOCAL, param4=0.5), mav.MAV_MISSION_INVALID_PARAM4,
     "yaw relative flag 0.5"),
    (MissionItem(mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_MISSION, param1=0),
     mav.MAV_MISSION_INVALID_PARAM1, "jump target 0"),
    (MissionItem(mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_MISSION, param1=1.5),
     mav.MAV_MISSION_INVALID_PARAM1, "jump target 1.5"),
    (MissionItem(mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_MISSION, param1=2, param2=-2),
     mav.MAV_MISSION_INVALID_PARAM2, "repeat count -2"),
]


@pytest.mark.parametrize("item, code, words", BAD_ITEMS)
def test_bad_items_get_their_specific_result_and_a_reason(item, code, words):
    got_code, reason = validate_item(item)
    assert (result_name(got_code), words in reason) == (result_name(code), True), reason


def test_every_field_must_fit_the_float32_it_travels_in_even_unused_ones():
    rtl = MissionItem(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_FRAME_MISSION, param3=1e39)
    assert validate_item(rtl) == (mav.MAV_MISSION_INVALID_PARAM3,
                                  "param3 1e+39 does not fit a float32")
    assert validate_item(replace(rtl, param3=0.0, x=-1e300))[0] == mav.MAV_MISSION_INVALID_PARAM5_X
    assert validate_item(replace(rtl, param3=math.inf))[0] == ACCEPTED


def test_jump_target_must_lie_inside_the_mission_and_not_be_the_jump_itself():
    jump = MissionItem(mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_MISSION, param1=3, param2=1)
    assert validate_item(jump, seq=2, count=4)[0] == ACCEPTED
    assert validate_item(jump, seq=1, count=3)[0] == mav.MAV_MISSION_INVALID_PARAM1
    assert validate_item(jump, seq=3, count=5) == (mav.MAV_MISSION_INVALID_PARAM1,
                                                   "jump target 3 is the jump itself")


def test_item_0_is_home_and_must_be_a_waypoint():
    code, reason = validate_item(MissionItem(mav.MAV_CMD_NAV_LAND, REL_INT), seq=0, count=2)
    assert code == mav.MAV_MISSION_UNSUPPORTED and "home" in reason
    assert validate_item(wp(), seq=0, count=2)[0] == ACCEPTED


def test_unused_fields_may_be_nan():
    rtl = MissionItem(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, REL_INT, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
    assert validate_item(rtl)[0] == ACCEPTED


def test_mission_of_too_many_items_is_no_space_and_first_bad_item_is_named():
    home = wp()
    assert validate_mission(Mission((home,) * MAX_ITEMS))[0] == ACCEPTED
    code, reason, index = validate_mission(Mission((home,) * (MAX_ITEMS + 1)))
    assert (code, index) == (mav.MAV_MISSION_NO_SPACE, -1) and str(MAX_ITEMS) in reason
    code, _, index = validate_mission(Mission((home, wp(), wp(param2=-1), wp(x=100))))
    assert (code, index) == (mav.MAV_MISSION_INVALID_PARAM2, 2)
    assert validate_mission(Mission()) == (ACCEPTED, "", -1)


def test_items_compare_equal_with_nan_fields_and_hash_alike():
    a, b = wp(param4=float("nan")), wp(param4=float("nan"))
    assert a == b and hash(a) == hash(b) and a != wp(param4=0.0)
    assert Mission((a,)) == Mission((b,))


def test_land_at_zero_zero_in_a_global_frame_means_here():
    assert not has_position(MissionItem(mav.MAV_CMD_NAV_LAND, REL_INT))
    assert has_position(MissionItem(mav.MAV_CMD_NAV_LAND, REL_INT, x=54.5, y=18.5))
    assert has_position(MissionItem(mav.MAV_CMD_NAV_LAND, LOCAL))
    assert not has_position(MissionItem(mav.MAV_CMD_DO_JUMP, LOCAL, param1=1))
