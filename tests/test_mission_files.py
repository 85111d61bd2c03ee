"""Mission files: QGC WPL 110 and .plan round trips (pymavlink's mavwp the reference reader),
errors naming file, line and field, and the shipped paper track in both formats and frames."""

import json
import math

import pytest

from hal.mavlink import mavlink2 as mav
from mission.files import (
    SHIPPED_MISSIONS,
    MissionFileError,
    load_mission_file,
    plan_document,
    save_plan,
    save_wpl,
    shipped_mission_path,
    wpl_text,
)
from mission.geodesy import DEFAULT_ORIGIN, GeodeticOrigin, local_ned_of_item, mission_in_frame
from mission.items import Mission, MissionItem

NAN = math.nan
WP = mav.MAV_CMD_NAV_WAYPOINT
LOCAL = mav.MAV_FRAME_LOCAL_NED
REL_INT = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT

GLOBAL_MISSION = Mission((
    MissionItem(WP, mav.MAV_FRAME_GLOBAL, x=54.5333, y=18.5667, z=0.0),
    MissionItem(WP, REL_INT, param2=1.0, param4=NAN, x=54.53338983512345, y=18.566854476839737,
                z=-5.0),
    MissionItem(mav.MAV_CMD_NAV_LOITER_TIME, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, param1=12.5,
                x=54.5334, y=18.5668, z=-2.25),
    MissionItem(mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_FRAME_MISSION, param1=1, param2=0.7,
                param3=-1, x=NAN, y=NAN, z=NAN),
    MissionItem(mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_MISSION, param1=1, param2=2,
                autocontinue=False),
    MissionItem(mav.MAV_CMD_NAV_LAND, mav.MAV_FRAME_GLOBAL_INT, z=0.0),
))
LOCAL_MISSION = Mission((
    MissionItem(WP, LOCAL),
    MissionItem(WP, LOCAL, param2=1.0, param4=90.0, x=10.0, y=90.0, z=5.0),
    MissionItem(mav.MAV_CMD_CONDITION_YAW, LOCAL, param1=270, param2=15, param3=0, param4=0),
    MissionItem(mav.MAV_CMD_NAV_LOITER_UNLIM, LOCAL, param4=NAN, x=-3.125, y=1e-5, z=0.5),
))


def mavwp_loader():
    """pymavlink's own mission-file reader (imported after hal.mavlink selected MAVLink 2)."""
    from pymavlink import mavwp
    return mavwp.MAVWPLoader()


def mavwp_items(path):
    loader = mavwp_loader()
    loader.load(str(path))
    return [loader.wp(i) for i in range(loader.count())]


def same(a, b):
    return (math.isnan(a) and math.isnan(b)) or a == b


@pytest.mark.parametrize("mission", [GLOBAL_MISSION, LOCAL_MISSION])
def test_wpl_we_write_is_read_by_mavwp_field_for_field(tmp_path, mission):
    path = tmp_path / "m.waypoints"
    save_wpl(path, mission)
    items = mavwp_items(path)
    assert len(items) == len(mission.items)
    for seq, (w, item) in enumerate(zip(items, mission.items, strict=True)):
        assert (w.seq, w.frame, w.command, bool(w.autocontinue)) == (
            seq, item.frame, item.command, item.autocontinue)
        for name in ("param1", "param2", "param3", "param4", "x", "y", "z"):
            assert same(getattr(w, name), getattr(item, name)), (seq, name)


@pytest.mark.parametrize("mission", [GLOBAL_MISSION, LOCAL_MISSION])
def test_wpl_mavwp_writes_is_read_by_us_to_its_six_decimals(tmp_path, mission):
    ours, theirs = tmp_path / "ours.waypoints", tmp_path / "theirs.waypoints"
    save_wpl(ours, mission)
    loader = mavwp_loader()
    loader.load(str(ours))
    loader.save(str(theirs))
    back = load_mission_file(theirs)
    for got, want in zip(back.items, mission.items, strict=True):
        assert (got.command, got.frame, got.autocontinue) == (want.command, want.frame,
                                                              want.autocontinue)
        for name in ("param1", "param2", "param3", "param4", "x", "y", "z"):
            g, w = getattr(got, name), getattr(want, name)
            assert same(g, w) or abs(g - w) <= 5e-7, name


