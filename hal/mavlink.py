"""pymavlink, imported once with MAVLink 2 selected: every MAVLink user imports it from here.

pymavlink chooses its wire version from the ``MAVLINK20`` environment variable at import time, so
it must be set before the first ``import pymavlink``: ``hal``'s package init sets it (dronecan
imports pymavlink too), so importing ``mavutil`` and the dialect from here gets MAVLink 2. The
dialect is ardupilotmega (ArduSub's). Imports nothing of ours.

:func:`open_connection` is pymavlink's ``mavlink_connection`` with what pymavlink prints while
it connects (a TCP link's "[Errno 111] Connection refused sleeping" at each retry) sent to this
module's logger instead of stdout, which is a process's data channel (the simulator's control
port line, a CLI's answers) and no place for a library's chatter; it also opens the in-memory
links (``memory:NAME``, :mod:`hal.mavlink_memory`) of a simulator and an autopilot in one process.
"""

from __future__ import annotations

import contextlib
import logging
from typing import Any, Protocol

from pymavlink import mavutil  # MAVLink 2: hal/__init__.py set MAVLINK20 before this import
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = ["ARDUSUB_MODE_NAMES", "ARDUSUB_MODE_NUMBERS", "NETWORK_SCHEMES", "MavlinkMessage",
           "is_network_url", "mavlink2", "mavutil", "open_connection"]

_log = logging.getLogger(__name__)

ARDUSUB_MODE_NAMES: dict[int, str] = {**mavutil.mode_mapping_sub, 21: "SURFTRAK"}
"""ArduSub's custom mode numbers → names, the one table both sides read: pymavlink's
``mode_mapping_sub`` (what MAVProxy and scripts resolve names with) and SURFTRAK (ArduSub 4.5),
which it lacks."""

ARDUSUB_MODE_NUMBERS: dict[str, int] = {name: number for number, name
                                        in ARDUSUB_MODE_NAMES.items()}
"""ArduSub's mode names → custom mode numbers (:data:`ARDUSUB_MODE_NAMES` turned round)."""

NETWORK_SCHEMES = ("udpin", "udpout", "udp", "udpbcast", "tcpin", "tcp")
"""pymavlink's network URL schemes (``SCHEME:HOST:PORT``)."""


class MavlinkMessage(Protocol):
    """A pymavlink message where a typed boundary hands one over (pymavlink ships no types):
    its name and id; its fields are the message's own."""

    def get_type(self) -> str: ...

    def get_msgId(self) -> int: ...  # pymavlink's name


def is_network_url(url: str) -> bool:
    """True if ``url`` names a pymavlink network link; anything else pymavlink would open as a
    serial device or a file, which no link of ours is."""
    scheme, sep, _ = url.partition(":")
    return bool(sep) and scheme.lower() in NETWORK_SCHEMES


class _LogLines:
    """A text stream whose lines go to the logger as warnings, naming the link."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._partial = ""

    def write(self, text: str) -> int:
        lines = (self._partial + text).split("\n")
        self._partial = lines.pop()
        for line in lines:
            if line.strip():
                _log.warning("MAVLink link %s: %s", self.url, line.strip())
        return len(text)

    def flush(self) -> None:
        if self._partial.strip():
            _log.warning("MAVLink link %s: %s", self.url, self._partial.strip())
        self._partial = ""


def open_connection(url: str, **kwargs: Any) -> Any:
    """``mavutil.mavlink_connection(url, **kwargs)``, its prints logged (see the module doc).

    Raises what pymavlink raises (``OSError`` for a TCP link nobody accepts, once its retries
    are spent); the caller says what it means. ``memory:NAME`` is an in-memory link
    (:class:`hal.mavlink_memory.MemoryLink`; ``dialect`` is always ardupilotmega there).
    """
    from hal.mavlink_memory import MemoryLink, is_memory_url  # it imports this module
    if is_memory_url(url):
        return MemoryLink(url.partition(":")[2].strip(), **kwargs)
    lines = _LogLines(url)
    try:
        with contextlib.redirect_stdout(lines):
            return mavutil.mavlink_connection(url, **kwargs)
    finally:
        lines.flush()
