"""The report's sections, in report order (see analysis/report/section.py for the interface).

To add a section: write a `Section` subclass in its own module and append an instance here.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from analysis.outcome import AnalysisResult
from analysis.report.bidirectional import BidirectionalSection
from analysis.report.map_section import map_headline, map_html, map_report, map_warnings
from analysis.report.section import Section


class MapSection(Section):
    """The per-pixel roughness map (`analysis.report.map_section`): report.json `map` and the
    "Roughness map" part of report.html."""

    key = "map"

    def data(self, result: AnalysisResult, document: Mapping[str, Any]) -> Any:
        """The `map` object, compared with the document's fits."""
        return map_report(result.roughness_map, document.get("fits") or {})

    def warnings(self, data: Any) -> list[str]:
        """Failure or disagreement with the window fit."""
        return map_warnings(data)

    def headline(self, data: Any) -> str:
        """One line on the map for the summary."""
        return map_headline(data) or ""

    def html(self, data: Any, result: AnalysisResult) -> str:
        """The "Roughness map" section with its PNGs."""
        return map_html(data, result.roughness_map)


SECTIONS: list[Section] = [MapSection(), BidirectionalSection()]
