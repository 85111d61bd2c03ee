"""The merge of the thruster monitor's verdicts and the effectiveness fit into one state per
thruster (``autopilot.health.state``), and from it into the allocator's mask.

Imports ``autopilot.allocation``, ``autopilot.events`` and ``autopilot.health``; never the loop
or ``sim_bridge``. Each step (:meth:`ThrusterHealth.update`): the monitor on the ESC telemetry
and the thrusts sent, the effectiveness fit on the motion, each thruster's state from both; a
failed thruster leaves the readiness mask now, so the next τ is allocated without it (a stuck
one's known force taken off τ first), and a degraded one is allocated with its effectiveness
(P = diag(e)). What the pilot must hear goes to the event queue: a thruster failed or back, a
telemetry gap on every ESC at once (said once, changing nothing), roll or pitch left to the
hull's righting moment.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

from autopilot.allocation import ThrustAllocator
from autopilot.events import EventQueue, Severity
from autopilot.health.effectiveness import EffectivenessEstimator, EffectivenessReport
from autopilot.health.state import HEALTHY, Condition, ThrusterState, with_effectiveness


class Monitor(Protocol):
    """The thruster monitor as the merge uses it (:class:`autopilot.health.thruster_monitor`)."""

    def update(self, now_s: float, thrusts_n: Sequence[float], *, armed: bool,
               statuses: Sequence[Any], node_statuses: Sequence[Any]) -> Any: ...

    def disarmed(self, now_s: float) -> None: ...

    def detected_failures(self) -> tuple[str | None, ...]: ...

    @property
    def telemetry_lost(self) -> bool: ...


class ThrusterHealth:
    """Each thruster's state, the known forces and the mask, as of the latest :meth:`update`.

    ``states``: each thruster's :class:`ThrusterState`; ``known_n``: the force (N, along the
    thruster) of each failed thruster that still pushes (a stuck one), 0 for the others;
    ``ready``: the allocator's readiness mask; ``p_diag``: the diagonal of P in use (readiness
    × effectiveness level); ``report``: the effectiveness fit's latest report.
    """

    def __init__(self, monitor: Monitor, effectiveness: EffectivenessEstimator,
                 allocator: ThrustAllocator, events: EventQueue,
                 velocity_measured: Callable[[], bool] = lambda: True) -> None:
        self.monitor = monitor
        self.velocity_measured = velocity_measured
        """Whether the navigation filter's velocity is measured now (the DVL fused lately,
        ``autopilot.aiding``): without it the model-aided filter's velocity is its own vehicle
        model's prediction from the same thrusts, and the fit would learn its e's from the
        model they are tested against, so it holds."""
        self.effectiveness = effectiveness
        self.allocator = allocator
        self.events = events
        count = allocator.thruster_count
        self.states: tuple[ThrusterState, ...] = (HEALTHY,) * count
        self.known_n: tuple[float, ...] = (0.0,) * count
        self.ready = tuple(bool(r) for r in allocator.readiness)
        self.p_diag: tuple[float, ...] = tuple(allocator.P.tolist())
        self.report: EffectivenessReport = effectiveness.report

    def update(self, now_s: float, sent_n: Sequence[float], *, driven: bool, armed: bool,
               estimate: Any, previous_n: Sequence[float], statuses: Sequence[Any],
               node_statuses: Sequence[Any]) -> bool:
        """One step: ``sent_n`` the thrusts (N) of the RawCommand the ESCs follow now and
        ``driven`` whether they were driven; ``previous_n`` the thrusts (N) behind the motion
        ``estimate`` shows (the fit's input, zero while disarmed). True when the mask or P
        changed (the allocator's reach is then new)."""
        report = self.monitor.update(now_s, sent_n, armed=driven, statuses=statuses,
                                     node_statuses=node_statuses)
        for ev in report.events:
            severity = (Severity.INFO if not ev.failed else
                        Severity.WARNING if ev.thruster is None else Severity.CRITICAL)
            self.events.post(ev.time_s, severity, ev.text)
            if ev.failed and ev.thruster is not None:
                self.effectiveness.forget_recent(now_s)
        doubt = any(report.suspect) or any(
            s.condition is Condition.FAILED_UNKNOWN_FORCE for s in report.states)
        weak = self.effectiveness.update(now_s, estimate, previous_n if armed
                                         else (0.0,) * len(previous_n), self.ready,
                                         known_n=self.known_n,
                                         hold=doubt or not self.velocity_measured())
        self.report = weak
        for eff_event in weak.events:
            self.events.post(eff_event.time_s,
                             Severity.CRITICAL if eff_event.failed else Severity.WARNING,
                             eff_event.text)
        self.states = tuple(with_effectiveness(state, fit_ready, e) for state, fit_ready, e
                            in zip(report.states, weak.ready, weak.allocate, strict=True))
        self.known_n = tuple(s.force_n for s in self.states)
        ready = tuple(s.ready for s in self.states)
        changed = ready != self.ready
        if changed:
            self._set_readiness(now_s, ready)
        if self.allocator.set_effectiveness(weak.allocate):
            changed = True
        if changed:
            self.p_diag = tuple(self.allocator.P.tolist())
        return changed

    def refusal(self) -> str | None:
        """Why arming must wait on the thrusters (one the monitor found failed, no ESC
        telemetry), or None."""
        reason = next((text for text in self.monitor.detected_failures() if text), None)
        if reason is None and self.monitor.telemetry_lost:
            reason = "no ESC telemetry"
        return reason

    def disarmed(self, now_s: float) -> None:
        """The vehicle disarmed at ``now_s`` (s): the monitor and the fit stop judging."""
        self.monitor.disarmed(now_s)
        self.effectiveness.disarmed()

    def _set_readiness(self, now_s: float, ready: tuple[bool, ...]) -> None:
        before = self.allocator.hull_held_dofs
        self.allocator.set_readiness(list(ready))
        self.ready = ready
        after = self.allocator.hull_held_dofs
        if after and after != before:     # roll or pitch left to the hull's righting moment
            self.events.post(now_s, Severity.WARNING, f"Lost DOF {' '.join(after)}: the hull "
                             "holds it")
        elif before and not after:
            self.events.post(now_s, Severity.INFO, f"DOF {' '.join(before)} on the thrusters "
                             "again")
