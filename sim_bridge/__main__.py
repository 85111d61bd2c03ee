"""Command line of the simulator (`python -m sim_bridge`, console script `ukwial-sim`)."""

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    """Parse the command line; the simulator lands with its own issue."""
    parser = argparse.ArgumentParser(prog="ukwial-sim", description=__doc__)
    parser.parse_args(argv)
    print("ukwial-sim: not built yet; see the open issues", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
