"""Flight modes, one module each behind :class:`~autopilot.modes.base.Mode`, numbered as
ArduSub numbers them (``hal.mavlink.ARDUSUB_MODE_NUMBERS``, pymavlink's table with SURFTRAK):
STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4, SURFACE 9, POSHOLD 16, MANUAL 19, SURFTRAK 21.

Imports ``autopilot.control``, ``autopilot.events``, ``autopilot.params``,
``autopilot.rangefinder`` and ``hal``; never the loop or ``sim_bridge``.
"""

from __future__ import annotations

from autopilot.modes.alt_hold import AltHold
from autopilot.modes.auto import Auto
from autopilot.modes.base import Mode
from autopilot.modes.guided import Guided
from autopilot.modes.manual import Manual
from autopilot.modes.mission_runner import ToLocal
from autopilot.modes.poshold import PosHold
from autopilot.modes.stabilize import Stabilize
from autopilot.modes.surface import Surface
from autopilot.modes.surftrak import Surftrak
from autopilot.rangefinder import RangeTracker


def build_modes(to_local: ToLocal, rangefinder: RangeTracker) -> dict[int, Mode]:
    """One instance of every mode, by ArduSub number; AUTO turns items into NED with
    ``to_local``, SURFTRAK follows the seabed from ``rangefinder``."""
    modes: list[Mode] = [Stabilize(), AltHold(), Auto(to_local), Guided(), Surface(), PosHold(),
                         Manual(), Surftrak(rangefinder)]
    return {m.number: m for m in modes}


MODE_NUMBERS = {mode.name: mode.number for mode in (Stabilize, AltHold, Auto, Guided, Surface,
                                                    PosHold, Manual, Surftrak)}
"""The modes this autopilot has: name → ArduSub custom mode number."""
