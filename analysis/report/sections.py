"""The report's sections, in report order (see analysis/report/section.py for the interface).

To add a section: write a `Section` subclass in its own module and append an instance here.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from analysis.outcome import AnalysisResult
from analysis.report.bidirectional import BidirectionalSection
from analysis.report.map_section import map_headline, map_html, map_report, map_warnings
from analysis.report.radiometry_section import radiometry_html, radiometry_report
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


class RadiometrySection(Section):
    """Response curve, flat field, HDR brackets and the white reference
    (`analysis.report.radiometry_section`): report.json `radiometry` (null when the analysis used
    none of them) and the "Radiometry" part of report.html."""

    key = "radiometry"

    def data(self, result: AnalysisResult, document: Mapping[str, Any]) -> Any:
        """The `radiometry` object; its notes (e.g. a response file from another camera) are kept
        under `notes` and become report warnings."""
        notes: list[str] = []
        camera = (result.session_info.get("rig") or {}).get("camera")
        out = radiometry_report(
            result.config,
            result.records,
            result.visits,
            result.measurements,
            notes,
            camera,
            result.response_propagation,
            result.drift,
        )
        if out is not None:
            out["notes"] = notes
        return out

    def warnings(self, data: Any) -> list[str]:
        """The notes gathered while building the section."""
        return list((data or {}).get("notes") or [])

    def html(self, data: Any, result: AnalysisResult) -> str:
        """The "Radiometry" section (response, flat field, reflectance factor plots)."""
        return radiometry_html(data)


SECTIONS: list[Section] = [MapSection(), RadiometrySection(), BidirectionalSection()]
