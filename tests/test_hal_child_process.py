"""``hal.child_process.die_with_parent``: a child started with it ends when its parent is
killed outright (SIGKILL: no clean-up of the parent's runs), as the scenario runner's simulator
and autopilot must; without it the child lives on (the control case)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_PARENT = """
import subprocess, sys, time
from hal.child_process import die_with_parent
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                         start_new_session=True,
                         preexec_fn=die_with_parent if sys.argv[1] == "yes" else None)
print(child.pid, flush=True)
time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return not Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"


@pytest.mark.parametrize("use_it", ["yes", "no"])
def test_the_child_ends_with_its_killed_parent_only_when_asked(use_it: str) -> None:
    parent = subprocess.Popen([sys.executable, "-c", _PARENT, use_it], stdout=subprocess.PIPE,
                              text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    try:
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 5.0
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _alive(child) is (use_it == "no")
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)
