"""Command line of the simulator (``python -m sim_bridge``, console script ``ukwial-sim``).

Imports ``hal`` (bus, vehicle descriptions, command-line helpers) and ``sim_bridge``; never
``autopilot``.

Every option is checked before anything is opened: a bad value ends the program with one line
naming it and what is allowed, and exit status 2. Links are opened on one ``ExitStack``, so every
way out (a link that fails to open, the run's end, an error) closes each of them and puts the
signal handlers back. Exit codes (:data:`EXIT_CODES`): 0 the run ended (its duration, or Ctrl-C /
SIGTERM when it had none); 2 bad options or a link that cannot be opened; 3 the vehicle left the
plant model's range (pitch at ±90°, the ZYX Euler singularity); 4 lockstep: no autopilot answered
the first sensor frame within ``--startup-timeout``; 5 the truth file could not be written where
asked (it was kept elsewhere, and the log says where); 128 + N stopped by signal N before the
duration ended (130 Ctrl-C, 143 SIGTERM). The truth file is written whenever a frame was
simulated.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import math
import os
import signal
import sys
import tempfile
import time
from collections.abc import Sequence
from typing import Any

from hal.can_bus import CanBusError, CanLink
from hal.cli import (
    USAGE_EXIT,
    OneLineParser,
    integer,
    number,
    stop_on_signals,
    udp_port,
    usage_error,
)
from hal.esc_node import DEFAULT_COMMAND_TIMEOUT_S
from hal.realtime import DEFAULT_PRIORITY, enter_realtime
from hal.vehicle import VehicleDescriptionError, available_vehicles, load_vehicle
from sim_bridge.buoyancy import BuoyancyError, BuoyancyOffset, parse_buoyancy
from sim_bridge.control import ControlPort
from sim_bridge.current import CurrentError, SeaCurrent, parse_current
from sim_bridge.drivers import LockstepDriver, LockstepStartupError, RealTimeDriver
from sim_bridge.esc_bus import EscBus
from sim_bridge.faults import FaultError, parse_fault
from sim_bridge.plant import PlantError
from sim_bridge.scenario import Scenario, SimulatorScenarioError, available_scenarios, load_scenario
from sim_bridge.seabed import SeabedError, parse_seabed
from sim_bridge.sensor_faults import SensorFault, SensorFaultError, parse_sensor_fault
from sim_bridge.sensor_link import DEFAULT_SENSOR_LINK, SensorSender, SensorSenderError, StateLink
from sim_bridge.simulator import Simulator, SimulatorConfig, SimulatorError
from sim_bridge.thrusters import MotorModel
from sim_bridge.truth import TruthFileError, check_truth_path

log = logging.getLogger("sim_bridge")

PROG = "ukwial-sim"
EXIT_MODEL_RANGE = 3
EXIT_NO_AUTOPILOT = 4
EXIT_TRUTH_ELSEWHERE = 5
EXIT_CODES = {
    0: "the run ended (its duration, or Ctrl-C / SIGTERM when it had none)",
    USAGE_EXIT: "bad options, or a link that cannot be opened (nothing ran)",
    EXIT_MODEL_RANGE: "the vehicle left the plant model's range (pitch at ±90°)",
    EXIT_NO_AUTOPILOT: "lockstep: no autopilot answered the first frame (--startup-timeout)",
    EXIT_TRUTH_ELSEWHERE: "the truth file could not be written where asked; kept elsewhere",
    128 + signal.SIGINT: "stopped by Ctrl-C (SIGINT) before the duration ended",
    128 + signal.SIGTERM: "stopped by SIGTERM before the duration ended",
}
"""What each exit status of ``python -m sim_bridge`` means (also in ``--help``)."""

DESCRIPTION = """\
Simulated ROV: the Ukwiał 6-DOF plant (Garus, Appendix A) with its thrusters, sea current,
sensors and one simulated DroneCAN ESC node per thruster. ESC commands (RawCommand) come in on
the CAN bus; sensor messages (HIL_SENSOR, VISION_POSITION_DELTA, GPS_INPUT, BATTERY_STATUS,
NAMED_VALUE_FLOAT LEAK) go out on the MAVLink sensor link, stamped with simulated time."""

EPILOG = """\
fault modes (--fault N:MODE[@TIME_S], N = thruster number counted from 1 as in the paper's
"thruster 3", i.e. the N-th [[thrusters]] entry of the vehicle description):
  dead            motor does not turn: no thrust, ESC reports rpm 0, errors rise
  esc_offline     ESC gone: no thrust, no Status, no NodeStatus
  telemetry_lost  thrust as commanded, Status stops (NodeStatus goes on)
  stalled         rotor jammed: rpm 0, current high, heats up, no thrust
  propeller_lost  rpm high (unloaded motor), no-load current, no thrust
  degraded=F      thrust x F (0..1), e.g. 3:degraded=0.5@60
  stuck           ESC holds the command it had, ignores new ones
  ok              clears an earlier fault (e.g. 3:ok@200)

