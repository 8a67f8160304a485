"""The roughness report: `report.json` (schema in docs/report-schema.md) and a self-contained
`report.html` (plots inline as PNG, no network), written from an `analysis.outcome.AnalysisResult`
by `write_report`; its sections share the interface of `analysis.report.section`."""

from analysis.report.html import render_html
from analysis.report.schema import SCHEMA_VERSION, Report, build_report_data, write_report

__all__ = ["SCHEMA_VERSION", "Report", "build_report_data", "render_html", "write_report"]
