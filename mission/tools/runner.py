"""The scenario runner: one simulator and one autopilot, a mission flown, its results.

Imports ``hal`` and ``mission`` only; the simulator (``python -m sim_bridge``) and the autopilot
(``python -m autopilot``) are processes it launches, never modules it imports, or, with
``RunOptions.one_process``, both run in this process through
:mod:`mission.tools.one_process` (imported only then), on the same options. One run:

1. the run folder gets what the run is made of: the vehicle description (with the scenario's
   thrust limit written in, when it has one), the simulator's scenario, the mission;
2. a CAN bus of the run's own (see :func:`choose_can`) and free loopback ports for the sensor
   link and the ground-station link (one process: in-memory links of the run's own) and the
   simulator's control port, so runs side by side never hear each other;
3. the autopilot, then the simulator, in lockstep (or real time with ``realtime``, two processes
   only); their logs go to ``autopilot.log`` and ``simulator.log``;
4. over MAVLink as a ground station would: wait for the heartbeat, upload the mission, set the
   scenario's parameters, arm, MISSION_START; follow MISSION_CURRENT / MISSION_ITEM_REACHED and
   the STATUSTEXTs (a tqdm bar over simulated time, closed at 100 % of what was run), holding
   the sticks neutral as QGroundControl does with a joystick attached (MANUAL_CONTROL), until
   the last waypoint is reached, the vehicle leaves AUTO (a failsafe took over: the mission is
   over, not complete), the timeout passes in simulated time, or a process dies. A pilot's run
   (``[pilot]``, :class:`mission.tools.scenario.PilotRun`) instead enters its mode, arms and holds
   its sticks for its duration, and ends early only as a mission does (it leaves the mode,
   the timeout, a process dies);
5. stop cleanly (disarm, SIGTERM to the simulator, which writes its truth file, then to the
   autopilot) — also on Ctrl-C or when either process crashes (its last log lines are shown);
6. score the run from the truth file (:mod:`mission.tools.results`; the estimate's error
   against it, from the autopilot's loop log: :mod:`mission.tools.estimate_error`) into
   ``results.json``, plots and a summary; a pilot's run over a seabed is scored by its altitude
   (:func:`score_pilot_run`; no plots).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
import uuid
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from hal.atomic_file import write_atomically
from hal.can_bus import DEFAULT_MULTICAST_GROUP, socketcan_interface_exists
from hal.child_process import die_with_parent
from hal.mavlink import ARDUSUB_MODE_NAMES, ARDUSUB_MODE_NUMBERS, mavlink2
from hal.vehicle import VehicleDescription, load_vehicle, load_vehicle_file
from mission.files import load_mission_file, shipped_mission_path
from mission.geodesy import DEFAULT_ORIGIN, local_ned_of_item
from mission.items import Mission, has_position
from mission.tools import results as scoring
from mission.tools.estimate_error import dvl_outages, read_estimate, run_estimate_figures
from mission.tools.fault_names import blamed_thrusters, named_modes
from mission.tools.ground import GroundStationError, VehicleLink
from mission.tools.plots import plot_estimate, plot_run
from mission.tools.report import write_summary
from mission.tools.scenario import PilotRun, RunScenario

PROCESS_START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 15.0
LOG_TAIL_LINES = 15
DEFAULT_WP_RADIUS_M = 2.0
EFFECTIVENESS_PREFIX = "THR_EFF_"
"""NAMED_VALUE_FLOAT ``THR_EFF_i``: thruster i's estimated effectiveness (the autopilot's)."""
SIGMA_PREFIX = "THR_SIG_"
"""NAMED_VALUE_FLOAT ``THR_SIG_i``: the 1σ of thruster i's estimated effectiveness."""
EFFECTIVENESS_REPORT_DEFAULT = 0.8
"""The autopilot's ``THR_EFF_REPORT`` default: the share of its thrust below which a thruster
is reported degraded (a scenario's ``[params]`` may set another)."""
EFFECTIVENESS_SIGMA_DEFAULT = 0.05
"""The autopilot's ``THR_EFF_SIGMA`` default: an estimate counts once its 1σ is below this."""
ESTIMATE_TIMEOUT_S = 60.0
"""Wall seconds to wait for the vehicle's position estimate before arming."""


class RunError(RuntimeError):
    """A run that could not be made or finished; the message says what went wrong."""


