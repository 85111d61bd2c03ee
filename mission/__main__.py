"""``python -m mission``: the ground-station tools' command line (:mod:`mission.tools.cli`)."""

import sys

from mission.tools.cli import main

if __name__ == "__main__":
    sys.exit(main())
