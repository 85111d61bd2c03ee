"""Run-time control of a running simulator process: faults and leaks injected over local UDP.

Imports ``sim_bridge.simulator`` and ``sim_bridge.faults``; never ``autopilot``. Started with
``--control PORT``; binds 127.0.0.1 only. Each datagram is one text command; the reply goes back
to the sender::

    fault 3:dead            thruster 3 (counted from 1) dies now (any --fault text; @TIME
                            schedules it at a simulated time instead)
    fault 3:ok              clears it
    leak                    the leak detector turns wet now
    time                    replies with the simulated time

Replies are ``ok …`` or ``error …`` with the reason; a bad command changes nothing. Every
command is logged (logger ``sim_bridge``) with its sender and reply, and an accepted fault is
recorded in the truth file when it applies, like one given on the command line. For example
``echo "fault 3:dead" | nc -u -w1 127.0.0.1 14570``.
"""

from __future__ import annotations

import logging
import socket

from sim_bridge.faults import FaultError
from sim_bridge.simulator import Simulator

log = logging.getLogger("sim_bridge")


class ControlPort:
    """A non-blocking UDP command socket on 127.0.0.1:``port`` (0: any free port)."""

    def __init__(self, sim: Simulator, port: int) -> None:
        self.sim = sim
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.socket.bind(("127.0.0.1", port))
        except OSError as exc:
            self.socket.close()
            raise OSError(f"control port 127.0.0.1:{port}: {exc.strerror}") from exc
        self.socket.setblocking(False)
        self.port = self.socket.getsockname()[1]
        self.handled = 0

    def poll(self) -> int:
        """Handle the commands waiting (never blocks); returns how many."""
        count = 0
        while True:
            try:
                data, sender = self.socket.recvfrom(512)
            except BlockingIOError:
                return count
            except OSError:  # e.g. ICMP port unreachable from an earlier reply
                continue
            text = data.decode("utf-8", "replace").strip()
            reply = self.handle(text)
            log.log(logging.WARNING if reply.startswith("error") else logging.INFO,
                    "control from %s:%d at t=%.3f s: %r -> %s", sender[0], sender[1],
                    self.sim.t_s, text, reply)
            try:
                self.socket.sendto(reply.encode(), sender)
            except OSError:
                pass
            count += 1
            self.handled += 1

    def handle(self, text: str) -> str:
        """Carry out one command; returns the reply text."""
        verb, _, argument = text.partition(" ")
        sim = self.sim
        if verb == "fault" and argument:
            try:
                fault = sim.inject_fault(argument.strip())
            except FaultError as exc:
                return f"error {exc}"
            return f"ok {fault.describe()}"
        if verb == "leak" and not argument:
            sim.sensors.leak_at_s = min(sim.sensors.leak_at_s, sim.t_s)
            return f"ok leak at {sim.sensors.leak_at_s:g}"
        if verb == "time" and not argument:
            return f"ok {sim.t_s:.6f}"
        return f"error unknown command {text!r}; commands: fault N:MODE[@TIME_S], leak, time"

    def close(self) -> None:
        """Close the socket."""
        self.socket.close()