@dataclass
class RunOptions:
    """How to run a scenario: output folder, clock, overrides and the CAN bus."""

    out_dir: Path
    realtime: bool = False
    faults: Sequence[str] = ()
    seed: int | None = None
    can: str = "auto"
    progress: bool = True
    python: str = sys.executable
    extra_env: dict[str, str] = field(default_factory=dict)
    one_process: bool = False
    """The simulator and the autopilot in this process (:mod:`mission.tools.one_process`):
    lockstep only; ``python`` and ``extra_env`` then play no part."""


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A loopback port nothing is bound to now (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def choose_can(spec: str, *, one_process: bool = False) -> tuple[str, str]:
    """The CAN bus of one run and a line saying why: ``auto`` takes, for a one-process run,
    python-can's ``virtual`` bus on a channel of the run's own; else SocketCAN ``vcan0`` where
    it exists, else python-can's multicast bus on this host with a UDP port of the run's own (it
    needs nothing but the loopback interface; see ``hal/host_local_multicast.py``)."""
    if spec != "auto":
        return spec, f"CAN bus {spec} (as asked)"
    if one_process:
        chosen = f"virtual:ukwial-{uuid.uuid4().hex[:12]}"
        return chosen, f"CAN bus {chosen} (auto: one process, python-can's in-process bus)"
    if socketcan_interface_exists("vcan0"):
        return "socketcan:vcan0", "CAN bus socketcan:vcan0 (auto: vcan0 exists)"
    chosen = f"udp_multicast:{DEFAULT_MULTICAST_GROUP},port={free_port()}"
    return chosen, f"CAN bus {chosen} (auto: no vcan0; host-local multicast, a port of its own)"


def vehicle_toml(name_or_path: str) -> dict[str, Any]:
    """The vehicle description file's table (shipped name or path)."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return tomllib.loads(path.read_text(encoding="utf-8"))
    resource = resources.files("hal").joinpath("vehicles", f"{name_or_path}.toml")
    if not resource.is_file():
        load_vehicle(name_or_path)  # raises the loader's error naming the shipped frames
    return tomllib.loads(resource.read_text(encoding="utf-8"))


def limited_vehicle_toml(name_or_path: str, limit_n: float | None) -> dict[str, Any]:
    """A vehicle description's TOML data with every thruster's limit set to ``limit_n`` (N,
    both ways; None: as described)."""
    data = vehicle_toml(name_or_path)
    if limit_n is not None:
        data.setdefault("thruster_defaults", {}).update(max_forward_n=limit_n,
                                                        max_reverse_n=limit_n)
        for thruster in data.get("thrusters", []):
            for key in ("max_forward_n", "max_reverse_n"):
                if key in thruster:
                    thruster[key] = limit_n
        data["summary"] = (f"{data.get('summary', data.get('name', ''))} "
                           f"(limited to ±{limit_n:g} N)")
    return data


def write_vehicle(scenario: RunScenario, folder: Path) -> Path:
    """The run's vehicle description (the scenario's thrust limit written into every thruster)."""
    data = limited_vehicle_toml(scenario.vehicle, scenario.thrust_limit_n)
    path = folder / "vehicle.toml"
    write_atomically(path, tomli_w.dumps(data).encode("utf-8"))
    load_vehicle_file(path)
    return path


def write_simulator_scenario(scenario: RunScenario, options: RunOptions, folder: Path) -> Path:
    """The simulator's scenario for the run (seed and extra faults applied)."""
    data = json.loads(json.dumps(scenario.simulator))
    data["seed"] = scenario.seed if options.seed is None else options.seed
    path = folder / "simulator.toml"
    write_atomically(path, tomli_w.dumps(data).encode("utf-8"))
    return path


def mission_file(name_or_path: str) -> Path:
    """A mission file by path, or a shipped one by name (``mission/missions/``)."""
    path = Path(name_or_path)
    return path if path.exists() else shipped_mission_path(name_or_path)


