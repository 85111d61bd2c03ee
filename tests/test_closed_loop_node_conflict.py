"""A second simulator on the bus (issue 23): the closed loop's real simulator and vehicle on one
``virtual`` CAN bus, and a second simulator's ESC nodes (the same vehicle, so the same node ids)
joining that bus mid-run. The vehicle says each node id shared, once, within 2 s; both
simulators warn that another node sends with their ids."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from autopilot.events import Severity
from autopilot.vehicle import NODE_CONFLICT_TEXT
from hal.can_bus import CanLink
from hal.vehicle import load_vehicle
from sim_bridge.esc_bus import EscBus
from sim_bridge.simulator import Simulator, SimulatorConfig
from tests.closed_loop import ClosedLoop

JOINS_AT_S = 3.0
"""Simulated time (s) at which the second simulator's nodes join the bus."""


def test_a_second_simulator_on_the_bus_is_reported_within_2_s(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="sim_bridge")
    loop = ClosedLoop(tmp_path)
    node_ids = [t.node_id for t in loop.description.thrusters]
    try:
        v = loop.vehicle
        loop.run_until(JOINS_AT_S)
        assert not [e for e in v.events.drain() if e.text.startswith("CAN node")]
        assert not caplog.records
        with CanLink(loop.channel) as second_link:
            second = EscBus(Simulator(load_vehicle("ukwial"), SimulatorConfig(seed=2)),
                            second_link)
            loop.run_until(JOINS_AT_S + 3.0, lambda v: second.service(v.clock.now_s()))
        said = [e for e in v.events.drain() if e.text.startswith("CAN node")]
    finally:
        loop.close()
    assert sorted(e.text for e in said) == [NODE_CONFLICT_TEXT.format(node_id=n)
                                            for n in node_ids]  # each node id once
    assert all(e.severity == Severity.CRITICAL for e in said)
    assert max(e.time_s for e in said) <= JOINS_AT_S + 2.0, [(e.time_s, e.text) for e in said]
    warned = [r.getMessage() for r in caplog.records if r.name == "sim_bridge"
              and "another node on the bus sends with this node's ID" in r.getMessage()]
    for n in node_ids:  # the first simulator and the second, once each
        assert sum(f"CAN node {n}:" in w for w in warned) == 2, warned