@pytest.mark.parametrize("mission", [GLOBAL_MISSION, LOCAL_MISSION])
def test_wpl_round_trip_is_exact(tmp_path, mission):
    save_wpl(tmp_path / "m.txt", mission)
    assert load_mission_file(tmp_path / "m.txt") == mission


def test_plan_round_trip_keeps_every_item_and_home_as_a_global_position(tmp_path):
    save_plan(tmp_path / "g.plan", GLOBAL_MISSION)
    assert load_mission_file(tmp_path / "g.plan") == GLOBAL_MISSION
    save_plan(tmp_path / "l.plan", LOCAL_MISSION)
    back = load_mission_file(tmp_path / "l.plan")
    assert back.items[1:] == LOCAL_MISSION.items[1:]
    assert back.items[0] == MissionItem(WP, mav.MAV_FRAME_GLOBAL, x=DEFAULT_ORIGIN.lat_deg,
                                        y=DEFAULT_ORIGIN.lon_deg, z=DEFAULT_ORIGIN.alt_m)


def test_plan_home_in_a_relative_frame_is_written_above_mean_sea_level():
    origin = GeodeticOrigin(54.0, 18.0, 120.0)
    mission = Mission((MissionItem(WP, REL_INT, x=54.0, y=18.0, z=-1.0),))
    doc = plan_document(mission, origin)
    assert doc["mission"]["plannedHomePosition"] == [54.0, 18.0, 119.0]
    assert plan_document(Mission(), origin)["mission"]["plannedHomePosition"] == [54.0, 18.0, 120.0]


QGC_PLAN = """{
    "fileType": "Plan",
    "geoFence": {"circles": [], "polygons": [], "version": 2},
    "groundStation": "QGroundControl",
    "mission": {
        "cruiseSpeed": 15,
        "firmwareType": 3,
        "globalPlanAltitudeMode": 1,
        "hoverSpeed": 5,
        "items": [
            {
                "AMSLAltAboveTerrain": null,
                "Altitude": -5,
                "AltitudeMode": 1,
                "autoContinue": true,
                "command": 16,
                "doJumpId": 1,
                "frame": 3,
                "params": [0, 0, 0, null, 54.5334, 18.5668, -5],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 178,
                "doJumpId": 2,
                "frame": 2,
                "params": [1, 0.5, -1, 0, 0, 0, 0],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 16,
                "doJumpId": 4,
                "frame": 3,
                "params": [2, 1, 0, 90, 54.5335, 18.5669, -6],
                "type": "SimpleItem"
            },
            {
                "autoContinue": true,
                "command": 177,
                "doJumpId": 5,
                "frame": 2,
                "params": [4, 3, 0, 0, 0, 0, 0],
                "type": "SimpleItem"
            }
        ],
        "plannedHomePosition": [54.5333, 18.5667, 0.3],
        "vehicleType": 12,
        "version": 2
    },
    "rallyPoints": {"points": [], "version": 2},
    "version": 1
}
"""


def test_a_plan_as_qgroundcontrol_writes_it_loads_with_do_jump_by_do_jump_id(tmp_path):
    path = tmp_path / "qgc.plan"
    path.write_text(QGC_PLAN)
    mission = load_mission_file(path)
    assert [i.command for i in mission.items] == [WP, WP, 178, WP, 177]
    assert mission.items[0] == MissionItem(WP, mav.MAV_FRAME_GLOBAL, x=54.5333, y=18.5667, z=0.3)
    assert math.isnan(mission.items[1].param4) and mission.items[1].z == -5.0
    assert mission.items[4].param1 == 3.0        # doJumpId 4 is the item at sequence 3
    assert mission.items[4].param2 == 3.0