def track_of(mission: Mission, start: dict[str, float]) -> list[scoring.Waypoint]:
    """The track the run is scored on: the start pose, then every NAV_WAYPOINT's position and
    heading (param4; NaN keeps the previous one), in local NED about the default origin. A
    waypoint where the track already is (the paper's mission starts with its start point) adds
    no leg."""
    heading = math.radians(start.get("heading_deg", 0.0))
    track = [scoring.Waypoint(start.get("x_m", 0.0), start.get("y_m", 0.0),
                              start.get("z_m", 0.0), heading)]
    for item in mission.items[1:]:
        if item.command != mavlink2.MAV_CMD_NAV_WAYPOINT or not has_position(item):
            continue
        north, east, down = local_ned_of_item(item, DEFAULT_ORIGIN)
        if math.isfinite(item.param4):
            heading = math.radians(item.param4)
        point = scoring.Waypoint(north, east, down, heading)
        if math.hypot(north - track[-1].north_m, east - track[-1].east_m) < 1e-3:
            track[-1] = point  # a first waypoint at the start: no leg to score
        else:
            track.append(point)
    return track


class Processes:
    """The run's two processes: started, watched, stopped; their logs kept."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.running: dict[str, subprocess.Popen[bytes]] = {}
        self.logs: dict[str, Path] = {}

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> None:
        """Start ``argv`` as ``name`` with its output appended to ``name.log`` (``env``: the
        environment, default this process's)."""
        log_path = self.folder / f"{name}.log"
        self.logs[name] = log_path
        with open(log_path, "ab") as log:
            self.running[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                                  env=env, start_new_session=True,
                                                  preexec_fn=die_with_parent)

    def crashed(self) -> str | None:
        """The name of a process that has exited, with its code, or None."""
        for name, proc in self.running.items():
            code = proc.poll()
            if code is not None:
                return f"{name} exited with code {code}"
        return None

    def tail(self, name: str) -> str:
        """The last lines of a process's log."""
        path = self.logs.get(name)
        if path is None or not path.exists():
            return ""
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
        return "\n".join(lines[-LOG_TAIL_LINES:])

    def stop(self, name: str) -> int | None:
        """SIGTERM ``name``, then SIGKILL after the timeout; its exit code."""
        proc = self.running.get(name)
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        return proc.returncode


class _TwoProcesses(Processes):
    """The run's simulator and autopilot as two processes of ``python``, with ``env``."""

    def __init__(self, folder: Path, python: str, env: dict[str, str]) -> None:
        super().__init__(folder)
        self.python, self.env = python, env

    def attach(self, connection: Any) -> None:
        """Nothing: the ground station on ``connection`` and the processes run side by side."""

    def launch(self, simulator_args: Sequence[str], autopilot_args: Sequence[str]) -> None:
        """The autopilot, then the simulator, each with its options."""
        self.start("autopilot", [self.python, "-m", "autopilot", *autopilot_args], self.env)
        self.start("simulator", [self.python, "-m", "sim_bridge", *simulator_args], self.env)

    def close(self) -> None:
        """Stop the simulator (it writes its truth file), then the autopilot."""
        self.stop("simulator")
        self.stop("autopilot")


@contextmanager
def _processes(folder: Path, options: RunOptions) -> Iterator[Any]:
    """The run's simulator and autopilot: two processes, or one (``options.one_process``:
    :class:`mission.tools.one_process.OneProcess`, imported only then, since it imports both);
    stopped on the way out."""
    if options.one_process:
        from mission.tools.one_process import OneProcess
        procs: Any = OneProcess(folder)
    else:
        procs = _TwoProcesses(folder, options.python, {**os.environ, **options.extra_env})
    try:
        yield procs
    finally:
        procs.close()


@dataclass
class FlightLog:
    """What the ground station saw: sim time of each event, waypoints reached, STATUSTEXTs."""

    sim_time_s: float = 0.0
    mission_seq: int = 0
    mode: int | None = None
    reached: list[tuple[float, int]] = field(default_factory=list)
    texts: list[tuple[float, str]] = field(default_factory=list)
    esc_power: list[tuple[float, float]] = field(default_factory=list)
    effectiveness: dict[int, list[tuple[float, float, float]]] = field(default_factory=dict)
    """Per thruster (from 1): (sim time, estimated effectiveness, its latest 1σ) from
    ``THR_EFF_i`` and ``THR_SIG_i``."""
    effectiveness_sigma: dict[int, float] = field(default_factory=dict)
    """Per thruster (from 1): its latest ``THR_SIG_i`` (the estimate's 1σ)."""
    _esc_blocks: dict[int, float] = field(default_factory=dict)

    def take(self, msg: Any) -> None:
        """Note one message from the vehicle."""
        kind = msg.get_type()
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None and kind in ("ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME"):
            self.sim_time_s = boot_ms / 1000.0
        if kind == "HEARTBEAT" and msg.type == mavlink2.MAV_TYPE_SUBMARINE:
            self.mode = msg.custom_mode
        elif kind == "MISSION_CURRENT":
            self.mission_seq = msg.seq
        elif kind == "MISSION_ITEM_REACHED":
            self.reached.append((self.sim_time_s, msg.seq))
        elif kind == "STATUSTEXT":
            self.texts.append((self.sim_time_s, msg.text))
        elif kind == "NAMED_VALUE_FLOAT" and msg.name.startswith(EFFECTIVENESS_PREFIX):
            number = msg.name[len(EFFECTIVENESS_PREFIX):]
            if number.isdigit():
                self.effectiveness.setdefault(int(number), []).append(
                    (self.sim_time_s, float(msg.value),
                     self.effectiveness_sigma.get(int(number), math.inf)))
        elif kind == "NAMED_VALUE_FLOAT" and msg.name.startswith(SIGMA_PREFIX):
            number = msg.name[len(SIGMA_PREFIX):]
            if number.isdigit():
                self.effectiveness_sigma[int(number)] = float(msg.value)
        elif kind.startswith("ESC_TELEMETRY_"):
            block = int(kind.split("_")[2]) // 4
            self._esc_blocks[block] = sum(v * c for v, c in zip(msg.voltage, msg.current,
                                                                 strict=True)) / 1e4
            self.esc_power.append((self.sim_time_s, sum(self._esc_blocks.values())))


def _fault_records(scenario: RunScenario, options: RunOptions,
                   flight: FlightLog) -> list[dict[str, Any]]:
    """The run's faults, each with when and why it was detected and the thruster's estimated
    effectiveness at the end of the run. A partial fault (``degraded``, telemetry normal) is
    detected when the streamed estimate, confident (``THR_SIG_i`` within ``THR_EFF_SIGMA``),
    first fell below the reporting threshold (``THR_EFF_REPORT``); the others at their first
    "Thruster N failed" STATUSTEXT."""
    faults: list[dict[str, Any]] = [
        {"thruster": int(f["thruster"]), "mode": str(f["mode"]),
         "injected_at_s": float(f.get("at_s", 0.0)),
         **({"factor": float(f["factor"])} if "factor" in f else {})}
        for f in scenario.faults()]
    for text in options.faults:
        spec, _, at = text.partition("@")
        number, _, mode_text = spec.partition(":")
        mode, _, factor = mode_text.partition("=")
        faults.append({"thruster": int(number), "mode": mode, "injected_at_s": float(at or 0.0),
                       **({"factor": float(factor)} if factor else {})})
    threshold = float(scenario.params.get("THR_EFF_REPORT", EFFECTIVENESS_REPORT_DEFAULT))
    confident = float(scenario.params.get("THR_EFF_SIGMA", EFFECTIVENESS_SIGMA_DEFAULT))
    for fault in faults:
        number, since = fault["thruster"], fault["injected_at_s"]
        series = flight.effectiveness.get(number, [])
        fault["estimated_effectiveness"] = series[-1][1] if series else None
        texts = [(t, s) for t, s in flight.texts if t >= since
                 and s.startswith((f"Thruster {number} failed", f"Thruster {number} at "))]
        if fault["mode"].startswith("degraded"):
            below = [t for t, value, sigma in series
                     if t >= since and value < threshold and sigma <= confident]
            fault["detected_at_s"] = below[0] if below else None
        else:
            texts = [(t, s) for t, s in texts if s.startswith(f"Thruster {number} failed")]
            fault["detected_at_s"] = texts[0][0] if texts else None
        fault["reason"] = texts[0][1] if texts else None
        fault["named"] = list(named_modes(fault["reason"]))
    return faults


def run_scenario(scenario: RunScenario, options: RunOptions) -> dict[str, Any]:
    """Run ``scenario`` (see the module doc); returns the results also written to
    ``results.json`` in ``options.out_dir``. :class:`RunError` if the run cannot be made."""
    folder = options.out_dir
    folder.mkdir(parents=True, exist_ok=True)
    vehicle_path = write_vehicle(scenario, folder)
    vehicle = load_vehicle_file(vehicle_path)
    sim_scenario = write_simulator_scenario(scenario, options, folder)
    pilot = scenario.pilot
    mission = Mission()
    if pilot is None:
        mission_path = mission_file(scenario.mission)
        mission = load_mission_file(mission_path)
        shutil.copyfile(mission_path, folder / mission_path.name)
    if options.one_process and options.realtime:
        raise RunError(f"{scenario.name}: a one-process run is lockstep (no --realtime)")
    can, can_note = choose_can(options.can, one_process=options.one_process)
    control_port = free_port()
    if options.one_process:
        name = f"ukwial-{uuid.uuid4().hex[:12]}"
        listen = send = f"memory:{name}"
        vehicle_gcs = ground = f"memory:{name}-gcs"
    else:
        sensor_port, gcs_port = free_port(), free_port()
        listen, send = f"udpin:127.0.0.1:{sensor_port}", f"udpout:127.0.0.1:{sensor_port}"
        vehicle_gcs, ground = f"udpout:127.0.0.1:{gcs_port}", f"udpin:127.0.0.1:{gcs_port}"
    lockstep = [] if options.realtime else ["--lockstep"]
    autopilot_args = ["--vehicle", str(vehicle_path), "--can", can, "--sensor-link", listen,
                      "--params", str(folder / "params.parm"), "--log-dir", str(folder),
                      "--gcs", vehicle_gcs, *lockstep,
                      # at start too: the parameters read only at start (the estimator's, the
                      # allocator's) would otherwise keep their defaults for the run
                      *[arg for name, value in scenario.params.items()
                        for arg in ("--set", f"{name}={value:g}")]]
    seed = scenario.seed if options.seed is None else options.seed
    simulator_args = ["--vehicle", str(vehicle_path), "--can", can, "--sensor-link", send,
                      "--scenario", str(sim_scenario), "--seed", str(seed),
                      "--truth", str(folder / "truth.npz"), "--control", str(control_port),
                      "--duration", str(scenario.timeout_s + 60.0),
                      "--loop-rate", f"{scenario.loop_rate_hz:g}", *lockstep,
                      *[arg for f in options.faults for arg in ("--fault", f)]]
    started = time.monotonic()
    flight = FlightLog()
    complete = False
    failure = ""
    last_nav = len(mission.items) - 1
    # the mode flown (a mission: AUTO); the run ends when the vehicle leaves it (a failsafe)
    flown_mode = ARDUSUB_MODE_NUMBERS["AUTO" if pilot is None else pilot.mode.upper()]
    with ExitStack() as stack:
        procs = stack.enter_context(_processes(folder, options))
        link = VehicleLink(ground, timeout_s=PROCESS_START_TIMEOUT_S, on_message=flight.take)
        stack.callback(link.close)
        link.log_to(folder / "ground.tlog")
        procs.attach(link.conn)
        procs.launch(simulator_args, autopilot_args)
        try:
            try:
                link.connect(alive=lambda: procs.crashed() is None)
            except GroundStationError as exc:
                crash = procs.crashed()
                if crash is None:
                    raise
                # one line: the process's last word (its own one-line refusal of a bad
                # option), unless the crash says it already (a one-process run's does)
                said = procs.tail(crash.split()[0]).strip().splitlines()
                last = said[-1] if said else ""
                raise RunError(f"{scenario.name}: {crash} at start"
                               + (f": {last}" if last and last.rsplit(": ", 1)[-1] not in crash
                                  else "")) from exc
            link.hold_sticks_neutral()
            link.timeout_s = 10.0
            if pilot is None:
                link.upload(mission)
            for name, value in scenario.params.items():
                link.param_set(name, value)
            link.wait_estimate(ESTIMATE_TIMEOUT_S)
            if pilot is not None:
                link.set_mode(pilot.mode)
            link.arm()
            if pilot is None:
                link.start()
            else:
                link.hold_sticks(pilot.sticks)
            mission_start_s = flight.sim_time_s
            flight.mode = None  # the next heartbeat says the mode flown, or a failsafe's
        except GroundStationError as exc:
            crash = procs.crashed()
            raise RunError(f"{scenario.name}: {exc}"
                           + (f"; {crash}:\n{procs.tail(crash.split()[0])}" if crash else "")
                           ) from exc
        bar = _progress(options.progress, scenario)
        last_beat = 0.0
        try:
            while True:
                link.pump(0.05)
                if time.monotonic() - last_beat > 1.0:
                    link.send_heartbeat()
                    last_beat = time.monotonic()
                if bar is not None and flight.sim_time_s - bar.n >= 1.0:
                    bar.set_postfix_str(f"wp {flight.mission_seq}/{last_nav}", refresh=False)
                    bar.update(min(flight.sim_time_s, scenario.timeout_s) - bar.n)
                if (any(seq == last_nav for _, seq in flight.reached) if pilot is None
                        else flight.sim_time_s >= mission_start_s + pilot.duration_s):
                    complete = True
                    break
                if flight.sim_time_s >= scenario.timeout_s:
                    failure = f"timeout: {scenario.timeout_s:g} s of simulated time"
                    break
                if flight.mode is not None and flight.mode != flown_mode:
                    said = flight.texts[-1][1] if flight.texts else ""
                    failure = (f"the vehicle left {ARDUSUB_MODE_NAMES[flown_mode]} at "
                               f"{flight.sim_time_s:.1f} s (mode "
                               f"{ARDUSUB_MODE_NAMES.get(flight.mode, flight.mode)}"
                               f"{'; ' + said if said else ''})")
                    break
                crash = procs.crashed()
                if crash:
                    name = crash.split()[0]
                    failure = f"{crash}; last lines of {name}.log:\n{procs.tail(name)}"
                    break
        finally:
            if bar is not None:
                _finish_progress(bar, flight.sim_time_s, f"wp {flight.mission_seq}/{last_nav}")
        try:
            link.disarm(force=True)
        except GroundStationError:
            pass
        end_sim_s = flight.sim_time_s
    wall_s = time.monotonic() - started
    truth_path = folder / "truth.npz"
    if not truth_path.exists():
        raise RunError(f"{scenario.name}: no truth file was written; {failure}")
    if pilot is not None:
        results = score_pilot_run(scenario, pilot, truth_path, flight, options,
                                  complete=complete, start_sim_s=mission_start_s,
                                  end_sim_s=end_sim_s, wall_s=wall_s)
    else:
        results = score_run(scenario, vehicle, mission, truth_path, flight, options,
                            complete=complete, start_sim_s=mission_start_s,
                            end_sim_s=end_sim_s, wall_s=wall_s)
    results["can"] = can_note
    if failure:
        results["failure"] = failure
    write_atomically(folder / "results.json",
                     (json.dumps(results, indent=2, sort_keys=True) + "\n").encode("utf-8"))
    if pilot is not None:
        write_summary(folder, results)
        return results
    truth = np.load(truth_path)
    title = f"{scenario.name}: {scenario.description}"
    plot_run(truth, track_of(mission, scenario.simulator.get("start", {})), folder,
             title=title, window=(mission_start_s, end_sim_s), faults=results["faults"])
    estimate = read_estimate(folder)
    if estimate is not None:
        plot_estimate(truth, estimate, folder, title=title, window=(mission_start_s, end_sim_s),
                      outages=dvl_outages(json.loads(str(truth["meta"])), end_sim_s))
    write_summary(folder, results)
    return results


def score_run(scenario: RunScenario, vehicle: VehicleDescription, mission: Mission,
              truth_path: Path, flight: FlightLog, options: RunOptions, *, complete: bool,
              start_sim_s: float, end_sim_s: float, wall_s: float) -> dict[str, Any]:
    """The run's figures over the mission (MISSION_START to the end), from the truth file (the
    module doc of :mod:`mission.tools.results` lists them)."""
    truth = np.load(truth_path)
    t = truth["t_s"]
    start = scenario.simulator.get("start", {})
    track = track_of(mission, start)
    window = (t >= start_sim_s) & (t <= (end_sim_s or t[-1]))
    eta = truth["eta"][window]
    errors = scoring.track_errors(eta, track)
    lower, upper = vehicle.thrust_limits_n
    thrust = truth["thrust_n"][window]
    power_t = np.array([p[0] for p in flight.esc_power])
    power_w = np.array([p[1] for p in flight.esc_power])
    return {
        **_run_record(scenario, vehicle.name, options, flight, t[window], complete=complete,
                      wall_s=wall_s),
        "waypoints_reached": scoring.waypoints_reached(eta, track, DEFAULT_WP_RADIUS_M),
        "waypoints_total": len(track) - 1,
        "rms_cross_track_m": scoring.rms(errors.cross_track_m),
        "max_cross_track_m": float(np.max(errors.cross_track_m)) if len(eta) else math.nan,
        "rms_heading_error_deg": math.degrees(scoring.rms(errors.heading_error_rad)),
        "rms_depth_error_m": scoring.rms(errors.depth_error_m),
        "max_depth_error_m": (float(np.max(np.abs(errors.depth_error_m))) if len(eta)
                              else math.nan),
        "max_thrust_n": float(np.max(np.abs(thrust))) if len(thrust) else 0.0,
        "saturated_fraction": scoring.saturated_fraction(thrust, lower, upper),
        "energy_wh": scoring.energy_wh(power_t, power_w),
        "items_reached": sorted({seq for _, seq in flight.reached}),
        **run_estimate_figures(options.out_dir, truth, (start_sim_s, end_sim_s or t[-1])),
    }


def _run_record(scenario: RunScenario, vehicle_name: str, options: RunOptions,
                flight: FlightLog, t_s: np.ndarray, *, complete: bool,
                wall_s: float) -> dict[str, Any]:
    """What every run's results say: the run, its completion, its scored times ``t_s`` (sim
    s), the faults and who was blamed, the pilot's messages."""
    faults = _fault_records(scenario, options, flight)
    return {
        "scenario": scenario.name,
        "description": scenario.description,
        "vehicle": vehicle_name,
        "thrust_limit_n": scenario.thrust_limit_n,
        "seed": scenario.seed if options.seed is None else options.seed,
        "mission_complete": complete,
        "sim_duration_s": float(t_s[-1] - t_s[0]) if len(t_s) else 0.0,
        "wall_s": wall_s,
        "faults": faults,
        "blamed": blamed_thrusters((text for _, text in flight.texts),
                                   (f["thruster"] for f in faults)),
        "events": [{"t_s": ts, "text": text} for ts, text in flight.texts],
        "params": dict(scenario.params),
    }


def score_pilot_run(scenario: RunScenario, pilot: PilotRun, truth_path: Path, flight: FlightLog,
                    options: RunOptions, *, complete: bool, start_sim_s: float,
                    end_sim_s: float, wall_s: float) -> dict[str, Any]:
    """A pilot's run's figures from ``pilot.settle_s`` after arming to its end: the altitude
    above the seabed (truth ``altitude_m``; m) against the altitude held, which is the truth's
    at arming (``altitude_target_m``): ``rms_altitude_error_m``, ``max_altitude_error_m``;
    the depth it went through; NaN figures without a seabed."""
    truth = np.load(truth_path)
    t = truth["t_s"]
    window = (t >= start_sim_s + pilot.settle_s) & (t <= (end_sim_s or t[-1]))
    figures = dict.fromkeys(("altitude_target_m", "rms_altitude_error_m",
                             "max_altitude_error_m"), math.nan)
    if "altitude_m" in truth.files and window.any():
        altitude = truth["altitude_m"]
        target = float(altitude[int(np.searchsorted(t, start_sim_s))])
        error = altitude[window] - target
        figures = {"altitude_target_m": target, "rms_altitude_error_m": scoring.rms(error),
                   "max_altitude_error_m": float(np.max(np.abs(error)))}
    eta = truth["eta"][window]
    return {
        **_run_record(scenario, scenario.vehicle, options, flight, t[window], complete=complete,
                      wall_s=wall_s),
        "mode": pilot.mode,
        **figures,
        "depth_range_m": [float(eta[:, 2].min()), float(eta[:, 2].max())] if len(eta) else [],
        "distance_m": float(np.hypot(*(eta[-1, :2] - eta[0, :2]))) if len(eta) else 0.0,
        **run_estimate_figures(options.out_dir, truth, (start_sim_s + pilot.settle_s,
                                                        end_sim_s or t[-1])),
    }


def _finish_progress(bar: Any, sim_time_s: float, postfix: str) -> None:
    """Close the progress bar at 100 %: its total becomes the simulated seconds run
    (``sim_time_s``), so a run that ends before its timeout shows what it took, not a share of
    the timeout."""
    bar.total = max(sim_time_s, bar.n, 1e-9)
    bar.n = bar.total
    bar.set_postfix_str(postfix, refresh=False)
    bar.close()


def _progress(enabled: bool, scenario: RunScenario) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=scenario.timeout_s, desc=scenario.name, unit="sim s", mininterval=2.0,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} sim s "
                           "[{elapsed}{postfix}]")
