"""MAVProxy, the ground station, run headless for tests: commands typed on its stdin, its console
read line by line. Not a test module: the ground-station tests import it.

MAVProxy reads its commands from stdin unless ``--daemon`` or ``--non-interactive`` is given
(those ignore stdin), so it is started with neither, stdin a pipe. Its start is trimmed to the
modules a pilot needs here (``--default-modules``: waypoints, parameters, modes, arming, long
commands; the full list loads some twenty more, the terrain and FTP ones among them), no state
or logs on disk (``--no-state``) and ``HOME`` in the test's folder, so ``~/.mavproxy`` is the
test's own. Closing stdin is MAVProxy's end of input: it exits.
"""

from __future__ import annotations

import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

MODULES = "wp,param,mode,arm,cmdlong"
"""MAVProxy modules loaded at start (``--default-modules``)."""


class MavProxyError(AssertionError):
    """MAVProxy did not print what was expected in time; the message holds its console."""


def executable() -> str:
    """The ``mavproxy.py`` script of this environment (MAVProxy is a test dependency)."""
    here = Path(sys.executable).parent / "mavproxy.py"
    found = str(here) if here.exists() else shutil.which("mavproxy.py")
    if found is None:
        raise MavProxyError("mavproxy.py not found: MAVProxy is in setup.cfg's 'test' extra "
                            "(pip install -e '.[test]')")
    return found


class MavProxy:
    """One MAVProxy process on ``master`` (a MAVProxy --master string, e.g.
    ``udpin:127.0.0.1:PORT``), its home and working folder ``folder``; ``idle(seconds)`` is
    called while waiting for its console (e.g. to keep another link pumped)."""

    def __init__(self, master: str, folder: Path, *, source_system: int = 255,
                 idle: Callable[[float], None] = time.sleep) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.idle = idle
        self.lines: list[str] = []
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._read = 0
        self.proc = subprocess.Popen(
            [executable(), f"--master={master}", "--no-state", f"--default-modules={MODULES}",
             f"--source-system={source_system}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            cwd=folder, env={**os.environ, "HOME": str(folder)}, start_new_session=True)
        self._reader = threading.Thread(target=self._pump, name="mavproxy-console", daemon=True)
        self._reader.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def send(self, command: str) -> None:
        """Type ``command`` at MAVProxy's prompt."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def console(self) -> str:
        """Everything MAVProxy printed so far."""
        return "\n".join(self.lines)

    def expect(self, pattern: str, timeout_s: float = 20.0) -> re.Match[str]:
        """The first line printed since the last match that matches ``pattern`` (a regular
        expression, searched); :class:`MavProxyError` with the console if none comes within
        ``timeout_s``."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while True:
            while self._read < len(self.lines):
                match = regex.search(self.lines[self._read])
                self._read += 1
                if match:
                    return match
            if time.monotonic() > deadline:
                raise MavProxyError(f"MAVProxy printed no line matching {pattern!r} within "
                                    f"{timeout_s:g} s; its console:\n{self.console()}")
            self._drain()
            if self._read == len(self.lines):
                if self.proc.poll() is not None and self._queue.empty():
                    raise MavProxyError(f"MAVProxy exited ({self.proc.returncode}) before "
                                        f"printing {pattern!r}:\n{self.console()}")
                self.idle(0.05)

    def _drain(self) -> None:
        while True:
            try:
                line = self._queue.get_nowait()
            except queue.Empty:
                return
            if line is not None:
                self.lines.append(line)

    def lines_after(self, marker: str) -> list[str]:
        """The lines printed after the last one containing ``marker`` (up to the last matched
        by :meth:`expect`)."""
        seen = self.lines[:self._read]
        starts = [i for i, line in enumerate(seen) if marker in line]
        return seen[starts[-1] + 1:] if starts else []

    def close(self) -> int:
        """End MAVProxy's input (it exits); kill it if it has not within 10 s. Its exit code."""
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()
            except BrokenPipeError:
                pass
        try:
            self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(5.0)
        self._drain()
        return self.proc.returncode
