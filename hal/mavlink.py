"""pymavlink, imported once with MAVLink 2 selected: every MAVLink user imports it from here.

pymavlink chooses its wire version from the ``MAVLINK20`` environment variable at import time, so
it must be set before the first ``import pymavlink``; importing ``mavutil`` and the dialect from
this module guarantees it. The dialect is ardupilotmega (ArduSub's). Imports nothing of ours.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

__all__ = ["NETWORK_SCHEMES", "is_network_url", "mavlink2", "mavutil"]

NETWORK_SCHEMES = ("udpin", "udpout", "udp", "udpbcast", "tcpin", "tcp")
"""pymavlink's network URL schemes (``SCHEME:HOST:PORT``)."""


def is_network_url(url: str) -> bool:
    """True if ``url`` names a pymavlink network link; anything else pymavlink would open as a
    serial device or a file, which no link of ours is."""
    scheme, sep, _ = url.partition(":")
    return bool(sep) and scheme.lower() in NETWORK_SCHEMES
