"""Clocks that run a Simulator against its links: lockstep (simulated time) and real time.

Imports ``sim_bridge.simulator``, ``sim_bridge.esc_bus``, ``sim_bridge.sensor_link`` and
``sim_bridge.control``; never ``autopilot``. Both drivers do, per loop frame: telemetry into
the ESC nodes, the frame's sensor samples out on the sensor link (stamped with simulated
time), the ESC nodes' commands into :meth:`Simulator.step`.

Lockstep (DESIGN.md "Clock"): after sending a frame's sensors the driver waits, at most
``answer_timeout_s`` of wall-clock time, for the RawCommand that answers it ("the first
RawCommand after the sensors went out"). A frame without an answer is logged (the first, then
every ``log_every`` th) and stepped with what the ESC nodes hold, as real ESCs would: the last
command until the ESC timeout (simulated time), then 0. The first frame is re-sent every
:data:`STARTUP_RESEND_S` (or ``answer_timeout_s`` if shorter) until ``startup_timeout_s`` so an
autopilot started after the simulator still joins in; when nobody has answered by then,
:meth:`LockstepDriver.run` raises :class:`LockstepStartupError` rather than crawl on at one
frame per answer timeout. Every wait for an answer looks at the ``stop`` event at least every
:data:`STOP_POLL_S`, so Ctrl-C ends a run at once, at startup or mid-run.
Lockstep runs are deterministic for a seed as long as every frame is answered.

Optionally, both send the true state as HIL_STATE_QUATERNION on a :class:`StateLink`, and
take run-time commands (faults, leak) from a :class:`~sim_bridge.control.ControlPort` once per
frame.

Real time: the ESC nodes run on the wall clock in the HAL's thread; the driver steps once per
frame period of wall-clock time and never waits for commands. When it falls behind by more than
``max_lag_s`` it says so once and drops the lag rather than running fast to catch up.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

from sim_bridge.control import ControlPort
from sim_bridge.esc_bus import EscBus
from sim_bridge.sensor_link import SensorSender, StateLink
from sim_bridge.simulator import Simulator

log = logging.getLogger("sim_bridge")

STARTUP_RESEND_S = 1.0
"""Frame 0 is sent again this often (s, or each answer timeout if shorter) until answered: an
autopilot that starts after the simulator (its sensor socket not bound when the first copy went
out) is answered within a second, whatever ``--answer-timeout`` a slow machine was given."""

STOP_POLL_S = 0.1
"""Longest wall-clock wait (s) between two looks at the stop event while waiting for an
autopilot's answer."""


class LockstepStartupError(RuntimeError):
    """No RawCommand answered the first sensor frame within the startup timeout."""


@dataclass
class RunStats:
    """What a driver did: frames stepped, frames answered / missed (lockstep), wall time (s) of
    the stepping, and (lockstep) wall time spent waiting for the first answer."""

    frames: int = 0
    answered: int = 0
    missed: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    startup_s: float = 0.0


class _FrameDriver:
    """The per-frame body both drivers share; they differ in how they keep time."""

    def __init__(self, sim: Simulator, escs: EscBus, link: SensorSender,
                 state_link: StateLink | None, control: ControlPort | None) -> None:
        self.sim = sim
        self.escs = escs
        self.link = link
        self.state_link = state_link
        self.control = control
        self.stats = RunStats()

    def _send_sensors(self, *, service_escs: bool) -> int:
        """The thrusters' telemetry into the ESC nodes (``service_escs``, lockstep: and the
        frames due at the frame's time onto the bus), then the frame's sensor samples out.
        Returns the RawCommand count before the sensors went out (the answer comes after)."""
        escs = self.escs
        escs.publish()
        if service_escs:
            escs.service(self.sim.t_s)
        count = escs.commands_received
        self.link.send(self.sim.sense())
        return count

    def _step(self) -> None:
        """One frame on the commands the ESC nodes hold; then the true state to the ground
        station when one is due, and the run-time commands waiting."""
        sim = self.sim
        sim.step(self.escs.commands())
        if self.state_link is not None:
            self.state_link.send(round(sim.t_s * 1e6), sim.plant.state,
                                 sim.sensors.specific_force_m_s2)
        if self.control is not None:
            self.control.poll()
        self.stats.frames += 1


