"""The loop's ground-station stage, and the one place that builds it from the command line.

Imports ``hal``, ``mission`` and ``autopilot.links``, and the loop's types for
:func:`build_links`' wiring. :class:`GcsStage` is what :class:`autopilot.vehicle.Vehicle` calls
each iteration: :meth:`GcsStage.receive` (every endpoint read and answered) at the step's start
and again before the step's snapshot is published, then :meth:`GcsStage.service`:
MISSION_ITEM_REACHED for every item the mission run reached, and what is due, built from the
snapshot. :func:`build_links` opens the endpoints (default: DESIGN's ``udpout:127.0.0.1:14550`` and
``tcpin:127.0.0.1:5760``), the tlog in the run's log folder, the persistent mission store and
signing key in the state folder, and the mission protocol, whose completed uploads go to the
vehicle (and a stored mission is loaded at start, so it survives a restart).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from autopilot.links.endpoint import GcsEndpoint
from autopilot.links.gcs import DEFAULT_GCS_URLS, GroundStations
from autopilot.links.signing import SigningKeyStore
from autopilot.links.tlog import Tlog
from autopilot.links.vehicle_face import VehicleFace
from hal.mavlink import mavlink2
from hal.timing import Clock
from mission.geodesy import GeodeticOrigin
from mission.items import Mission
from mission.protocol import MissionProtocol
from mission.store import MissionStore

if TYPE_CHECKING:
    from autopilot.vehicle import Vehicle
    from autopilot.vehicle_commands import Commander

MISSION_FILE = "mission.json"
SIGNING_KEY_FILE = "signing.key"


class GcsStage:
    """The links stage of the loop (see the module doc)."""

    def __init__(self, stations: GroundStations, face: VehicleFace,
                 tlog: Tlog | None = None) -> None:
        self.stations = stations
        self.face = face
        self.tlog = tlog

    def receive(self, now_s: float) -> None:
        """Read and answer every endpoint (before the loop's mode and control stages)."""
        self.stations.receive(now_s)

    def service(self, now_s: float) -> None:
        """Announce reached items, then send what is due (the loop read every endpoint with
        :meth:`receive` just before it published the step's snapshot)."""
        for seq in self.face.newly_reached():
            self.stations.broadcast(mavlink2.MAVLink_mission_item_reached_message(seq))
        self.stations.send_due(now_s, self.face.status)

    def close(self) -> None:
        """Close the endpoints and the tlog."""
        self.stations.close()
        if self.tlog is not None:
            self.tlog.close()


def _mission_to_vehicle(commands: Commander) -> Callable[[Mission], object]:
    """What the mission protocol calls with a mission it stored: the protocol checked each
    item as it came and the fence with :meth:`Commander.fence_refusal` before storing it, so
    the vehicle takes it as it is (a cleared one: AUTO has none)."""
    def take(mission: Mission) -> object:
        if not mission.flyable:
            commands.auto.load(None)
            return None
        return commands.take_mission(mission)
    return take


def build_links(vehicle: Vehicle, urls: Sequence[str], clock: Clock, *, origin: GeodeticOrigin,
                state_dir: Path, log_dir: Path | None,
                unix_time_s: Callable[[], float]) -> GcsStage:
    """The ground-station stage of ``vehicle`` on ``urls`` (none given: the defaults).

    ``state_dir`` keeps the mission and the signing key across restarts; ``log_dir`` (None: no
    tlog) gets the run's tlog; ``unix_time_s`` is calendar time for the tlog and signing.
    Raises :class:`autopilot.links.transport.LinkUrlError` for a URL that cannot be opened and
    ``mission.store.MissionStoreError`` for a corrupt stored mission.
    """
    params = vehicle.params
    system_id = int(params.get("SYSID_THISMAV", 1))
    tlog = Tlog(log_dir, unix_time_s) if log_dir is not None else None
    endpoints: list[GcsEndpoint] = []
    try:
        for url in urls or DEFAULT_GCS_URLS:
            endpoints.append(GcsEndpoint(url, clock, system_id=system_id, tlog=tlog))
    except Exception:
        for endpoint in endpoints:
            endpoint.close()
        raise
    commands = vehicle.commands
    face = VehicleFace(lambda: vehicle.snapshot, commands, vehicle.stop, origin, clock)
    missions = MissionProtocol(MissionStore(state_dir / MISSION_FILE), system_id=system_id,
                               on_mission=_mission_to_vehicle(commands),
                               set_current=commands.auto.set_current, current_seq=face.current_seq,
                               home=face.home_item, check=commands.fence_refusal)
    if missions.mission.flyable:
        commands.load_mission(missions.mission)
    stations = GroundStations(endpoints, commands, face, params, vehicle.events,
                              missions=missions,
                              signing_store=SigningKeyStore(state_dir / SIGNING_KEY_FILE),
                              unix_time_s=unix_time_s)
    return GcsStage(stations, face, tlog)
