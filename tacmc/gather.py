"""``python -m tacmc.gather SWEEP_DIR [--out DIR]``: one Hive-partitioned dataset of a sweep's
complete cells (the command; the work is :func:`tacmc.results.dataset.gather`)."""

import sys

from tacmc.results.dataset import main

if __name__ == "__main__":
    sys.exit(main())
