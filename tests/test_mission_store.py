"""The mission store: a versioned JSON file, written atomically, read whole or refused."""

import json
import math
import os
import subprocess
import sys
import time

import pytest

from hal.mavlink import mavlink2 as mav
from mission.items import Mission, MissionItem
from mission.store import MissionStore, MissionStoreError

LOCAL = mav.MAV_FRAME_LOCAL_NED

MISSION = Mission((
    MissionItem(mav.MAV_CMD_NAV_WAYPOINT, LOCAL),
    MissionItem(mav.MAV_CMD_NAV_WAYPOINT, LOCAL, param2=1.0, param4=math.nan, x=10, y=10, z=5),
    MissionItem(mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, param4=90.0,
                x=54.5333899, y=18.5679441, z=-5.0),
    MissionItem(mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_MISSION, param1=1, param2=2,
                autocontinue=False),
))


def test_missing_file_is_the_empty_mission(tmp_path):
    assert MissionStore(tmp_path / "none.json").load() == Mission()


def test_save_then_load_gives_the_same_mission_nan_included(tmp_path):
    store = MissionStore(tmp_path / "sub" / "mission.json")
    store.save(MISSION)
    assert store.load() == MISSION
    assert MissionStore(store.path).load() == MISSION   # a fresh store: as after a restart
    assert list(tmp_path.joinpath("sub").iterdir()) == [store.path]   # no temporary left


def test_file_is_readable_versioned_json_with_null_for_nan(tmp_path):
    store = MissionStore(tmp_path / "m.json")
    store.save(MISSION)
    data = json.loads(store.path.read_text())
    assert (data["format"], data["version"]) == ("ukwial-mission", 1)
    assert data["items"][1]["param4"] is None and data["items"][1]["x"] == 10.0
    assert data["items"][3]["autocontinue"] is False


@pytest.mark.parametrize("text, words", [
    ("", "not JSON"),
    ('{"format": "ukwial-mission", "version": 1, "items": [', "line 1: not JSON"),
    ("[]", "expected a JSON object"),
    ('{"format": "other", "version": 1, "items": []}', "format: 'other'"),
    ('{"format": "ukwial-mission", "version": 2, "items": []}', "version: 2"),
    ('{"format": "ukwial-mission", "version": 1, "items": {}}', "items: expected a list"),
    ('{"format": "ukwial-mission", "version": 1, "items": [3]}', "items[0]: expected an object"),
])
def test_corrupt_file_is_a_clear_error(tmp_path, text, words):
    path = tmp_path / "m.json"
    path.write_text(text)
    with pytest.raises(MissionStoreError, match="m.json") as err:
        MissionStore(path).load()
    assert words in str(err.value)


def _document_with(item_change):
    items = [{"command": 16, "frame": 1, "param1": 0.0, "param2": 0.0, "param3": 0.0,
              "param4": None, "x": 0.0, "y": 0.0, "z": 0.0, "autocontinue": True}
             for _ in range(3)]
    item_change(items[2])
    return json.dumps({"format": "ukwial-mission", "version": 1, "items": items})


@pytest.mark.parametrize("change, words", [
    (lambda d: d.pop("z"), "items[2]: missing field(s) z"),
    (lambda d: d.update(speed=1), "items[2]: unknown field(s) speed"),
    (lambda d: d.update(command="16"), "items[2].command: '16' is not an integer"),
    (lambda d: d.update(param2="x"), "items[2].param2: 'x' is not a number"),
    (lambda d: d.update(autocontinue=1), "items[2].autocontinue: 1 is not a bool"),
    (lambda d: d.update(param2=-1.0), "items[2]: MAV_MISSION_INVALID_PARAM2"),
    (lambda d: d.update(command=22), "items[2]: MAV_MISSION_UNSUPPORTED"),
])
def test_a_bad_item_refuses_the_whole_file_naming_the_item_and_field(tmp_path, change, words):
    path = tmp_path / "m.json"
    path.write_text(_document_with(change))
    with pytest.raises(MissionStoreError) as err:
        MissionStore(path).load()
    assert words in str(err.value)


def test_an_invalid_mission_is_not_stored_and_the_old_one_stays(tmp_path):
    store = MissionStore(tmp_path / "m.json")
    store.save(MISSION)
    bad = Mission(MISSION.items + (MissionItem(mav.MAV_CMD_NAV_TAKEOFF, LOCAL),))
    with pytest.raises(MissionStoreError, match="item 4: MAV_MISSION_UNSUPPORTED"):
        store.save(bad)
    assert store.load() == MISSION


def test_an_unwritable_folder_is_a_clear_error_and_the_old_mission_stays(tmp_path):
    store = MissionStore(tmp_path / "m.json")
    store.save(MISSION)
    if os.geteuid() == 0:
        blocker = tmp_path / "file"
        blocker.write_text("")
        with pytest.raises(MissionStoreError, match="cannot write"):
            MissionStore(blocker / "m.json").save(MISSION)
    else:
        tmp_path.chmod(0o500)
        try:
            with pytest.raises(MissionStoreError, match="cannot write"):
                store.save(Mission())
        finally:
            tmp_path.chmod(0o700)
    assert store.load() == MISSION


SAVER = r"""
import sys
from mission.items import Mission, MissionItem
from mission.store import MissionStore
store = MissionStore(sys.argv[1])
a = store.load()
b = Mission(a.items[:1])
print("ready", flush=True)
while True:
    store.save(b)
    store.save(a)
"""


def test_a_kill_at_any_moment_of_saving_leaves_one_whole_mission(tmp_path):
    store = MissionStore(tmp_path / "m.json")
    store.save(MISSION)
    whole = {MISSION, Mission(MISSION.items[:1])}
    for delay_s in (0.0, 0.003, 0.011, 0.023, 0.05):
        saver = subprocess.Popen([sys.executable, "-c", SAVER, str(store.path)],
                                 stdout=subprocess.PIPE, text=True)
        try:
            assert saver.stdout is not None and saver.stdout.readline() == "ready\n"
            time.sleep(delay_s)
        finally:
            saver.kill()
            saver.wait(timeout=60)
        assert store.load() in whole
