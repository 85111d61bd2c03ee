"""The loop's seams as protocols (:class:`typing.Protocol`): what the loop
(:class:`~autopilot.vehicle.Vehicle`) asks of the sensor link, the estimator, the ground-station
links and the loop log (the thrusters' seam is ``hal.thruster_bus.Thrusters``, the clock's
``hal.timing.Clock``). The implementations are passed in (:mod:`autopilot.build`); tests swap
one, never patch a module.

Imports ``autopilot.snapshot`` only; never the loop, the links or ``sim_bridge``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from autopilot.snapshot import VehicleSnapshot


class SensorSource(Protocol):
    """The sensor link as the loop uses it (:class:`autopilot.sensors.SensorReceiver`)."""

    frame_time_s: float | None

    def poll(self) -> list[Any]: ...

    def wait_for_frame(self, timeout_s: float) -> list[Any]: ...

    def close(self) -> None: ...


class NavEstimator(Protocol):
    """The estimator as the loop uses it (:class:`autopilot.estimator.Estimator`)."""

    def process(self, m: Any) -> bool: ...

    def thrust(self, thrusts_n: Sequence[float], driven: bool, p_diag: Sequence[float],
               known_n: Sequence[float]) -> None: ...

    def estimate(self) -> Any: ...


class LinkService(Protocol):
    """The ground-station links as the loop uses them (:class:`autopilot.links.stage.GcsStage`)."""

    def receive(self, now_s: float) -> None: ...

    def service(self, now_s: float) -> None: ...

    def close(self) -> None: ...


class LoopRecorder(Protocol):
    """Where the loop writes one row per iteration (:class:`autopilot.loop_log.LoopLog`)."""

    def record(self, snapshot: VehicleSnapshot) -> None: ...

    def close(self) -> None: ...
