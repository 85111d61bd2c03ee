"""Command line of the autopilot (`python -m autopilot`, console script `ukwial-autopilot`)."""

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    """Parse the command line; the process itself lands with its own issue."""
    parser = argparse.ArgumentParser(prog="ukwial-autopilot", description=__doc__)
    parser.parse_args(argv)
    print("ukwial-autopilot: not built yet; see the open issues", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
