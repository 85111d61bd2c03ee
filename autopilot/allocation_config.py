"""The allocator's parameters: how it meets a demand the thrusters cannot give.

Imports ``autopilot.allocation`` and ``autopilot.params``. ``ALLOC_SAT`` picks
:class:`~autopilot.allocation.Saturation` (1 PRIORITY, the default; 0 SCALE) and
``ALLOC_LVL_X`` … ``ALLOC_LVL_N`` the priority level of each DOF (1 is met first; equal numbers
share a level), by default ``DEFAULT_PRIORITY_LEVELS``: roll and pitch, then heave, then yaw,
then surge and sway, as ArduSub's AP_Motors6DOF fits its outputs. The allocator caches its
decomposition per readiness mask when it is built, so they take effect at the next start (as
ArduPilot's frame parameters do).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from autopilot.allocation import DEFAULT_PRIORITY_LEVELS, Saturation
from autopilot.params import ParamDef, values_for

_DOFS = ("X", "Y", "Z", "K", "M", "N")
_WORDS = ("surge", "sway", "heave", "roll", "pitch", "yaw")

PARAMETERS: tuple[ParamDef, ...] = (
    ParamDef("ALLOC_SAT", 1, 0, 1, "", "Demand beyond the thrusters: 0 scale it along its "
             "direction, 1 meet the DOFs by priority level (at the next start)", integer=True),
    *(ParamDef(f"ALLOC_LVL_{dof}", level, 1, 6, "", f"Priority level of {word} (1 first; at "
               "the next start)", integer=True)
      for dof, word, level in zip(_DOFS, _WORDS, DEFAULT_PRIORITY_LEVELS, strict=True)),
)


@dataclass(frozen=True)
class AllocationConfig:
    """The allocator options the parameters give (``ThrustAllocator.from_vehicle`` keywords)."""

    saturation: Saturation
    priority_levels: tuple[int, ...]

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> AllocationConfig:
        """From parameter values (missing names take their defaults)."""
        v = values_for(PARAMETERS, values)
        return cls(Saturation.PRIORITY if int(v["ALLOC_SAT"]) else Saturation.SCALE,
                   tuple(int(v[f"ALLOC_LVL_{dof}"]) for dof in _DOFS))
