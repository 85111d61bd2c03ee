"""The human side of a run's results: the summary text and where the plots are.

Imports ``mission`` only.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from mission.tools.compare import detection_text, markdown_table


def report_run(folder: Path, results: dict[str, Any]) -> str:
    """A few lines on a finished run: the table row, faults, plots, the folder."""
    lines = [f"{results['scenario']}: {results.get('description', '')}",
             "", markdown_table([results]), ""]
    if "rms_altitude_error_m" in results:
        lines.append(f"{results['mode']}: altitude {results['altitude_target_m']:.2f} m held "
                     f"with RMS error {results['rms_altitude_error_m']:.3f} m, max "
                     f"{results['max_altitude_error_m']:.3f} m")
    if math.isfinite(results.get("rms_position_error_m", math.nan)):
        lines.append(f"position estimate against the truth: RMS "
                     f"{results['rms_position_error_m']:.2f} m, max "
                     f"{results['max_position_error_m']:.2f} m"
                     + "".join(f"; DVL outage {o['start_s']:g}–{o['end_s']:g} s: "
                               f"{o['end_position_error_m']:.2f} m off at its end (σ "
                               f"{o['end_position_sigma_m']:.2f} m, {o['distance_m']:.1f} m "
                               f"flown)" for o in results.get("dvl_outages", [])))
    if results.get("faults"):
        lines.append(f"faults: {detection_text(results)}")
    if results.get("can"):
        lines.append(results["can"])
    if results.get("failure"):
        lines.append(f"failure: {results['failure']}")
    plots = sorted(folder.glob("*.png"))
    if plots:
        lines.append("plots: " + ", ".join(str(p) for p in plots))
    lines.append(f"run folder: {folder} (results.json, truth.npz, tlogs, logs)")
    return "\n".join(lines)


def write_summary(folder: Path, results: dict[str, Any]) -> Path:
    """``summary.md`` in the run folder (the same text as :func:`report_run`)."""
    path = folder / "summary.md"
    path.write_text(report_run(folder, results) + "\n", encoding="utf-8")
    return path
