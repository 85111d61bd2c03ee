"""What a protocol handler answers: messages for the link a request came from, or for every link.

Imports nothing of ours. Handlers are pure (a message and the time in, :class:`Outgoing` out); the
ground-station service sends what they return, so their timeouts and pacing are unit tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hal.mavlink import mavlink2

STATUSTEXT_MAX_CHARS = 50


@dataclass(frozen=True)
class Outgoing:
    """One message to send: to ``link`` (the requester's endpoint), or to every link if None."""

    msg: Any
    link: object | None = None


def statustext(severity: int, text: str) -> Any:
    """A STATUSTEXT message (the text cut to the 50 characters one message carries)."""
    return mavlink2.MAVLink_statustext_message(severity, text[:STATUSTEXT_MAX_CHARS].encode())
