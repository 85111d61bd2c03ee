"""A new user's first scenario run (issue 23): ``python -m mission run`` as a subprocess, a short
mission flown by the real simulator and autopilot in lockstep; what it leaves must be whole."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hal.mavlink import mavutil
from tests.test_mission_runner import _short_scenario


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The run folder of one short run and what the runner printed on stderr (its bar)."""
    folder = tmp_path_factory.mktemp("new-user-run")
    scenario = _short_scenario(folder)
    done = subprocess.run([sys.executable, "-m", "mission", "run", str(scenario),
                           "--out", str(folder / "run")], capture_output=True, text=True,
                          timeout=300, cwd=folder)
    assert done.returncode == 0, done.stderr[-3000:]
    return folder / "run", done.stderr


def test_the_progress_bar_ends_at_100_percent_of_what_was_run(
        short_run: tuple[Path, str]) -> None:
    run, stderr = short_run
    frames = [f for f in stderr.replace("\r", "\n").splitlines() if "sim s" in f]
    last = frames[-1]
    assert "100%|" in last, frames
    seconds = json.loads((run / "results.json").read_text())["sim_duration_s"]
    done, total = last.split("| ", 1)[1].split(" sim s")[0].split("/")
    assert done == total and float(total) < 150.0 and float(total) >= seconds - 1.0, last
    assert ", wp 2/2]" in last and "] ," not in last  # no stray leading comma


def test_ground_tlog_holds_the_ground_stations_traffic(short_run: tuple[Path, str]) -> None:
    run, _ = short_run
    log = mavutil.mavlink_connection(str(run / "ground.tlog"))
    kinds: dict[str, int] = {}
    while (msg := log.recv_match()) is not None:
        kinds[msg.get_type()] = kinds.get(msg.get_type(), 0) + 1
    log.close()
    for sent in ("MISSION_COUNT", "MISSION_ITEM_INT", "COMMAND_LONG", "MANUAL_CONTROL"):
        assert kinds.get(sent), (sent, kinds)
    for received in ("MISSION_ACK", "COMMAND_ACK", "MISSION_ITEM_REACHED", "STATUSTEXT",
                     "GLOBAL_POSITION_INT"):
        assert kinds.get(received), (received, kinds)


def test_an_auto_run_has_no_pilot_input_failsafe(short_run: tuple[Path, str]) -> None:
    run, _ = short_run
    texts = [e["text"] for e in json.loads((run / "results.json").read_text())["events"]]
    assert "Mission complete" in texts
    assert not [t for t in texts if "ilot input" in t or "manual control" in t], texts
