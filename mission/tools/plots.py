"""Plots of a run in the layout of the paper's Fig. 4/5 (matplotlib, PNG), from its truth file.

Imports numpy, matplotlib and ``mission`` only. :func:`plot_run` writes two figures into the run
folder:

- ``tracking.png``: desired (d) and real (r) x, y, ψ over time; the deviations; the τ inputs X,
  Y, N; each thruster's thrust — the rows of Fig. 4/5, with the fault times marked — and beside
  them depth (desired, the leg's; real), its deviation, the heave τ Z and the moments τ K, M, so
  a depth or attitude lost to saturation is seen at a glance;
- ``track.png``: the x–y plane (x north up, y east right, as the paper draws it) with the
  waypoints, the path flown and where each fault was injected;
- ``estimate.png`` (:func:`plot_estimate`, where the run has a loop log): the autopilot's
  estimate of north and east against the truth with the filter's 3σ band (its horizontal
  position σ, the larger principal axis, on each axis: a bound on either), and the horizontal
  error against 3σ, the DVL outages shaded.

"Desired" is the point of the current leg nearest the vehicle and the leg's heading: the
reference the track-keeping controller follows. ψ real is drawn unwrapped and ψ desired beside
it at the wrapped heading error (``hal.frames.heading_pair_deg``), so a leg at 270° flown at
−90° is one line, not two 360° apart.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from hal.frames import heading_pair_deg  # noqa: E402
from mission.tools.estimate_error import EstimateTrack, position_errors  # noqa: E402
from mission.tools.results import Waypoint, track_errors  # noqa: E402


def desired_pose(eta: np.ndarray, track: Sequence[Waypoint]) -> np.ndarray:
    """N×3 desired (x, y, ψ): the foot of each pose on its leg, and the leg's heading."""
    errors = track_errors(eta, track)
    starts = np.array([(p.north_m, p.east_m) for p in track[:-1]])[errors.leg]
    ends = np.array([(p.north_m, p.east_m) for p in track[1:]])[errors.leg]
    legs = ends - starts
    share = np.sum((eta[:, :2] - starts) * legs, axis=1) / np.maximum(
        np.sum(legs * legs, axis=1), 1e-18)
    foot = starts + np.clip(share, 0.0, 1.0)[:, None] * legs
    headings = np.array([p.heading_rad for p in track[1:]])[errors.leg]
    return np.column_stack([foot, headings])


def plot_run(truth: Any, track: Sequence[Waypoint], folder: Path, *, title: str,
             window: tuple[float, float], faults: Sequence[dict[str, Any]] = ()) -> list[Path]:
    """Write ``tracking.png`` and ``track.png`` for the truth arrays over ``window`` (sim s)."""
    fig = tracking_figure(truth, track, title=title, window=window, faults=faults)
    tracking = folder / "tracking.png"
    fig.savefig(tracking, dpi=90)
    plt.close(fig)
    return [tracking, _plot_plane(truth, track, folder, title=title, window=window,
                                  faults=faults)]


