"""A stand-in for the autopilot in tests and benchmarks: answers each sensor frame with RawCommand.

Imports ``hal`` (command sender, bus, vehicle, pymavlink through ``hal.mavlink``); never
``autopilot`` (it is not one: it neither estimates nor controls). It listens on the sensor link
(``udpin:…``) and, for every HIL_SENSOR, sends one RawCommand through the HAL's
:class:`hal.esc_command.EscCommandSender` with commands that are a fixed function of the
message's simulated time, so lockstep runs driven by it are deterministic. Run it in a thread
(:meth:`TrivialController.start`) or as a process::

    python -m sim_bridge.trivial_controller --can SPEC --sensor-link udpin:127.0.0.1:14560
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
from collections.abc import Callable, Sequence

from hal.can_bus import CanBusError, CanLink
from hal.cli import OneLineParser, number, usage_error
from hal.esc_command import EscCommandSender
from hal.mavlink import is_network_url, open_connection
from hal.vehicle import VehicleDescription, VehicleDescriptionError, load_vehicle

CommandPattern = Callable[[int], Sequence[int]]
"""Commands (one per thruster) for the sensor frame stamped ``time_usec``."""


def surge_and_turn(thruster_count: int) -> CommandPattern:
    """A slowly varying test pattern: every thruster at 1500 ± 1000 with its own phase."""

    def pattern(time_usec: int) -> list[int]:
        """Commands for the frame stamped ``time_usec``."""
        t = time_usec * 1e-6
        return [round(1500 + 1000 * math.sin(0.5 * t + i)) for i in range(thruster_count)]

    return pattern


class TrivialController:
    """Answers every HIL_SENSOR on ``sensor_url`` with ``pattern(time_usec)`` on ``link``, as
    the autopilot does: once per frame, a re-sent copy of the frame answered last not again."""

    def __init__(self, vehicle: VehicleDescription, link: CanLink, sensor_url: str,
                 pattern: CommandPattern | None = None) -> None:
        self.sender = EscCommandSender(link, vehicle)
        self.pattern = pattern or surge_and_turn(len(vehicle.thrusters))
        self.connection = open_connection(sensor_url, dialect="ardupilotmega")
        self.answered = 0
        self.last_time_usec: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def poll(self, timeout_s: float = 0.1) -> bool:
        """Answer the next HIL_SENSOR if one arrives within ``timeout_s``; True if answered
        (False too for a copy of the frame answered last)."""
        msg = self.connection.recv_match(type="HIL_SENSOR", blocking=True, timeout=timeout_s)
        if msg is None or msg.time_usec == self.last_time_usec:
            return False
        self.sender.send_commands(list(self.pattern(msg.time_usec)), armed=True)
        self.last_time_usec = msg.time_usec
        self.answered += 1
        return True

    def run(self, idle_timeout_s: float = math.inf, first_timeout_s: float = math.inf) -> None:
        """Answer frames until :meth:`stop`, until none came for ``idle_timeout_s`` after the
        first, or until the first has not come within ``first_timeout_s``."""
        idle = 0.0
        while not self._stop.is_set():
            limit = idle_timeout_s if self.answered else first_timeout_s
            if idle >= limit:
                break
            idle = 0.0 if self.poll(0.1) else idle + 0.1

    def start(self) -> None:
        """Run in a daemon thread."""
        self._thread = threading.Thread(target=self.run, name="trivial-controller", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread and close the sensor link."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self.connection.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Run a trivial controller process until the sensor frames stop (``--idle-timeout``).

    Exit status: 0 when the frames stopped (or none came within ``--first-timeout``); 2 a bad
    option, vehicle, bus or sensor link (one line naming it); 130 Ctrl-C.
    """
    prog = "python -m sim_bridge.trivial_controller"
    p = OneLineParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("--vehicle", default="ukwial", help="vehicle description (default: ukwial)")
    p.add_argument("--can", default="auto", metavar="SPEC", help="CAN bus spec (default: auto)")
    p.add_argument("--sensor-link", default="udpin:127.0.0.1:14560", metavar="URL",
                   help="pymavlink URL to hear the simulator on (default: udpin:127.0.0.1:14560)")
    p.add_argument("--idle-timeout", type=number("s", above=0.0, finite=False), default=2.0,
                   metavar="S", help="exit this many seconds after the last sensor frame "
                                     "(default: 2)")
    p.add_argument("--first-timeout", type=number("s", above=0.0, finite=False), default=30.0,
                   metavar="S", help="exit if no sensor frame came within this many seconds "
                                     "(default: 30)")
    args = p.parse_args(argv)
    try:
        vehicle = load_vehicle(args.vehicle)
    except VehicleDescriptionError as exc:
        return usage_error(prog, str(exc))
    with contextlib.ExitStack() as stack:
        try:
            link = stack.enter_context(CanLink(args.can))
        except CanBusError as exc:
            return usage_error(prog, str(exc))
        if not is_network_url(args.sensor_link):
            return usage_error(prog, f"--sensor-link {args.sensor_link!r}: not a network URL; "
                                     "expected udpin:HOST:PORT")
        try:
            controller = TrivialController(vehicle, link, args.sensor_link)
        except (OSError, ValueError, OverflowError) as exc:
            return usage_error(prog, f"--sensor-link {args.sensor_link!r}: cannot listen there "
                                     f"({exc}); expected udpin:HOST:PORT")
        stack.callback(controller.connection.close)
        try:
            controller.run(args.idle_timeout, args.first_timeout)
        except KeyboardInterrupt:
            return 130
    print(f"answered {controller.answered} sensor frames", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
