"""Plot runs' loop logs: ``python -m autopilot.plot_log RUN_DIR... [-o FILE.png]``.

Each RUN_DIR (a run folder of ``--log-dir``, holding ``loop.csv``) gets its ``loop.png``; an
argument that is no such folder (a shell glob such as ``runs/*/`` also matches the demo's
``runs/demo/``) is skipped with a line saying so on stderr. Exit 0 when at least one was drawn,
2 when none was (or ``-o`` was given with more than one folder).

Imports ``autopilot.loop_log``, ``autopilot.thrust_limit`` (the shares), ``hal.frames`` and
matplotlib (Agg backend: no display needed); never ``sim_bridge``. Six panels: the track
(north/east: the estimate from the first position fix, and the position setpoints where one was
held), depth and its setpoint, heading and its setpoint (unwrapped, the setpoint at the wrapped
error from it: ``hal.frames.heading_pair_deg``), thrust per
thruster, the heave τ Z demanded and achieved (a depth lost to saturation shows as the two
parting), and the share of each DOF's demand achieved.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

from autopilot.loop_log import read_loop_log
from autopilot.thrust_limit import dof_shares
from hal.frames import heading_pair_deg

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the backend)

PROG = "python -m autopilot.plot_log"
DOFS = "XYZKMN"
"""The loop log's τ columns, tau_d_X … tau_d_N."""


def plot(folder: str | Path, output: str | Path) -> Path:
    """Draw the loop log of ``folder`` into ``output`` (PNG); returns its path."""
    fig = figure(folder)
    out = Path(output)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def figure(folder: str | Path) -> Any:
    """The loop log of ``folder`` as a matplotlib ``Figure`` of six panels (the module doc);
    the caller closes it. Panel [0, 0] is the track, [1, 0] the heading."""
    log = read_loop_log(folder)
    t = log["t_s"]
    fig, ax = plt.subplots(3, 2, figsize=(12, 11))
    fixed = log["pos_ok"] > 0  # before the first position fix the estimate sits at (0, 0)
    ax[0, 0].plot(np.where(fixed, log["east_m"], np.nan), np.where(fixed, log["north_m"], np.nan),
                  label="estimate")
    held = np.isfinite(log["sp_north_m"]) & np.isfinite(log["sp_east_m"])
    if held.any():
        ax[0, 0].plot(log["sp_east_m"][held], log["sp_north_m"][held], "o", ms=3,
                      label="position setpoint (where held)")
    ax[0, 0].set(xlabel="east (m)", ylabel="north (m)", aspect="equal", title="track")
    ax[0, 0].legend()
    ax[0, 1].plot(t, log["depth_m"], label="depth")
    ax[0, 1].plot(t, log["sp_depth_m"], "--", label="setpoint")
    ax[0, 1].set(xlabel="t (s)", ylabel="depth (m)", title="depth")
    ax[0, 1].invert_yaxis()
    ax[0, 1].legend()
    heading, wanted = heading_pair_deg(log["yaw"], log["sp_yaw"])
    ax[1, 0].plot(t, heading, label="heading")
    ax[1, 0].plot(t, wanted, "--", label="setpoint")
    ax[1, 0].set(xlabel="t (s)", ylabel="deg", title="heading")
    ax[1, 0].legend()
    names = [n for n in log.dtype.names or () if n.startswith("thrust_")]
    for name in names:
        ax[1, 1].plot(t, log[name], label=name.replace("thrust_", "thruster "))
    ax[1, 1].set(xlabel="t (s)", ylabel="N", title="thrust")
    ax[1, 1].legend(fontsize="small")
    ax[2, 0].plot(t, log["tau_d_Z"], label="demanded")
    ax[2, 0].plot(t, log["tau_a_Z"], "--", label="achieved")
    ax[2, 0].set(xlabel="t (s)", ylabel="N", title="heave τ Z")
    ax[2, 0].legend()
    asked = np.column_stack([log[f"tau_d_{dof}"] for dof in DOFS])
    given = np.column_stack([log[f"tau_a_{dof}"] for dof in DOFS])
    shares = np.array([dof_shares(d, a) for d, a in zip(asked, given, strict=True)]).reshape(
        -1, len(DOFS))
    for k, dof in enumerate(DOFS):
        ax[2, 1].plot(t, shares[:, k], label=dof)
    ax[2, 1].set(xlabel="t (s)", ylabel="share", title="share of each DOF's demand achieved")
    ax[2, 1].legend(fontsize="small", ncol=6)
    fig.tight_layout()
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    """Plot each RUN_DIR/loop.csv to RUN_DIR/loop.png (or ``-o`` for a single one); returns
    the exit code (see the module doc)."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__)
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                   help="run folders of --log-dir (each holds loop.csv)")
    p.add_argument("-o", "--output", help="PNG file (one RUN_DIR only; default: RUN_DIR/loop.png)")
    args = p.parse_args(argv)
    if args.output is not None and len(args.run_dirs) > 1:
        print(f"{PROG}: error: -o takes one RUN_DIR, got {len(args.run_dirs)}", file=sys.stderr)
        return 2
    drawn = 0
    for folder in map(Path, args.run_dirs):
        if not (folder / "loop.csv").is_file():
            print(f"{PROG}: skipped {folder}: no loop.csv (not a run folder of --log-dir)",
                  file=sys.stderr)
            continue
        print(plot(folder, args.output or folder / "loop.png"))
        drawn += 1
    if not drawn:
        print(f"{PROG}: error: no run folder among {len(args.run_dirs)} argument(s)",
              file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
