"""Regime warnings: each fitted model's validity predicate (registry `ModelKnowledge.validity`)
evaluated at the measurements where the data are informative (value >= 5 % of the peak).

The predicate reads the parameters it `needs` (sigma and wavelength for the B-K closed forms, with
g = (2 pi sigma / lambda)^2 (cos ti + cos tr)^2) from the model's own fit when it has them, and from
the best-AIC fit of a model valid for every roughness (`universal`, the full series) otherwise, or in
addition: a slightly-rough fit can sit at small g on data that the series says are rough. That
reference's non-identifiable values count too: an undetermined sigma of a very-rough curve is large,
an undetermined sigma of a slightly-rough curve small. Without any source the model's `unchecked`
line is reported.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from analysis.fitting.result import FitResult
from analysis.models import resolve
from analysis.models.geometry import cosd


def _cosines(r: FitResult) -> tuple[np.ndarray, np.ndarray]:
    mask = r.informative if r.informative.size == r.theta_i.size and r.informative.any() else slice(None)
    return cosd(r.theta_i[mask]), cosd(r.theta_r[mask])


def regime_warnings(results: Mapping[str, FitResult]) -> list[str]:
    """Append each model's regime warnings to its fit's `warnings`; return them as "name: text"."""
    out: list[str] = []
    universal = [r for r in results.values() if r.ok and resolve(r.canonical).knowledge.universal]
    ref = min(universal, key=lambda r: r.aic) if universal else None
    for name, r in results.items():
        validity = resolve(r.canonical).knowledge.validity if r.ok else None
        if validity is None:
            continue
        ci, cr = _cosines(r)
        own = {**r.fixed, **r.non_identifiable, **r.shape_values}
        msgs: list[str] = []
        has_own = all(k in own for k in validity.needs)
        if has_own:
            msg = validity.check(own, ci, cr)
            if msg:
                msgs.append(msg)
        if ref is not None and ref is not r:
            rp = {**ref.fixed, **ref.non_identifiable, **ref.shape_values}
            if all(k in rp for k in validity.needs):
                msg = validity.check(rp, ci, cr)
                if msg:
                    msgs.append(f"{msg} (judged by the {ref.model} fit)")
        elif not has_own and validity.unchecked:
            msgs.append(validity.unchecked)
        for msg in msgs:
            r.warnings.append(msg)
            out.append(f"{name}: {msg}")
    return out
