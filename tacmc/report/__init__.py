"""Report: finished runs read back as comparison tables, verdicts, plots and two pages.

Enters: run directories, multirun directories or gathered datasets (:mod:`tacmc.results`).
Leaves: DataFrames (:func:`load`, :func:`comparison_table`, :func:`diverged_table`,
:func:`cell_summary`: one row per cell with the verdict of :func:`honesty_verdict` and the
:func:`settling_time`), PNG plots (:func:`plot_envelopes`, :func:`plot_cells`), and
``report.md`` with the self-contained ``report.html`` (:func:`write_report`);
``python -m tacmc.report DIR``. The analysis is in :mod:`tacmc.report.analysis`, the
verdict and settling time in :mod:`tacmc.report.honesty`, the page in
:mod:`tacmc.report.html`.
"""

from tacmc.report.analysis import (  # noqa: F401
    ANGLE_UNITS,
    COMPARISON_COLUMNS,
    HTML_FILE,
    NEVER,
    RATE_UNITS,
    REPORT_FILE,
    REPORT_MARKER,
    TIME_COLUMNS,
    cell_columns,
    cell_summary,
    check_report_dir,
    comparison_table,
    display_unit,
    diverged_table,
    find_runs,
    fmt_time,
    load,
    main,
    plot_cells,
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
