"""Parameter values as a ground station's user gives them: one on the command line, or a file.

Imports nothing of ours. ``python -m mission param set NAME VALUE`` and ``param load FILE`` read
every value here before the vehicle is reached, so a bad one is refused with its name (and the
file's line) and nothing is sent. A file holds one ``NAME VALUE`` per line (MAVProxy's
``param save`` form; a comma may stand for the space), ``#`` starts a comment.
"""

from __future__ import annotations

import math
from pathlib import Path


class ParamInputError(ValueError):
    """A parameter value or file that cannot be sent; the message names it and why."""


def param_value(name: str, text: str) -> float:
    """``text`` as the value of parameter ``name`` (a finite number, in the parameter's own
    units); :class:`ParamInputError` naming both if it is not one."""
    try:
        value = float(text)
    except ValueError:
        raise ParamInputError(f"{name}: value {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ParamInputError(f"{name}: value {text!r} is not a finite number")
    return value


def read_param_file(path: Path) -> list[tuple[str, float]]:
    """The (name, value) pairs of the parameter file at ``path``, in file order;
    :class:`ParamInputError` naming the file (and the line) if it cannot be read or a line is
    not ``NAME VALUE`` with a finite number."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ParamInputError(f"{path}: cannot be read as a parameter file ({reason})") from None
    values = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        words = raw.split("#", 1)[0].replace(",", " ").split()
        if not words:
            continue
        if len(words) != 2:
            raise ParamInputError(f"{path}:{lineno}: expected 'NAME VALUE', got {raw.strip()!r}")
        try:
            values.append((words[0], param_value(words[0], words[1])))
        except ParamInputError as exc:
            raise ParamInputError(f"{path}:{lineno}: {exc}") from None
    if not values:
        raise ParamInputError(f"{path}: no 'NAME VALUE' line in it")
    return values
