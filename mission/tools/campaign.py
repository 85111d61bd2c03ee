"""Fault campaigns: many scenario runs (faults × thrusters × seeds × thrust limits) and their table.

Imports ``mission`` only (and ``dask.distributed`` when given a scheduler). Each run is
independent and writes a self-contained folder, so a campaign scales out unchanged: runs go to a
local process pool (one worker per core) by default, or to a Dask cluster with ``scheduler``
(``tcp://HOST:8786``; ``dask.distributed``, the ``cluster`` extra), and folders from many
machines merge by copying. Each run's simulator and autopilot run in its worker's process by
default (:mod:`mission.tools.one_process`: no process start-up, no sockets between them);
``one_process=False`` starts them as two processes, as ``python -m mission run`` does.

The full campaign: every fault mode on every single thruster, the partial faults (``degraded`` of
0.7, 0.5 and 0.2: ``PARTIAL_FAULTS``) on every horizontal thruster, every pair of horizontal
thrusters dead, on each thrust-limit level (the vehicle's and a lower one, ``LOWER_LIMIT_N``:
±75 N for Ukwiał, ±25 N for the BlueROV2 Heavy, unless ``levels`` says otherwise), for each seed,
on a base scenario (the command line runs that of each shipped frame,
``mission.tools.scenario.CAMPAIGN_BASES``; runs are named ``FRAME-LEVEL-FAULTS-sSEED``); and,
asked for,
fault-free runs over seeds, currents and levels, which must raise no report. ``quick``: two fault
modes and a partial fault on thruster 3 and a pair, one seed, a short timeout — for a test or a
first look.
"""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from hal.atomic_file import write_atomically
from hal.vehicle import load_vehicle
from mission.tools.compare import fault_table, markdown_table
from mission.tools.runner import RunError, RunOptions, run_scenario
from mission.tools.scenario import CAMPAIGN_MODES, FAULT_MODES, RunScenario, load_scenario

LOWER_LIMIT_N = {"ukwial": 75.0, "bluerov2_heavy": 25.0}
"""Per frame, the thrust limit (N, both ways) a campaign also runs at: Ukwiał's level that
matches the paper's stated speeds, about half of the BlueROV2 Heavy's T200s."""


@dataclass(frozen=True)
class CampaignRun:
    """One run of a campaign: a base scenario, its thrust limit, faults and seed, and the sea
    current's speed (m/s, the base's direction) where it is not the base's."""

    name: str
    base: str
    thrust_limit_n: float | None
    faults: tuple[tuple[int, str], ...]
    seed: int
    timeout_s: float | None = None
    current_m_s: float | None = None

    def scenario(self) -> RunScenario:
        """The run's scenario: the base one with this run's limit, faults (at t = 0 … the base's
        fault time) and seed; a partial fault's run turns the effectiveness estimate on."""
        base = load_scenario(self.base)
        simulator = dict(base.simulator)
        at = float(base.faults()[0]["at_s"]) if base.faults() else 0.0
        simulator["fault"] = [{"thruster": n, **_mode(mode), "at_s": at}
                              for n, mode in self.faults]
        if self.current_m_s is not None:
            simulator["current"] = [{**c, "speed_m_s": self.current_m_s}
                                    for c in simulator.get("current", [])]
        partial = any(mode.startswith("degraded") for _, mode in self.faults)
        params = base.params | ({"THR_EFF_ENABLE": 1.0} if partial else {})  # even if base is 0
        return replace(base, name=self.name, seed=self.seed, thrust_limit_n=self.thrust_limit_n,
                       simulator=simulator, params=params,
                       timeout_s=self.timeout_s if self.timeout_s else base.timeout_s)


def _mode(text: str) -> dict[str, Any]:
    mode, _, factor = text.partition("=")
    return {"mode": mode, **({"factor": float(factor)} if factor else {})}


HEALTHY_CURRENTS_M_S = (0.0, 0.25, 0.5)
"""The sea currents the fault-free runs take in turn (m/s, the base scenario's direction)."""


