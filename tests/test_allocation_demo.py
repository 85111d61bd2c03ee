"""The allocation demo (``make demo``) as a user runs it: a real subprocess per frame."""

import subprocess
import sys


def run_demo(*args: str) -> str:
    done = subprocess.run([sys.executable, "-m", "autopilot.allocation_demo", *args],
                          capture_output=True, text=True, timeout=120, check=True)
    return done.stdout


def test_ukwial_demo_names_eq_4_10_for_the_papers_failure():
    out = run_demo()
    healthy, failed = out.split("== thruster 3 failed")
    assert "[X, Y, N]: eq. 4.6" in healthy
    assert "[X, Y, N]: eq. 4.10" in failed and "[Z, M]: eq. 4.6" in failed
    assert "beyond the limits" in failed and " no " in failed.splitlines()[-1]


def test_bluerov2_demo_names_the_minimum_norm_form_not_eq_4_10_and_scales_its_demands():
    out = run_demo("--vehicle", "bluerov2_heavy", "--failed", "5")
    _, failed = out.split("== thruster 5 failed")
    assert "minimum-norm form of eq. 4.8" in failed
    assert "eq. 4.10" not in out
    rows = [line for line in out.splitlines() if line.startswith(("surge", "crab", "dive"))]
    assert rows and all(" yes " in row for row in rows)   # demands within the frame's reach
