"""The compact loop log: one CSV row per logged iteration, and the run's events.

Imports ``autopilot.events`` and ``autopilot.snapshot``; never the loop or ``sim_bridge``: a row
is one :class:`~autopilot.snapshot.VehicleSnapshot`. A run folder
(``--log-dir``) holds ``loop.csv`` (columns below), ``events.csv`` (time_s, severity, text) and
the HAL's CAN log. Read ``loop.csv`` with ``numpy.genfromtxt(path, delimiter=",", names=True)``
or :func:`read_loop_log`; ``python -m autopilot.plot_log RUN_DIR`` draws it.

Columns: ``t_s`` (the loop clock at the iteration's start, µs resolution), ``mode``,
``armed``; the estimate ``north_m east_m depth_m roll pitch yaw``
(rad) ``u v w`` (m/s) ``r`` (rad/s) ``pos_ok``, its 1σ ``pos_sigma_m`` (the larger principal
axis of the horizontal position's covariance, m) ``vel_sigma_m_s`` (the largest body velocity
σ) ``depth_sigma_m`` ``yaw_sigma`` (rad) and the other health flags ``vel_ok depth_ok yaw_ok``
(what EKF_STATUS_REPORT and the EKF failsafe read); setpoints ``sp_depth_m sp_yaw sp_north_m
sp_east_m sp_vn sp_ve`` (NaN where not held); ``tau_d_X…tau_d_N`` demanded and ``tau_a_X…
tau_a_N`` achieved (N, N·m, body); ``scale``; ``thrust_1…thrust_n`` (N); ``eff_1…eff_n``
(each thruster's estimated effectiveness, 1 where not judged) and ``eff_sigma_1…eff_sigma_n``
(its 1σ, NaN where not judged), ``P_1…P_n`` (the diagonal of P the allocator used: readiness ×
effectiveness level), ``current_n`` ``current_e`` (the current the effectiveness fit holds,
m/s NED); ``known_1…known_n`` (the force, N, of a failed thruster that still pushes: a stuck
one; 0 for the others); ``ready`` (a letter per thruster, its condition in
``autopilot.health.state``: R healthy, D degraded, F failed with no force, K failed with a known
force, U failed with an unknown force); ``faults`` (each failed or degraded thruster's fault
names, ``2:stuck 5:telemetry_lost|esc_offline``; empty while all are healthy). ``LOG_LOOP_DIV``
logs one iteration in N (default 4: 100 Hz at 400 Hz).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import IO

import numpy as np

from autopilot.events import Event
from autopilot.params import ParamDef
from autopilot.snapshot import VehicleSnapshot

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("LOG_LOOP_DIV", 4, 1, 1000, "", "Loop log: one row every N iterations",
             integer=True),
)

_DOFS = ("X", "Y", "Z", "K", "M", "N")


def _opt(value: float | None) -> float:
    return math.nan if value is None else value


class LoopLog:
    """Writes ``loop.csv`` and ``events.csv`` in ``folder`` (created); :meth:`close` flushes."""

    def __init__(self, folder: str | Path, thruster_count: int, every: int = 4) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.every = max(1, int(every))
        self._count = 0
        # Line-buffered: each row reaches the file whole in one write, so a run that is killed
        # leaves a log that reads to its last iteration (no lost buffer, no half row).
        self._loop: IO[str] = open(self.folder / "loop.csv", "w", newline="", encoding="utf-8",
                                   buffering=1)
        self._events: IO[str] = open(self.folder / "events.csv", "w", newline="",
                                     encoding="utf-8", buffering=1)
        self._rows = csv.writer(self._loop)
        self._event_rows = csv.writer(self._events)
        self._rows.writerow(
            ["t_s", "mode", "armed", "north_m", "east_m", "depth_m", "roll", "pitch", "yaw",
             "u", "v", "w", "r", "pos_ok", "pos_sigma_m", "vel_sigma_m_s", "depth_sigma_m",
             "yaw_sigma", "vel_ok", "depth_ok", "yaw_ok", "sp_depth_m", "sp_yaw", "sp_north_m",
             "sp_east_m", "sp_vn", "sp_ve"]
            + [f"tau_d_{d}" for d in _DOFS] + [f"tau_a_{d}" for d in _DOFS]
            + ["scale"] + [f"thrust_{i + 1}" for i in range(thruster_count)]
            + [f"eff_{i + 1}" for i in range(thruster_count)]
            + [f"eff_sigma_{i + 1}" for i in range(thruster_count)]
            + [f"P_{i + 1}" for i in range(thruster_count)] + ["current_n", "current_e"]
            + [f"known_{i + 1}" for i in range(thruster_count)] + ["ready", "faults"])
        self._event_rows.writerow(["time_s", "severity", "text"])

    def event(self, event: Event) -> None:
        """One event row (subscribe this to the vehicle's event queue)."""
        self._event_rows.writerow([f"{event.time_s:.4f}", event.severity, event.text])

    def record(self, snapshot: VehicleSnapshot) -> None:
        """One loop row every ``every`` calls, from the step's snapshot."""
        self._count += 1
        if (self._count - 1) % self.every:
            return
        e, sp, result = snapshot.estimate, snapshot.setpoints, snapshot.allocation
        assert result is not None, "a step's snapshot carries its allocation"
        vn, ve = sp.vel_north_m_s, sp.vel_east_m_s
        row = [snapshot.mode, int(snapshot.armed), e.north_m, e.east_m,
               e.depth_m, e.roll_rad, e.pitch_rad, e.yaw_rad, e.u_m_s, e.v_m_s, e.w_m_s,
               e.r_rad_s, int(e.position_ok), e.position_sigma_m, e.velocity_sigma_m_s,
               e.depth_sigma_m, e.heading_sigma_rad, int(e.velocity_ok), int(e.depth_ok),
               int(e.heading_ok), _opt(sp.depth_m), _opt(sp.yaw_rad),
               _opt(sp.north_m), _opt(sp.east_m), vn, ve]
        row += result.tau_demanded.tolist() + result.tau_achieved.tolist() + [result.scale]
        row += list(snapshot.thrusts_n)
        eff = snapshot.effectiveness
        row += list(eff.effectiveness) + list(eff.sigma) + list(snapshot.p_diag)
        row += list(eff.current_ned_m_s) + list(snapshot.known_n)
        text = [f"{snapshot.time_s:.6f}"]
        text += [f"{v:.6g}" if isinstance(v, float) else str(v) for v in row]
        states = snapshot.thruster_states
        text.append("".join(s.condition.letter for s in states))
        text.append(" ".join(f"{i + 1}:{'|'.join(f.value for f in s.faults)}"
                             for i, s in enumerate(states) if s.faults))
        self._rows.writerow(text)

    def close(self) -> None:
        """Flush and close both files."""
        self._loop.close()
        self._events.close()


def read_loop_log(folder: str | Path) -> np.ndarray:
    """``loop.csv`` of a run folder as a numpy structured array (one field per column)."""
    return np.genfromtxt(Path(folder) / "loop.csv", delimiter=",", names=True,
                         dtype=None, encoding="utf-8")
