"""Soak (issue 13, item 9): the whole stack in lockstep for a long stretch of simulated time,
missions flown again and again while random thruster faults are injected and cleared.

The simulator and the autopilot run as processes (``tests/stack.py``) at a 50 Hz lockstep loop;
a pymavlink ground station uploads a 70 m lap about the paper's start once, then over and over
arms, starts the mission, waits for "Mission complete" and disarms. While the vehicle is on a
leg, one thruster at a time (of the four horizontal ones, seeded choice; the next only once the
last is back in) gets a fault through the simulator's control port — dead, ESC offline,
telemetry lost, stalled, propeller lost — held 3 to 6 s and cleared; the autopilot re-admits a
thruster that has been healthy for THR_FD_REC_TIME (THR_FD_RECOVER 1; the time doubles with each
re-admission until disarm). The vehicle must stay in AUTO on every lap. What must hold over the
whole run:

- memory: the resident set (VmRSS in ``/proc/PID/status``) of both processes grows less than 5 %
  after the warm-up (the first lap);
- the loop: one iteration per simulated frame, every frame answered (the loop log's times are
  evenly spaced; the simulator counts no unanswered frame); the CPU time each process spends per
  simulated second is printed per quarter (and, in the long run, the last quarter's must be
  within 1.5 times the second's: nothing slows the loop as the run goes on);
- no false alarm: every "Thruster N failed" falls while thruster N has a fault, or is confirmed
  after the clear for a condition that began under it (:func:`_caused_by`);
- every injected fault is detected while it lasts, and every cleared one re-admitted.

``make test`` runs about two simulated minutes (two laps); ``make reliability`` (``-m long``)
an hour.
"""

from __future__ import annotations

import csv
import json
import random
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pytest

from hal.mavlink import mavlink2
from mission.items import Mission, MissionItem
from tests.stack import Stack

LOOP_RATE_HZ = 50.0
FAULT_MODES = ("dead", "esc_offline", "telemetry_lost", "stalled", "propeller_lost")
"""Faults the telemetry shows (degraded and stuck thrusters do not, by design)."""
HORIZONTAL = (1, 2, 3, 4)
"""Ukwiał's horizontal thrusters (numbered from 1): each is working on every leg."""
REC_TIME_S = 2.0
WARM_UP_S = 70.0
"""Simulated seconds before RSS is taken as the baseline (the first lap and a bit)."""
SAMPLE_EVERY_S = 5.0
DEBOUNCE_S = 0.2
"""A failure confirmed this long after its fault was cleared is still that fault's: the rpm rule's
debounce (THR_FD_RPM_TIME, 0.1 s) and a telemetry period (seen in the long soak: a dead thruster
re-admitted at zero thrust while still dead, commanded, cleared 0.18 s later, confirmed 0.06 s
after that while its rotor spun up)."""
AUTO = 3
"""ArduSub's AUTO: the vehicle must stay in it on every lap (no failsafe)."""


def _waypoint(north: float, east: float, heading_deg: float) -> MissionItem:
    return MissionItem(command=mavlink2.MAV_CMD_NAV_WAYPOINT,
                       frame=mavlink2.MAV_FRAME_LOCAL_NED, param2=1.0, param4=heading_deg,
                       x=north, y=east, z=5.0)


LAP = Mission((_waypoint(0, 0, 0), _waypoint(10, 10, 90), _waypoint(10, 30, 90),
               _waypoint(25, 30, 0), _waypoint(25, 10, 270), _waypoint(10, 10, 180)))
"""Home, then a 20 m × 15 m box from the paper's start and back to it."""


@dataclass
class Injected:
    """One fault: thruster (from 1), mode, simulated times it was injected and cleared (s)."""

    thruster: int
    mode: str
    injected_s: float
    cleared_s: float = float("inf")


@dataclass
class Sample:
    """Resident set (kB) and CPU time (s) of both processes at simulated time ``sim_s``."""

    sim_s: float
    rss_kb: dict[str, int]
    cpu_s: dict[str, float]


@dataclass
class SoakRun:
    """What a soak run did and measured."""

    folder: Path
    laps: int = 0
    faults: list[Injected] = field(default_factory=list)
    samples: list[Sample] = field(default_factory=list)
    wall_s: float = 0.0
    sim_s: float = 0.0


def _proc_status(pid: int) -> tuple[int, float]:
    status = Path(f"/proc/{pid}/status").read_text()
    rss = int(re.search(r"^VmRSS:\s+(\d+) kB", status, re.M)[1])  # type: ignore[index]
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])  # utime + stime
    return rss, ticks / 100.0  # USER_HZ


def _control(stack: Stack, spec: str) -> float:
    """Inject ``spec`` now (e.g. ``3:dead``, ``3:ok``); the simulated time it applied at."""
    reply = stack.fault(spec)
    assert reply.startswith("ok "), reply
    return float(reply.rsplit("@", 1)[1])