def _wpl(tmp_path, *lines, header="QGC WPL 110"):
    path = tmp_path / "bad.waypoints"
    path.write_text("\n".join((header,) + lines) + "\n")
    return path


HOME = "0\t1\t0\t16\t0\t0\t0\t0\t54.5\t18.5\t0\t1"


@pytest.mark.parametrize("lines, header, words", [
    ((), "QGC WPL 100", "bad.waypoints:1: header 'QGC WPL 100'"),
    ((HOME, "1 0 3 16 0 0 0 0 54.5 18.5"), None, "bad.waypoints:3: 10 values, expected 12"),
    ((HOME, "# comment", "1 0 3 16 0 x 0 0 54.5 18.5 -5 1"), None,
     "bad.waypoints:4: param2: 'x' is not a number"),
    ((HOME, "1 0 3.5 16 0 0 0 0 54.5 18.5 -5 1"), None, "bad.waypoints:3: frame: '3.5'"),
    ((HOME, "2 0 3 16 0 0 0 0 54.5 18.5 -5 1"), None, "bad.waypoints:3: seq: 2, expected 1"),
    ((HOME, "1 0 3 16 0 0 0 0 54.5 18.5 -5 7"), None, "bad.waypoints:3: autocontinue: 7"),
    ((HOME, "", "1 0 3 16 0 -1 0 0 54.5 18.5 -5 1"), None,
     "bad.waypoints:4: param2: acceptance radius -1 m not in [0, 100000] "
     "(MAV_MISSION_INVALID_PARAM2)"),
    ((HOME, "1 0 3 16 0 0 0 0 54.5 18.5 -5 1", "2 0 3 22 0 0 0 0 54.5 18.5 10 1"), None,
     "bad.waypoints:4: command: NAV_TAKEOFF not supported (MAV_MISSION_UNSUPPORTED)"),
    ((HOME, "1 0 12 16 0 0 0 0 54.5 18.5 -5 1"), None,
     "bad.waypoints:3: frame: frame BODY_FRD not supported"),
    ((HOME, "1 0 3 16 0 0 0 0 95 18.5 -5 1"), None, "bad.waypoints:3: x: latitude 95"),
])
def test_wpl_errors_name_the_file_line_and_field(tmp_path, lines, header, words):
    path = _wpl(tmp_path, *lines, header=header or "QGC WPL 110")
    with pytest.raises(MissionFileError) as err:
        load_mission_file(path)
    assert words in str(err.value)


def test_invalid_items_load_when_validation_is_off(tmp_path):
    path = _wpl(tmp_path, HOME, "1 0 3 22 0 0 0 0 54.5 18.5 10 1")
    assert load_mission_file(path, validate=False).items[1].command == mav.MAV_CMD_NAV_TAKEOFF


def _plan(tmp_path, change):
    doc = json.loads(QGC_PLAN)
    change(doc)
    path = tmp_path / "bad.plan"
    path.write_text(json.dumps(doc, indent=4))
    return path


def _line_of(path, needle, occurrence=0):
    lines = [i for i, line in enumerate(path.read_text().splitlines(), 1) if needle in line]
    return lines[occurrence]


def test_plan_syntax_error_names_its_line(tmp_path):
    path = tmp_path / "bad.plan"
    path.write_text(QGC_PLAN.replace('"doJumpId": 2,', '"doJumpId": 2'))
    with pytest.raises(MissionFileError, match=r"bad.plan:\d+: not JSON"):
        load_mission_file(path)


