"""filterpy's Kalman filters, imported without loading ``scipy.stats`` until it is needed.

Imports filterpy only. Every vehicle process starts with ``import filterpy.kalman``, and
filterpy's package imports ``filterpy.stats`` at once, which imports ``scipy.stats`` for its
distributions: 0.65 of the 1.46 s the autopilot took to import (``python -X importtime``),
at every start of every process, for ``logpdf``, which only a filter's ``log_likelihood``
property calls, and nothing here asks for it. So before filterpy is first imported,
``filterpy.stats`` is put in ``sys.modules`` as a module that loads the real one
(``filterpy.stats.stats``) on first use: ``logpdf`` is a forwarder that loads it when
called, any other name loads it when looked up. Nothing of filterpy's is copied or changed;
``tests/test_kalman_import.py`` pins that the answers are filterpy's own.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types
from pathlib import Path
from typing import Any

_REAL = "filterpy.stats.stats"


def _real() -> types.ModuleType:
    return importlib.import_module(_REAL)


class _LazyStats(types.ModuleType):
    """``filterpy.stats`` until first use: every name is the real module's, looked up then."""

    def __getattr__(self, name: str) -> Any:
        return getattr(_real(), name)


def _logpdf(*args: Any, **kwargs: Any) -> Any:
    """filterpy.stats.logpdf, loaded on the first call."""
    return _real().logpdf(*args, **kwargs)


def _install() -> None:
    if "filterpy" in sys.modules or "filterpy.stats" in sys.modules:
        return                      # already imported the usual way: nothing to gain
    package = importlib.util.find_spec("filterpy")
    if package is None or package.origin is None:
        return
    stats = _LazyStats("filterpy.stats", "filterpy's statistics, loaded on first use")
    stats.__path__ = [str(Path(package.origin).parent / "stats")]
    stats.__dict__["logpdf"] = _logpdf
    sys.modules["filterpy.stats"] = stats


_install()

from filterpy.kalman import ExtendedKalmanFilter  # noqa: E402

__all__ = ["ExtendedKalmanFilter"]
