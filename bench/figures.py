"""Machine-readable benchmark figures and the README section made from them.

A benchmark's `main()` returns its Markdown section, or `(section, figures)` where figures is a
list of `figure(...)` dicts. `save(name, result)` writes `bench/results/NAME.md` and, with figures,
`bench/results/NAME.json`:

    {"bench": NAME, "title": ..., "generated": "YYYY-MM-DD HH:MM UTC",
     "figures": [{"name", "value", "unit", "definition", "target", "met"}, ...]}

value: a number, or [low, high] for a range over the bench's cases; unit: a string ("" for a pure
number); definition: what is measured, in one sentence (how the number is computed); target: the
target as text, or null when there is none; met: true / false in that run, null without a target.

`readme_section(results_dir)` turns every NAME.json into one README line per figure and
`update_readme(readme, lines)` puts them between the markers <!-- figures:begin --> and
<!-- figures:end --> (`python bench/run_all.py --collect`).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

BEGIN = "<!-- figures:begin -->"
END = "<!-- figures:end -->"


def figure(
    name: str,
    value: float | tuple[float, float] | list[float],
    unit: str,
    definition: str,
    target: str | None = None,
    met: bool | None = None,
) -> dict[str, Any]:
    """One figure (module docstring); a range is given as (low, high)."""
    if isinstance(value, tuple | list):
        lo, hi = (float(v) for v in value)
        val: float | list[float] = [min(lo, hi), max(lo, hi)]
    else:
        val = float(value)
    return {"name": name, "value": val, "unit": unit, "definition": definition, "target": target,
            "met": None if met is None else bool(met)}


def save(name: str, result: str | tuple[str, list[dict[str, Any]]], results: Path, title: str = "") -> None:
    """Write results/NAME.md and, when the bench gave figures, results/NAME.json."""
    results.mkdir(parents=True, exist_ok=True)
    text, figs = (result, None) if isinstance(result, str) else result
    (results / f"{name}.md").write_text(text.rstrip() + "\n")
    if figs is not None:
        save_figures(name, title or _title(text, name), figs, results)


def save_figures(
    name: str, title: str, figs: list[dict[str, Any]], results: Path, source: str | None = None
) -> Path:
    """Write results/NAME.json alone (module docstring), for a run whose Markdown lives elsewhere
    (`source`, relative to the repository: bench/soak.py writes bench/RELIABILITY.md); the path written."""
    results.mkdir(parents=True, exist_ok=True)
    doc = {
        "bench": name,
        "title": title,
        "generated": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        **({"source": source} if source else {}),
        "figures": figs,
    }
    path = results / f"{name}.json"
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def _title(text: str, name: str) -> str:
    for line in text.splitlines():
        if line.startswith("#"):
            return line.lstrip("#").strip()
    return name


def _fmt(v: float) -> str:
    if v == 0 or not math.isfinite(v):
        return str(v)
    a = abs(v)
    if a >= 1e5 or a < 1e-3:
        return f"{v:.2g}"
    if a >= 100:
        return f"{v:,.0f}"
    return f"{v:.3g}"


def line(fig: dict[str, Any]) -> str:
    """'name: value unit (definition). Target ...: met.' for one figure."""
    v = fig["value"]
    val = f"{_fmt(v[0])}–{_fmt(v[1])}" if isinstance(v, list) else _fmt(v)
    unit = f" {fig['unit']}" if fig.get("unit") else ""
    text = f"{fig['name']}: {val}{unit} ({fig['definition'].rstrip('.')})."
    if fig.get("target"):
        verdict = {True: "met", False: "**not met**", None: "not judged"}[fig.get("met")]
        text += f" Target {fig['target']}: {verdict} in that run."
    return text


def readme_section(results: Path) -> list[str]:
    """One Markdown bullet per figure of every results/*.json, grouped by benchmark."""
    out = []
    for path in sorted(results.glob("*.json")):
        doc = json.loads(path.read_text())
        figs = doc.get("figures") or []
        if not figs:
            continue
        src = doc.get("source") or f"bench/results/{path.stem}.md"
        out.append(f"- **{doc.get('title', doc.get('bench'))}** (`{src}`, "
                   f"{doc.get('generated', '')}):")
        out += [f"  - {line(f)}" for f in figs]
    return out


def update_readme(readme: Path, lines: list[str]) -> bool:
    """Replace the text between the markers by `lines`; False (README unchanged) without markers."""
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        return False
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(head + BEGIN + "\n" + "\n".join(lines) + "\n" + END + tail)
    return True
