"""Files written whole or not at all: the one atomic write every persistent state uses.

Imports the standard library only. Missions, parameters, signing keys and truth files are written
to a temporary file in the same folder, flushed and fsynced, renamed over the target (atomic on
POSIX) and the folder fsynced, so a kill or a power cut at any moment leaves the old content or
the new, never half of either. A kill in the middle of a save can leave that temporary file
behind (``.NAME.XXXX.tmp``, never read as the target); :func:`remove_leftovers` clears them when
the owner of the file starts again.
"""

from __future__ import annotations

import os
import tempfile
from glob import escape as glob_escape
from pathlib import Path


def write_atomically(path: str | Path, data: bytes, *, mode: int | None = None) -> None:
    """Replace ``path``'s content with ``data`` atomically (see the module doc).

    ``mode``: permission bits for the new file (e.g. 0o600 for a secret); default the
    temporary file's (0o600) widened to the umask's usual 0o644 for a plain file.
    Raises ``OSError`` (the target is unchanged) if any step fails.
    """
    target = Path(path)
    folder = target.parent
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o644 if mode is None else mode)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def remove_leftovers(path: str | Path) -> list[Path]:
    """Delete the temporary files an interrupted :func:`write_atomically` of ``path`` left
    behind; returns those deleted.

    Only the process that owns ``path`` may call this, and only while it is not saving ``path``
    (at its start): a save under way in another process would lose its temporary file and fail.
    """
    target = Path(path)
    removed = []
    for leftover in target.parent.glob(f".{glob_escape(target.name)}.*.tmp"):
        try:
            leftover.unlink()
        except FileNotFoundError:
            continue
        removed.append(leftover)
    return removed
