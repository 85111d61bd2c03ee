"""What the vehicle told the pilot about its thrusters, read back from its STATUSTEXTs.

Imports the standard library only. The autopilot names each thruster fault in one STATUSTEXT
("Thruster 2 failed: stuck at 41 N"; ``autopilot.health.thruster_monitor`` and
``autopilot.health.effectiveness``); the ground side sees only that text, so this module maps it
back to the simulator's fault modes, to score a run: was the fault named for what it is, and was
any thruster blamed that had nothing wrong with it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

_NAMES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("no telemetry", ("telemetry_lost", "esc_offline")),
    ("ESC offline", ("esc_offline",)),
    ("node silent", ("esc_offline",)),
    ("dead motor", ("dead",)),
    ("not turning", ("dead", "stuck")),
    ("jammed", ("stalled",)),
    ("prop lost or stuck", ("propeller_lost", "stuck")),
    ("propeller lost", ("propeller_lost",)),
    ("stuck at", ("stuck",)),
    ("% of its thrust", ("degraded",)),
)
"""A phrase of the vehicle's text and the fault modes it names (the first phrase found wins)."""

_THRUSTER = re.compile(r"^Thruster (\d+) (failed: |at \d+ % of its thrust)")


def named_modes(text: str | None) -> tuple[str, ...]:
    """The simulator fault modes a thruster STATUSTEXT names (two where the telemetry could not
    tell them apart), () for None or a text that names none."""
    if text is None:
        return ()
    return next((modes for phrase, modes in _NAMES if phrase in text), ())


def blamed_thrusters(texts: Iterable[str], faulty: Iterable[int]) -> list[int]:
    """Thrusters (numbered from 1) a failure or weakness was reported on while none was injected
    on them (``faulty``): the false blame of a run, each once, in order."""
    innocent = set()
    faulty_set = set(faulty)
    blamed = []
    for text in texts:
        match = _THRUSTER.match(text)
        if match is None:
            continue
        number = int(match.group(1))
        if number not in faulty_set and number not in innocent:
            innocent.add(number)
            blamed.append(number)
    return blamed
