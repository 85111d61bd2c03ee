"""The paper's allocation example on the Ukwiał frame: τ → f healthy and with thruster 3 failed.

Run with ``python -m autopilot.allocation_demo`` (``make demo``). Prints the configuration
matrix T (paper, Appendix A), its singular values, and the thrusts for a few demands with all
thrusters ready (eq. 4.6) and with thruster 3 off (eq. 4.10), including one beyond the limits.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from autopilot.allocation import ThrustAllocator
from hal.cli import usage_error
from hal.vehicle import DOF_NAMES, VehicleDescriptionError, load_vehicle

DEMANDS = (
    ("surge 400 N", (400.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
    ("crab: X 300 N, Y 200 N, N 50 N·m", (300.0, 200.0, 0.0, 0.0, 0.0, 50.0)),
    ("dive 100 N with yaw 80 N·m", (0.0, 0.0, 100.0, 0.0, 0.0, 80.0)),
    ("X 1600 N, Y 500 N (near the limits)", (1600.0, 500.0, 0.0, 0.0, 0.0, 0.0)),
)


def _row(values: np.ndarray, digits: int = 2) -> str:
    return " ".join(f"{v:9.{digits}f}" for v in values)


def main(argv: list[str] | None = None) -> int:
    """Print the allocation example for a frame (default ``ukwial``) and a failed thruster."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--vehicle", default="ukwial", help="frame name or description file")
    parser.add_argument("--failed", type=int, default=3,
                        help="thruster number (1-based, as the paper counts) to fail")
    args = parser.parse_args(argv)
    try:
        vehicle = load_vehicle(args.vehicle)
    except VehicleDescriptionError as exc:  # a folder, a missing file, an unknown name
        return usage_error(parser.prog, f"argument --vehicle: {exc}")
    if not 1 <= args.failed <= len(vehicle.thrusters):
        parser.error(f"--failed must be 1..{len(vehicle.thrusters)}")
    allocator = ThrustAllocator.from_vehicle(vehicle)
    names = " ".join(f"{t.name:>9}" for t in vehicle.thrusters)
    print(f"vehicle {vehicle.name}: {vehicle.summary}")
    for block in allocator.blocks:
        dofs = ", ".join(DOF_NAMES[i] for i in block.dofs)
        thrusters = ", ".join(vehicle.thrusters[i].name for i in block.thrusters)
        print(f"\nblock [{dofs}] over [{thrusters}]:  T =")
        for row in np.round(block.T, 3):
            print("   " + _row(row, 3))
        sigma = np.linalg.svd(block.T, compute_uv=False)
        print("   singular values: " + ", ".join(f"{s:.3f}" for s in sigma))
    ready = np.ones(len(vehicle.thrusters), dtype=bool)
    failed = ready.copy()
    failed[args.failed - 1] = False
    for label, mask in (("all thrusters ready (eq. 4.6)", ready),
                        (f"thruster {args.failed} failed (eq. 4.10)", failed)):
        allocator.set_readiness(mask)
        print(f"\n== {label}")
        print(f"{'':38}{names}   met  scale  achieved [X Y Z K M N]")
        for text, tau in DEMANDS:
            result = allocator.allocate(np.array(tau))
            achieved = " ".join(f"{v:.1f}" for v in result.tau_achieved)
            print(f"{text:38}{_row(result.thrust_n)}   {'yes' if result.attainable else 'no ':3}"
                  f"  {result.scale:5.3f}  [{achieved}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
