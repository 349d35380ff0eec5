"""``python -m benchmarks``: the speed benchmark (:func:`benchmarks.command.main`)."""

import sys

from benchmarks.command import main

if __name__ == "__main__":
    sys.exit(main())
