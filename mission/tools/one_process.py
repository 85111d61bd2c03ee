"""One-process runs: the simulator and the autopilot in one thread of this process, in lockstep.

As ArduPilot's SITL runs its physics inside the vehicle binary, a scenario run (``python -m
mission run SCENARIO --one-process``, campaigns and ``make demo`` by default) can put the
simulator and the autopilot in the runner's own process. This module is the only one of
``mission.tools`` that imports them (an import-linter contract says so), and only their command
lines' set-up (``sim_bridge.__main__.simulate``, ``autopilot.__main__.open_flight``): the very
functions ``python -m sim_bridge`` and ``python -m autopilot`` run, given the same options as
the two processes would be, so nothing of the wiring exists twice. The simulator and the
autopilot still never import each other; this module wires them:

- the CAN bus is python-can's ``virtual`` bus on a channel of the run's own, the sensor link
  an in-memory MAVLink link (``hal.mavlink_memory``, ``memory:NAME``): the same DroneCAN
  frames and MAVLink packets as between two processes, without a socket;
- one thread alternates: the simulator sends frame k's telemetry and sensors, the autopilot runs
  its iteration on it (the simulator's lockstep driver calls it: ``respond``) and its RawCommand
  is on the bus when the driver looks, the simulator steps, frame k + 1. No sleeping, no
  timeout on the way: the run goes as fast as the two computations, and is deterministic for a
  seed (the same truth file to the bit as two processes whose frame 0 went out once:
  ``tests/test_one_process.py``);
- the runner's ground station is in this process too, in its own thread, on an in-memory link
  to the autopilot's ground-station endpoint (``--gcs memory:NAME``), and the two threads take
  turns (:class:`_Turns`): the run steps only while the ground station waits for the vehicle,
  and hands back at the frame whose packets reach it (or when its wait is over). They never
  compete for the interpreter (Python's GIL: a ground station thread running beside the run
  had to win it for every packet, fell behind the streams, and made the runs slower than two
  processes), and the ground station sees the vehicle's messages at once. Its own timers
  (heartbeat, the sticks' period, its timeouts) are on the wall clock, so where its commands
  land in simulated time is not deterministic, in one process as in two.

The thread's log records go to ``autopilot.log`` (loggers ``autopilot`` and ``hal``) and
``simulator.log`` (``sim_bridge``) in the run folder, only the run thread's own records, so
runs in other threads of the process (a Dask worker with several threads) keep theirs apart. A
ground station's reboot request ends the autopilot, so the run (two processes: the autopilot
starts again).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import autopilot.__main__ as autopilot_main
import sim_bridge.__main__ as simulator_main
from hal.mavlink_memory import MemoryLink

STOP_TIMEOUT_S = 15.0
"""Wall seconds :meth:`OneProcess.close` waits for the run's thread to end."""

LOGS = {"autopilot": ("autopilot", "hal"), "simulator": ("sim_bridge",)}
"""Each log file of the run folder (``NAME.log``) and the loggers whose records it gets."""

_FORMAT = "%(asctime)s %(name)s: %(message)s"
"""The records' format: the two processes' own (their ``logging.basicConfig``)."""


def run_together(simulator_args: Sequence[str], autopilot_args: Sequence[str],
                 stop: threading.Event, checkpoint: Callable[[], None] | None = None) -> int:
    """Run the simulator (``python -m sim_bridge``'s options ``simulator_args``) and the
    autopilot (``python -m autopilot``'s ``autopilot_args``) in this thread, frame by frame,
    until the simulator's duration ends, the autopilot's run ends (its ``--duration``) or
    ``stop`` is set; returns the simulator's exit code. Both must be ``--lockstep`` and name
    the same CAN bus (``virtual:NAME``) and sensor link (``memory:NAME``). ``checkpoint`` is
    called before each of the autopilot's iterations (a ground station's turn: it may wait).

    Raises :class:`autopilot.__main__.StartError` when the autopilot cannot start, ValueError
    when a side is not in lockstep, SystemExit (status 2) for options either side refuses."""
    sim_args = simulator_main.build_parser().parse_args(simulator_args)
    vehicle_args = autopilot_main.build_parser().parse_args(autopilot_args)
    if not (sim_args.lockstep and vehicle_args.lockstep):
        raise ValueError("a one-process run is lockstep: give both sides --lockstep")
    with contextlib.ExitStack() as stack:
        flight = autopilot_main.open_flight(vehicle_args, stack)
        vehicle, until = flight.vehicle, flight.until

        def respond() -> None:
            """The autopilot's iteration on the frame just sent (Vehicle.run's loop body)."""
            if checkpoint is not None:
                checkpoint()
            if stop.is_set() or until(vehicle):
                stop.set()
                return
            vehicle.step()

        code = simulator_main.simulate(sim_args, stop=stop, respond=respond)
        flight.log_end()
    return code


