"""The whole stack as processes for tests: ``python -m autopilot --lockstep`` and ``python -m
sim_bridge --lockstep`` on a CAN bus of their own (the host-local multicast bus on a free port,
see hal/host_local_multicast.py) and a pymavlink ground station
(mission.tools.ground.VehicleLink) on the autopilot's --gcs port. Not a test module: the
end-to-end tests import it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mission.tools.ground import VehicleLink
from mission.tools.runner import Processes, free_port

PYTHON = sys.executable


class Stack:
    """Autopilot + simulator processes and a ground station; ``restart_autopilot`` keeps the
    state folder (parameters, mission, signing key), as a restarted vehicle would.

    ``lockstep`` False runs both on the wall clock (the autopilot at SCHED_LOOP_RATE). The
    ground station listens on :attr:`gcs_port`; the autopilot sends to ``link_port`` (default:
    the same port; a test puts e.g. a lossy proxy there, started with ``gcs_port``).
    """

    def __init__(self, folder: Path, *, vehicle: str = "ukwial",
                 start: str = "10,10,5,0", sim_args: Sequence[str] = (),
                 autopilot_args: Sequence[str] = (), loop_rate_hz: float = 100.0,
                 lockstep: bool = True, gcs_port: int | None = None,
                 link_port: int | None = None) -> None:
        self.folder = folder
        self.vehicle = vehicle
        self.can = f"udp_multicast:239.74.163.2,port={free_port()}"
        self.sensor_port = free_port()
        self.gcs_port = gcs_port if gcs_port is not None else free_port()
        self.link_port = link_port if link_port is not None else self.gcs_port
        self.control_port = free_port()
        self.clock_args = ["--lockstep"] if lockstep else []
        self.autopilot_args = list(autopilot_args)
        self.procs = Processes(folder)
        self.gcs = VehicleLink(f"udpin:127.0.0.1:{self.gcs_port}", timeout_s=30.0,
                               on_message=self._take)
        self.received: list[Any] = []
        try:
            self.start_autopilot()
            self.procs.start("simulator", [
                PYTHON, "-m", "sim_bridge", "--vehicle", vehicle, "--can", self.can,
                "--sensor-link", f"udpout:127.0.0.1:{self.sensor_port}", *self.clock_args,
                "--start", start, "--loop-rate", f"{loop_rate_hz:g}", "--control",
                str(self.control_port), "--truth", str(folder / "truth.npz"), *sim_args])
            self.connect()
        except BaseException:
            self.close()   # a start that failed leaves no process behind
            raise

    def _take(self, msg: Any) -> None:
        self.received.append(msg)

    def of(self, kind: str) -> list[Any]:
        """Every message of ``kind`` received so far."""
        return [m for m in self.received if m.get_type() == kind]

    def start_autopilot(self) -> None:
        """Start (or start again) the autopilot process on the same state folder."""
        self.procs.start("autopilot", [
            PYTHON, "-m", "autopilot", "--vehicle", self.vehicle, "--can", self.can,
            "--sensor-link", f"udpin:127.0.0.1:{self.sensor_port}", *self.clock_args,
            "--params", str(self.folder / "state" / "params.parm"),
            "--log-dir", str(self.folder / "log"),
            "--gcs", f"udpout:127.0.0.1:{self.link_port}", *self.autopilot_args])

    def restart_autopilot(self) -> None:
        """SIGTERM the autopilot, start it again, wait for its heartbeat."""
        assert self.procs.stop("autopilot") == 0, self.procs.tail("autopilot")
        self.received.clear()
        self.start_autopilot()
        self.connect()

    def connect(self, timeout_s: float = 30.0) -> None:
        """Wait (up to ``timeout_s``: a process start on a loaded machine) for the autopilot's
        heartbeat; the ground station's answers then wait its usual 10 s."""
        self.gcs.timeout_s = timeout_s
        self.gcs.connect()
        self.gcs.timeout_s = 10.0

    def fault(self, spec: str) -> str:
        """Inject a fault through the simulator's control port; its answer."""
        import socket
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(5.0)
            sock.sendto(f"fault {spec}".encode(), ("127.0.0.1", self.control_port))
            return sock.recv(1024).decode()

    def close(self) -> None:
        """Stop both processes and the ground station."""
        self.gcs.close()
        self.procs.stop("simulator")
        self.procs.stop("autopilot")


def sent_while(gcs: VehicleLink, action: Callable[[], object]) -> list[bytes]:
    """The packets ``gcs`` sends (as written, signed if it signs) while ``action()`` runs."""
    captured: list[bytes] = []
    original = gcs.conn.write

    def keep(data: bytes) -> None:
        captured.append(bytes(data))
        original(data)
    gcs.conn.write = keep
    try:
        action()
    finally:
        gcs.conn.write = original
    return captured
