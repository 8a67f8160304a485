"""The one interface every report section implements (the roughness map is the template).

A section is a small class deriving from `Section`, listed once in `analysis.report.sections.SECTIONS`;
`build_report_data` and `render_html` then call it, in that order:

    class MySection(Section):
        key = "my_key"                                  # its report.json key (None: HTML only)

        def data(self, result, document):               # -> JSON-ready value for report.json[key]
            ...                                         #    (None when there is nothing to say)
        def warnings(self, data):                       # -> lines appended to report.json warnings
            return []
        def headline(self, data):                       # -> HTML for the summary box ("" for none)
            return ""
        def html(self, data, result):                   # -> its report.html part ("" for none)
            return ""

`result` is the `analysis.outcome.AnalysisResult` of `analysis.pipeline.analyze`; `document` is
the report.json document built so far (schema, session, analysis, measurements, fits, ranking, ...)
so a section can compare with the fits; `data` is what its own `data` returned, after the report's
cleaning (no NaN or infinity: non-finite numbers became null). Sections never write files.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from analysis.outcome import AnalysisResult


class Section:
    """Base of a report section (module docstring); override what the section needs."""

    key: str | None = None

    def data(self, result: AnalysisResult, document: Mapping[str, Any]) -> Any:
        """The section's report.json value (JSON-ready; None when it has nothing)."""
        return None

    def warnings(self, data: Any) -> list[str]:
        """Warning lines for report.json `warnings`."""
        return []

    def headline(self, data: Any) -> str:
        """An HTML paragraph for the report's summary box ("" for none)."""
        return ""

    def html(self, data: Any, result: AnalysisResult) -> str:
        """The section's part of report.html ("" for none)."""
        return ""
