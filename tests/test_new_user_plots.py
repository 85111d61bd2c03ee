"""The plots a new user looks at first (issue 23): no heading drawn 360° from its setpoint, no
track line from (0, 0) before the first position fix, no legend entry without points."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from autopilot.plot_log import figure
from hal.frames import heading_pair_deg
from mission.tools.plots import tracking_figure
from mission.tools.results import Waypoint, track_errors


def test_heading_pair_is_one_line_across_the_wrap() -> None:
    real = np.radians([-90.0, -91.0, -89.0, -100.0, 179.0, -179.0, 178.0, np.nan])
    wanted = np.radians([270.0, 270.0, 270.0, 180.0, 180.0, 180.0, 180.0, 180.0])
    shown_real, shown_wanted = heading_pair_deg(real, wanted)
    assert shown_real[:3] == pytest.approx([-90.0, -91.0, -89.0])
    assert shown_wanted[:3] == pytest.approx([-90.0, -90.0, -90.0])  # 270° drawn where −90° is
    assert shown_real[4:7] == pytest.approx([-181.0, -179.0, -182.0])  # no jump at ±180°
    assert shown_wanted[4:7] == pytest.approx([-180.0, -180.0, -180.0])
    assert np.isnan(shown_real[7]) and np.isnan(shown_wanted[7])


def _truth(n: int = 400) -> tuple[dict[str, np.ndarray], list[Waypoint]]:
    """A vehicle flying west (leg heading 270°) at yaw −90° ± 1°, then south (180°) with its
    yaw swinging across ±180°."""
    t = np.arange(n) * 0.1
    half = n // 2
    north = np.concatenate([np.zeros(half), -np.linspace(0.0, 10.0, n - half)])
    east = np.concatenate([-np.linspace(0.0, 10.0, half), np.full(n - half, -10.0)])
    eta = np.column_stack([north, east, np.full(n, 5.0), np.zeros((n, 3))])
    track = [Waypoint(0.0, 0.0, 5.0, 0.0), Waypoint(0.0, -10.0, 5.0, math.radians(270.0)),
             Waypoint(-10.0, -10.0, 5.0, math.radians(180.0))]
    second_leg = track_errors(eta, track).leg == 1  # the vehicle turns as its leg changes
    eta[:, 5] = np.where(second_leg, math.pi, -math.pi / 2) + np.radians(np.sin(t))
    truth = {"t_s": t, "eta": eta, "tau": np.zeros((n, 6)), "thrust_n": np.zeros((n, 2)),
             "thruster_names": np.array(["t1", "t2"])}
    return truth, track


def test_tracking_png_heading_has_no_360_degree_error() -> None:
    truth, track = _truth()
    fig = tracking_figure(truth, track, title="wrap", window=(0.0, 40.0))
    try:
        heading, error = fig.axes[2], fig.axes[6]  # row 0 and row 1 of the ψ column
        (wanted_line, real_line) = heading.get_lines()
        wanted, real = wanted_line.get_ydata(), real_line.get_ydata()
        turn = np.flatnonzero(np.diff(track_errors(truth["eta"], track).leg))[0]
        legs = np.abs(np.arange(len(real)) - turn) > 1  # away from the turn at the corner
        assert np.max(np.abs(real - wanted)[legs]) <= 1.0 + 1e-6  # the 1° swing, never 360°
        assert np.max(np.abs(real - wanted)) <= 180.0
        assert np.max(np.abs(np.diff(real)[legs[1:]])) < 5.0  # one line, no jump at ±180°
        deviation = error.get_lines()[0].get_ydata()
        assert np.allclose(deviation, real - wanted)
        assert np.max(np.abs(deviation[legs])) <= 1.0 + 1e-6
    finally:
        fig.clf()


def _loop_csv(folder: Path, *, held: bool) -> None:
    """A loop.csv of 200 rows: no position fix for the first 50 (the estimate at 0, 0), the
    heading at −90° against a 270° setpoint; a position setpoint only where ``held``."""
    n = 200
    columns: dict[str, np.ndarray] = {
        "t_s": np.arange(n) * 0.01, "pos_ok": (np.arange(n) >= 50).astype(float),
        "north_m": np.where(np.arange(n) >= 50, 10.0 + np.arange(n) * 0.01, 0.0),
        "east_m": np.where(np.arange(n) >= 50, 20.0, 0.0),
        "depth_m": np.full(n, 5.0), "sp_depth_m": np.full(n, 5.0),
        "yaw": np.full(n, -math.pi / 2), "sp_yaw": np.full(n, math.radians(270.0)),
        "sp_north_m": np.where(np.arange(n) >= 150, 12.0, np.nan) if held else np.full(n, np.nan),
        "sp_east_m": np.where(np.arange(n) >= 150, 20.0, np.nan) if held else np.full(n, np.nan),
        "thrust_1": np.zeros(n)}
    for dof in "XYZKMN":
        columns[f"tau_d_{dof}"] = np.ones(n)
        columns[f"tau_a_{dof}"] = np.ones(n)
    rows = [",".join(columns)]
    rows += [",".join(f"{columns[c][i]:g}" for c in columns) for i in range(n)]
    (folder / "loop.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")


def test_plot_log_track_starts_at_the_first_fix_and_heading_is_wrapped(tmp_path: Path) -> None:
    _loop_csv(tmp_path, held=False)
    fig = figure(tmp_path)
    try:
        track, heading = fig.axes[0], fig.axes[2]
        (estimate,) = track.get_lines()  # no setpoint held: no empty "position setpoint" entry
        east, north = estimate.get_xdata(), estimate.get_ydata()
        drawn = np.isfinite(east) & np.isfinite(north)
        assert (east[drawn][0], north[drawn][0]) == (20.0, 10.5)  # not (0, 0)
        assert [t.get_text() for t in track.get_legend().get_texts()] == ["estimate"]
        real, wanted = (line.get_ydata() for line in heading.get_lines())
        assert np.allclose(real, -90.0) and np.allclose(wanted, -90.0)
    finally:
        fig.clf()


def test_plot_log_draws_held_setpoints_as_visible_points(tmp_path: Path) -> None:
    _loop_csv(tmp_path, held=True)
    fig = figure(tmp_path)
    try:
        track = fig.axes[0]
        setpoints = track.get_lines()[1]
        assert setpoints.get_label() == "position setpoint (where held)"
        assert len(setpoints.get_xdata()) == 50 and setpoints.get_markersize() >= 3
    finally:
        fig.clf()
    done = subprocess.run([sys.executable, "-m", "autopilot.plot_log", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and (tmp_path / "loop.png").stat().st_size > 10_000
