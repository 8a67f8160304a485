"""Machine-readable benchmark figures (issue 13 item 4, bench/figures.py): every bench that
writes a table, the CUReT one and the soak included, has a figures JSON whose figures carry a
definition, and a verdict wherever a target is given."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "bench" / "results"


def _figures_module():
    spec = importlib.util.spec_from_file_location("bench_figures", ROOT / "bench" / "figures.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def test_every_named_bench_has_figures_with_definitions_and_verdicts():
    for name in ("curet", "response", "live", "raw_decode", "soak"):
        doc = json.loads((RESULTS / f"{name}.json").read_text())
        assert doc["bench"] == name and doc["figures"], name
        for f in doc["figures"]:
            assert f["definition"] and f["name"], (name, f)
            values = f["value"] if isinstance(f["value"], list) else [f["value"]]
            assert all(isinstance(v, float | int) and math.isfinite(v) for v in values), (name, f)
            assert (f["met"] is None) == (f["target"] is None), (name, f)


def test_figures_json_without_markdown_links_its_source(tmp_path):
    figures = _figures_module()
    fig = figures.figure("x", 3, "of 3", "what is counted", "all", True)
    figures.save_figures("soak", "Soak (10 sweeps)", [fig], tmp_path, source="bench/RELIABILITY.md")
    (line, item) = figures.readme_section(tmp_path)
    assert "`bench/RELIABILITY.md`" in line and "results/soak.md" not in line
    assert item.strip() == "- x: 3 of 3 (what is counted). Target all: met in that run."
