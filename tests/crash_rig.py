"""Autopilot processes to kill -9, cheaply: a fork server with the vehicle process's code loaded.

Not a test module: the crash-safety tests import it. ``python -m autopilot`` spends about a
second importing numpy, filterpy, pymavlink and dronecan before it opens anything; a hundred
kills would spend most of their time there. :class:`ForkServer` runs one Python process that
has imported ``autopilot.__main__`` and forks a child per start; the child calls
``autopilot.__main__.main(argv)``, the very function ``python -m autopilot`` runs, with its
output in a log file of its own. A child is a whole autopilot process (its own sockets, CAN
bus, files and signal handlers); SIGKILL ends it as it ends any process. Only the interpreter
start is shared, which a crash does not touch.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_SERVER = r"""
import json, os, sys, traceback
import autopilot.__main__ as entry
print("ready", flush=True)
for line in sys.stdin:
    request = json.loads(line)
    if request["op"] == "start":
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                null = os.open(os.devnull, os.O_RDONLY)
                out = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
                os.dup2(null, 0)
                os.dup2(out, 1)
                os.dup2(out, 2)
                sys.stdin = open(os.devnull)
                code = entry.main(request["argv"])
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 1
            except BaseException:
                traceback.print_exc()
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        print(pid, flush=True)
    else:
        _, status = os.waitpid(request["pid"], 0)
        print(os.waitstatus_to_exitcode(status), flush=True)
"""


class ForkServer:
    """Starts autopilot processes by fork (see the module doc); :meth:`close` ends the server.

    Children are reaped by :meth:`wait`; the caller ends them (SIGKILL, SIGTERM) by pid.
    """

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _SERVER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        if self._answer() != "ready":
            raise RuntimeError("the autopilot fork server did not start")

    def _answer(self) -> str:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the autopilot fork server ended (exit {self.proc.wait()})")
        return line.strip()

    def _ask(self, request: dict[str, object]) -> str:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        return self._answer()

    def start(self, argv: Sequence[str], log: Path) -> int:
        """A new autopilot process running ``main(argv)``, its stdout and stderr appended to
        ``log``; returns its pid."""
        return int(self._ask({"op": "start", "argv": list(argv), "log": str(log)}))

    def wait(self, pid: int) -> int:
        """Wait for child ``pid`` to end; its exit code (−9 after SIGKILL)."""
        return int(self._ask({"op": "wait", "pid": pid}))

    def close(self) -> None:
        """End the server (after its children have been waited for)."""
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
