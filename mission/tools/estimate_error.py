"""The navigation estimate against the truth: how far the autopilot's horizontal position
estimate was from where the simulated vehicle really was, over a run and at the end of each DVL
outage.

Imports numpy only, nothing of ours: pure functions of arrays and one reader of the autopilot's
loop log (``loop.csv`` in the run folder, or in the newest of the folders the autopilot makes
in it per start, ``YYYYmmdd-HHMMSS``; its columns are ``autopilot/loop_log.py``'s: ``t_s``
on the loop clock, which in lockstep is the simulator's time, ``north_m``, ``east_m`` and
``pos_sigma_m``, the larger principal axis of the horizontal position's 1σ). The truth is
interpolated to the estimate's times. The DVL outages are the simulator's sensor faults that
take its velocities away (``dvl:lost``, ``dvl:outage``), as the truth file's ``meta`` lists them.

Figures (``results.json``; NaN where the run has no loop log):

================================ ===============================================================
rms_position_error_m             RMS of the horizontal estimate error over the scored window (m)
max_position_error_m             its largest value (m)
outage_end_position_error_m      the error at the end of the DVL outage, its last sample before
                                 the DVL is back (the largest over them when there are several;
                                 null without one in the window)
dvl_outages                      per outage: ``start_s``, ``end_s`` (sim s), ``distance_m`` (the
                                 true horizontal path length flown in it), ``end_position_error_m``
                                 and ``end_position_sigma_m`` (the filter's 1σ then: an honest
                                 filter has the error within 3σ)
================================ ===============================================================
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

LOOP_LOG = "loop.csv"
"""The autopilot's loop log in a run folder."""
OUTAGE_MODES = ("lost", "outage")
"""The DVL sensor-fault modes in which the filter gets no velocity from it."""


@dataclass(frozen=True)
class EstimateTrack:
    """The horizontal position estimate over time: loop time (s), north and east (m, NED about
    the origin) and its 1σ (m, the larger principal axis)."""

    t_s: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray
    sigma_m: np.ndarray


def loop_log_path(folder: str | Path) -> Path | None:
    """The run folder's loop log (see the module docstring); None when it has none."""
    folder = Path(folder)
    if (folder / LOOP_LOG).is_file():
        return folder / LOOP_LOG
    started = sorted(folder.glob(f"*/{LOOP_LOG}"), key=lambda p: p.parent.name)
    return started[-1] if started else None


def read_estimate(folder: str | Path) -> EstimateTrack | None:
    """The estimate in a run folder's loop log; None when the run has none (or a log from
    before the σ was logged)."""
    path = loop_log_path(folder)
    if path is None:
        return None
    with open(path, encoding="utf-8") as f:
        header = f.readline().strip().split(",")
    columns = ("t_s", "north_m", "east_m", "pos_sigma_m")
    if not set(columns) <= set(header):
        return None
    table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2,
                       usecols=[header.index(c) for c in columns])
    return EstimateTrack(*(np.ascontiguousarray(table[:, k]) for k in range(len(columns))))


def position_errors(estimate: EstimateTrack, truth_t_s: np.ndarray,
                    truth_eta: np.ndarray) -> np.ndarray:
    """The horizontal distance (m) from the truth (its x, y interpolated at the estimate's
    times) to the estimate, one per estimate sample."""
    north = np.interp(estimate.t_s, truth_t_s, truth_eta[:, 0])
    east = np.interp(estimate.t_s, truth_t_s, truth_eta[:, 1])
    return np.asarray(np.hypot(estimate.north_m - north, estimate.east_m - east))


def dvl_outages(meta: Mapping[str, Any], end_s: float) -> list[tuple[float, float]]:
    """The (start, end) sim times (s) of the DVL outages the truth's ``meta`` lists (an outage
    with no end lasts to ``end_s``), in time order."""
    return sorted((float(f["start_s"]), end_s if f.get("end_s") is None else float(f["end_s"]))
                  for f in meta.get("sensor_faults", ())
                  if f.get("sensor") == "dvl" and f.get("mode") in OUTAGE_MODES)


def run_estimate_figures(folder: str | Path, truth: Mapping[str, Any],
                         window: tuple[float, float]) -> dict[str, Any]:
    """:func:`estimate_figures` of a run folder's loop log against its truth arrays (with the
    ``meta`` JSON text of the file) over ``window`` (sim s)."""
    t = truth["t_s"]
    meta = json.loads(str(truth["meta"]))
    return estimate_figures(read_estimate(folder), t, truth["eta"],
                            dvl_outages(meta, float(t[-1]) if len(t) else 0.0), window)


def estimate_figures(estimate: EstimateTrack | None, truth_t_s: np.ndarray,
                     truth_eta: np.ndarray, outages: Sequence[tuple[float, float]],
                     window: tuple[float, float]) -> dict[str, Any]:
    """The figures of the module docstring over ``window`` (sim s); the outages counted are
    those that end inside it."""
    nan: dict[str, Any] = {"rms_position_error_m": math.nan, "max_position_error_m": math.nan,
           "outage_end_position_error_m": None, "dvl_outages": []}
    if estimate is None:
        return nan
    inside = (estimate.t_s >= window[0]) & (estimate.t_s <= window[1])
    if not inside.any():
        return nan
    errors = position_errors(estimate, truth_t_s, truth_eta)
    records = []
    for start, end in outages:
        if not window[0] <= end <= window[1]:
            continue
        at = max(0, int(np.searchsorted(estimate.t_s, end)) - 1)   # the last sample before it
        flown = (truth_t_s >= start) & (truth_t_s <= end)
        steps = np.diff(truth_eta[flown, :2], axis=0)
        records.append({"start_s": start, "end_s": end,
                        "distance_m": float(np.sum(np.hypot(steps[:, 0], steps[:, 1]))),
                        "end_position_error_m": float(errors[at]),
                        "end_position_sigma_m": float(estimate.sigma_m[at])})
    scored = errors[inside]
    return {"rms_position_error_m": float(np.sqrt(np.mean(scored ** 2))),
            "max_position_error_m": float(np.max(scored)),
            "outage_end_position_error_m": (max(r["end_position_error_m"] for r in records)
                                            if records else None),
            "dvl_outages": records}