examples:
  python -m sim_bridge.trivial_controller &      # or the autopilot: answers each frame
  python -m sim_bridge --lockstep --current 0.3@135 --fault 3:dead@120 --truth run.npz
  python -m sim_bridge --can virtual:demo --duration 60 --seed 4
  python -m sim_bridge --scenario paper_section5 --control 14570 &
      echo "fault 3:dead" | nc -u -w1 127.0.0.1 14570     # thruster 3 dies now

exit status:
""" + "\n".join(f"  {code:<3}  {meaning}" for code, meaning in EXIT_CODES.items())


def _sensor_fault(text: str) -> SensorFault:
    try:
        return parse_sensor_fault(text)
    except SensorFaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _start_pose(text: str) -> tuple[float, ...]:
    try:
        x, y, z, heading = (float(v) for v in text.split(","))
    except ValueError:  # not four numbers
        x = y = z = heading = math.nan
    if not all(math.isfinite(v) for v in (x, y, z, heading)):
        raise argparse.ArgumentTypeError(
            f"start {text!r}: expected X,Y,Z,HEADING_DEG, finite numbers (m NED, degrees), e.g. "
            "10,10,5,0")
    return (x, y, z, 0.0, 0.0, math.radians(heading))


def _origin(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        lat = lon = math.nan
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise argparse.ArgumentTypeError(
            f"origin {text!r}: expected LAT,LON in degrees (-90..90, -180..180), e.g. "
            "54.5333,18.5667")
    return lat, lon


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (every option explained in ``--help``)."""
    p = OneLineParser(prog=PROG, description=DESCRIPTION, epilog=EPILOG,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicle", default="ukwial",
                   help=f"vehicle description: a shipped frame ({', '.join(available_vehicles())})"
                        " or a path to a .toml file (default: ukwial)")
    p.add_argument("--can", default="auto", metavar="SPEC",
                   help="CAN bus spec: socketcan:vcan0, udp_multicast:239.74.163.2, virtual:NAME, "
                        "INTERFACE:CHANNEL[,key=value...] or auto (vcan0 if it exists, else the "
                        "udp_multicast group; default: auto)")
    p.add_argument("--sensor-link", default=DEFAULT_SENSOR_LINK, metavar="URL",
                   help=f"pymavlink URL the sensor messages go to (default: {DEFAULT_SENSOR_LINK},"
                        " where the autopilot listens with udpin:127.0.0.1:14560)")
    p.add_argument("--lockstep", action="store_true",
                   help="lockstep clock: after each sensor frame wait for the RawCommand that "
                        "answers it before stepping (deterministic for a seed, faster than real "
                        "time); default is the wall clock")
    p.add_argument("--answer-timeout", type=number("s", above=0.0), default=1.0, metavar="S",
                   help="lockstep: wall-clock seconds to wait for each answer before stepping "
                        "on with what the ESCs hold (default: 1.0)")
    p.add_argument("--startup-timeout", type=number("s", minimum=0.0, finite=False),
                   default=30.0, metavar="S",
                   help="lockstep: wall-clock seconds to keep re-sending the first sensor frame "
                        "until the autopilot answers; then the run stops with exit status 4 "
                        "(default: 30; inf waits for ever; Ctrl-C ends the wait at once)")
    p.add_argument("--esc-timeout", type=number("s", above=0.0),
                   default=DEFAULT_COMMAND_TIMEOUT_S, metavar="S",
                   help="an ESC stops its motor when its last command is older than this "
                        f"(simulated seconds in lockstep; default: {DEFAULT_COMMAND_TIMEOUT_S})")
    p.add_argument("--current", action="append", default=[], metavar="SPEED@DIR[@START]",
                   help="sea current: speed m/s flowing toward DIR degrees from north "
                        "(0 <= DIR < 360), from START seconds (default 0); repeat for a "
                        "piecewise current (e.g. 0.3@135); "
                        "replaces the scenario's current (default: still water)")
    p.add_argument("--buoyancy", action="append", default=[], metavar="N[@START]",
                   help="buoyancy offset (ArduPilot's SIM_BUOYANCY): N newtons up (negative: "
                        "heavier) beyond the vehicle description's net buoyancy, from START "
                        "seconds (default 0); repeat for steps (e.g. 0 --buoyancy 10@20); "
                        "replaces the scenario's")
    p.add_argument("--fault", action="append", default=[], metavar="N:MODE[@TIME_S]",
                   help="inject a thruster fault at a simulated time; N counts thrusters from 1 "
                        "(the paper's numbering); repeatable; modes below")
    p.add_argument("--scenario", metavar="NAME|FILE",
                   help="scenario TOML (start, current, faults, sensors, seed, duration; see "
                        "sim_bridge/scenario.py), a path or a shipped one ("
                        f"{', '.join(available_scenarios())}); command-line options add to / "
                        "override it")
    p.add_argument("--seed", type=integer(0), default=None,
                   help="seed of every sensor noise stream (default: the scenario's, else 0)")
    p.add_argument("--truth", metavar="FILE",
                   help="write ground truth (η, ν, τ, thrust, rpm, commands, faults per step) to "
                        "this .npz when the run ends (also on Ctrl-C / SIGTERM)")
    p.add_argument("--gcs-truth", metavar="URL",
                   help="also send the true state as HIL_STATE_QUATERNION at 10 Hz to this "
                        "pymavlink URL (e.g. udpout:127.0.0.1:14551 for a ground station's "
                        "truth overlay; default: not sent)")
    p.add_argument("--control", type=udp_port, default=None, metavar="PORT",
                   help="accept run-time commands on UDP 127.0.0.1:PORT (0: any free port), one "
                        "per datagram: 'fault 3:dead' (any --fault text), 'leak', 'time'; each "
                        "is answered 'ok …' or 'error …' and logged; the port bound is printed "
                        "on stdout as 'control 127.0.0.1:PORT' (default: no control port)")
    p.add_argument("--truth-every", type=integer(1), default=1, metavar="N",
                   help="record one physics step in N (default: 1, every step)")
    p.add_argument("--duration", type=number("s", above=0.0, finite=False), default=None,
                   metavar="S",
                   help="simulated seconds to run, > 0 (default: the scenario's, else until "
                        "stopped; inf: until stopped)")
    p.add_argument("--physics-rate", type=number("Hz", minimum=400.0), default=400.0,
                   metavar="HZ",
                   help="RK4 steps per simulated second, >= 400 (default: 400)")
    p.add_argument("--loop-rate", type=number("Hz", above=0.0), default=None, metavar="HZ",
                   help="sensor frames (HIL_SENSOR) and lockstep exchanges per second; divides "
                        "the physics rate (default: the physics rate)")
    p.add_argument("--start", type=_start_pose, default=None, metavar="X,Y,Z,HEADING",
                   help="start pose: north, east, depth (m) and heading (degrees) (default: "
                        "the scenario's, else 0,0,0,0)")
    p.add_argument("--origin", type=_origin, default=None, metavar="LAT,LON",
                   help="geodetic origin of the local NED frame for GPS_INPUT fixes (default: "
                        "Gdynia harbour, 54.5333,18.5667)")
    p.add_argument("--leak-at", type=number("s", minimum=0.0), default=None, metavar="S",
                   help="the leak detector turns wet at this simulated time (default: never)")
    p.add_argument("--battery-mah", type=number("mAh", above=0.0), default=None, metavar="MAH",
                   help="run the thrusters from a battery of this capacity: its voltage falls "
                        "as charge is used and BATTERY_STATUS reports the charge left (default: "
                        "a tether supply at the vehicle's supply voltage)")
    p.add_argument("--damping-scale", type=number("", above=0.0), default=None, metavar="K",
                   help="the plant's damping is the vehicle description's times K (1.1: 10 %% "
                        "more than the autopilot's model, a mis-calibration test; default: the "
                        "scenario's, else 1)")
    p.add_argument("--model-error", type=number("", minimum=-0.99, maximum=0.99), default=None,
                   metavar="E",
                   help="the plant differs from the vehicle description by E (0.2: mass and "
                        "added mass 20 %% more, damping 20 %% less; a fixed sign pattern, see "
                        "sim_bridge/plant.py; default: the scenario's, else 0)")
    p.add_argument("--seabed", metavar="DEPTH|DEPTH,GRADE,TOWARD|FILE.csv", default=None,
                   help="the seabed under the DVL and the echo sounder (sim_bridge/seabed.py): "
                        "flat at DEPTH m, a slope DEPTH m at the origin deepening GRADE m per m "
                        "toward TOWARD degrees, or a depth grid from a CSV file; replaces the "
                        "scenario's (default: none, the DVL holds lock everywhere)")
    p.add_argument("--sensor-fault", action="append", default=[], type=_sensor_fault,
                   metavar="SENSOR:MODE[=V]@START[-END]",
                   help="a sensor fault over simulated time; repeatable: usbl:outage, "
                        "usbl:outlier=METRES, dvl:outage, dvl:lost, dvl:stuck, mag:step=DEGREES, "
                        "depth:spike=METRES (e.g. usbl:outlier=30@40-45; no END: to the end); "
                        "added to the scenario's sensor_faults")
    p.add_argument("--dvl-dropouts", type=number("per s", minimum=0.0), default=None,
                   metavar="PER_S",
                   help="mean DVL bottom-lock losses per second (default: 0, none)")
    p.add_argument("--priority", type=integer(0, 99), default=DEFAULT_PRIORITY, metavar="N",
                   help="real time: SCHED_FIFO priority of the simulator, with its memory "
                        f"locked, so the plant keeps time on a busy machine as the autopilot's "
                        f"loop does (default: {DEFAULT_PRIORITY}; 0: normal scheduling; needs "
                        "root or CAP_SYS_NICE, else it says so; lockstep keeps normal "
                        "scheduling)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                   help="log level of the messages on stderr (default: INFO)")
    return p


def config_from_args(args: argparse.Namespace, thruster_count: int,
                     scenario: Scenario) -> SimulatorConfig:
    """The SimulatorConfig the options and scenario ask for (options win)."""
    segments = [parse_current(text) for text in args.current] or list(scenario.current)
    segments.sort(key=lambda s: s.start_s)
    faults = list(scenario.faults) + [parse_fault(text, thruster_count) for text in args.fault]
    sensors = scenario.sensors()
    overrides: dict[str, Any] = {}
    if args.origin is not None:
        overrides["origin_lat_deg"], overrides["origin_lon_deg"] = args.origin
    if args.leak_at is not None:
        overrides["leak_at_s"] = args.leak_at
    if args.dvl_dropouts is not None:
        overrides["dvl_dropout_rate_per_s"] = args.dvl_dropouts
    sensors = dataclasses.replace(sensors, **overrides)
    seed = args.seed if args.seed is not None else (scenario.seed or 0)
    eta0 = args.start or scenario.eta0 or (0.0,) * 6
    damping = args.damping_scale if args.damping_scale is not None else (
        scenario.damping_scale or 1.0)
    motor = MotorModel()
    if args.battery_mah is not None:
        motor = dataclasses.replace(motor, battery_capacity_mah=args.battery_mah)
    return SimulatorConfig(
        motor=motor,
        physics_rate_hz=args.physics_rate,
        loop_rate_hz=args.physics_rate if args.loop_rate is None else args.loop_rate,
        seed=seed, eta0=eta0, current=SeaCurrent(segments), faults=tuple(faults),
        sensors=sensors, sensor_faults=scenario.sensor_faults + tuple(args.sensor_fault),
        record_truth=args.truth is not None, truth_every=args.truth_every,
        damping_scale=damping,
        model_error=args.model_error if args.model_error is not None else (
            scenario.model_error or 0.0),
        seabed=parse_seabed(args.seabed) if args.seabed is not None else scenario.seabed,
        buoyancy=BuoyancyOffset(sorted((parse_buoyancy(text) for text in args.buoyancy),
                                       key=lambda b: b.start_s) or scenario.buoyancy))


def _check_faults_in_run(sim: Simulator, duration_s: float) -> None:
    """Warn about scheduled faults that come after the run's end (they will not happen)."""
    late = [f.describe() for f in sim.faults.pending if f.at_s >= duration_s]
    if late:
        log.warning("fault %s comes after the run's end (%g s) and will not happen",
                    ", ".join(late), duration_s)


def _save_truth(sim: Simulator, path: str) -> int:
    """Write the truth file; if ``path`` cannot take it any more, keep it in the temporary
    folder and say where. Returns 0, or :data:`EXIT_TRUTH_ELSEWHERE`."""
    truth = sim.truth
    assert truth is not None
    if len(truth) == 0:
        log.warning("truth: nothing was simulated; %s not written", path)
        return 0
    try:
        truth.save(path)
    except OSError as exc:
        spare = ""
        try:
            fd, spare = tempfile.mkstemp(
                prefix=f"ukwial-truth-{time.strftime('%Y%m%dT%H%M%S')}-", suffix=".npz")
            os.close(fd)
            truth.save(spare)
        except OSError as again:
            if spare:
                os.unlink(spare)
            log.error("truth: cannot write %s (%s) nor keep it in the temporary folder (%s); "
                      "the run's truth is lost", path, exc.strerror or exc,
                      again.strerror or again)
            return EXIT_TRUTH_ELSEWHERE
        log.error("truth: cannot write %s (%s); %d steps kept in %s instead", path,
                  exc.strerror or exc, len(truth), spare)
        return EXIT_TRUTH_ELSEWHERE
    log.info("truth: %d steps to %s", len(truth), path)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator until its duration ends or it is stopped; returns the exit code
    (:data:`EXIT_CODES`)."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s: %(message)s",
                        stream=sys.stderr)
    try:
        vehicle = load_vehicle(args.vehicle)
        count = len(vehicle.thrusters)
        scenario = load_scenario(args.scenario, count) if args.scenario else Scenario()
        config = config_from_args(args, count, scenario)
        sim = Simulator(vehicle, config)
        if args.truth is not None:
            check_truth_path(args.truth)
    except (VehicleDescriptionError, SimulatorScenarioError, CurrentError, BuoyancyError,
            SeabedError,
            FaultError, SimulatorError, TruthFileError, ValueError) as exc:
        return usage_error(PROG, str(exc))
    duration = args.duration if args.duration is not None else scenario.duration_s or math.inf
    if args.priority and not args.lockstep:
        log.info("scheduling: %s", enter_realtime(args.priority))
    with contextlib.ExitStack() as stack:
        try:
            link = stack.enter_context(CanLink(args.can))
        except CanBusError as exc:
            return usage_error(PROG, f"CAN bus: {exc}")
        try:
            sensors = SensorSender(args.sensor_link)
            stack.callback(sensors.close)
            state_link = None
            if args.gcs_truth is not None:
                try:
                    state_link = StateLink(args.gcs_truth, (config.sensors.origin_lat_deg,
                                                            config.sensors.origin_lon_deg))
                except SensorSenderError as exc:
                    raise SensorSenderError(f"--gcs-truth: {exc}") from exc
                stack.callback(state_link.close)
            control = None
            if args.control is not None:
                control = ControlPort(sim, args.control)
                stack.callback(control.close)
        except (SensorSenderError, OSError) as exc:
            return usage_error(PROG, str(exc))
        if control is not None:
            print(f"control 127.0.0.1:{control.port}", flush=True)
        stop, signals = stop_on_signals(stack)
        escs = EscBus(sim, link, timeout_s=args.esc_timeout)
        stack.callback(escs.stop)
        driver: LockstepDriver | RealTimeDriver
        if args.lockstep:
            driver = LockstepDriver(sim, escs, sensors, answer_timeout_s=args.answer_timeout,
                                    startup_timeout_s=args.startup_timeout,
                                    state_link=state_link, control=control)
        else:
            driver = RealTimeDriver(sim, escs, sensors, state_link=state_link, control=control)
        log.info("%s on %s, sensors to %s, %s clock, %g Hz physics, seed %d%s%s", vehicle.name,
                 link.spec, args.sensor_link, "lockstep" if args.lockstep else "real-time",
                 config.physics_rate_hz, config.seed,
                 "".join(f", fault {f.describe()}" for f in config.faults),
                 f", control on 127.0.0.1:{control.port}" if control is not None else "")
        _check_faults_in_run(sim, duration)
        code = 0
        try:
            driver.run(duration, stop)
        except PlantError as exc:
            log.error("stopped at t=%.3f s: %s", sim.t_s, exc)
            code = EXIT_MODEL_RANGE
        except LockstepStartupError as exc:
            log.error("%s (CAN bus %s, sensor link %s)", exc, link.spec, args.sensor_link)
            code = EXIT_NO_AUTOPILOT
        finally:
            stack.close()
            truth_code = _save_truth(sim, args.truth) if sim.truth is not None else 0
    if sim.faults.pending:
        log.info("faults not reached by the end of the run (t=%.3f s): %s", sim.t_s,
                 ", ".join(f.describe() for f in sim.faults.pending))
    stats = driver.stats
    log.info("ran %.2f s simulated in %.2f s wall (%d frames, %d answered, %d unanswered; "
             "%.2f s waiting for the first answer)", stats.sim_s, stats.wall_s, stats.frames,
             stats.answered, stats.missed, stats.startup_s)
    if code == 0 and signals and sim.t_s < duration - 1e-9 and not math.isinf(duration):
        code = 128 + signals[0]
        log.warning("stopped by %s at t=%.3f s of %g s; exit status %d",
                    signal.Signals(signals[0]).name, sim.t_s, duration, code)
    return code or truth_code


if __name__ == "__main__":
    sys.exit(main())
