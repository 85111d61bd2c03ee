"""The MAVLink parameter protocol (PARAM_REQUEST_LIST / _READ / SET → PARAM_VALUE) on the registry.

Imports ``autopilot.params`` and ``autopilot.links`` only; pure, no sockets: :meth:`handle` takes a
message and the link it came from, :meth:`tick` paces a list download, both return
:class:`~autopilot.links.outgoing.Outgoing` messages.

As ArduPilot does it:

- the list goes out paced (``rate_hz`` messages per second per requesting link), every entry
  with its ``param_index`` and ``param_count``, sorted by name;
- READ by name (``param_index`` −1) or by index;
- SET of a known name with a value the definition accepts stores it and sends the new
  PARAM_VALUE to every link; a refused value (out of range, not an integer, not finite) answers
  the requester with the unchanged value and a STATUSTEXT saying why; an unknown name gets a
  STATUSTEXT and nothing else (the MAVLink protocol sends no PARAM_VALUE for it);
- integers go out as MAV_PARAM_TYPE_INT32 with the value in the float field (ArduPilot's "C cast"
  encoding, which AUTOPILOT_VERSION advertises as MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from autopilot.links.outgoing import Outgoing, statustext
from autopilot.params import ParamError, ParamRegistry
from hal.mavlink import mavlink2
from hal.timing import Periodic

DEFAULT_LIST_RATE_HZ = 400.0
"""PARAM_VALUE messages per second while a list download runs (ArduPilot paces by bandwidth)."""


class ParamProtocol:
    """Serves ``registry`` over MAVLink; see the module doc for the behaviour."""

    def __init__(self, registry: ParamRegistry, *, rate_hz: float = DEFAULT_LIST_RATE_HZ) -> None:
        self.registry = registry
        self._pacer = Periodic(rate_hz)
        self._pending: dict[object, deque[int]] = {}
        self.refused = 0

    def value_message(self, name: str) -> Any:
        """PARAM_VALUE of ``name`` with its index and the count."""
        definition = self.registry.definition(name)
        kind = (mavlink2.MAV_PARAM_TYPE_INT32 if definition.integer
                else mavlink2.MAV_PARAM_TYPE_REAL32)
        return mavlink2.MAVLink_param_value_message(
            name.encode(), float(self.registry[name]), kind, len(self.registry),
            self.registry.index(name))

    def handle(self, msg: Any, link: object) -> list[Outgoing]:
        """Answer one PARAM_* message from ``link`` (other messages: nothing)."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            self._pending[link] = deque(range(len(self.registry)))
            return []
        if kind == "PARAM_REQUEST_READ":
            return self._read(msg, link)
        if kind == "PARAM_SET":
            return self._set(msg, link)
        return []

    def _read(self, msg: Any, link: object) -> list[Outgoing]:
        names = self.registry.names()
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                return [Outgoing(statustext(mavlink2.MAV_SEVERITY_WARNING,
                                            f"No parameter index {msg.param_index}"), link)]
            return [Outgoing(self.value_message(names[msg.param_index]), link)]
        name = _name(msg.param_id)
        if name not in self.registry:
            return [Outgoing(statustext(mavlink2.MAV_SEVERITY_WARNING,
                                        f"Unknown parameter {name}"), link)]
        return [Outgoing(self.value_message(name), link)]

    def _set(self, msg: Any, link: object) -> list[Outgoing]:
        name = _name(msg.param_id)
        if name not in self.registry:
            self.refused += 1
            return [Outgoing(statustext(mavlink2.MAV_SEVERITY_WARNING,
                                        f"Unknown parameter {name}"), link)]
        value = float(msg.param_value)
        if math.isfinite(value) and value == int(value):
            value = int(value)
        try:
            self.registry.set(name, value)
        except (ParamError, OSError) as exc:
            self.refused += 1
            reason = str(exc).removeprefix(f"{name}: ")
            return [Outgoing(self.value_message(name), link),
                    Outgoing(statustext(mavlink2.MAV_SEVERITY_WARNING,
                                        f"{name} refused: {reason}"), link)]
        return [Outgoing(self.value_message(name))]

    def tick(self, now_s: float) -> list[Outgoing]:
        """The list entries due now (at most one per requesting link per pacing period)."""
        if not self._pending or not self._pacer.due(now_s):
            return []
        names = self.registry.names()
        out: list[Outgoing] = []
        for link, queue in list(self._pending.items()):
            out.append(Outgoing(self.value_message(names[queue.popleft()]), link))
            if not queue:
                del self._pending[link]
        return out

    @property
    def listing(self) -> bool:
        """True while a list download is going out."""
        return bool(self._pending)


def _name(param_id: Any) -> str:
    """The name a PARAM_* message carries (pymavlink gives str or bytes, NUL-padded)."""
    text = param_id.decode("ascii", "replace") if isinstance(param_id, bytes) else str(param_id)
    return text.split("\x00", 1)[0].strip()
