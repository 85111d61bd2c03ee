"""The parameter protocol on a real registry and file: list paced and complete, read by name and
index, set stored and announced, refusals answered with the unchanged value and the reason."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from autopilot.links.param_protocol import ParamProtocol
from autopilot.params import ParamDef, ParamRegistry
from hal.mavlink import mavlink2

DEFS = (
    ParamDef("WPNAV_SPEED", 50.0, 5.0, 500.0, "cm/s", "waypoint speed"),
    ParamDef("FS_GCS_ENABLE", 1, 0, 4, "", "GCS failsafe action", integer=True),
    ParamDef("JS_GAIN_DEFAULT", 0.5, 0.1, 1.0, "", "pilot gain"),
)
GCS, OTHER = object(), object()


@pytest.fixture
def protocol(tmp_path: Path) -> ParamProtocol:
    registry = ParamRegistry(DEFS, tmp_path / "params.parm")
    registry.load()
    return ParamProtocol(registry, rate_hz=100.0)


def _set(name: str, value: float) -> Any:
    return mavlink2.MAVLink_param_set_message(1, 1, name.encode(), value,
                                              mavlink2.MAV_PARAM_TYPE_REAL32)


def _read(name: str = "", index: int = -1) -> Any:
    return mavlink2.MAVLink_param_request_read_message(1, 1, name.encode(), index)


def test_list_is_paced_complete_and_indexed(protocol: ParamProtocol) -> None:
    assert protocol.handle(mavlink2.MAVLink_param_request_list_message(1, 1), GCS) == []
    sent = []
    for k in range(20):
        out = protocol.tick(k * 0.01)
        assert len(out) <= 1
        sent += out
    assert [o.link for o in sent] == [GCS] * 3
    values = [o.msg for o in sent]
    assert [(v.param_id, v.param_index, v.param_count) for v in values] == [
        ("FS_GCS_ENABLE", 0, 3), ("JS_GAIN_DEFAULT", 1, 3), ("WPNAV_SPEED", 2, 3)]
    assert values[0].param_type == mavlink2.MAV_PARAM_TYPE_INT32 and values[0].param_value == 1.0
    assert not protocol.listing


def test_read_by_name_and_by_index(protocol: ParamProtocol) -> None:
    by_name = protocol.handle(_read("WPNAV_SPEED"), GCS)
    by_index = protocol.handle(_read(index=2), GCS)
    assert by_name[0].msg.param_value == by_index[0].msg.param_value == 50.0
    assert by_name[0].link is GCS
    unknown = protocol.handle(_read("NOPE"), GCS)
    assert unknown[0].msg.get_type() == "STATUSTEXT"
    assert unknown[0].msg.text == "Unknown parameter NOPE"


def test_set_is_stored_persisted_and_sent_to_every_link(protocol: ParamProtocol,
                                                        tmp_path: Path) -> None:
    out = protocol.handle(_set("WPNAV_SPEED", 120.0), GCS)
    assert len(out) == 1 and out[0].link is None and out[0].msg.param_value == 120.0
    reloaded = ParamRegistry(DEFS, tmp_path / "params.parm")
    reloaded.load()
    assert reloaded["WPNAV_SPEED"] == 120.0


@pytest.mark.parametrize(("name", "value", "reason"), [
    ("WPNAV_SPEED", 9999.0, "outside 5..500"),
    ("FS_GCS_ENABLE", 2.5, "not an integer"),
    ("JS_GAIN_DEFAULT", float("nan"), "not finite"),
])
def test_refused_set_answers_the_unchanged_value_and_why(protocol: ParamProtocol, name: str,
                                                         value: float, reason: str) -> None:
    before = protocol.registry[name]
    out = protocol.handle(_set(name, value), GCS)
    assert [o.link for o in out] == [GCS, GCS]
    assert out[0].msg.param_value == before and protocol.registry[name] == before
    assert out[1].msg.get_type() == "STATUSTEXT" and reason in out[1].msg.text
    assert protocol.refused == 1


def test_unknown_name_gets_a_statustext_only(protocol: ParamProtocol) -> None:
    out = protocol.handle(_set("NO_SUCH_PARAM", 1.0), OTHER)
    assert len(out) == 1 and out[0].msg.get_type() == "STATUSTEXT" and out[0].link is OTHER
