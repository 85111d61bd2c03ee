"""Ground-station tools of Ukwiał: missions, modes, parameters, live monitor, scenario runs.

``python -m mission COMMAND …`` (console script ``ukwial-mission``). Vehicle commands reach the
vehicle over MAVLink at ``--master`` (pymavlink URL, as MAVProxy names it; default
``udpin:127.0.0.1:14550``, where the autopilot sends). Every failure says what went wrong and
exits 1; bad usage exits 2; Ctrl-C exits 130.

  upload FILE             send a mission (QGC WPL 110 .waypoints or QGC .plan; global or local)
  download [FILE]         fetch the vehicle's mission (print it, or save .waypoints/.plan)
  clear                   clear the vehicle's mission
  mode NAME               MANUAL, STABILIZE, ALT_HOLD, POSHOLD, GUIDED, AUTO, SURFACE
  arm [--force] / disarm  arm (the vehicle's pre-arm reason if refused) / disarm
  start                   MISSION_START (AUTO from the first item)
  param get NAME | set NAME VALUE | list | save FILE | load FILE
  monitor                 live: mode, armed, waypoint and distance, cross-track, thrusters
  fault N:MODE --control PORT   inject a fault into a running simulator (its --control port)
  run SCENARIO            simulator + autopilot + this ground station: a whole run, scored
                          (--param NAME=VALUE over the scenario's [params], repeatable)
  compare RUN_DIR...      finished runs side by side (markdown table; others skipped)
  campaign                fault campaign on a process pool or a Dask cluster
  demo                    the paper's experiment: nominal, thruster 3 off, thruster 3 failing
  scenarios               the shipped scenarios
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import signal
import socket
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hal.cli import OneLineParser, integer, number, usage_error
from mission.files import load_mission_file, save_plan, save_wpl, wpl_text
from mission.items import MissionError
from mission.tools.compare import finished_runs, load_results, markdown_table
from mission.tools.ground import DEFAULT_MASTER, GroundStationError, VehicleLink
from mission.tools.monitor import status_line
from mission.tools.param_file import ParamInputError, param_value, read_param_file
from mission.tools.scenario import (
    CAMPAIGN_BASES,
    CAMPAIGN_MODES,
    RunScenarioError,
    available_scenarios,
    load_scenario,
)

EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
PROG = "ukwial-mission"
DEMO_SCENARIOS = ("garus-nominal", "garus-thruster3-off", "garus-thruster3-fails",
                  "bluerov2-nominal", "bluerov2-thruster1-fails")


def build_parser() -> argparse.ArgumentParser:
    """The command line (see the module doc)."""
    parser = OneLineParser(prog=PROG, description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--master", default=DEFAULT_MASTER,
                        help=f"pymavlink URL of the vehicle (default {DEFAULT_MASTER})")
    parser.add_argument("--timeout", type=number("s", above=0.0), default=10.0, metavar="S",
                        help="seconds to wait for the heartbeat and each answer (default 10)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser("upload", help="send a mission file").add_argument("file", type=Path)
    sub.add_parser("download", help="fetch the mission").add_argument("file", type=Path,
                                                                     nargs="?")
    sub.add_parser("clear", help="clear the mission")
    sub.add_parser("mode", help="set the mode").add_argument("name")
    arm = sub.add_parser("arm", help="arm")
    arm.add_argument("--force", action="store_true", help="past the pre-arm checks")
    sub.add_parser("disarm", help="disarm")
    sub.add_parser("start", help="start the mission (AUTO)")
    param = sub.add_parser("param", help="parameters: get, set, list, save, load")
    param.add_argument("action", choices=("get", "set", "list", "save", "load"))
    param.add_argument("args", nargs="*")
    sub.add_parser("monitor", help="live status")
    fault = sub.add_parser("fault", help="inject a fault into a running simulator")
    fault.add_argument("spec", help="N:MODE[@TIME_S], as the simulator's --fault")
    fault.add_argument("--control", type=integer(1, 65535), required=True, metavar="PORT",
                       help="the simulator's --control port (UDP on 127.0.0.1)")
    run = sub.add_parser("run", help="run a scenario end to end")
    run.add_argument("scenario", help="shipped name or .toml path (see: scenarios)")
    run.add_argument("--out", type=Path, help="run folder (default runs/SCENARIO)")
    run.add_argument("--realtime", action="store_true", help="wall clock instead of lockstep")
    run.add_argument("--fault", action="append", default=[], metavar="N:MODE@T",
                     help="an extra fault (repeatable)")
    run.add_argument("--seed", type=integer(minimum=0), help="noise seed instead of the scenario's")
    run.add_argument("--can", default="auto", metavar="SPEC", help="CAN bus (default auto)")
    run.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                     help="an autopilot parameter for the run over the scenario's [params]; "
                          "repeatable (e.g. a feature off for a comparison)")
    compare = sub.add_parser("compare", help="runs side by side")
    compare.add_argument("runs", nargs="+", type=Path)
    campaign = sub.add_parser("campaign", help="fault campaign")
    campaign.add_argument("--quick", action="store_true", help="a few short runs")
    campaign.add_argument("--scheduler", metavar="ADDRESS",
                          help="Dask scheduler (tcp://HOST:8786); default a local process pool")
    campaign.add_argument("--out", type=Path, default=Path("runs/campaign"))
    campaign.add_argument("--seeds", type=integer(minimum=1), default=1,
                          help="seeds per case (default 1)")
    campaign.add_argument("--workers", type=integer(minimum=1),
                          help="local pool size (default: cores)")
    campaign.add_argument("--base", action="append", choices=CAMPAIGN_BASES,
                          help="base scenario (repeatable; default: every shipped frame's: "
                               f"{', '.join(CAMPAIGN_BASES)})")
    campaign.add_argument("--levels", metavar="L1,L2",
                          help="thrust limits: 'vehicle' (its own) and/or N per thruster "
                               "(default: the vehicle's and its lower level, 75 N for Ukwiał, "
                               "25 N for the BlueROV2 Heavy)")
    campaign.add_argument("--resume", action="store_true",
                          help="keep the runs already finished in --out (a stopped campaign "
                               "goes on where it stopped)")
    campaign.add_argument("--healthy", type=integer(minimum=0), default=0, metavar="N",
                          help="N fault-free runs per base as well (seeds 1..N, currents 0, "
                               "0.25, 0.5 m/s and the levels in turn; default 0)")
    campaign.add_argument("--modes", default=",".join(CAMPAIGN_MODES), metavar="M1,M2",
                          help="single-thruster fault modes to run (default: all: "
                               f"{','.join(CAMPAIGN_MODES)}; the degraded ones but 0.5 on the "
                               "horizontal thrusters only)")
    demo = sub.add_parser("demo", help="the paper's experiment: its runs side by side")
    demo.add_argument("scenarios", nargs="*", default=list(DEMO_SCENARIOS))
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
    demo.add_argument("--workers", type=integer(minimum=1), help="parallel runs (default: cores)")
    sub.add_parser("scenarios", help="list the shipped scenarios")
    return parser


def _vehicle(args: argparse.Namespace) -> VehicleLink:
    link = VehicleLink(args.master, timeout_s=args.timeout)
    link.connect()
    return link


def _with_vehicle(action: Callable[[VehicleLink, argparse.Namespace], None]
                  ) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        link = _vehicle(args)
        try:
            action(link, args)
        finally:
            link.close()
        return 0
    return run


def _upload(link: VehicleLink, args: argparse.Namespace) -> None:
    mission = load_mission_file(args.file)
    link.upload(mission)
    print(f"uploaded {len(mission.items)} items (home + {len(mission.items) - 1}) from {args.file}")


def _download(link: VehicleLink, args: argparse.Namespace) -> None:
    mission = link.download()
    if args.file is None:
        print(wpl_text(mission), end="")
        return
    if args.file.suffix == ".plan":
        save_plan(args.file, mission)
    else:
        save_wpl(args.file, mission)
    print(f"downloaded {len(mission.items)} items (home + {len(mission.items) - 1}) "
          f"to {args.file}")


def _done(action: Callable[[VehicleLink, argparse.Namespace], object],
          said: Callable[[argparse.Namespace], str]
          ) -> Callable[[VehicleLink, argparse.Namespace], None]:
    """``action``, then the one line ``said(args)`` saying what the vehicle accepted."""
    def run(link: VehicleLink, args: argparse.Namespace) -> None:
        action(link, args)
        print(said(args))
    return run


PARAM_ARGUMENTS = {"get": 1, "set": 2, "list": 0, "save": 1, "load": 1}
"""How many words each ``param`` action takes after it."""


def _param_values(args: argparse.Namespace) -> list[tuple[str, float]]:
    """The (name, value) pairs ``param set`` or ``param load`` will send, read before the
    vehicle is reached (none for the other actions); :class:`ParamInputError` naming a wrong
    count of words, a bad value or a bad file line."""
    action, rest = args.action, args.args
    need = PARAM_ARGUMENTS[action]
    if len(rest) != need:
        raise ParamInputError(f"param {action} takes {need} argument(s), got {len(rest)}")
    if action == "set":
        return [(rest[0], param_value(rest[0], rest[1]))]
    if action == "load":
        return read_param_file(Path(rest[0]))
    return []


def _param(link: VehicleLink, args: argparse.Namespace, values: list[tuple[str, float]]
           ) -> None:
    action, rest = args.action, args.args
    if action == "get":
        print(f"{rest[0]} {link.param_get(rest[0]):g}")
    elif action == "set":
        name, value = values[0]
        print(f"{name} {link.param_set(name, value):g}")
    elif action in ("list", "save"):
        lines = [f"{name} {value:g}" for name, value in link.param_list().items()]
        if action == "list":
            print("\n".join(lines))
        else:
            Path(rest[0]).write_text("\n".join(lines) + "\n", encoding="utf-8")
            print(f"saved {len(lines)} parameters to {rest[0]}")
    else:
        for name, value in values:
            link.param_set(name, value)
        print(f"loaded {len(values)} parameters from {rest[0]}")


def _param_command(args: argparse.Namespace) -> int:
    """``param``: its values checked (exit 2 on a bad one, nothing sent), then the vehicle."""
    try:
        values = _param_values(args)
    except ParamInputError as exc:
        return usage_error(f"{PROG} param", str(exc))
    return _with_vehicle(lambda link, a: _param(link, a, values))(args)


def _monitor(link: VehicleLink, args: argparse.Namespace) -> None:
    from tqdm import tqdm
    latest: dict[str, Any] = {}

    def take(msg: Any) -> None:
        latest[msg.get_type()] = msg
    link.on_message = take
    with tqdm(total=1, unit="wp", bar_format="mission {n}/{total} |{bar}| {desc}") as bar:
        while True:
            link.pump(1.0)
            link.send_heartbeat()
            current = latest.get("MISSION_CURRENT")
            if current is not None and current.total != 65535:
                bar.total, bar.n = max(current.total, 1), min(current.seq, current.total)
            bar.set_description_str(status_line(latest, link.heartbeat))
            for text in link.statustexts:
                bar.write(f"! {text}")
            link.statustexts.clear()


def _fault(args: argparse.Namespace) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(args.timeout)
        sock.sendto(f"fault {args.spec}".encode(), ("127.0.0.1", args.control))
        try:
            answer = sock.recv(1024).decode(errors="replace").strip()
        except (TimeoutError, ConnectionRefusedError):
            raise GroundStationError(
                f"no simulator answered on control port {args.control}") from None
    print(answer)
    return 0 if answer.startswith("ok") else EXIT_FAILED


def _param_overrides(texts: list[str]) -> dict[str, float]:
    """``run --param NAME=VALUE`` texts → {NAME: value}; :class:`ParamInputError` naming a text
    without ``=`` or with a bad value."""
    overrides = {}
    for text in texts:
        name, equals, value = text.partition("=")
        if not equals or not name.strip():
            raise ParamInputError(f"--param {text!r}: expected NAME=VALUE, e.g. FS_EKF_ACTION=0")
        overrides[name.strip()] = param_value(name.strip(), value.strip())
    return overrides


def _run(args: argparse.Namespace) -> int:
    from mission.tools.report import report_run
    from mission.tools.runner import RunOptions, run_scenario
    try:
        overrides = _param_overrides(args.param)
    except ParamInputError as exc:
        return usage_error(f"{PROG} run", str(exc))
    scenario = load_scenario(args.scenario)
    scenario = dataclasses.replace(scenario, params={**scenario.params, **overrides})
    out = args.out or Path("runs") / scenario.name
    results = run_scenario(scenario, RunOptions(out_dir=out, realtime=args.realtime,
                                                faults=args.fault, seed=args.seed, can=args.can))
    print(report_run(out, results))
    return 0 if results["mission_complete"] else EXIT_FAILED


def _compare(args: argparse.Namespace) -> int:
    """The finished runs among the arguments side by side; every other argument is named on
    stderr as skipped, and none at all is a failure."""
    runs, skipped = finished_runs(args.runs)
    for note in skipped:
        print(f"{PROG} compare: skipped {note}", file=sys.stderr)
    if not runs:
        raise FileNotFoundError(f"no finished run folder (with results.json) among the "
                                f"{len(args.runs)} argument(s)")
    print(markdown_table(load_results(runs)))
    return 0


def _levels(text: str) -> list[float | None]:
    """``--levels``: "vehicle" → None, a number → that limit (N); ValueError names a bad one."""
    levels: list[float | None] = []
    for item in (t.strip() for t in text.split(",") if t.strip()):
        if item == "vehicle":
            levels.append(None)
            continue
        try:
            value = float(item)
        except ValueError:
            raise ValueError(f"--levels: {item!r} is neither 'vehicle' nor a number") from None
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"--levels: {item!r} must be a positive number of newtons")
        levels.append(value)
    if not levels:
        raise ValueError("--levels: give at least one level")
    return levels


def _campaign(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from mission.tools.campaign import campaign_runs, run_many
    try:
        levels = None if args.levels is None else _levels(args.levels)
        plan = [run for base in args.base or CAMPAIGN_BASES
                for run in campaign_runs(quick=args.quick, seeds=tuple(range(1, args.seeds + 1)),
                                         base=base, modes=[m for m in args.modes.split(",") if m],
                                         levels=levels, healthy=args.healthy)]
    except ValueError as exc:
        raise GroundStationError(str(exc)) from None
    runs = [run.scenario() for run in plan]
    with tqdm(total=len(runs), desc="campaign", unit="run") as bar:
        results = run_many(runs, args.out, scheduler=args.scheduler, workers=args.workers,
                           progress=lambda done, _total: bar.update(done - bar.n),
                           resume=args.resume)
    print(markdown_table(results))
    print(f"\n{sum(bool(r.get('mission_complete')) for r in results)} of {len(results)} runs "
          f"completed their mission; table in {args.out / 'campaign.md'}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from mission.tools.campaign import run_many
    scenarios = [load_scenario(name) for name in args.scenarios]
    with tqdm(total=len(scenarios), desc="demo runs", unit="run") as bar:
        results = run_many(scenarios, args.out, workers=args.workers, table_name="demo",
                           progress=lambda done, _total: bar.update(done - bar.n))
    print(markdown_table(results))
    for result in results:
        if result.get("failure"):
            print(f"\n{result['scenario']} failed: {result['failure']}")
    print(f"\nplots: {args.out}/*/tracking.png and track.png; table: {args.out / 'demo.md'}")
    return 0 if all(r.get("mission_complete") for r in results) else EXIT_FAILED


def _scenarios(args: argparse.Namespace) -> int:
    for name in available_scenarios():
        print(f"{name:<28} {load_scenario(name).description}")
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "upload": _with_vehicle(_upload),
    "download": _with_vehicle(_download),
    "clear": _with_vehicle(_done(lambda link, _: link.clear(), lambda _: "mission cleared")),
    "mode": _with_vehicle(_done(lambda link, a: link.set_mode(a.name),
                                lambda a: f"mode {a.name.upper()} set")),
    "arm": _with_vehicle(_done(lambda link, a: link.arm(force=a.force),
                               lambda a: "armed" + (" (forced past the pre-arm checks)"
                                                    if a.force else ""))),
    "disarm": _with_vehicle(_done(lambda link, _: link.disarm(), lambda _: "disarmed")),
    "start": _with_vehicle(_done(lambda link, _: link.start(),
                                 lambda _: "mission started (AUTO from item 1)")),
    "param": _param_command,
    "monitor": _with_vehicle(_monitor),
    "fault": _fault,
    "run": _run,
    "compare": _compare,
    "campaign": _campaign,
    "demo": _demo,
    "scenarios": _scenarios,
}


def main(argv: list[str] | None = None) -> int:
    """Run one command (see the module doc); returns the exit code."""
    args = build_parser().parse_args(argv)
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(EXIT_INTERRUPTED))
    try:
        return COMMANDS[args.command](args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (RuntimeError, MissionError, RunScenarioError, FileNotFoundError) as exc:
        # RuntimeError: GroundStationError and the runner's RunError
        print(f"{PROG} {args.command}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
