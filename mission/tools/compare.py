"""Runs side by side: their ``results.json`` as one markdown table.

Imports the standard library only. Columns are the figures a reader compares first; a missing
figure shows as "–".
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("scenario", "run", "{}"),
    ("thrust_limit_n", "limit N", "{:g}"),
    ("mission_complete", "complete", "{}"),
    ("waypoints_reached", "wp", "{}"),
    ("rms_cross_track_m", "RMS xtrack m", "{:.3f}"),
    ("max_cross_track_m", "max xtrack m", "{:.2f}"),
    ("rms_heading_error_deg", "RMS ψ err °", "{:.2f}"),
    ("rms_depth_error_m", "RMS depth m", "{:.3f}"),
    ("max_depth_error_m", "max depth m", "{:.2f}"),
    ("max_thrust_n", "max thrust N", "{:.0f}"),
    ("saturated_fraction", "saturated", "{:.1%}"),
    ("energy_wh", "energy Wh", "{:.1f}"),
    ("rms_position_error_m", "RMS nav error m", "{:.2f}"),
    ("outage_end_position_error_m", "DVL outage end error m", "{:.2f}"),
    ("sim_duration_s", "sim s", "{:.0f}"),
    ("wall_s", "wall s", "{:.0f}"),
    ("detection", "fault detected after", "{}"),
    ("named", "named", "{}"),
    ("blamed", "healthy blamed", "{}"),
    ("lost", "lost DOF / mode", "{}"),
    ("partial", "partial fault: ê (true)", "{}"),
)


def finished_runs(paths: Iterable[Path]) -> tuple[list[Path], list[str]]:
    """The finished run folders among ``paths`` (those holding ``results.json``), in order, and
    for every other path a note naming it and why it is no run (a shell glob such as
    ``runs/demo/*`` also matches the demo's ``demo.json`` and ``demo.md``)."""
    runs, notes = [], []
    for path in map(Path, paths):
        if (path / "results.json").is_file():
            runs.append(path)
        elif path.is_dir():
            notes.append(f"{path}: no results.json (not a finished run folder)")
        else:
            notes.append(f"{path}: {'a file' if path.exists() else 'no such folder'}, "
                         "not a run folder")
    return runs, notes


def load_results(folders: Iterable[Path]) -> list[dict[str, Any]]:
    """``results.json`` of each run folder (a folder without one is an error naming it)."""
    out = []
    for folder in folders:
        path = Path(folder) / "results.json"
        if not path.is_file():
            raise FileNotFoundError(f"{folder}: no results.json (not a finished run folder)")
        out.append(json.loads(path.read_text(encoding="utf-8")))
    return out


def _mode_text(fault: dict[str, Any]) -> str:
    factor = fault.get("factor")
    return fault["mode"] if factor is None else f"{fault['mode']}={factor:g}"


def detection_text(result: dict[str, Any]) -> str:
    """"3 dead: 0.08 s" per fault (or "missed"), "–" for none."""
    parts = []
    for fault in result.get("faults", []):
        detected = fault.get("detected_at_s")
        latency = "missed" if detected is None else f"{detected - fault['injected_at_s']:.2f} s"
        parts.append(f"{fault['thruster']} {_mode_text(fault)}: {latency}")
    return "; ".join(parts) or "–"


def partial_text(result: dict[str, Any]) -> str:
    """"3: 0.49 (0.5)" per partial (``degraded``) fault: the thruster's effectiveness estimated
    at the end of the run and the true factor; "–" for a run without one."""
    parts = []
    for fault in result.get("faults", []):
        if not str(fault.get("mode", "")).startswith("degraded"):
            continue
        estimate = fault.get("estimated_effectiveness")
        true = fault.get("factor")
        parts.append(f"{fault['thruster']}: " + ("–" if estimate is None else f"{estimate:.2f}")
                     + ("" if true is None else f" ({true:g})"))
    return "; ".join(parts) or "–"


def named_text(result: dict[str, Any]) -> str:
    """Per fault, whether the vehicle named it for what it is: "3 stuck" when right, "3 dead as
    stuck" when it named another mode, "3 –" when it named none; "–" for a run without one."""
    parts = []
    for fault in result.get("faults", []):
        mode = str(fault.get("mode", ""))
        base = "degraded" if mode.startswith("degraded") else mode
        named = fault.get("named", [])
        text = (f"{fault['thruster']} {'/'.join(named)}" if base in named else
                f"{fault['thruster']} {mode} as {'/'.join(named)}" if named else
                f"{fault['thruster']} –")
        parts.append(text)
    return "; ".join(parts) or "–"


def lost_text(result: dict[str, Any]) -> str:
    """What the vehicle said of lost directions and which modes it took from then on, in order
    ("Lost DOF X Y N: thrusters → Mode POSHOLD"); "–" when it lost none."""
    texts = [e["text"] for e in result.get("events", [])]
    first = next((i for i, t in enumerate(texts) if t.startswith("Lost DOF")), None)
    if first is None:
        return "–"
    return " → ".join(t for t in texts[first:]
                      if t.startswith(("Lost DOF", "Mode ", "DOF control restored")))


def _cell(result: dict[str, Any], key: str, fmt: str) -> str:
    derived = {"detection": detection_text, "partial": partial_text, "named": named_text,
               "lost": lost_text}
    value = (derived[key](result) if key in derived else
             (", ".join(map(str, result.get("blamed", []))) or "none")
             if key == "blamed" else result.get(key))
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    try:
        return fmt.format(value)
    except (ValueError, TypeError):
        return str(value)


def markdown_table(results: Sequence[dict[str, Any]]) -> str:
    """One row per run, the :data:`COLUMNS` as columns."""
    header = "| " + " | ".join(title for _, title, _ in COLUMNS) + " |"
    rule = "|" + "|".join("---" for _ in COLUMNS) + "|"
    rows = ["| " + " | ".join(_cell(r, key, fmt) for key, _, fmt in COLUMNS) + " |"
            for r in results]
    return "\n".join([header, rule, *rows])


def _fault_cell(result: dict[str, Any]) -> str:
    """One single-fault run in a cell: detection latency, ✓ when named for what it is (else
    what it was named), the RMS cross-track when completed, else what the vehicle did."""
    fault = result["faults"][0]
    detected = fault.get("detected_at_s")
    latency = "missed" if detected is None else f"{detected - fault['injected_at_s']:.2f} s"
    mode = str(fault["mode"])
    base = "degraded" if mode.startswith("degraded") else mode
    named = fault.get("named", [])
    name = "✓" if base in named else ("as " + "/".join(named) if named else "unnamed")
    blamed = result.get("blamed", [])
    blame = f", blamed {', '.join(map(str, blamed))}" if blamed else ""
    end = (f"{result['rms_cross_track_m']:.3f} m" if result.get("mission_complete")
           else "not completed: " + lost_text(result).replace("Lost DOF ", "lost ")
           .replace(": thrusters", "").replace("Mode ", ""))
    return f"{latency} {name} {end}{blame}"


def fault_table(results: Sequence[dict[str, Any]]) -> str:
    """The campaign as a reader wants it: one row per single-thruster fault mode, one column per
    thruster (:func:`_fault_cell`), then one row per pair and one line on the fault-free runs."""
    flown = [r for r in results if "faults" in r]          # a run that could not be made has none
    singles = [r for r in flown if len(r["faults"]) == 1]
    pairs = [r for r in flown if len(r["faults"]) == 2]
    healthy = [r for r in flown if not r["faults"]]
    thrusters = sorted({r["faults"][0]["thruster"] for r in singles})
    modes = list(dict.fromkeys(_mode_text(r["faults"][0]) for r in singles))
    lines = ["| mode | " + " | ".join(f"thruster {n}" for n in thrusters) + " |",
             "|---|" + "---|" * len(thrusters)]
    for mode in modes:
        cells = {r["faults"][0]["thruster"]: _fault_cell(r) for r in singles
                 if _mode_text(r["faults"][0]) == mode}
        lines.append(f"| {mode} | " + " | ".join(cells.get(n, "–") for n in thrusters) + " |")
    if pairs:
        lines += ["", "| pair | detected | lost, and what the vehicle did |", "|---|---|---|"]
        lines += [f"| {'+'.join(str(f['thruster']) for f in r['faults'])} "
                  f"{r['faults'][0]['mode']} | {detection_text(r)} | {lost_text(r)} |"
                  for r in pairs]
    if healthy:
        rms = [r["rms_cross_track_m"] for r in healthy]
        blamed = sorted({n for r in healthy for n in r.get("blamed", [])})
        lines += ["", f"{len(healthy)} fault-free runs: "
                  f"{sum(bool(r.get('mission_complete')) for r in healthy)} completed, RMS "
                  f"cross-track {min(rms):.3f}–{max(rms):.3f} m, thrusters reported: "
                  + (", ".join(map(str, blamed)) or "none")]
    return "\n".join(lines)