def tracking_figure(truth: Any, track: Sequence[Waypoint], *, title: str,
                    window: tuple[float, float], faults: Sequence[dict[str, Any]] = ()) -> Any:
    """The ``tracking.png`` figure (matplotlib ``Figure``; the caller closes it) for the truth
    arrays over ``window`` (sim s): its first row x, y, ψ desired (dashed) and real, its second
    the deviations (ψ's wrapped into [−180°, 180°))."""
    t_all = truth["t_s"]
    keep = (t_all >= window[0]) & (t_all <= window[1])
    t = t_all[keep] - window[0]
    eta, tau, thrust = truth["eta"][keep], truth["tau"][keep], truth["thrust_n"][keep]
    names = [str(n) for n in truth["thruster_names"]]
    desired = desired_pose(eta, track)
    depth_wanted = np.array([p.down_m for p in track[1:]])[track_errors(eta, track).leg]
    fault_times = [f["injected_at_s"] - window[0] for f in faults]

    fig, axes = plt.subplots(4, 4, figsize=(18, 11), sharex=True)
    psi_real, psi_wanted = heading_pair_deg(eta[:, 5], desired[:, 2])
    real = (eta[:, 0], eta[:, 1], psi_real)
    wanted = (desired[:, 0], desired[:, 1], psi_wanted)
    for col, (label, unit) in enumerate((("x", "m"), ("y", "m"), ("ψ", "deg"))):
        axes[0, col].plot(t, wanted[col], "--", label=f"{label}d")
        axes[0, col].plot(t, real[col], label=f"{label}r")
        axes[0, col].set_ylabel(f"{label} [{unit}]")
        axes[0, col].legend(loc="best", fontsize=8)
        axes[1, col].plot(t, real[col] - wanted[col])  # ψ: the wrapped error by construction
        axes[1, col].set_ylabel(f"Δ{label} [{unit}]")
    for col, (index, label, unit) in enumerate(((0, "X", "N"), (1, "Y", "N"), (5, "N", "N·m"))):
        axes[2, col].plot(t, tau[:, index])
        axes[2, col].set_ylabel(f"τ {label} [{unit}]")
    axes[0, 3].plot(t, depth_wanted, "--", label="zd")
    axes[0, 3].plot(t, eta[:, 2], label="zr")
    axes[0, 3].set_ylabel("depth z [m]")
    axes[0, 3].invert_yaxis()
    axes[0, 3].legend(loc="best", fontsize=8)
    axes[1, 3].plot(t, eta[:, 2] - depth_wanted)
    axes[1, 3].set_ylabel("Δz [m]")
    axes[2, 3].plot(t, tau[:, 2])
    axes[2, 3].set_ylabel("τ Z [N]")
    for index, label in ((3, "K"), (4, "M")):
        axes[3, 3].plot(t, tau[:, index], label=f"τ {label}")
    axes[3, 3].set_ylabel("τ K, M [N·m]")
    axes[3, 3].legend(loc="best", fontsize=8)
    for k in range(thrust.shape[1]):
        axes[3, k % 3].plot(t, thrust[:, k], label=names[k])
    for col in range(3):
        axes[3, col].set_ylabel("thrust [N]")
        axes[3, col].legend(loc="best", fontsize=8)
    for col in range(4):
        axes[3, col].set_xlabel("t [s]")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        for ft in fault_times:
            ax.axvline(ft, color="red", alpha=0.5, linewidth=1)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _plot_plane(truth: Any, track: Sequence[Waypoint], folder: Path, *, title: str,
                window: tuple[float, float], faults: Sequence[dict[str, Any]]) -> Path:
    """Write ``track.png``: the x–y plane over ``window`` (sim s); returns its path."""
    t_all = truth["t_s"]
    keep = (t_all >= window[0]) & (t_all <= window[1])
    eta = truth["eta"][keep]
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot([p.east_m for p in track], [p.north_m for p in track], "o--", color="grey",
            label="waypoints")
    ax.plot(eta[:, 1], eta[:, 0], label="real")
    for fault in faults:
        at = np.searchsorted(t_all, fault["injected_at_s"])
        if at < len(t_all):
            north, east = truth["eta"][at, 0], truth["eta"][at, 1]
            ax.plot(east, north, "x", color="red", markersize=12,
                    label=f"thruster {fault['thruster']} {fault['mode']}")
    ax.set_xlabel("y (east) [m]")
    ax.set_ylabel("x (north) [m]")
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    plane = folder / "track.png"
    fig.savefig(plane, dpi=90)
    plt.close(fig)
    return plane


def plot_estimate(truth: Any, estimate: EstimateTrack, folder: Path, *, title: str,
                  window: tuple[float, float],
                  outages: Sequence[tuple[float, float]] = ()) -> Path:
    """Write ``estimate.png`` (see the module docstring) over ``window`` (sim s, drawn from its
    start); returns its path."""
    keep = (estimate.t_s >= window[0]) & (estimate.t_s <= window[1])
    t_est = estimate.t_s[keep]
    t = t_est - window[0]
    north = np.interp(t_est, truth["t_s"], truth["eta"][:, 0])
    east = np.interp(t_est, truth["t_s"], truth["eta"][:, 1])
    band = 3.0 * estimate.sigma_m[keep]
    error = position_errors(estimate, truth["t_s"], truth["eta"])[keep]
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
    for ax, real, est, label in ((axes[0], north, estimate.north_m[keep], "x (north)"),
                                 (axes[1], east, estimate.east_m[keep], "y (east)")):
        ax.fill_between(t, est - band, est + band, color="tab:orange", alpha=0.25,
                        label="estimate ± 3σ")
        ax.plot(t, est, color="tab:orange", label="estimate")
        ax.plot(t, real, "--", color="tab:blue", label="truth")
        ax.set_ylabel(f"{label} [m]")
    axes[2].plot(t, error, label="|estimate − truth| (horizontal)")
    axes[2].plot(t, band, "--", label="3σ")
    axes[2].set_ylabel("error [m]")
    axes[2].set_yscale("symlog", linthresh=1.0)
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        for start, end in outages:
            ax.axvspan(start - window[0], end - window[0], color="grey", alpha=0.2)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0].set_title(f"{title}\n(grey: DVL outage)" if outages else title)
    fig.tight_layout()
    path = folder / "estimate.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