@pytest.mark.parametrize("change, field, words", [
    (lambda d: d.update(fileType="Other"), "fileType", "not 'Plan'"),
    (lambda d: d["mission"].update(version=1), "mission.version", "this reader takes 2"),
    (lambda d: d["mission"].update(plannedHomePosition=[1, 2]),
     "mission.plannedHomePosition", "[1, 2] is not"),
    (lambda d: d["mission"]["items"][2].update(type="ComplexItem"), "mission.items[2].type",
     "only SimpleItem"),
    (lambda d: d["mission"]["items"][2].update(params=[1, 2]), "mission.items[2].params",
     "not a list of 7"),
    (lambda d: d["mission"]["items"][2]["params"].__setitem__(1, "one"),
     "mission.items[2].params[1]", "'one' is not a number"),
    (lambda d: d["mission"]["items"][2].update(command="16"), "mission.items[2].command",
     "not an integer"),
    (lambda d: d["mission"]["items"][2]["params"].__setitem__(1, -2),
     "mission.items[2].params[1]", "acceptance radius -2 m"),
    (lambda d: d["mission"]["items"][2]["params"].__setitem__(6, -5000),
     "mission.items[2].params[6]", "MAV_MISSION_INVALID_PARAM7"),
    (lambda d: d["mission"]["items"][3]["params"].__setitem__(0, 9),
     "mission.items[3].params[0]", "doJumpId 9 is no item's"),
])
def test_plan_errors_name_the_file_line_and_field(tmp_path, change, field, words):
    path = _plan(tmp_path, change)
    with pytest.raises(MissionFileError) as err:
        load_mission_file(path)
    message = str(err.value)
    assert f": {field}: " in message and words in message, message
    if field.startswith("mission.items["):
        index = int(field.split("[")[1].split("]")[0])
        item_line = _line_of(path, '"autoContinue"', index) - 1   # the item's opening brace
        assert f"bad.plan:{item_line}:" in message


def test_a_file_of_neither_format_is_refused(tmp_path):
    path = tmp_path / "x.txt"
    path.write_text("hello\n")
    with pytest.raises(MissionFileError, match="x.txt:1: neither"):
        load_mission_file(path)
    with pytest.raises(MissionFileError, match="cannot read"):
        load_mission_file(tmp_path / "missing.plan")


# ------------------------------------------------------------- the shipped paper track

PAPER_TRACK = [(10, 10, 0), (10, 90, 90), (30, 90, 0), (30, 10, 270), (60, 10, 0), (60, 90, 90)]
WORKING_DEPTH_M = 5.0


def test_the_four_shipped_files_describe_the_papers_track_to_the_millimetre():
    frames = {}
    for name in SHIPPED_MISSIONS:
        mission = load_mission_file(shipped_mission_path(name))
        if name.endswith(".waypoints"):
            assert len(mavwp_items(shipped_mission_path(name))) == len(mission.items)
        frames[name] = {item.frame for item in mission.items[1:]}
        assert len(mission.items) == 1 + len(PAPER_TRACK), name
        home = local_ned_of_item(mission.items[0], DEFAULT_ORIGIN)
        assert max(abs(v) for v in home) < 1e-3, name
        for item, (north, east, heading) in zip(mission.items[1:], PAPER_TRACK, strict=True):
            assert item.command == WP and item.param4 == heading, name
            n, e, d = local_ned_of_item(item, DEFAULT_ORIGIN)
            error = math.dist((n, e, d), (north, east, WORKING_DEPTH_M))
            assert error < 1e-3, (name, item, error)
    assert frames == {"paper-track-local.waypoints": {LOCAL}, "paper-track-local.plan": {LOCAL},
                      "paper-track-global.waypoints": {REL_INT},
                      "paper-track-global.plan": {REL_INT}}


def test_shipped_global_files_are_the_local_track_converted_about_the_default_origin():
    local = load_mission_file(shipped_mission_path("paper-track-local.waypoints"))
    converted = mission_in_frame(local, REL_INT, DEFAULT_ORIGIN)
    assert load_mission_file(shipped_mission_path("paper-track-global.waypoints")) == converted
    assert load_mission_file(shipped_mission_path("paper-track-global.plan")).items[1:] == \
        converted.items[1:]


def test_unknown_shipped_mission_names_the_ones_there_are():
    with pytest.raises(MissionFileError, match="paper-track-local.plan"):
        shipped_mission_path("nope.plan")


def test_wpl_text_marks_home_current_and_writes_nan():
    text = wpl_text(LOCAL_MISSION)
    assert text.splitlines()[1].split("\t")[1] == "1"
    assert "nan" in text.splitlines()[4]
