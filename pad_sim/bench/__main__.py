"""``python -m pad_sim.bench``: see :mod:`pad_sim.bench.cli`."""

import sys

from pad_sim.bench.cli import main

if __name__ == "__main__":
    sys.exit(main())
