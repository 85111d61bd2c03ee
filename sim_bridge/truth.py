"""Ground truth of a simulated run: η, ν, τ, current, thrust, rpm, commands and faults per step.

Imports numpy and ``sim_bridge.seabed`` only; never ``autopilot``. The mission tools read the
file with :func:`load_truth` or plain ``numpy.load``.

File format: a ``.npz`` (numpy zip) with arrays

=============== ========= ===================================================================
name            shape     meaning
=============== ========= ===================================================================
t_s             (N,)      simulated time at the end of each recorded step (s)
eta             (N, 6)    x, y, z (m, NED), φ, θ, ψ (rad, ZYX Euler)
nu              (N, 6)    u, v, w (m/s, body, over ground), p, q, r (rad/s, body)
tau             (N, 6)    thrust τ = B f applied over the step (N, N·m, body)
current_ned     (N, 3)    sea current (m/s, NED)
thrust_n        (N, n)    thrust per thruster (N), ordered like the vehicle's thrusters
rpm             (N, n)    propeller speed per thruster (rpm, signed)
command         (N, n)    ESC command in effect (−8191…8191)
fault           (N, n)    ``FaultMode`` code per thruster (0 healthy)
thruster_names  (n,)      names from the vehicle description
fault_events    (k,)      faults applied, in text form (``3:dead@120``)
meta            ()        JSON text: vehicle, seed, rates, start pose, current segments
                          ([start_s, speed m/s, toward °]), fault mode names and codes,
                          sensor faults (``sensor_faults``: ``text`` as ``dvl:lost@300-360``,
                          ``sensor``, ``mode``, ``start_s``, ``end_s``, null: to the end)
altitude_m      (N,)      over a seabed only: its depth under the vehicle less the depth (m)
=============== ========= ===================================================================

The file is written atomically (temporary file, fsync, rename) with fixed zip timestamps, so two
identical runs give byte-identical files. :func:`check_truth_path` says before a run whether a
path can take the file; :func:`load_truth` raises :class:`TruthFileError` for anything that is
not a whole truth file (missing, truncated, text, another program's ``.npz``).
"""

from __future__ import annotations

import array
import io
import json
import os
import tempfile
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hal.atomic_file import write_atomically
from sim_bridge.seabed import Seabed

_FIXED_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
TRUTH_ARRAYS = ("t_s", "eta", "nu", "tau", "current_ned", "thrust_n", "rpm", "command", "fault",
                "thruster_names", "fault_events", "meta")
"""The arrays every truth file holds (the module docstring's table)."""


class TruthFileError(ValueError):
    """A path that cannot take a truth file, or a file that is not a truth file; the message
    names the path and what is wrong with it."""


