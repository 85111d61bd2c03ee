# Two commands do everything from a fresh clone: `make demo` and `make test`.
# Both create the virtual environment in .venv first if it is missing or setup.cfg changed.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo allocation-demo test lint typecheck bench bench-can bench-sim bench-autopilot \
	bench-mavlink bench-scenario bench-one-process bench-telemetry bench-loop-cost profile-loop \
	campaign reliability clean

$(STAMP): setup.cfg pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	$(PY) -c "import autopilot.priority_kernel"   # numba compiles the kernel into its cache once
	touch $(STAMP)

# The paper's experiment flown end to end: simulator + autopilot + ground station per run,
# nominal / thruster 3 off / thruster 3 failing mid-track, and the BlueROV2 Heavy nominal /
# thruster 1 failing mid-track, side by side (runs/demo/).
demo: $(STAMP)
	$(PY) -m mission demo --out runs/demo

# The paper's allocation example alone (T, its SVD, thrusts with and without thruster 3).
allocation-demo: $(STAMP)
	$(PY) -m autopilot.allocation_demo

# The suite on every core (pytest-xdist; one file's tests stay on one worker, so a module's
# fixture is set up once). TEST_WORKERS=0 runs it in this process. The SocketCAN HIL test's qemu
# guest boots in the background from the session's start (UKWIAL_HIL_EARLY, tests/conftest.py):
# its minutes under emulation, mostly waiting, overlap the rest instead of holding a worker.
TEST_WORKERS ?= auto
test: $(STAMP)
	$(PY) -m ruff check .
	UKWIAL_HIL_EARLY=1 $(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile

# The fault table: every single-thruster fault mode on every thruster of each shipped frame, the
# partial faults on the horizontal ones, every pair of horizontal thrusters, at the frame's limits
# and a lower level (Ukwiał ±75 N, BlueROV2 Heavy ±25 N), and 20 fault-free runs per frame (seeds,
# currents 0-0.5 m/s, both levels); one run per core, some hours on two; stopped, it goes on where
# it stopped (--resume). CAMPAIGN_OPTS adds options (e.g. --base garus-thruster3-fails,
# --levels vehicle, --scheduler ADDR).
CAMPAIGN_OPTS ?=
campaign: $(STAMP)
	$(PY) -m mission campaign --healthy 20 --resume --out runs/campaign $(CAMPAIGN_OPTS)

# The long versions of the reliability runs (fuzz, lossy link, crash safety, soak, partial faults):
# the tests marked `long`, which `make test` leaves out; RELIABILITY.md reports their figures.
reliability: $(STAMP)
	$(PY) -m pytest -m long

lint: $(STAMP)
	$(PY) -m ruff check .
	$(VENV)/bin/lint-imports

# Everything type-checks; the bottom layer (hal) and the vehicle process (autopilot) under
# --strict: every side builds on the first, and the second is what flies.
typecheck: $(STAMP)
	$(PY) -m mypy autopilot hal sim_bridge mission
	$(PY) -m mypy --strict hal autopilot

bench: $(STAMP)
	$(PY) bench/bench_allocation.py

# CAN HAL figures; needs root (creates and removes its own network namespace).
bench-can: $(STAMP)
	$(PY) bench/bench_can.py

# Simulator figures (in-process and lockstep); the two-process part needs root (own netns).
bench-sim: $(STAMP)
	$(PY) bench/bench_sim.py

# Vehicle-process figures (estimator; the loop's stages add theirs) against the 400 Hz budget.
bench-autopilot: $(STAMP)
	$(PY) bench/bench_autopilot.py

# Ground-station figures: MANUAL_CONTROL → RawCommand latency, loop period under busy streams.
bench-mavlink: $(STAMP)
	$(PY) bench/bench_mavlink.py

# Scenario figures: garus-nominal's wall time and simulated/wall factor, campaign runs a minute.
bench-scenario: $(STAMP)
	$(PY) bench/bench_scenario.py

# One process against two, side by side: lockstep speed of the paper's track, garus-nominal end
# to end; DEMO=1 times `mission demo` both ways too (about 10 minutes more).
bench-one-process: $(STAMP)
	$(PY) bench/bench_one_process.py $(if $(DEMO),--demo)

# ESC telemetry gaps at the autopilot (real-time simulator, 400 Hz loop, quiet and loaded): the
# relative and common gaps behind THR_FD_TLM_TO; about a minute, no root (host-local bus).
bench-telemetry: $(STAMP)
	$(PY) bench/bench_telemetry_gaps.py

# The autopilot's CPU share at 400 Hz real time and the lockstep speed, side by side with a
# baseline revision (BASELINE=REV; default the code before issue 27's cuts); a few minutes.
BASELINE ?= d205815
bench-loop-cost: $(STAMP)
	$(PY) bench/bench_loop_cost.py --baseline $(BASELINE)

# Where the loop's time goes: a py-spy profile of the real-time autopilot, by stage (root).
profile-loop: $(STAMP)
	$(PY) bench/profile_loop.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache runs
