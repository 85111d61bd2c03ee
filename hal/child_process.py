"""Children that do not outlive their parent: ``Popen(..., preexec_fn=die_with_parent)``.

Imports nothing of ours. A scenario run starts the simulator and the autopilot in sessions of
their own (so a Ctrl-C at the terminal reaches the runner, which stops them in order). If the
runner itself is killed (SIGKILL, a test timeout, a campaign worker lost), nothing would stop
them: two lockstep processes waiting on each other, or a wall-clock loop, left running for good.
Linux's ``PR_SET_PDEATHSIG`` makes the kernel send the child SIGTERM when the parent dies, and
SIGTERM is the signal on which both programs stop cleanly (thrusters neutral, logs flushed).
"""

from __future__ import annotations

import ctypes
import os
import signal

_PR_SET_PDEATHSIG = 1
_LIBC = ctypes.CDLL(None, use_errno=True)  # the C library the interpreter runs on


def die_with_parent() -> None:
    """In a child between fork and exec: ask for SIGTERM when the parent dies (Linux; elsewhere
    nothing). If the parent is already gone, terminate now."""
    if not hasattr(_LIBC, "prctl"):
        return
    parent = os.getppid()
    _LIBC.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGTERM)
