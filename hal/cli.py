"""Command-line helpers the programs share: one-line argument errors and checked number types.

Imports the standard library only; nothing of ours. Used by ``python -m sim_bridge``,
``python -m hal.esc_node`` and ``python -m autopilot.allocation_demo``, so that every bad value
gets the same kind of answer: one line on stderr naming the option, the value and what is
allowed, and exit status 2 (argparse's), before any work starts.

    parser = OneLineParser(prog="ukwial-sim")
    parser.add_argument("--loop-rate", type=number("Hz", above=0.0))
    parser.add_argument("--control", type=udp_port)

``--loop-rate 0`` then ends the program with
``ukwial-sim: error: argument --loop-rate: must be > 0 Hz, got 0 (see --help)``.

:func:`stop_on_signals` turns Ctrl-C and SIGTERM into an event the program's loop watches, so
it ends cleanly (files closed) and can exit with 128 + the signal's number, the shell's
convention (130 for Ctrl-C, 143 for SIGTERM), when the signal cut a bounded run short.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
from collections.abc import Callable
from typing import NoReturn

USAGE_EXIT = 2
"""Exit status for a bad command line (argparse's, and the shell's convention)."""


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (no usage block): ``PROG: error: …``."""

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: error: MESSAGE (see --help)`` on stderr and exit with status 2."""
        self.exit(USAGE_EXIT, f"{self.prog}: error: {message} (see --help)\n")


def usage_error(prog: str, message: str) -> int:
    """Print the one-line answer to a bad value found after parsing; returns the exit status."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    return USAGE_EXIT


def number(unit: str = "", *, above: float | None = None, minimum: float | None = None,
           maximum: float | None = None, finite: bool = True) -> Callable[[str], float]:
    """An argparse ``type``: a float, > ``above`` and/or ≥ ``minimum`` and ≤ ``maximum``.

    NaN is always refused; ±inf unless ``finite`` is False. ``unit`` goes into the message.
    """
    bounds = []
    if above is not None:
        bounds.append(f"> {above:g}")
    if minimum is not None:
        bounds.append(f">= {minimum:g}")
    if maximum is not None:
        bounds.append(f"<= {maximum:g}")
    allowed = " and ".join(bounds) or "a number"
    if finite:
        allowed = f"a finite number {allowed}" if bounds else "a finite number"
    allowed += f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}") from None
        if (math.isnan(value) or (finite and math.isinf(value))
                or (above is not None and not value > above)
                or (minimum is not None and not value >= minimum)
                or (maximum is not None and not value <= maximum)):
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text}")
        return value

    return parse


def integer(minimum: int | None = None, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer in [``minimum``, ``maximum``] (either bound optional)."""
    if minimum is not None and maximum is not None:
        allowed = f"an integer {minimum}..{maximum}"
    elif minimum is not None:
        allowed = f"an integer >= {minimum}"
    elif maximum is not None:
        allowed = f"an integer <= {maximum}"
    else:
        allowed = "an integer"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}") from None
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {value}")
        return value

    return parse


udp_port = integer(0, 65535)
"""An argparse ``type``: a UDP port number 0..65535 (0: any free port, reported once bound)."""


def stop_on_signals(stack: contextlib.ExitStack) -> tuple[threading.Event, list[int]]:
    """Until ``stack`` closes (which puts the previous handlers back), SIGINT and SIGTERM set
    the returned event and append their number to the returned list. Main thread only."""
    stop = threading.Event()
    received: list[int] = []

    def handler(signum: int, _frame: object) -> None:
        received.append(signum)
        stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        stack.callback(signal.signal, signum, signal.signal(signum, handler))
    return stop, received