class LockstepDriver(_FrameDriver):
    """Steps ``sim`` one frame per answered sensor frame (see the module docstring)."""

    def __init__(self, sim: Simulator, escs: EscBus, link: SensorSender, *,
                 answer_timeout_s: float = 1.0, startup_timeout_s: float = 30.0,
                 log_every: int = 100, state_link: StateLink | None = None,
                 control: ControlPort | None = None) -> None:
        if not answer_timeout_s > 0.0 or not startup_timeout_s >= 0.0:
            raise ValueError("answer and startup timeouts must be > 0 s and >= 0 s")
        super().__init__(sim, escs, link, state_link, control)
        self.answer_timeout_s = answer_timeout_s
        self.startup_timeout_s = startup_timeout_s
        self.log_every = max(1, log_every)

    def _wait_for_answer(self, count: int, stop: threading.Event | None,
                         timeout_s: float) -> bool:
        """Wait ``timeout_s`` at most for a command after the ``count``-th, looking at ``stop``
        every :data:`STOP_POLL_S` (so Ctrl-C ends a run whose autopilot went silent at once, not
        an answer timeout later); True if one came."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if self.escs.wait_for_command(count, max(0.0, min(remaining, STOP_POLL_S))):
                return True
            if remaining <= STOP_POLL_S or (stop is not None and stop.is_set()):
                return False

    def _startup(self, stop: threading.Event | None) -> bool:
        """Send frame 0 until it is answered (True) or ``stop`` is set (False); raises
        :class:`LockstepStartupError` once the startup timeout has passed.

        A slow-starting autopilot may find several copies of frame 0 queued: it answers the
        first and not the copies of a frame it has answered (``autopilot.vehicle``, and
        ``sim_bridge.trivial_controller`` likewise), so its next answer is frame 1's. (Waiting
        here for answers to the copies could not tell how many of them reached it, and an
        extra answer taken for frame 1's put the run one frame off.)
        """
        sim, escs = self.sim, self.escs
        escs.publish()
        escs.service(sim.t_s)
        samples = sim.sense()
        deadline = time.monotonic() + self.startup_timeout_s
        copies = 0
        while True:
            count = escs.commands_received
            self.link.send(samples)
            copies += 1
            if self._wait_for_answer(count, stop, min(self.answer_timeout_s, STARTUP_RESEND_S)):
                return True
            if stop is not None and stop.is_set():
                return False
            if time.monotonic() >= deadline:
                raise LockstepStartupError(
                    f"lockstep: no RawCommand answered the first sensor frame within "
                    f"{self.startup_timeout_s:g} s; start the autopilot (or python -m "
                    f"sim_bridge.trivial_controller) on the same CAN bus and sensor link, or "
                    f"give a longer --startup-timeout")
            if copies == 1:
                log.info("lockstep: waiting for the autopilot's first RawCommand; re-sending "
                         "frame 0 every %g s for up to %g s",
                         min(self.answer_timeout_s, STARTUP_RESEND_S),
                         self.startup_timeout_s)

    def run(self, duration_s: float = math.inf, stop: threading.Event | None = None) -> RunStats:
        """Run until ``duration_s`` of simulated time has passed or ``stop`` is set; raises
        :class:`LockstepStartupError` when nobody answers the first frame in time."""
        sim, stats = self.sim, self.stats
        frames = math.inf if math.isinf(duration_s) else round(duration_s / sim.frame_s)
        start_wall = time.monotonic()
        answered = self._startup(stop)
        stats.startup_s = time.monotonic() - start_wall
        start_wall += stats.startup_s
        while stats.frames < frames:
            if stop is not None and stop.is_set():
                break
            if stats.frames > 0:
                count = self._send_sensors(service_escs=True)
                answered = self._wait_for_answer(count, stop, self.answer_timeout_s)
            if answered:
                stats.answered += 1
            else:
                stats.missed += 1
                if stats.missed == 1 or stats.missed % self.log_every == 0:
                    log.warning("lockstep: no RawCommand within %.3f s after the sensors of "
                                "t=%.4f s (%d frames unanswered so far); ESCs keep the last "
                                "command until their timeout", self.answer_timeout_s, sim.t_s,
                                stats.missed)
            self._step()
        stats.wall_s = time.monotonic() - start_wall
        stats.sim_s = sim.t_s
        return stats


class RealTimeDriver(_FrameDriver):
    """Steps ``sim`` at wall-clock pace (see the module docstring)."""

    def __init__(self, sim: Simulator, escs: EscBus, link: SensorSender, *,
                 max_lag_s: float = 0.5, state_link: StateLink | None = None,
                 control: ControlPort | None = None) -> None:
        super().__init__(sim, escs, link, state_link, control)
        self.max_lag_s = max_lag_s

    def run(self, duration_s: float = math.inf, stop: threading.Event | None = None) -> RunStats:
        """Run until ``duration_s`` of simulated time has passed or ``stop`` is set."""
        sim, escs, stats = self.sim, self.escs, self.stats
        escs.start_real_time()
        start_wall = time.monotonic()
        origin = start_wall - sim.t_s
        end_s = sim.t_s + duration_s
        lagging = False
        try:
            while sim.t_s < end_s - 1e-9:
                if stop is not None and stop.is_set():
                    break
                self._send_sensors(service_escs=False)
                self._step()
                lag = time.monotonic() - (origin + sim.t_s)
                if lag > self.max_lag_s:
                    if not lagging:
                        log.warning("real time: the simulator is %.2f s behind the wall clock; "
                                    "dropping the lag", lag)
                    lagging = True
                    origin += lag
                elif lag < 0.0:
                    time.sleep(-lag)
        finally:
            escs.stop()
        stats.wall_s = time.monotonic() - start_wall
        stats.sim_s = sim.t_s
        return stats
