"""Properties over random valid missions: every file format, the store and the protocol give the
mission back (the protocol on MISSION_ITEM_INT's 1e-7° / 0.1 mm grid and float32 parameters)."""

import math
from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.mavlink import mavlink2 as mav
from mission.files import load_mission_file, save_plan, save_wpl
from mission.items import ACCEPTED, GLOBAL_FRAMES, Mission, MissionItem, validate_mission
from mission.protocol import MissionProtocol
from mission.store import MissionStore
from tests.test_mission_protocol import Gcs, as_mission

FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
          mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_LOCAL_NED)
finite32 = st.floats(allow_nan=False, allow_infinity=False, width=32)


@st.composite
def waypoints(draw):
    frame = draw(st.sampled_from(FRAMES))
    if frame in GLOBAL_FRAMES:
        x, y = draw(st.floats(-90, 90)), draw(st.floats(-180, 180))
    else:
        x, y = draw(st.floats(-1e5, 1e5)), draw(st.floats(-1e5, 1e5))
    z = draw(st.floats(-100, 100))
    heading = draw(st.one_of(st.just(math.nan), st.floats(-360, 360)))
    return MissionItem(mav.MAV_CMD_NAV_WAYPOINT, frame, draw(st.floats(0, 3600)),
                       draw(st.floats(0, 100)), draw(finite32), heading, x, y, z,
                       draw(st.booleans()))


missions = st.lists(waypoints(), min_size=1, max_size=12).map(lambda items: Mission(tuple(items)))


def on_the_wire(mission):
    """What MISSION_ITEM_INT keeps: x, y on the int grid of their frame, params as float32."""
    def f32(v):
        return float(np.float32(v))

    out = []
    for i in mission.items:
        scale = 1e7 if i.frame in GLOBAL_FRAMES else 1e4
        out.append(replace(i, param1=f32(i.param1), param2=f32(i.param2), param3=f32(i.param3),
                           param4=f32(i.param4), x=round(i.x * scale) / scale,
                           y=round(i.y * scale) / scale, z=f32(i.z)))
    return Mission(tuple(out))


@settings(max_examples=40, deadline=None)
@given(missions)
def test_random_missions_survive_wpl_plan_and_the_store(tmp_path_factory, mission):
    assert validate_mission(mission)[0] == ACCEPTED
    folder = tmp_path_factory.mktemp("m")
    save_wpl(folder / "m.waypoints", mission)
    assert load_mission_file(folder / "m.waypoints") == mission
    save_plan(folder / "m.plan", mission)
    assert load_mission_file(folder / "m.plan").items[1:] == mission.items[1:]
    store = MissionStore(folder / "store.json")
    store.save(mission)
    assert store.load() == mission


@settings(max_examples=40, deadline=None)
@given(missions)
def test_random_missions_upload_and_download_on_the_int_grid(tmp_path_factory, mission):
    wire = on_the_wire(mission)
    store = MissionStore(tmp_path_factory.mktemp("p") / "store.json")
    gcs = Gcs(MissionProtocol(store))
    out = gcs.upload(mission)
    assert [m.get_type() for m in out] == ["MISSION_ACK"] and out[0].type == ACCEPTED
    assert as_mission(gcs.download()) == wire
    assert store.load() == as_mission(gcs.download())