def _note_readiness(out: set[int], text: str) -> None:
    """Keep ``out`` (thrusters the autopilot has taken out, from 1) up to date from its
    STATUSTEXT."""
    if m := re.match(r"Thruster (\d+) failed", text):
        out.add(int(m[1]))
    elif m := re.match(r"Thruster (\d+) (back|cleared on disarm)", text):
        out.discard(int(m[1]))


def soak(folder: Path, sim_duration_s: float, seed: int, wall_timeout_s: float) -> SoakRun:
    """Fly laps for ``sim_duration_s`` simulated seconds with faults (see the module doc)."""
    rng = random.Random(seed)
    run = SoakRun(folder)
    stack = Stack(folder, start="10,10,5,90", loop_rate_hz=LOOP_RATE_HZ,
                  # lockstep waits for every answer: a loaded machine slows the run, never
                  # steps the plant on without the autopilot
                  sim_args=["--truth-every", "4000", "--answer-timeout", "5"],
                  autopilot_args=["--set", "THR_FD_RECOVER=1",
                                  "--set", f"THR_FD_REC_TIME={REC_TIME_S:g}",
                                  "--set", "WPNAV_SPEED=150"])
    started = time.monotonic()
    pids = {name: stack.procs.running[name].pid for name in ("autopilot", "simulator")}
    sim_s, seq = 0.0, 0
    out: set[int] = set()
    try:
        link = stack.gcs
        link.upload(LAP)
        link.wait_estimate(60.0)
        while sim_s < sim_duration_s:
            link.arm()
            link.start()
            complete = in_auto = False
            active: Injected | None = None
            clear_at = next_fault_at = sim_s + rng.uniform(3.0, 8.0)
            last_sample = -SAMPLE_EVERY_S
            while not complete:
                assert time.monotonic() - started < wall_timeout_s, "soak ran out of time"
                crash = stack.procs.crashed()
                assert crash is None, f"{crash}\n{stack.procs.tail('autopilot')}"
                link.pump(0.2)
                for msg in stack.received:
                    kind = msg.get_type()
                    if kind in ("ATTITUDE", "GLOBAL_POSITION_INT"):
                        sim_s = max(sim_s, msg.time_boot_ms / 1000.0)
                    elif kind == "MISSION_CURRENT":
                        seq = msg.seq
                    elif kind == "HEARTBEAT" and msg.type == mavlink2.MAV_TYPE_SUBMARINE:
                        assert msg.custom_mode == AUTO or not in_auto, \
                            f"left AUTO at {sim_s:.1f} s (a failsafe?): {run.faults[-3:]}"
                        in_auto = msg.custom_mode == AUTO
                    elif kind == "STATUSTEXT":
                        complete = complete or msg.text.startswith("Mission complete")
                        _note_readiness(out, msg.text)
                stack.received.clear()
                # one thruster out at a time (the vehicle tolerates a single failure): the next
                # fault waits until the last one's thruster has been re-admitted
                # and none on the last leg (it must be cleared before the lap ends)
                if active is None and not out and sim_s >= next_fault_at \
                        and 2 <= seq < len(LAP.items) - 1:
                    thruster, mode = rng.choice(HORIZONTAL), rng.choice(FAULT_MODES)
                    active = Injected(thruster, mode, _control(stack, f"{thruster}:{mode}"))
                    clear_at = active.injected_s + rng.uniform(3.0, 6.0)
                    run.faults.append(active)
                elif active is not None and sim_s >= clear_at:
                    active.cleared_s = _control(stack, f"{active.thruster}:ok")
                    active = None
                    next_fault_at = sim_s + rng.uniform(2.0 * REC_TIME_S, 12.0)
                if sim_s - last_sample >= SAMPLE_EVERY_S:
                    last_sample = sim_s
                    status = {name: _proc_status(pid) for name, pid in pids.items()}
                    run.samples.append(Sample(sim_s, {n: s[0] for n, s in status.items()},
                                              {n: s[1] for n, s in status.items()}))
            if active is not None:
                active.cleared_s = _control(stack, f"{active.thruster}:ok")
            link.pump(0.5)
            link.disarm()
            stack.received.clear()
            out.clear()  # failures are cleared on disarm
            run.laps += 1
    finally:
        stack.close()
    run.wall_s, run.sim_s = time.monotonic() - started, sim_s
    (folder / "faults.json").write_text(json.dumps([asdict(f) for f in run.faults], indent=1))
    (folder / "samples.json").write_text(json.dumps([asdict(s) for s in run.samples]))
    return run


def _events(folder: Path) -> list[tuple[float, str]]:
    (path,) = sorted((folder / "log").glob("*/events.csv"))
    with open(path, newline="") as handle:
        return [(float(r["time_s"]), r["text"]) for r in csv.DictReader(handle)]


