"""Report: finished runs read back as comparison tables, plots and a Markdown page.

Enters: run directories, multirun directories or gathered datasets (:mod:`tacmc.results`).
Leaves: DataFrames (:func:`load`, :func:`comparison_table`, :func:`diverged_table`), PNG
envelope plots and ``report.md`` (:func:`write_report`); ``python -m tacmc.report DIR``.
The analysis itself is in :mod:`tacmc.report.analysis`.
"""

from tacmc.report.analysis import (  # noqa: F401
    ANGLE_UNITS,
    COMPARISON_COLUMNS,
    NEVER,
    RATE_UNITS,
    REPORT_FILE,
    TIME_COLUMNS,
    cell_columns,
    comparison_table,
    display_unit,
    diverged_table,
    find_runs,
    fmt_time,
    load,
    main,
    plot_envelopes,
    to_markdown,
    varying_columns,
    write_report,
)
from tacmc.report.honesty import (  # noqa: F401
    VERDICT_RULE,
    VERDICTS,
    Verdict,
    cell_settling,
    honesty_verdict,
    settling_time,
)