def campaign_runs(*, quick: bool, seeds: Sequence[int] = (1,),
                  base: str = "garus-thruster3-fails",
                  modes: Sequence[str] = CAMPAIGN_MODES,
                  levels: Sequence[float | None] | None = None,
                  healthy: int = 0) -> list[CampaignRun]:
    """Every run of the campaign (see the module doc); ``modes`` limits the single-thruster
    faults to those modes (the pairs are always both dead; the partial faults beyond
    ``FAULT_MODES`` run on the horizontal thrusters only); ``levels`` the thrust limits (N per
    thruster, None: the vehicle's; default the vehicle's and ``LOWER_LIMIT_N``); ``healthy``
    adds that many fault-free runs, seeds 1, 2, …, the levels and the currents of
    :data:`HEALTHY_CURRENTS_M_S` taken in turn (no thruster may be reported in them)."""
    unknown = sorted(set(modes) - set(CAMPAIGN_MODES))
    if unknown:
        raise ValueError(f"unknown fault mode(s) {', '.join(unknown)}; the simulator's: "
                         f"{', '.join(CAMPAIGN_MODES)}")
    vehicle = load_vehicle(load_scenario(base).vehicle)
    horizontal = [i + 1 for i, t in enumerate(vehicle.thrusters) if abs(t.direction[2]) < 0.5]
    vertical = [i + 1 for i, t in enumerate(vehicle.thrusters) if abs(t.direction[2]) >= 0.5]
    if levels is None:
        levels = [None, LOWER_LIMIT_N[vehicle.name]]
    if quick:
        faults: list[tuple[tuple[int, str], ...]] = [((3, "dead"),), ((3, "stalled"),),
                                                      ((3, "degraded=0.5"),),
                                                      ((1, "dead"), (3, "dead"))]
        seeds = seeds[:1]
    else:
        faults = [((n, mode),) for n in horizontal + vertical for mode in modes
                  if mode in FAULT_MODES or n in horizontal]
        faults += [((a, "dead"), (b, "dead")) for a, b in itertools.combinations(horizontal, 2)]
    runs = []
    for limit, fault, seed in itertools.product(levels, faults, seeds):
        label = "+".join(f"{n}{mode.replace('=', '')}" for n, mode in fault)
        level = "vehicle" if limit is None else f"{limit:g}n"
        runs.append(CampaignRun(f"{vehicle.name}-{level}-{label}-s{seed}", base, limit, fault,
                                seed, 120.0 if quick else None))
    for k in range(healthy):
        limit = levels[k % len(levels)]
        current = HEALTHY_CURRENTS_M_S[k % len(HEALTHY_CURRENTS_M_S)]
        level = "vehicle" if limit is None else f"{limit:g}n"
        runs.append(CampaignRun(f"{vehicle.name}-{level}-healthy-c{current:g}-s{k + 1}", base,
                                limit, (), k + 1, 120.0 if quick else None, current))
    return runs


def run_one(scenario: RunScenario, out_dir: str, resume: bool = False,
            one_process: bool = True) -> dict[str, Any]:
    """Run one scenario into ``out_dir/scenario.name`` (what a worker executes); a run that
    cannot be made is a result with ``failure`` set, never an exception. With ``resume``, a
    folder that already holds a finished run's ``results.json`` is taken as it is (a campaign
    stopped part way goes on where it stopped). ``one_process``: the simulator and the
    autopilot in the worker's process (:mod:`mission.tools.one_process`), else two processes."""
    folder = Path(out_dir) / scenario.name
    finished = folder / "results.json"
    try:
        result = (json.loads(finished.read_text(encoding="utf-8"))
                  if resume and finished.is_file() else
                  run_scenario(scenario, RunOptions(out_dir=folder, progress=False,
                                                    one_process=one_process)))
    except (RunError, OSError, ValueError) as exc:
        result = {"scenario": scenario.name, "mission_complete": False, "failure": str(exc)}
    result["faults_injected"] = [f"{f['thruster']}:{f['mode']}" for f in scenario.faults()]
    return result


def run_many(scenarios: Sequence[RunScenario], out_dir: Path, *, scheduler: str | None = None,
             workers: int | None = None, table_name: str = "campaign",
             progress: Callable[[int, int], None] | None = None,
             resume: bool = False, one_process: bool = True) -> list[dict[str, Any]]:
    """Run every scenario (a local process pool, or the Dask cluster at ``scheduler``); write
    ``TABLE.json`` and ``TABLE.md`` in ``out_dir``; returns the results in the given order.
    ``resume``: keep the runs already finished in ``out_dir``; ``one_process``: each run's
    simulator and autopilot in its worker's process (:func:`run_one`). A one-process run holds
    one core (Python's GIL): give Dask workers one thread each (``dask worker --nthreads 1``)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = list(scenarios)
    done: dict[str, dict[str, Any]] = {}

    def collect(results: Iterable[dict[str, Any]]) -> None:
        for result in results:
            done[result["scenario"]] = result
            if progress is not None:
                progress(len(done), len(runs))

    if scheduler is not None:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
        with Client(scheduler) as client:
            futures = client.map(run_one, runs, out_dir=str(out_dir), resume=resume,
                                 one_process=one_process, pure=False)
            collect(f.result() for f in dask_completed(futures))
    else:
        with ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
            pending: list[Future[dict[str, Any]]] = [
                pool.submit(run_one, r, str(out_dir), resume, one_process) for r in runs]
            collect(f.result() for f in as_completed(pending))
    results = [done[r.name] for r in runs]
    write_atomically(out_dir / f"{table_name}.json",
                     (json.dumps(results, indent=2, sort_keys=True) + "\n").encode("utf-8"))
    write_atomically(out_dir / f"{table_name}.md",
                     (markdown_table(results) + "\n\n" + fault_table(results) + "\n")
                     .encode("utf-8"))
    return results
