"""The MAVLink 2 signing key: kept in a file (atomically, mode 0600), set by SETUP_SIGNING.

Imports ``hal`` only. The file holds the 32-byte secret as 64 hex digits. An all-zero key in
SETUP_SIGNING turns signing off (ArduPilot's convention) and removes the file.
"""

from __future__ import annotations

from pathlib import Path

from hal.atomic_file import write_atomically

KEY_BYTES = 32


class SigningKeyError(ValueError):
    """A key file that does not hold a 32-byte key; the message names the file."""


class SigningKeyStore:
    """The signing key of this vehicle in ``path`` (None: signing off)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> bytes | None:
        """The stored key, or None when there is none; :class:`SigningKeyError` if corrupt."""
        if not self.path.exists():
            return None
        text = self.path.read_text(encoding="ascii", errors="replace").strip()
        try:
            key = bytes.fromhex(text)
        except ValueError:
            raise SigningKeyError(f"{self.path}: not a hex signing key") from None
        if len(key) != KEY_BYTES:
            raise SigningKeyError(f"{self.path}: signing key has {len(key)} bytes, expected "
                                  f"{KEY_BYTES}")
        return key

    def save(self, key: bytes | None) -> None:
        """Store ``key`` (None or all zeros: remove, signing off)."""
        if key is None or not any(key):
            self.path.unlink(missing_ok=True)
            return
        if len(key) != KEY_BYTES:
            raise SigningKeyError(f"signing key has {len(key)} bytes, expected {KEY_BYTES}")
        write_atomically(self.path, (key.hex() + "\n").encode("ascii"), mode=0o600)
