"""CAN log: every frame a :class:`hal.can_bus.CanLink` sends and receives, in a python-can format.

Imports third-party packages only (python-can), nothing of ours except ``hal`` itself.

The file is written by python-can's ``can.Logger``, so ``can.LogReader`` and ``can.player`` (and
Vector / Linux can-utils tools) read it back. The format follows the suffix: ``.asc`` (Vector
ASCII), ``.blf`` (Vector binary), ``.log`` (candump -L), ``.trc`` (PEAK). Sent frames are
marked ``is_rx=False``, received ones ``is_rx=True``. Every frame is stamped with one clock, the
wall clock (s since the epoch) when it is logged, and the stamps never go backwards in the file
(interfaces stamp received frames on clocks of their own, some relative to an arbitrary start,
which mixed with ours would jump). :func:`check_log_path` refuses a path before anything is
opened; the file is complete (``.asc`` end block, ``.blf`` header) once :meth:`CanLog.close`
has run.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import can

from hal.can_bus import CanLink

LOG_SUFFIXES = (".asc", ".blf", ".log", ".trc")
"""File suffixes a CAN log may have (all written by ``can.Logger``, read by ``can.LogReader``)."""


class CanLogError(ValueError):
    """The log file cannot be written in a format python-can reads back."""


def check_log_path(path: str | Path) -> Path:
    """``path`` as a Path if a CAN log can be created there, else :class:`CanLogError` naming
    what is wrong (suffix, a folder, a folder that does not exist). Creates nothing."""
    path = Path(path)
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise CanLogError(f"CAN log {path}: suffix must be one of {', '.join(LOG_SUFFIXES)} "
                          "(formats can.LogReader reads)")
    if path.is_dir():
        raise CanLogError(f"CAN log {path}: is a folder; give a file name such as "
                          f"{path / 'bus.asc'}")
    if not path.parent.is_dir():
        raise CanLogError(f"CAN log {path}: folder {path.parent} does not exist")
    return path


class CanLog:
    """A python-can log file fed with frames; usable as a :class:`CanLink` listener.

    Thread-safe (sends and receives may come from different threads).
    """

    def __init__(self, path: str | Path) -> None:
        """Create (truncate) the log at ``path``; its suffix picks the format."""
        self.path = check_log_path(path)
        self._lock = threading.Lock()
        self._writer: can.io.generic.MessageWriter | None = can.Logger(self.path)
        self._last_stamp = 0.0
        self.frames_written = 0

    def __call__(self, msg: can.Message, is_rx: bool) -> None:
        """Write one frame (``is_rx`` False: we sent it).

        The direction is ours, not the interface's: SocketCAN flags every frame that
        originated on this host (all of them, on ``vcan0``) as not received. The stamp is the
        wall clock now, never earlier than the frame logged before it.
        """
        with self._lock:
            if self._writer is None:
                return
            self._last_stamp = max(time.time(), self._last_stamp)
            entry = can.Message(
                timestamp=self._last_stamp, arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame, is_fd=msg.is_fd, dlc=msg.dlc, data=msg.data,
                is_rx=is_rx, channel=msg.channel)
            self._writer.on_message_received(entry)
            self.frames_written += 1

    def close(self) -> None:
        """Flush and close the file (later frames are dropped)."""
        with self._lock:
            writer, self._writer = self._writer, None
        if writer is not None:
            writer.stop()


def attach_log(link: CanLink, path: str | Path) -> CanLog:
    """Log every frame ``link`` sends and receives to ``path``; close the log when done."""
    log = CanLog(path)
    link.add_listener(log)
    return log