def _caused_by(fault: Injected, t_s: float, text: str) -> bool:
    """Whether the failure ``text`` at ``t_s`` is ``fault``'s: during it, or confirmed after it
    was cleared for a condition that began under it: the rpm rule's debounce, or a silence
    ("no telemetry for X s", "node silent for X s": NodeStatus comes once a second, so an ESC
    back from offline is silent by DroneCAN's rule until its first one) that began before."""
    if not fault.injected_s <= t_s:
        return False
    if t_s <= fault.cleared_s + DEBOUNCE_S:
        return True
    silent = re.search(r"for ([\d.]+) s", text)
    return silent is not None and t_s - float(silent[1]) <= fault.cleared_s + 0.05


def _cpu_per_sim_s(samples: list[Sample], name: str) -> list[float]:
    """CPU seconds per simulated second of process ``name`` over each quarter after warm-up."""
    kept = [s for s in samples if s.sim_s >= WARM_UP_S]
    edges = np.linspace(0, len(kept) - 1, 5).astype(int)
    return [(kept[b].cpu_s[name] - kept[a].cpu_s[name]) / (kept[b].sim_s - kept[a].sim_s)
            for a, b in zip(edges[:-1], edges[1:], strict=True)]


def check(run: SoakRun, *, cpu_trend: bool) -> dict[str, object]:
    """Assert what the module doc says must hold; the figures measured."""
    events = _events(run.folder)
    failures = [(t, int(m[1]), text) for t, text in events
                if (m := re.match(r"Thruster (\d+) failed", text))]
    # re-admitted: healthy long enough while armed, or failures cleared by the disarm after a lap
    backs = [(t, int(m[1])) for t, text in events
             if (m := re.match(r"Thruster (\d+) (back|cleared on disarm)", text))]
    false_alarms = [(t, n) for t, n, text in failures
                    if not any(f.thruster == n and _caused_by(f, t, text) for f in run.faults)]
    assert not false_alarms, (false_alarms, run.faults)
    latencies = []
    for fault in run.faults:
        detected = [t for t, n, _ in failures
                    if n == fault.thruster and fault.injected_s <= t <= fault.cleared_s]
        assert detected, f"not detected: {fault}"
        latencies.append(detected[0] - fault.injected_s)
        # back in after its last failure under the fault: after the clear, or before it when a
        # fault at low thrust looked healthy for the recovery time (back 20 ms before a clear)
        readmitted = [t for t, n in backs if n == fault.thruster and t >= detected[-1]]
        assert readmitted, f"not re-admitted after it was cleared: {fault}"
    assert len(run.faults) >= run.laps

    baseline = [s for s in run.samples if s.sim_s < WARM_UP_S][-1]
    after = [s for s in run.samples if s.sim_s >= WARM_UP_S]
    growth = {name: max(s.rss_kb[name] for s in after) / baseline.rss_kb[name] - 1.0
              for name in baseline.rss_kb}
    assert all(g < 0.05 for g in growth.values()), growth

    (loop_csv,) = sorted((run.folder / "log").glob("*/loop.csv"))
    with open(loop_csv, newline="") as handle:
        times = np.array([float(r["t_s"]) for r in csv.DictReader(handle)])
    steps = np.diff(times)
    assert np.allclose(steps, steps[0], atol=1e-6), np.unique(np.round(steps, 6))
    simulator_log = (run.folder / "simulator.log").read_text()
    stats = re.search(r"\((\d+) frames, (\d+) answered, (\d+) unanswered", simulator_log)
    assert stats is not None and int(stats[3]) == 0, stats
    cpu = {name: _cpu_per_sim_s(run.samples, name) for name in baseline.cpu_s}
    if cpu_trend:
        assert all(q[-1] < 1.5 * q[1] for q in cpu.values()), cpu
    return {"sim_s": round(run.sim_s, 1), "wall_s": round(run.wall_s, 1), "laps": run.laps,
            "faults": len(run.faults), "detected": len(latencies),
            "max_detection_s": round(max(latencies), 3), "false_alarms": 0,
            "readmissions": len(backs), "frames": int(stats[1]),
            "rss_kb_baseline": baseline.rss_kb,
            "rss_growth_pct": {n: round(100 * g, 2) for n, g in growth.items()},
            "loop_log_step_s": round(float(steps[0]), 6),
            "cpu_s_per_sim_s_by_quarter": {n: [round(v, 4) for v in q] for n, q in cpu.items()}}


def test_soak_two_simulated_minutes_of_laps_with_faults(tmp_path: Path) -> None:
    run = soak(tmp_path, 100.0, seed=7, wall_timeout_s=600.0)
    print("soak", check(run, cpu_trend=False))


@pytest.mark.long
def test_soak_an_hour_of_laps_with_faults(tmp_path: Path) -> None:
    run = soak(tmp_path, 3600.0, seed=13, wall_timeout_s=3 * 3600.0)
    print("soak", check(run, cpu_trend=True))
