"""Summaries, charts and the report of a benchmark output folder (see :mod:`polnlos_opt.bench`).

:mod:`.loading` (the tables as typed DataFrames), :mod:`.statistics` (success rates,
shifted geometric means, performance profiles, Pareto fronts, scaling slopes),
:mod:`.charts` (matplotlib figures), :mod:`.render` (Markdown and HTML) and
:mod:`.document` (:func:`write_report`: ``report.md`` with figures linked, ``report.html``
self-contained with PNGs base64-embedded).
"""

from .document import write_report
from .loading import ReportError, load_results
from .statistics import (SHIFT, backend_table, charged_times, fitted_slope, pareto_front,
                         performance_profile, shifted_geometric_mean, summary_table)

__all__ = ["ReportError", "SHIFT", "backend_table", "charged_times", "fitted_slope",
           "load_results", "pareto_front", "performance_profile", "shifted_geometric_mean",
           "summary_table", "write_report"]
