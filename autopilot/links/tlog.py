"""Telemetry logs (``.tlog``): every MAVLink packet in and out, as pymavlink and MAVProxy write.

Imports the standard library only. Each record is an 8-byte big-endian timestamp (µs since the
Unix epoch, the low two bits cleared as pymavlink does) followed by the packet's bytes, so
``mavlogdump.py``, ``mavgraph.py``, MAVExplorer and ``mavutil.mavlink_connection(path)`` read it.
One file per run, named by the time it was opened (``2026-12-14_01-23-45.tlog``); when it passes
``max_bytes`` the next one starts (``…_1.tlog``, ``…_2.tlog``); only the newest ``keep_files``
tlogs of the folder are kept.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

DEFAULT_MAX_BYTES = 64 * 1024 * 1024
DEFAULT_KEEP_FILES = 20
_STAMP = struct.Struct(">Q")


class Tlog:
    """Appends packets to the run's tlog in ``folder``; rotates by size, prunes old files.

    ``unix_time_s`` gives the time stamps (s since the epoch): wall time, also in lockstep, since
    the tools that read tlogs expect calendar time.
    """

    def __init__(self, folder: str | Path, unix_time_s: Callable[[], float], *,
                 max_bytes: int = DEFAULT_MAX_BYTES, keep_files: int = DEFAULT_KEEP_FILES) -> None:
        if max_bytes <= 0 or keep_files <= 0:
            raise ValueError(f"tlog max_bytes {max_bytes} and keep_files {keep_files} must be > 0")
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.unix_time_s = unix_time_s
        self.max_bytes = max_bytes
        self.keep_files = keep_files
        self._base = time.strftime("%Y-%m-%d_%H-%M-%S", time.gmtime(unix_time_s()))
        self._part = 0
        self.records = 0
        self._file: BinaryIO = self._open()

    def _path(self) -> Path:
        suffix = f"_{self._part}" if self._part else ""
        return self.folder / f"{self._base}{suffix}.tlog"

    def _open(self) -> BinaryIO:
        while self._path().exists():  # two runs in one second, or a restart: never overwrite
            self._part += 1
        # Unbuffered: each record goes to the file in one write, so a killed process leaves a
        # tlog that reads to its last packet (a buffer would lose the last seconds, or all).
        handle = open(self._path(), "ab", buffering=0)
        self._prune()
        return handle

    def _prune(self) -> None:
        logs = sorted(self.folder.glob("*.tlog"), key=lambda p: p.stat().st_mtime)
        for old in logs[:-self.keep_files]:
            old.unlink(missing_ok=True)

    @property
    def path(self) -> Path:
        """The file being written now."""
        return self._path()

    def write(self, packet: bytes) -> None:
        """One packet (its bytes as on the wire) with the current time stamp."""
        usec = int(self.unix_time_s() * 1e6) & ~3
        self._file.write(_STAMP.pack(usec) + packet)
        self.records += 1
        if self._file.tell() >= self.max_bytes:
            self._file.close()
            self._part += 1
            self._file = self._open()

    def flush(self) -> None:
        """Push what is buffered to the operating system (nothing is: writes are unbuffered)."""
        self._file.flush()

    def close(self) -> None:
        """Flush and close the file."""
        self._file.close()
