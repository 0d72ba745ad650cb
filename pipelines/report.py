"""HTML reports: re-exports :mod:`pipelines.html` (the generic builder) and :mod:`pipelines.compare_report`.

Kept so that ``from pipelines.report import HtmlReport, write_tables_report``
keeps working; new code imports the two modules. See docs/reports.md.
"""

from .compare_report import (observables_figure, phase_chart_figure, strip_figure,  # noqa: F401
                             write_movie_report, write_tables_report)
from .html import (HtmlReport, Section, figure_png, format_value, png_data_uri,  # noqa: F401
                   save_figure, value_with_error)

__all__ = ["HtmlReport", "Section", "figure_png", "png_data_uri", "save_figure", "format_value", "value_with_error",
           "observables_figure", "phase_chart_figure", "strip_figure", "write_movie_report", "write_tables_report"]