class _Turns:
    """A ground station's thread and the run's thread taking turns (see the module doc): the
    run steps while the ground station waits in :meth:`wait`, and pauses at its next
    :meth:`checkpoint` once the ground station's packet has come or its wait is over."""

    def __init__(self, stop: threading.Event) -> None:
        self.stop = stop
        self.attached = False
        self._changed = threading.Condition()
        self._run_turn = False
        self._ready: Callable[[], bool] = lambda: False
        self._until_s = 0.0

    def wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        """The ground station's wait (its link's ``select``): the run's turn until ``ready()``
        or ``timeout_s`` (wall clock) has passed; returns ``ready()``."""
        with self._changed:
            self._ready, self._until_s = ready, time.monotonic() + timeout_s
            self._run_turn = True
            self._changed.notify_all()
            self._changed.wait_for(lambda: not self._run_turn, timeout_s)
            self._run_turn = False
        return ready()

    def checkpoint(self) -> None:
        """The run's thread, before each iteration: hand back when the ground station's wait
        is over, and wait for its next (or the stop); nothing while none is attached."""
        if not self.attached:
            return
        with self._changed:
            if self._run_turn and (self._ready() or time.monotonic() >= self._until_s):
                self._run_turn = False
                self._changed.notify_all()
            self._changed.wait_for(lambda: self._run_turn or self.stop.is_set())

    def release(self) -> None:
        """Wake the run's thread (after the stop was set)."""
        with self._changed:
            self._changed.notify_all()


class _ThisThread(logging.Filter):
    """Passes the records of one thread only."""

    def __init__(self, thread_id: int) -> None:
        super().__init__()
        self.thread_id = thread_id

    def filter(self, record: logging.LogRecord) -> bool:
        return record.thread == self.thread_id


@contextlib.contextmanager
def _run_logs(folder: Path) -> Iterator[None]:
    """While open, this thread's records of :data:`LOGS`' loggers (INFO and up) go to their
    files in ``folder`` and nowhere else; the loggers' levels and propagation are put back."""
    only_here = _ThisThread(threading.get_ident())
    saved: list[tuple[logging.Logger, logging.Handler, int, bool]] = []
    try:
        for name, loggers in LOGS.items():
            handler = logging.FileHandler(folder / f"{name}.log", encoding="utf-8")
            handler.setFormatter(logging.Formatter(_FORMAT))
            handler.addFilter(only_here)
            for logger_name in loggers:
                logger = logging.getLogger(logger_name)
                saved.append((logger, handler, logger.level, logger.propagate))
                logger.addHandler(handler)
                logger.setLevel(logging.INFO)
                logger.propagate = False
        yield
    finally:
        for logger, added, level, propagate in reversed(saved):
            logger.removeHandler(added)
            logger.setLevel(level)
            logger.propagate = propagate
        for file_handler in {h for _, h, _, _ in saved}:
            file_handler.close()


class OneProcess:
    """The scenario runner's simulator and autopilot in a thread of this process (the
    two-process runner's :class:`mission.tools.runner.Processes`, for one process): started,
    watched, stopped; logs in ``folder``."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.stop_event = threading.Event()
        self._turns = _Turns(self.stop_event)
        self._thread: threading.Thread | None = None
        self._ended: str | None = None
        self._stopping = False

    def attach(self, connection: MemoryLink) -> None:
        """Take turns with the ground station on ``connection`` (its end of the in-memory
        ground-station link): from now on the run steps only while it waits."""
        connection.waiter = self._turns.wait
        self._turns.attached = True

    def launch(self, simulator_args: Sequence[str], autopilot_args: Sequence[str]) -> None:
        """Start the run (:func:`run_together`) in its thread."""
        self._thread = threading.Thread(target=self._run, args=(simulator_args, autopilot_args),
                                        name=f"one-process {self.folder.name}", daemon=True)
        self._thread.start()

    def _run(self, simulator_args: Sequence[str], autopilot_args: Sequence[str]) -> None:
        with _run_logs(self.folder):
            try:
                code = run_together(simulator_args, autopilot_args, self.stop_event,
                                    self._turns.checkpoint)
                self._ended = f"simulator exited with code {code}"
            except autopilot_main.StartError as exc:
                logging.getLogger("autopilot").error("%s: %s", autopilot_main.PROG, exc)
                self._ended = f"autopilot exited with code 2 ({exc})"
            except BaseException as exc:  # the thread's end, whatever it was: said, not lost
                logging.getLogger("sim_bridge").error(
                    "the one-process run ended: %s", "".join(traceback.format_exception(exc)))
                self._ended = f"simulator exited: {type(exc).__name__}: {exc}"

    def crashed(self) -> str | None:
        """What ended the run before it was stopped (as ``NAME exited …``), or None."""
        if self._thread is None or self._thread.is_alive() or self._stopping:
            return None
        return self._ended or "simulator exited"

    def tail(self, name: str, lines: int = 15) -> str:
        """The last ``lines`` lines of ``NAME.log``."""
        path = self.folder / f"{name}.log"
        if not path.exists():
            return ""
        return "\n".join(path.read_text(encoding="utf-8", errors="replace")
                         .splitlines()[-lines:])

    def close(self) -> None:
        """End the run (the simulator writes its truth file) and wait for its thread;
        RuntimeError if it has not ended within :data:`STOP_TIMEOUT_S`."""
        self._stopping = True
        self.stop_event.set()
        self._turns.release()
        if self._thread is not None:
            self._thread.join(STOP_TIMEOUT_S)
            if self._thread.is_alive():
                raise RuntimeError(f"the one-process run in {self.folder} did not stop within "
                                   f"{STOP_TIMEOUT_S:g} s")
