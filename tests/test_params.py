"""The parameter registry: typed, range-checked, persisted atomically; and the event queue."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from autopilot.events import Event, EventQueue, Severity
from autopilot.params import ParamDef, ParamError, ParamRegistry, values_for

DEFS = (
    ParamDef("FS_GCS_ENABLE", 1, 0, 4, "", "GCS failsafe action", integer=True),
    ParamDef("FS_GCS_TIMEOUT", 5.0, 0.1, 120.0, "s", "GCS heartbeat timeout"),
    ParamDef("WPNAV_SPEED", 50.0, 5.0, 500.0, "cm/s", "waypoint speed"),
)


def test_defaults_and_mapping_view() -> None:
    reg = ParamRegistry(DEFS)
    assert dict(reg) == {"FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 5.0, "WPNAV_SPEED": 50.0}
    assert reg.names() == ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "WPNAV_SPEED")
    assert reg.index("WPNAV_SPEED") == 2
    assert values_for(DEFS[1:2], {"FS_GCS_TIMEOUT": 9.0}) == {"FS_GCS_TIMEOUT": 9.0}
    assert values_for(DEFS[1:2], {}) == {"FS_GCS_TIMEOUT": 5.0}


@pytest.mark.parametrize("name, value, reason", [
    ("FS_GCS_ENABLE", 7, "outside 0..4"),
    ("FS_GCS_ENABLE", 1.5, "not an integer"),
    ("FS_GCS_TIMEOUT", "3", "not a number"),
    ("FS_GCS_TIMEOUT", float("nan"), "not finite"),
    ("FS_GCS_TIMEOUT", True, "not a number"),
    ("WPNAV_SPEED", 1.0, "outside 5..500 cm/s"),
    ("NO_SUCH_PARAM", 1.0, "unknown parameter"),
])
def test_bad_value_is_refused_with_reason_and_changes_nothing(tmp_path: Path, name: str,
                                                             value: object, reason: str) -> None:
    path = tmp_path / "params.parm"
    reg = ParamRegistry(DEFS, path)
    reg.set("FS_GCS_TIMEOUT", 7.5)
    before, file_before = dict(reg), path.read_bytes()
    with pytest.raises(ParamError, match=reason):
        reg.set(name, value)
    assert dict(reg) == before
    assert path.read_bytes() == file_before


def test_bad_definitions_are_refused() -> None:
    with pytest.raises(ParamError, match="16"):
        ParamDef("A_NAME_LONGER_THAN_16", 0, 0, 1)
    with pytest.raises(ParamError, match="outside"):
        ParamDef("X", 5, 0, 1)
    with pytest.raises(ParamError, match="integer"):
        ParamDef("X", 0.5, 0, 1, integer=True)
    with pytest.raises(ParamError, match="twice"):
        ParamRegistry([ParamDef("X", 0, 0, 1), ParamDef("X", 1, 0, 1)])


def test_values_survive_a_restart_and_only_changes_are_stored(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "params.parm"
    reg = ParamRegistry(DEFS, path)
    seen: list[tuple[str, float]] = []
    reg.on_change(lambda n, v: seen.append((n, v)))
    reg.set("FS_GCS_ENABLE", 3)
    reg.set("WPNAV_SPEED", 80.0)
    reg.set("WPNAV_SPEED", 50.0)
    assert seen == [("FS_GCS_ENABLE", 3.0), ("WPNAV_SPEED", 80.0), ("WPNAV_SPEED", 50.0)]
    again = ParamRegistry(DEFS, path)
    assert again.load() == []
    assert again["FS_GCS_ENABLE"] == 3.0 and again["WPNAV_SPEED"] == 50.0
    body = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
    assert body == ["FS_GCS_ENABLE 3"]


def test_bad_lines_in_the_file_are_reported_and_skipped(tmp_path: Path) -> None:
    path = tmp_path / "params.parm"
    path.write_text("FS_GCS_ENABLE 9\nGONE_PARAM 1\nWPNAV_SPEED 75 # comment\njunk\n")
    reg = ParamRegistry(DEFS, path)
    problems = reg.load()
    assert len(problems) == 3
    assert "outside" in problems[0] and "unknown" in problems[1] and "NAME VALUE" in problems[2]
    assert reg["FS_GCS_ENABLE"] == 1.0 and reg["WPNAV_SPEED"] == 75.0


_WRITER = textwrap.dedent("""
    import sys
    from autopilot.params import ParamDef, ParamRegistry
    defs = [ParamDef(f"P{i:02d}", 0.0, -1e9, 1e9) for i in range(60)]
    reg = ParamRegistry(defs, sys.argv[1])
    print("ready", flush=True)
    k = 1
    while True:
        for d in defs:
            reg.set(d.name, float(k))   # every save writes all 60 lines
        k += 1
""")


def test_kill_9_during_saves_leaves_a_whole_file(tmp_path: Path) -> None:
    path = tmp_path / "params.parm"
    root = Path(__file__).resolve().parents[1]
    for attempt in range(5):
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)],
                                stdout=subprocess.PIPE, text=True, cwd=root,
                                env={**os.environ, "PYTHONPATH": str(root)})
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(0.2 + 0.07 * attempt)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        reg = ParamRegistry([ParamDef(f"P{i:02d}", 0.0, -1e9, 1e9) for i in range(60)], path)
        assert reg.load() == []
        values = [reg[f"P{i:02d}"] for i in range(60)]
        # one save sets one more parameter to k: the file is a prefix at k, the rest at k - 1
        k = max(values)
        assert k >= 1
        assert all(v in (k, k - 1) for v in values)
        assert values == sorted(values, reverse=True)
        leftovers = [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
        for p in leftovers:           # a temp file may remain from the killed save; never read
            p.unlink()


def test_event_queue_logs_drains_and_bounds(caplog: pytest.LogCaptureFixture) -> None:
    queue = EventQueue(maxlen=2)
    seen: list[Event] = []
    queue.subscribe(seen.append)
    with caplog.at_level("INFO", logger="autopilot.events"):
        queue.post(1.0, Severity.WARNING, "Thruster 3 failed: no telemetry for 0.12 s")
        queue.post(2.0, Severity.INFO, "Mode ALT_HOLD")
        queue.post(3.0, Severity.CRITICAL, "Leak detected: surfacing")
    assert "Thruster 3 failed" in caplog.text
    assert [e.text for e in queue.drain()] == ["Mode ALT_HOLD", "Leak detected: surfacing"]
    assert queue.dropped == 1 and len(seen) == 3 and queue.drain() == []
    with pytest.raises(ValueError, match="50"):
        Event(0.0, Severity.INFO, "x" * 51)
