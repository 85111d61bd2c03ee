"""Command line of the autopilot (``python -m autopilot``, console script ``ukwial-autopilot``).

Imports ``hal``, ``mission`` and ``autopilot``; never ``sim_bridge``. With no options it finds a
simulator started with no options (``python -m sim_bridge``): CAN ``auto`` and the sensor link
``udpin:127.0.0.1:14560``.

Exit codes: 0 stopped (SIGINT, SIGTERM, ``--duration``): thrusters neutral, bus closed, logs
flushed; 2 bad options, or a bus, link or file that cannot be opened (one line on stderr). A
ground station's PREFLIGHT_REBOOT_SHUTDOWN (accepted only while disarmed) stops the same way and
starts the process again with the same arguments.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from autopilot.build import all_parameters, build_vehicle
from autopilot.estimator import Estimator, EstimatorConfig
from autopilot.health.thruster_monitor import MonitorConfig, ThrusterMonitor
from autopilot.links.gcs import DEFAULT_GCS_URLS
from autopilot.links.signing import SigningKeyError
from autopilot.links.stage import MISSION_FILE, SIGNING_KEY_FILE, GcsStage, build_links
from autopilot.links.transport import LinkUrlError
from autopilot.modes import MODE_NUMBERS
from autopilot.params import ParamError, ParamRegistry
from autopilot.sensors import (
    DEFAULT_SENSOR_LINK,
    SensorReceiver,
    SensorReceiverError,
    SensorsConfig,
)
from autopilot.vehicle import Vehicle
from hal.atomic_file import remove_leftovers
from hal.can_bus import CanBusError
from hal.cli import OneLineParser, integer, number
from hal.realtime import DEFAULT_PRIORITY, enter_realtime
from hal.thruster_bus import ThrusterBus
from hal.timing import Clock, LockstepClock, WallClock
from hal.vehicle import VehicleDescriptionError, available_vehicles, load_vehicle
from mission.files import load_mission_file
from mission.geodesy import DEFAULT_ORIGIN, GeodeticOrigin
from mission.items import MissionError
from mission.store import MissionStoreError

log = logging.getLogger("autopilot")

PROG = "ukwial-autopilot"
DURATION_SLACK_S = 1e-6
"""How far (s) short of ``--duration`` the iterations may end and still count as covering it
(the lockstep clock is the frames' whole microseconds)."""
DEFAULT_PARAMS = Path(os.environ.get("XDG_STATE_HOME", Path.home() / ".local" / "state")) \
    / "ukwial" / "params.parm"

DESCRIPTION = """\
The Ukwiał vehicle process: reads the sensor link (HIL_SENSOR, VISION_POSITION_DELTA,
GPS_INPUT, BATTERY_STATUS, LEAK), estimates, runs the mode's control, allocates thrust and drives
the thrusters over DroneCAN; detects failed thrusters and runs the failsafes."""

EPILOG = """\
examples:
  python -m sim_bridge & python -m autopilot                  # find each other, wall clock
  python -m sim_bridge --lockstep --scenario paper_section5 --truth run.npz &
  python -m autopilot --lockstep --mission mission/missions/paper-track-local.waypoints \\
      --mode AUTO --arm --log-dir runs
"""


def _origin(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"origin {text!r}: expected LAT,LON in degrees, e.g. 54.5333,18.5667") from None
    if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
        raise argparse.ArgumentTypeError(f"origin {text!r}: not a latitude,longitude")
    return lat, lon


def _mode(text: str) -> int:
    name = text.upper()
    if name not in MODE_NUMBERS:
        raise argparse.ArgumentTypeError(
            f"mode {text!r}: one of {', '.join(MODE_NUMBERS)}")
    return MODE_NUMBERS[name]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (every option explained in ``--help``)."""
    p = OneLineParser(prog=PROG, description=DESCRIPTION, epilog=EPILOG,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicle", default="ukwial", metavar="NAME|FILE",
                   help=f"vehicle description: a shipped frame ({', '.join(available_vehicles())})"
                        " or a .toml file (default: ukwial)")
    p.add_argument("--can", default="auto", metavar="SPEC",
                   help="CAN bus: socketcan:vcan0, udp_multicast:239.74.163.2, virtual:NAME, or "
                        "auto (vcan0 if it exists, else the udp_multicast group; default: auto)")
    p.add_argument("--sensor-link", default=DEFAULT_SENSOR_LINK, metavar="URL",
                   help=f"pymavlink URL of the sensor link (default: {DEFAULT_SENSOR_LINK}, "
                        "where the simulator sends by default)")
    p.add_argument("--lockstep", action="store_true",
                   help="run one iteration per HIL_SENSOR on its time_usec and answer each with "
                        "exactly one RawCommand (the simulator's --lockstep); default: the wall "
                        "clock at SCHED_LOOP_RATE")
    p.add_argument("--params", default=str(DEFAULT_PARAMS), metavar="FILE",
                   help=f"parameter file, read at start, rewritten atomically on every change "
                        f"(default: {DEFAULT_PARAMS})")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at start (stored in the parameter file); repeatable")
    p.add_argument("--log-dir", metavar="DIR",
                   help="write this run's logs (CAN log, loop.csv, events.csv) to a new folder "
                        "DIR/YYYYmmdd-HHMMSS (default: no logs)")
    p.add_argument("--mission", metavar="FILE",
                   help="load a mission (QGC WPL 110 .waypoints or .plan) for AUTO at start")
    p.add_argument("--gcs", action="append", default=[], metavar="URL",
                   help="ground-station endpoint (pymavlink URL: udpout:, udpin:, tcpin:, tcp:); "
                        "repeatable (default: udpout:127.0.0.1:14550 and tcpin:127.0.0.1:5760, "
                        "where QGroundControl, MAVProxy and MAVSDK look)")
    p.add_argument("--state-dir", metavar="DIR",
                   help="where the stored mission and the signing key live (default: the "
                        "parameter file's folder)")
    p.add_argument("--origin", type=_origin, default=(DEFAULT_ORIGIN.lat_deg,
                                                      DEFAULT_ORIGIN.lon_deg),
                   metavar="LAT,LON",
                   help="geodetic origin of the local NED frame (default: the simulator's, "
                        f"{DEFAULT_ORIGIN.lat_deg},{DEFAULT_ORIGIN.lon_deg})")
    p.add_argument("--mode", type=_mode, default=None, metavar="MODE",
                   help="mode to enter once the estimate allows it (e.g. ALT_HOLD, AUTO; "
                        "default: MANUAL)")
    p.add_argument("--arm", action="store_true",
                   help="arm once the mode is entered (scenario runs without a ground station)")
    p.add_argument("--duration", type=number("s", above=0.0, finite=False), default=math.inf,
                   metavar="S",
                   help="stop once the iterations run cover this many seconds on the loop's "
                        "clock (in lockstep: the simulator's --duration S, every frame answered; "
                        "default: until stopped)")
    p.add_argument("--priority", type=integer(0, 99), default=DEFAULT_PRIORITY, metavar="N",
                   help="SCHED_FIFO priority of the wall-clock loop, with its memory locked, as "
                        f"ArduPilot's Linux HAL runs its main loop (default: {DEFAULT_PRIORITY}; "
                        "0: normal scheduling; needs root or CAP_SYS_NICE, else it says so and "
                        "runs normally; lockstep runs keep normal scheduling: the simulator sets "
                        "the pace)")
    p.add_argument("--log-level", default="INFO",
                   choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                   help="level of the messages on stderr (default: INFO)")
    return p


def _checked_sets(params: ParamRegistry, texts: Sequence[str]) -> list[tuple[str, float]]:
    """The ``--set NAME=VALUE`` options as (name, value in the parameter's units), every one
    checked against its definition before any is stored; :class:`ParamError` naming the option
    and why if one is bad (nothing is changed then)."""
    checked = []
    for text in texts:
        name, sep, value = (part.strip() for part in text.partition("="))
        if not sep or not name:
            raise ParamError(f"--set {text}: expected NAME=VALUE")
        try:
            number = float(value)
        except ValueError:
            raise ParamError(f"{name}: value {value!r} is not a number (--set {text})") from None
        try:
            checked.append((name, params.definition(name).check(number)))
        except ParamError as exc:
            raise ParamError(f"{exc} (--set {text})") from None
    return checked


def _fail(message: str) -> int:
    print(f"{PROG}: {message}", file=sys.stderr)
    return 2


class StartError(Exception):
    """The vehicle process cannot start: a bad option, or a bus, link or file that cannot be
    opened; the message says which (exit status 2)."""


@dataclass
class Flight:
    """A vehicle process set up from its options (:func:`open_flight`): the vehicle with its
    links, what it flies on, and ``until``, the run's end and its start-up goals (enter
    ``--mode`` and ``--arm`` once the estimate allows; stop after ``--duration`` or at a ground
    station's reboot request), for :meth:`autopilot.vehicle.Vehicle.run`."""

    vehicle: Vehicle
    links: GcsStage
    thrusters: ThrusterBus
    sensors: SensorReceiver
    estimator: Estimator
    until: Callable[[Vehicle], bool]

    @property
    def rebooting(self) -> bool:
        """True once a ground station asked for a reboot (PREFLIGHT_REBOOT_SHUTDOWN)."""
        return bool(self.links.face.reboot_requested)

    def log_end(self) -> None:
        """The run's last lines: where it stopped, then what it received and refused."""
        vehicle = self.vehicle
        log.info("stopped at t=%.3f s after %d iterations", vehicle.clock.now_s(),
                 vehicle.iterations)
        _log_counters(self.thrusters, self.sensors, self.estimator)


def open_flight(args: argparse.Namespace, stack: contextlib.ExitStack) -> Flight:
    """The vehicle process ``args`` (:func:`build_parser`'s options) ask for, its links opened
    on ``stack`` (closing it puts the thrusters to neutral and closes every link and log);
    :class:`StartError` if it cannot start. Both ``python -m autopilot`` and a one-process run
    (the simulator in the same process: ``mission.tools.one_process``) start a vehicle here."""
    state_dir = Path(args.state_dir) if args.state_dir else Path(args.params).parent
    _clear_interrupted_saves((Path(args.params), state_dir / MISSION_FILE,
                              state_dir / SIGNING_KEY_FILE))
    try:
        description = load_vehicle(args.vehicle)
        params = ParamRegistry(all_parameters(), args.params)
        params.load()
        for name, value in _checked_sets(params, args.set):
            params.set(name, value)
        mission = load_mission_file(args.mission) if args.mission else None
    except (VehicleDescriptionError, ParamError, MissionError, OSError, ValueError) as exc:
        raise StartError(str(exc)) from exc
    clock: Clock = LockstepClock() if args.lockstep else WallClock()
    run_dir = _new_run_dir(Path(args.log_dir)) if args.log_dir else None
    try:
        sensors = stack.enter_context(contextlib.closing(SensorReceiver(
            args.sensor_link, *args.origin, config=SensorsConfig.from_params(params))))
        thrusters = stack.enter_context(ThrusterBus(
            description, args.can, clock=clock,
            log_path=run_dir / "can.asc" if run_dir else None))
    except (SensorReceiverError, CanBusError, OSError, ValueError) as exc:
        raise StartError(str(exc)) from exc
    estimator = Estimator(EstimatorConfig.from_params(params), description)
    vehicle = build_vehicle(
        description, params, clock, sensors=sensors, thrusters=thrusters,
        origin=args.origin, estimator=estimator,
        monitor=ThrusterMonitor(description, MonitorConfig.from_params(params)),
        log_dir=run_dir)
    if vehicle.recorder is not None:
        stack.callback(vehicle.recorder.close)      # last: it logs the disarm
    stack.callback(vehicle.neutral)
    try:
        links = build_links(
            vehicle, args.gcs, clock,
            origin=GeodeticOrigin(args.origin[0], args.origin[1]),
            state_dir=state_dir, log_dir=run_dir, unix_time_s=time.time)
    except (LinkUrlError, MissionStoreError, SigningKeyError, OSError) as exc:
        raise StartError(f"--gcs: {exc}") from exc
    vehicle.links = links
    stack.callback(links.close)
    if mission is not None:
        result = vehicle.commands.load_mission(mission)
        if not result.accepted:
            raise StartError(f"--mission {args.mission}: {result.reason}")
    log.info("%s on %s, sensors %s, %s clock, params %s (%d changed), log %s, GCS %s",
             description.name, thrusters.link.spec, args.sensor_link,
             "lockstep" if args.lockstep else "wall", args.params, len(params.changed()),
             run_dir or "off", ", ".join(args.gcs or DEFAULT_GCS_URLS))
    until = _until(args.mode, args.arm, args.duration, lambda: links.face.reboot_requested)
    return Flight(vehicle, links, thrusters, sensors, estimator, until)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the vehicle until stopped; returns the exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s: %(message)s",
                        stream=sys.stderr)
    stop = threading.Event()
    with contextlib.ExitStack() as stack:
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous = signal.signal(signum, lambda *_: stop.set())
            stack.callback(signal.signal, signum, previous)
        try:
            flight = open_flight(args, stack)
        except StartError as exc:
            return _fail(str(exc))
        if args.priority and not args.lockstep:
            log.info("loop scheduling: %s", enter_realtime(args.priority))
        flight.vehicle.run(stop, flight.until)
        flight.log_end()
        rebooting = flight.rebooting
    if rebooting:
        log.info("restarting on the ground station's PREFLIGHT_REBOOT_SHUTDOWN")
        os.execv(sys.executable, [sys.executable, "-m", "autopilot",
                                  *(sys.argv[1:] if argv is None else argv)])
    return 0


def _log_counters(thrusters: ThrusterBus, sensors: SensorReceiver, estimator: object) -> None:
    """What the run received and refused, one line per source (the figures fault tests and
    people read after a run): CAN telemetry, sensor link, estimator by sensor."""
    log.info("CAN telemetry: %s", ", ".join(
        f"{name} {count}" for name, count in dataclasses.asdict(thrusters.counters()).items()))
    link = sensors.counters()
    log.info("sensor link: messages %d, measurements %d, bad_data %d, rejected %s",
             link.messages, link.measurements, link.bad_data,
             " ".join(f"{k}={v}" for k, v in sorted(link.rejected.items())) or "none")
    if isinstance(estimator, Estimator):
        log.info("estimator: %s", "; ".join(
            f"{name} " + ", ".join(f"{k} {v}" for k, v in dataclasses.asdict(c).items())
            for name, c in estimator.counters().items()))


def _clear_interrupted_saves(paths: Sequence[Path]) -> None:
    """Remove what a save killed half-way left of the state files (their temporary files; the
    files themselves are always whole: ``hal.atomic_file``), saying so."""
    for path in paths:
        try:
            removed = remove_leftovers(path)
        except OSError as exc:
            log.warning("cannot remove what an interrupted save of %s left: %s", path, exc)
            continue
        for leftover in removed:
            log.warning("removed %s, left by a save that was interrupted (%s is whole)",
                        leftover, path.name)


def _new_run_dir(log_dir: Path) -> Path:
    """A new folder ``log_dir/YYYYmmdd-HHMMSS`` for this run's logs; ``-2``, ``-3``, … when a
    run of the same second has one (a restart after a crash or a reboot must not overwrite the
    logs of the run before)."""
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%d-%H%M%S")
    log_dir.mkdir(parents=True, exist_ok=True)
    run_dir, attempt = log_dir / stamp, 1
    while True:
        try:
            run_dir.mkdir()
            return run_dir
        except FileExistsError:
            attempt += 1
            run_dir = log_dir / f"{stamp}-{attempt}"


def _until(mode: int | None, arm: bool, duration_s: float,
           rebooting: Callable[[], bool]) -> Callable[[Vehicle], bool]:
    """The run's ``until`` for :meth:`Vehicle.run`: true once a ground station asked for a
    reboot or the iterations cover ``duration_s`` (s on the loop's clock); on the way it enters
    ``mode`` and arms as soon as the estimate allows."""
    pending_mode, pending_arm = mode, arm
    start_s: float | None = None
    last_s: float | None = None

    def until(v: Vehicle) -> bool:
        nonlocal pending_mode, pending_arm, start_s, last_s
        now = v.clock.now_s()
        if start_s is None and v.iterations:
            start_s = now
        period = 0.0 if last_s is None else now - last_s
        last_s = now
        commands = v.commands
        if pending_mode is not None and v.iterations \
                and commands.modes[pending_mode].refusal(v.snapshot.estimate) is None:
            if commands.set_mode(pending_mode).accepted:
                pending_mode = None
        if pending_arm and pending_mode is None and commands.arming_refusal() is None:
            if commands.arm().accepted:
                pending_arm = False
        # done once the iterations run cover duration_s, the last one's period included: in
        # lockstep, the simulator's --duration of the same seconds, answered frame for frame
        return rebooting() or (start_s is not None
                               and now - start_s + period >= duration_s - DURATION_SLACK_S)

    return until


if __name__ == "__main__":
    sys.exit(main())
