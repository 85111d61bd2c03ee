"""The real autopilot and simulator (two processes, lockstep) behind a lossy link
(tests/lossy_proxy.py: 20 % of the datagrams dropped, 20 % doubled, 20 % held back behind the
next, each way, seeded), a pymavlink ground station (mission.tools.ground.VehicleLink) on the
far side:
mission upload and download, the parameter list, a parameter set and commands complete through
the protocols' retries; an upload cut at a random item leaves the stored mission the old one or
the new one, whole (downloaded, and the store file read), never a mix. RELIABILITY.md section 2
reports the figures; ``-m long`` runs 100 cuts."""

from __future__ import annotations

import math
import random
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from mission.files import load_mission_file, shipped_mission_path
from mission.items import Mission, MissionItem
from mission.store import MissionStore
from mission.tools.ground import GroundStationError
from mission.tools.runner import free_port
from tests.lossy_proxy import LossyProxy
from tests.stack import Stack

PAPER = load_mission_file(shipped_mission_path("paper-track-local.waypoints"))
SHIFTED = Mission((PAPER.items[0], *(replace(item, x=item.x + 1.0, y=item.y - 2.0)
                                     for item in PAPER.items[1:])))
RETRY_S = 0.3
"""The ground station's retry interval here (its default is 1 s; the link is local)."""


class Lossy:
    """A Stack whose ground station talks through a LossyProxy."""

    def __init__(self, folder: Path, seed: int) -> None:
        ground_port = free_port()
        self.proxy = LossyProxy(ground_port, seed=seed)
        self.stack = Stack(folder, gcs_port=ground_port, link_port=self.proxy.port)
        self.gcs = self.stack.gcs
        self.gcs.retry_s = RETRY_S
        self.store = MissionStore(folder / "state" / "mission.json")

    def close(self) -> None:
        self.stack.close()
        self.proxy.close()


@pytest.fixture
def lossy(tmp_path: Path) -> Iterator[Lossy]:
    rig = Lossy(tmp_path, seed=13)
    yield rig
    rig.close()


def _same(a: MissionItem, b: MissionItem) -> bool:
    return (a.command, a.frame) == (b.command, b.frame) and all(
        (math.isnan(x) and math.isnan(y)) or math.isclose(x, y, abs_tol=1e-4)
        for x, y in zip((a.param1, a.param2, a.param3, a.param4, a.x, a.y, a.z),
                        (b.param1, b.param2, b.param3, b.param4, b.x, b.y, b.z), strict=True))


def same_mission(a: Mission, b: Mission) -> bool:
    """The same items after home (item 0 comes back as the vehicle's home)."""
    return len(a.items) == len(b.items) and all(
        _same(x, y) for x, y in zip(a.items[1:], b.items[1:], strict=True))


def _complete_everything(lossy: Lossy) -> str:
    """Upload, download, the parameter list, a set, a mode and arming through the lossy link;
    what it took."""
    gcs = lossy.gcs
    start = time.monotonic()
    gcs.upload(PAPER)
    assert same_mission(gcs.download(), PAPER) and same_mission(lossy.store.load(), PAPER)
    values = gcs.param_list()
    assert len(values) > 100 and {"WPNAV_SPEED", "FS_GCS_ENABLE", "SR0_EXTRA1"} <= set(values)
    assert gcs.param_set("WPNAV_SPEED", 35.0) == 35.0
    gcs.set_mode("ALT_HOLD")
    gcs.arm()
    assert gcs.wait(("HEARTBEAT",), 10.0, lambda m: m.base_mode & 128) is not None
    elapsed = time.monotonic() - start
    up, down = lossy.proxy.up, lossy.proxy.down
    for way in (up, down):
        assert way.dropped > 0 and way.duplicated > 0 and way.reordered > 0
    gcs.disarm()
    return (f"upload + download + {len(values)} parameters + set + mode + arm in "
            f"{elapsed:.1f} s; up {up}, down {down}")


def _cut_uploads(lossy: Lossy, cuts: int, seed: int, both_ways: float,
                 by_item: float = 0.0) -> Counter[str]:
    """``cuts`` uploads, each cut after a random MISSION_ITEM_INT datagram (``both_ways``: the
    share cut both ways, where only the vehicle's own timeout ends the upload; the others lose
    only the vehicle's way, and the ground station's cancel may get through).

    ``by_item``: the share cut instead right after the datagram that first brings a random item
    (home to last alike). Counted by datagram, a cut lands after the last item only when no
    earlier item needed a retry, about one upload in a hundred on this link; counted by item, one
    in seven of those cuts leaves the vehicle the whole new mission with its ACK cut off."""
    rng = random.Random(seed)
    gcs = lossy.gcs
    gcs.upload(PAPER)
    old = PAPER
    outcomes: Counter[str] = Counter()
    for _ in range(cuts):
        new = SHIFTED if old is PAPER else PAPER
        if by_item and rng.random() < by_item:
            count, seq = 1, rng.randrange(len(new.items))
        else:
            count, seq = rng.randint(1, len(new.items)), None
        lossy.proxy.cut_after("MISSION_ITEM_INT", count, seq=seq,
                              both_ways=rng.random() < both_ways)
        gcs.timeout_s = 1.0
        lossy.stack.received.clear()
        try:
            gcs.upload(new)
            finished = True
        except GroundStationError:
            finished = False
        lossy.proxy.restore()
        gcs.timeout_s = 30.0   # the vehicle may still wait for the cut upload (8 s, its clock)
        got = gcs.download()
        stored = lossy.store.load()
        assert same_mission(stored, got), "the store holds what the vehicle has"
        if same_mission(got, new):
            outcomes["new"] += 1
            old = new
        else:
            assert same_mission(got, old), "neither the old nor the new one"
            trace = [(m.get_type(), getattr(m, "seq", None), getattr(m, "type", None),
                      getattr(m, "text", None)) for m in lossy.stack.received
                     if m.get_type().startswith("MISSION_") and m.get_type() != "MISSION_CURRENT"
                     or m.get_type() == "STATUSTEXT"]
            assert not finished, f"the upload was reported done but the old mission stayed {trace}"
            outcomes["old"] += 1
        outcomes["cut" if lossy.proxy.cut_event.is_set() else "not cut"] += 1
    return outcomes


def test_everything_completes_and_cut_uploads_leave_the_old_or_the_new_mission(
        lossy: Lossy) -> None:
    print(f"lossy link: {_complete_everything(lossy)}")
    outcomes = _cut_uploads(lossy, 8, seed=1, both_ways=0.0)
    assert outcomes["old"] >= 1
    print(f"8 cut uploads: {dict(outcomes)}")


@pytest.mark.long
def test_100_cut_uploads_leave_the_old_or_the_new_mission(lossy: Lossy) -> None:
    print(f"lossy link: {_complete_everything(lossy)}")
    outcomes = _cut_uploads(lossy, 100, seed=2, both_ways=0.5, by_item=0.5)
    assert outcomes["old"] >= 1 and outcomes["new"] >= 1
    print(f"100 cut uploads: {dict(outcomes)}")
