"""One daemon thread that repeats a bounded step until told to stop: the reader and real-time
threads of the HAL (ESC telemetry, simulated ESC nodes) start and stop the same way.

Imports nothing of ours.
"""

from __future__ import annotations

import threading
from collections.abc import Callable


class LoopThread:
    """Calls ``step()`` over and over (its result is ignored) in a daemon thread named ``name``
    until :meth:`stop`.

    ``step`` must bound its own wait (e.g. a receive with a timeout): :meth:`stop` returns once
    the step in progress has ended. Start and stop are idempotent.
    """

    def __init__(self, name: str, step: Callable[[], object]) -> None:
        self.name = name
        self._step = step
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        """True between :meth:`start` and :meth:`stop`."""
        return self._thread is not None

    def start(self) -> None:
        """Start the thread (nothing if it runs)."""
        if self._thread is not None:
            return
        self._stopping.clear()
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stopping.is_set():
            self._step()

    def stop(self) -> None:
        """Stop the thread; returns once it has ended (nothing if it does not run)."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stopping.set()
            thread.join()
