"""Every bad value on the mission tools' command line: one line naming it, exit 2, nothing run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.parametrize(("argv", "message"), [
    (["run", "garus-nominal", "--seed", "-1"], "--seed: must be an integer >= 0, got -1"),
    (["campaign", "--workers", "0"], "--workers: must be an integer >= 1, got 0"),
    (["campaign", "--seeds", "many"], "--seeds: must be an integer >= 1, got 'many'"),
    (["demo", "--workers", "-3"], "--workers: must be an integer >= 1, got -3"),
    (["--timeout", "0", "arm"], "--timeout: must be a finite number > 0 s, got 0"),
    (["fault", "3:dead", "--control", "99999"],
     "--control: must be an integer 1..65535, got 99999"),
])
def test_bad_option_is_one_line_and_exit_2(argv: list[str], message: str,
                                           tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "mission", *argv], capture_output=True,
                          text=True, timeout=60, cwd=tmp_path)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ukwial-mission") and message in lines[0], \
        done.stderr
    assert list(tmp_path.iterdir()) == []


def test_unknown_campaign_mode_names_the_simulators() -> None:
    done = subprocess.run([sys.executable, "-m", "mission", "campaign", "--modes", "warp"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    assert done.stderr.strip().endswith("degraded=0.5, stuck, degraded=0.7, degraded=0.2")
    assert "unknown fault mode(s) warp" in done.stderr


@pytest.mark.parametrize("processes", [[], ["--one-process"]])
def test_a_parameter_the_autopilot_refuses_ends_the_run_at_once_in_one_line(
        processes: list[str], tmp_path: Path) -> None:
    """An unknown --param name is the autopilot's to refuse (exit 2 at start): the run says so
    in one line, without waiting out the heartbeat's timeout (30 s) for a vehicle that left."""
    done = subprocess.run([sys.executable, "-m", "mission", "run", "garus-nominal", "--param",
                           "NO_SUCH=1", *processes, "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()[-1:]
    assert lines and "autopilot exited with code 2 at start" in lines[0].replace(
        " (unknown parameter 'NO_SUCH' (--set NO_SUCH=1))", ""), done.stderr
    assert "unknown parameter 'NO_SUCH'" in lines[0] and "no heartbeat" not in done.stderr
