"""``python -m tacmc.report RUN_OR_MULTIRUN_DIR [...]`` (see :mod:`tacmc.report.analysis`)."""

import sys

from tacmc.report.analysis import main

sys.exit(main())
