"""``hal.realtime.enter_realtime``: SCHED_FIFO and locked memory where the system allows it, a
clear line where it refuses, and a ValueError for a priority outside 1–99. Each case runs in a
child process, so the test run itself keeps normal scheduling."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from hal.realtime import enter_realtime

ROOT = Path(__file__).resolve().parents[1]

_REPORT = """
import os
from hal.realtime import enter_realtime
line = enter_realtime({priority})
locked_kb = next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmLck'))
print(line)
print(os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO,
      os.sched_getparam(0).sched_priority, locked_kb)
child = os.fork()
if child == 0:
    os._exit(os.sched_getscheduler(0))
print(os.waitpid(child, 0)[1] >> 8 == os.SCHED_OTHER)
"""

_AS_NOBODY = """
import os, resource
import hal.realtime  # imported first: nobody may not read the interpreter's own folders
resource.setrlimit(resource.RLIMIT_MEMLOCK, (0, 0))
os.setgid(65534)
os.setuid(65534)
"""

needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root here")


def _child(code: str) -> list[str]:
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=60, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert result.returncode == 0, result.stderr
    return result.stdout.strip().splitlines()


@needs_root
def test_root_gets_fifo_at_the_priority_asked_with_memory_locked_and_children_do_not() -> None:
    line, state, child_normal = _child(_REPORT.format(priority=12))
    assert line == "SCHED_FIFO priority 12, memory locked"
    fifo, priority, locked_kb = state.split()
    assert fifo == "True" and priority == "12" and int(locked_kb) > 0
    assert child_normal == "True"  # what it starts runs under normal scheduling


@needs_root
def test_a_refusal_is_said_and_changes_nothing() -> None:
    line, state, child_normal = _child(_AS_NOBODY + _REPORT.format(priority=12))
    assert line.startswith("normal scheduling (SCHED_FIFO refused: ")
    assert "CAP_SYS_NICE" in line and "memory not locked (mlockall: " in line
    assert state.split() == ["False", "0", "0"] and child_normal == "True"


@pytest.mark.parametrize("priority", [0, 100, -1])
def test_a_priority_outside_1_to_99_is_refused_by_name(priority: int) -> None:
    with pytest.raises(ValueError, match=rf"real-time priority {priority}: must be 1–99"):
        enter_realtime(priority)
