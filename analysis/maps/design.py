"""Per-angle terms of the per-pixel fits, derived from `analysis.models.evaluate` (the single source
of truth for every model) and checked, not assumed.

Both map models are log-linear in β = 1/(4 m²) at fixed n:

    ln M(θ_j; m, n) = c(m, n) + L_j(n) − β t_j                                               (D1)

(θ_j: the j-th measurement's (θi, θr, φr), any geometry. Co-located: t_j = tan²θ_j;
L_j = ln(1/cos θ_j) for vh-rough, Eq. 6; L_j(n) = 2 ln[1 − f(θ_j, n)] for fresnel-rough, Eq. 13).
c(m, n) does not depend on the angle and is absorbed by the free scale of each pixel.
From evaluations at two slopes m1, m2 (same n):

    t_j = −(ln M_j(m1) − ln M_j(m2)) / (β1 − β2),    L_j = ln M_j(m1) + β1 t_j       (up to constants)

and a third slope (and, for n, a second n) verifies (D1): the largest deviation is returned as
`structure_error` and a model that is not of this form raises ValueError. Angles at which the model
is zero or not finite (θ → 90°: the exponential underflows) are flagged unusable. Reference slopes
are large (2, 3, 5) so that exp(−t/(4m²)) stays representable up to θ ≈ 89°.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.maps.solve_corrected_bk import FresnelTable


def map_solver(model: str) -> str | None:
    """The per-pixel solver the registry names for `model` ("vh": closed-form V-H, "fresnel-bk":
    variable projection with the Fresnel table), None for an unknown model or one without."""
    from analysis.models import resolve

    try:
        return resolve(model).knowledge.map_solver
    except ValueError:
        return None


def map_models(solver: str | None = None) -> tuple[str, ...]:
    """Names and aliases of the registered models with a per-pixel solver (`solver`: only that one)."""
    from analysis.models import REGISTRY

    out: list[str] = []
    for spec in REGISTRY.values():
        s = spec.knowledge.map_solver
        if s is not None and (solver is None or s == solver):
            out += [spec.name, *spec.aliases]
    return tuple(out)


VH_MODELS = map_models("vh")
BK_MODELS = map_models("fresnel-bk")
MAP_MODELS = map_models()

_M_REF = (2.0, 3.0, 5.0)
_N_REF = 1.5
_TOL = 1e-7


@dataclass
class Design:
    """Angles (deg), usable flags, t_j, L_j (n-independent models) or the L_j(n) table."""

    model: str
    angles_deg: np.ndarray
    usable: np.ndarray
    t: np.ndarray
    offset: np.ndarray
    table: FresnelTable | None
    structure_error: float

    @property
    def fits_n(self) -> bool:
        """Whether the model has a refractive index to fit."""
        return self.table is not None


def _evaluate(
    model: str, angles: np.ndarray, theta_r: np.ndarray | None, phi_r: np.ndarray, **params: object
) -> np.ndarray:
    from analysis.models import evaluate

    if theta_r is None:
        out = evaluate(model, angles, **params)
    else:
        out = evaluate(model, angles, theta_r=theta_r, phi_r=phi_r, **params)
    return np.asarray(out, dtype=np.float64)


def _log_model(
    model: str, angles: np.ndarray, theta_r: np.ndarray | None, phi_r: np.ndarray, **params: object
) -> np.ndarray:
    raw = _evaluate(model, angles, theta_r, phi_r, **params)
    vals = np.broadcast_to(raw, np.broadcast_shapes(raw.shape, angles.shape))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((vals > 0) & np.isfinite(vals), np.log(np.where(vals > 0, vals, 1.0)), -np.inf)


def _extract(logs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
    """t, L from the first two reference slopes; the third checks (D1). Entries must be finite."""
    b = [0.25 / m**2 for m in _M_REF]
    t = -(logs[0] - logs[1]) / (b[0] - b[1])
    t = t - t.min()
    lj = logs[0] + b[0] * t
    pred = lj - b[2] * t
    dev = logs[2] - pred
    err = float(np.max(np.abs(dev - dev.mean()))) if dev.size else 0.0
    return t, lj, err


def build_design(
    model: str,
    angles_deg: np.ndarray,
    theta_r_deg: np.ndarray | float | None = None,
    phi_r_deg: np.ndarray | float = 180.0,
    n_bounds: tuple[float, float] = (1.0001, 3.0),
    n_nodes: int = 801,
) -> Design:
    """The per-angle terms of MODEL at the given incidence angles θi (deg); see module docstring.

    theta_r_deg, phi_r_deg: each measurement's θr and φr (deg; scalars or one per angle, from
    `analysis.models.measurement_angles`); theta_r_deg None: co-located (θr = θi, φr = 180°).
    Raises ValueError for a model that is not a map model or not of the form (D1)."""
    solver = map_solver(model)
    if solver is None:
        raise ValueError(
            f"--map: model {model!r} has no per-pixel solver (choose from {', '.join(map_models())})"
        )
    ang = np.asarray(angles_deg, dtype=np.float64)
    tr = (
        None if theta_r_deg is None else np.broadcast_to(np.asarray(theta_r_deg, dtype=np.float64), ang.shape)
    )
    pr = np.broadcast_to(np.asarray(phi_r_deg, dtype=np.float64), ang.shape)
    fits_n = solver == "fresnel-bk"
    extra = {"n": _N_REF} if fits_n else {}
    logs = [_log_model(model, ang, tr, pr, slope=m, **extra) for m in _M_REF]
    usable = np.all([np.isfinite(lg) for lg in logs], axis=0)
    if np.count_nonzero(usable) < (3 if fits_n else 2):
        raise ValueError(f"{model}: fewer usable angles than parameters among {ang.tolist()} deg")
    t = np.zeros_like(ang)
    offset = np.zeros_like(ang)
    tu, lu, err = _extract([lg[usable] for lg in logs])
    scale = 1.0 + float(np.max(np.abs(lu)))
    if err > _TOL * scale:
        raise ValueError(f"{model}: ln I is not linear in 1/(4 m^2) at fixed n (deviation {err:.2e})")
    t[usable], offset[usable] = tu, lu
    table = None
    if fits_n:
        tru = None if tr is None else tr[usable]
        other = [_log_model(model, ang[usable], tru, pr[usable], slope=m, n=2.2) for m in _M_REF]
        t2, _, err2 = _extract(other)
        err = max(err, err2, float(np.max(np.abs(t2 - tu))) / (1.0 + float(tu.max())))
        if err > _TOL * scale:
            raise ValueError(
                f"{model}: the angular decay depends on n (deviation {err:.2e}); no separable fit"
            )
        n_grid = FresnelTable.grid(n_bounds, n_nodes)
        b0 = 0.25 / _M_REF[0] ** 2
        try:
            lv = _log_model(
                model,
                ang[usable][None, :],
                None if tru is None else tru[None, :],
                pr[usable][None, :],
                slope=_M_REF[0],
                n=n_grid[:, None],
            )
            if lv.shape != (n_nodes, int(usable.sum())):
                raise ValueError("no broadcasting over n")
        except (ValueError, TypeError):
            lv = np.stack(
                [_log_model(model, ang[usable], tru, pr[usable], slope=_M_REF[0], n=float(v)) for v in n_grid]
            )
        if not np.all(np.isfinite(lv)):
            raise ValueError(f"{model}: the model is zero or not finite for some n in {n_bounds}")
        lv = lv + b0 * tu[None, :]
        lv = lv - lv[:, :1]  # remove the angle-independent c(n): the scale absorbs it
        values = np.zeros((n_nodes, ang.size))
        values[:, usable] = lv
        table = FresnelTable(n_grid, values)
        offset = np.zeros_like(ang)
    return Design(model, ang, usable, t, offset, table, err)