class TruthRecorder:
    """Collects one row per recorded step in a compact buffer; :meth:`save` writes the file.

    ``every`` records one step in ``every`` (1: all of them); over a ``seabed`` the file also
    holds the altitude above it.
    """

    def __init__(self, thruster_names: Sequence[str], meta: Mapping[str, Any] | None = None,
                 every: int = 1, seabed: Seabed | None = None) -> None:
        if every < 1:
            raise ValueError(f"truth decimation must be >= 1 step, got {every}")
        self.thruster_names = tuple(thruster_names)
        self.meta = dict(meta or {})
        self.every = every
        self.seabed = seabed
        self.fault_events: list[str] = []
        n = len(self.thruster_names)
        self._width = 1 + 12 + 6 + 3 * n
        self._rows = array.array("d")
        self._skip = 0
        self._current_changes: list[tuple[int, tuple[float, ...]]] = []
        self._fault_changes: list[tuple[int, tuple[int, ...]]] = []

    def record(self, t_s: float, state: tuple[float, ...], tau: tuple[float, ...],
               thrust_n: Sequence[float], rpm: Sequence[float], command: Sequence[int]) -> None:
        """Add the step ending at ``t_s`` (see the module docstring for the quantities)."""
        self._skip += 1
        if self._skip < self.every:
            return
        self._skip = 0
        rows = self._rows
        rows.extend((t_s,) + state + tau)
        rows.extend(thrust_n)
        rows.extend(rpm)
        rows.extend(command)

    def set_current(self, current_ned: Sequence[float]) -> None:
        """The sea current (NED, m/s) from the next recorded step on (it is piecewise constant,
        so it is kept as changes and expanded per step on save)."""
        self._current_changes.append((len(self), tuple(float(c) for c in current_ned)))

    def set_faults(self, modes: Sequence[int]) -> None:
        """The fault mode codes per thruster from the next recorded step on (kept as changes)."""
        self._fault_changes.append((len(self), tuple(int(m) for m in modes)))

    def __len__(self) -> int:
        return len(self._rows) // self._width

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded data as the arrays the file holds."""
        n = len(self.thruster_names)
        table = np.frombuffer(self._rows, dtype=np.float64).reshape(-1, self._width)
        columns = {"t_s": 1, "eta": 6, "nu": 6, "tau": 6, "thrust_n": n, "rpm": n, "command": n}
        out: dict[str, np.ndarray] = {}
        start = 0
        for name, width in columns.items():
            block = table[:, start:start + width].copy()
            start += width
            out[name] = block[:, 0] if name == "t_s" else block
        out["command"] = out["command"].astype(np.int16)
        out["current_ned"] = _expand(self._current_changes, len(table), 3, np.float64)
        out["fault"] = _expand(self._fault_changes, len(table), n, np.int8)
        out["thruster_names"] = np.array(self.thruster_names)
        out["fault_events"] = np.array(self.fault_events, dtype=str)
        out["meta"] = np.array(json.dumps(self.meta, sort_keys=True))
        if self.seabed is not None:
            eta = out["eta"]
            out["altitude_m"] = np.array([self.seabed.depth_m(n, e) for n, e in eta[:, :2]]
                                         ) - eta[:, 2]
        return out

    def save(self, path: str | Path) -> Path:
        """Write the ``.npz`` atomically; returns its path."""
        return write_npz(path, self.arrays())


def _expand(changes: Sequence[tuple[int, tuple[Any, ...]]], rows: int, width: int,
            dtype: Any) -> np.ndarray:
    """A (rows, width) column from piecewise-constant changes (row, values); zeros before."""
    out = np.zeros((rows, width), dtype=dtype)
    for row, values in changes:
        out[row:] = values
    return out


def write_npz(path: str | Path, arrays: Mapping[str, np.ndarray]) -> Path:
    """Write ``arrays`` as an ``.npz`` readable by ``numpy.load``: deterministic (fixed zip
    times) and atomic (``hal.atomic_file``: mode 0644, as any run file)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, value in arrays.items():
            array_bytes = io.BytesIO()
            np.lib.format.write_array(array_bytes, np.asanyarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_FIXED_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, array_bytes.getvalue())
    write_atomically(path, buffer.getvalue())
    return Path(path)


def check_truth_path(path: str | Path) -> Path:
    """Check, before a run, that a truth file can be written at ``path``; returns it.

    Refused (:class:`TruthFileError`): an empty path, a folder, a path through a file, a place
    where no file can be created (tried with a temporary file that is removed at once). Folders
    missing on the way are fine (:func:`write_npz` creates them); nothing is left behind.
    """
    if not str(path).strip():
        raise TruthFileError("truth file: the path is empty; give a file name such as run.npz")
    path = Path(path)
    if path.is_dir():
        raise TruthFileError(f"truth file {path}: is a folder; give a file name such as "
                             f"{path / 'run.npz'}")
    folder = path.parent
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir():
        raise TruthFileError(f"truth file {path}: {folder} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", dir=folder)
    except OSError as exc:
        raise TruthFileError(f"truth file {path}: cannot write in {folder}: "
                             f"{exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(probe)
    return path


def load_truth(path: str | Path) -> dict[str, Any]:
    """Read a truth file: its arrays, with ``meta`` decoded from JSON into a dict.

    Raises :class:`TruthFileError` naming the file for a missing or unreadable file, a file
    that is not an ``.npz`` (text, a bare ``.npy``), a truncated or damaged one, and an
    ``.npz`` without the arrays of :data:`TRUTH_ARRAYS`.
    """
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise TruthFileError(f"{path}: a single .npy array, not a truth .npz file")
        with data:
            missing = [name for name in TRUTH_ARRAYS if name not in data.files]
            if missing:
                raise TruthFileError(f"{path}: an .npz but not a truth file: it lacks "
                                     f"{', '.join(missing)}")
            out: dict[str, Any] = {name: data[name] for name in data.files}
    except TruthFileError:
        raise
    except OSError as exc:
        raise TruthFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
        raise TruthFileError(f"{path}: truncated or damaged .npz ({exc})") from None
    except ValueError:
        raise TruthFileError(f"{path}: not an .npz file (text or another format)") from None
    try:
        out["meta"] = json.loads(str(out["meta"]))
    except json.JSONDecodeError as exc:
        raise TruthFileError(f"{path}: its meta is not JSON ({exc})") from None
    return out
