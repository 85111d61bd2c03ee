"""Command line of the `mission` package (`python -m mission`, console script `ukwial-mission`)."""

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    """Parse the command line; the process itself lands with its own issue."""
    parser = argparse.ArgumentParser(prog="ukwial-mission", description=__doc__)
    parser.parse_args(argv)
    print("ukwial-mission: not built yet; see the open issues", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
