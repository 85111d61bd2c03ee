"""The paper's allocation example on a frame: τ → f healthy and with one thruster failed.

Run with ``python -m autopilot.allocation_demo`` (``make demo``). Prints the configuration
matrix T of each block (for Ukwiał the paper's Appendix A), its singular values, and the thrusts
for a few demands with all thrusters ready and with one thruster off, naming the equation that
applies to each block (eq. 4.6 with all ready; eq. 4.10 when as many remain as the block has
DOFs, as for Ukwiał's thruster 3; the minimum-norm form of eq. 4.8 when more remain, as on
BlueROV2 Heavy). The demands are shares of what the frame can produce along each DOF, so they
mean the same on any frame; the last one is beyond the limits.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import numpy.typing as npt

from autopilot.allocation import ThrustAllocator
from hal.cli import usage_error
from hal.vehicle import DOF_NAMES, VehicleDescriptionError, load_vehicle

DEMANDS: tuple[tuple[str, dict[str, float]], ...] = (
    ("surge 40 %", {"X": 0.4}),
    ("crab: X 30 %, Y 40 %, N 20 %", {"X": 0.3, "Y": 0.4, "N": 0.2}),
    ("dive 30 % with yaw 40 %", {"Z": 0.3, "N": 0.4}),
    ("X 95 %, Y 60 % (beyond the limits)", {"X": 0.95, "Y": 0.6}),
)
"""Each demand as shares of the frame's largest attainable force or moment along each DOF."""

_PROBE = 1e9
"""A demand (N, N·m) far beyond any thruster, scaled back by the allocator to the frame's reach."""


def axis_capacity(allocator: ThrustAllocator) -> npt.NDArray[np.float64]:
    """The largest force/moment (N, N·m) the frame produces along each DOF alone, healthy."""
    capacity = np.zeros(6)
    for i in range(6):
        probe = np.zeros(6)
        probe[i] = _PROBE
        result = allocator.allocate(probe)
        capacity[i] = result.tau_achieved[i] if result.scale > 0 else 0.0
    return capacity


def demand(shares: dict[str, float], capacity: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """τ (N, N·m) for shares of the per-DOF capacity."""
    tau = np.zeros(6)
    for name, share in shares.items():
        tau[DOF_NAMES.index(name)] = share * capacity[DOF_NAMES.index(name)]
    return tau


def _row(values: npt.NDArray[np.float64], digits: int = 2) -> str:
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
        print("   singular values: " + ", ".join(f"{s:.3f}" for s in block.singular_values))
    capacity = axis_capacity(allocator)
    print("\nlargest along each DOF alone: "
          + ", ".join(f"{n} {c:.1f}" for n, c in zip(DOF_NAMES, capacity, strict=True))
          + "  (N, N·m)")
    ready = np.ones(len(vehicle.thrusters), dtype=bool)
    failed = ready.copy()
    failed[args.failed - 1] = False
    for label, mask in (("all thrusters ready", ready), (f"thruster {args.failed} failed", failed)):
        allocator.set_readiness(mask)
        print(f"\n== {label}")
        for block, form in zip(allocator.blocks, allocator.forms, strict=True):
            print(f"   [{', '.join(DOF_NAMES[i] for i in block.dofs)}]: {form.value}")
        print(f"{'':38}{names}   met  scale  achieved [X Y Z K M N]")
        for text, shares in DEMANDS:
            result = allocator.allocate(demand(shares, capacity))
            achieved = " ".join(f"{v:.1f}" for v in result.tau_achieved)
            print(f"{text:38}{_row(result.thrust_n)}   {'yes' if result.attainable else 'no ':3}"
                  f"  {result.scale:5.3f}  [{achieved}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
