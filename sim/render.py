"""The renderer: expected photo-electron rate of every pixel of a simulated frame.

Units: photo-electrons per second per pixel (e-/s), before PRNU, dark current and noise, which the
sensor model (`sim.sensor`) adds. The sample's radiance is eq. G2 of `sim.scene`; the background is
the constant `light.background_e_per_s`.

Pixel grid: pixel (row r, column j) covers x in [j, j+1], y in [r, r+1] (pixel units); the rotation
axis projects onto the image centre x = w/2 and the sample's centre onto (w/2, h/2).

Orthographic camera (default). The sample is a rectangle of W x H mm; at stage angle theta its
width projects to W cos(theta - alpha) / mm_per_px pixels (R1), its height to H / mm_per_px. Texels
are `mm_per_px` wide in u and one pixel row high in v (a texel per pixel at 0 deg). A pixel's value
is the exact area average of the piecewise-constant texel radiance M over the pixel's footprint on
the sample (R2). Pixel column j spans texel coordinates [s0, s1] (s1 - s0 = 1/c before clipping):

    P[r, j] = rowcov[r] * c * sum_k |[s0, s1] & [k, k+1]| M[r, k] + bg * (1 - rowcov[r] colcov[j])  (R2)
    s = (x - w/2) / c + W / (2 mm_per_px),   colcov[j] = c (s1 - s0) <= 1

with s clipped to the sample and c = cos(theta - alpha); the sum runs over the ceil(1/c) + 1 texels
a pixel can overlap, as that many gathers of whole texel columns (an untextured sample needs one
row only). The background term touches only the edge rows and columns. This is the
analytic anti-aliasing ("analytic", the default): edge columns get their exact coverage and a
foreshortened texture is box-filtered exactly. "supersample" point-samples N x N sub-pixels instead
(N = sensor.supersampling); it is kept as the baseline of the benchmark. The model is evaluated
once per frame, or once per distinct slope when a slope map is on.

Pinhole camera (option). Centre of projection at distance D = geometry.distance_mm from the axis,
focal length f = D / mm_per_px pixels (so mm_per_px holds on the axis). For the image column
x' = x - w/2 a ray meets the sample at (P1)

    u(x') = D x' / (f c - x' s),   v(x', y') = D c y' / (f c - x' s),   x'(u) = f c u / (D + u s)

with s = sin(theta - alpha): the sample's vertical edges stay vertical, its top and bottom edges
slant. Only then are the angles computed per pixel: V = (f d_c - x' e_x - y' e_y) / |.|,
cos theta_r = (f c - x' s) / sqrt(f^2 + x'^2 + y'^2), theta_i = |theta| (collimated light), and
phi_r from the tangent-plane projections of L and V. Columns are box-filtered exactly along u
(through the running integral of M along u); the row coverage of the slanted top and bottom
edges is taken at each column's centre, and the texture is sampled at the texel row under each
pixel centre (the supersampling knob does not apply to the pinhole).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from analysis.models.geometry import COLOCATED, RigGeometry
from sim.config import SceneConfig
from sim.scene import FrameGeometry, base_slope, frame_geometry, model_factor
from sim.texture import albedo_texture, slope_multiplier


@dataclass
class Radiance:
    """A rendered frame in sparse form: a constant background and the sample's bounding box.

    patch (float32, e-/s) covers rows y0:y0+patch.shape[0], columns x0:x0+patch.shape[1] and already
    blends the background into partially covered edge pixels; None when nothing of the sample shows.
    """

    shape: tuple[int, int]
    background: float
    y0: int
    x0: int
    patch: np.ndarray | None
    geometry: FrameGeometry

    def to_array(self) -> np.ndarray:
        """The full frame (float32, e-/s per pixel)."""
        out = np.full(self.shape, self.background, dtype=np.float32)
        if self.patch is not None:
            ph, pw = self.patch.shape
            out[self.y0 : self.y0 + ph, self.x0 : self.x0 + pw] = self.patch
        return out


class Renderer:
    """Precomputes a scene's texture and running integrals; `radiance(angle)` renders a frame."""

    def __init__(self, scene: SceneConfig, rig: RigGeometry = COLOCATED) -> None:
        self.scene = scene
        self.rig = rig
        sensor, geo = scene.sensor, scene.geometry
        self.h, self.w = sensor.height, sensor.width
        self.p = geo.mm_per_px
        self.W, self.H = scene.sample.width_mm, scene.sample.height_mm
        self.background = float(scene.light.background_e_per_s)
        model_factor(scene.material, 0.0)  # fails early if the model cannot be normalised (G2)
        if geo.projection == "pinhole" and geo.distance_mm <= 0.5 * math.hypot(self.W, self.H):
            raise ValueError(
                f"scene.geometry.distance_mm = {geo.distance_mm}: the pinhole must lie outside the sample"
            )
        # rows (fixed: rotation about the vertical axis does not foreshorten v)
        top = self.h / 2 - self.H / (2 * self.p)
        bottom = self.h / 2 + self.H / (2 * self.p)
        self.top, self.bottom = top, bottom
        self.r0 = max(int(math.floor(top)), 0)
        self.r1 = min(int(math.ceil(bottom)), self.h)
        r = np.arange(self.r0, self.r1, dtype=float)
        lo, hi = np.maximum(r, top), np.minimum(r + 1.0, bottom)
        self.rowcov = np.clip(hi - lo, 0.0, 1.0)
        v_mm = ((lo + hi) / 2 - self.h / 2) * self.p
        # texel columns along u
        self.s_max = self.W / self.p
        self.nu = max(int(math.ceil(self.s_max - 1e-9)), 1)
        k = np.arange(self.nu, dtype=float)
        centre = k + 0.5
        centre[-1] = ((self.nu - 1) + self.s_max) / 2  # the last texel may be partial
        u_mm = centre * self.p - self.W / 2
        self.u_mm, self.v_mm = u_mm, v_mm
        tex = albedo_texture(scene.texture, u_mm, v_mm, scene.seed)
        self.base = (scene.light.electrons_per_s * scene.sample.albedo) * tex  # M without the model
        self.base32 = self.base.astype(np.float32)
        self.rank1 = scene.texture.kind == "none" or scene.texture.contrast == 0.0
        self.rank1 = self.rank1 and scene.texture.slope_map in ("none", "gradient")
        if self.rank1:  # all rows equal: keep one
            self.base32 = self.base32[:1]
        self._K0: np.ndarray | None = None
        self.slope_map = scene.texture.slope_map != "none" and scene.texture.slope_map_amplitude > 0
        if self.slope_map:
            base_slope(scene.material)  # raises a ValueError when the material has no slope
            if scene.texture.slope_map == "gradient":
                mult = slope_multiplier(
                    scene.texture, u_mm[None, :], v_mm[:1, None], self.W, self.H, scene.seed
                )
                if not self.rank1:
                    mult = np.broadcast_to(mult, self.base.shape)
            else:
                mult = slope_multiplier(
                    scene.texture, u_mm[None, :], v_mm[:, None], self.W, self.H, scene.seed
                )
            self.mult_values, inverse = np.unique(mult, return_inverse=True)
            self.mult_index = inverse.reshape(mult.shape)

    # ------------------------------------------------------------------ public
    def radiance(
        self, angle_deg: float, antialias: str | None = None, supersampling: int | None = None
    ) -> Radiance:
        """Render the frame at stage angle `angle_deg` (degrees)."""
        geom = frame_geometry(self.scene, angle_deg, self.rig)
        if not geom.visible or self.r1 <= self.r0:
            return Radiance((self.h, self.w), self.background, 0, 0, None, geom)
        if self.scene.geometry.projection == "pinhole":
            return self._pinhole(geom)
        mode = antialias or self.scene.sensor.antialias
        n = supersampling or self.scene.sensor.supersampling
        M, scale = self._texel_radiance(geom)
        if mode == "supersample":
            return self._ortho_supersample(geom, M, scale, n)
        return self._ortho_analytic(geom, M, scale)

    def bbox_px(self, angle_deg: float) -> tuple[float, float, float, float] | None:
        """(x_left, x_right, y_top, y_bottom) of the sample in pixel-edge coordinates, None if unseen."""
        geom = frame_geometry(self.scene, angle_deg, self.rig)
        if not geom.visible:
            return None
        if self.scene.geometry.projection == "pinhole":
            c, s, D, f = geom.cos_proj, geom.sin_proj, self.scene.geometry.distance_mm, self._focal()
            xl = f * c * (-self.W / 2) / (D - self.W / 2 * s)
            xr = f * c * (self.W / 2) / (D + self.W / 2 * s)
            half = max(self.H * (f * c - x * s) / (2 * D * c) for x in (xl, xr))
            return (self.w / 2 + xl, self.w / 2 + xr, self.h / 2 - half, self.h / 2 + half)
        hw = self.W * geom.cos_proj / (2 * self.p)
        return (self.w / 2 - hw, self.w / 2 + hw, self.top, self.bottom)

    # ------------------------------------------------------------------ internals
    @property
    def K0(self) -> np.ndarray:
        """Running integral of the texel radiance along u (pinhole path)."""
        if self._K0 is None:
            self._K0 = _running_integral(self.base)
        return self._K0

    def _focal(self) -> float:
        return self.scene.geometry.distance_mm / self.p

    def _colocated_or_bistatic(self, geom: FrameGeometry) -> tuple[float | None, float]:
        return (None, 180.0) if geom.colocated else (geom.theta_r, geom.phi_r)

    def _texel_radiance(self, geom: FrameGeometry) -> tuple[np.ndarray, float]:
        """(texel radiance without the frame's scalar model factor, that factor): M = M0 * f."""
        theta_r, phi_r = self._colocated_or_bistatic(geom)
        if not geom.lit:
            return self.base32, 0.0
        if not self.slope_map:
            f = float(model_factor(self.scene.material, geom.theta_i, theta_r, phi_r))
            _check_finite(f, geom)
            return self.base32, f
        f_values = model_factor(
            self.scene.material, geom.theta_i, theta_r, phi_r, multiplier=self.mult_values
        )
        _check_finite(f_values, geom)
        base = self.base[:1] if self.rank1 else self.base
        return (base * f_values[self.mult_index]).astype(np.float32), 1.0

    def _columns(self, geom: FrameGeometry) -> tuple[int, int]:
        hw = self.W * geom.cos_proj / (2 * self.p)
        j0 = max(int(math.floor(self.w / 2 - hw)), 0)
        j1 = min(int(math.ceil(self.w / 2 + hw)), self.w)
        return j0, max(j1, j0)

    def _ortho_analytic(self, geom: FrameGeometry, M: np.ndarray, scale: float) -> Radiance:
        """Eq. R2 as a sum over the texels a pixel overlaps: P = sum_q w_q M[:, k0 + q] (+ edges)."""
        c = geom.cos_proj
        j0, j1 = self._columns(geom)
        if j1 <= j0:
            return Radiance((self.h, self.w), self.background, 0, 0, None, geom)
        xb = np.arange(j0, j1 + 1, dtype=float)
        s = np.clip((xb - self.w / 2) / c + self.s_max / 2, 0.0, self.s_max)
        s0, s1 = s[:-1], s[1:]
        colcov = np.minimum(c * (s1 - s0), 1.0)
        k0 = np.minimum(np.floor(s0), self.nu - 1).astype(np.intp)
        span = int(np.max(np.ceil(s1) - k0)) if len(k0) else 1
        rows, ncols = len(self.rowcov), j1 - j0
        if M.shape[0] == 1:  # every row alike up to rowcov: one row, then broadcast
            col = np.zeros(ncols)
            m_u = M[0].astype(float)
            for q in range(max(span, 1)):
                w, k = _overlap(k0 + q, s0, s1, self.nu)
                col += w * m_u[k]
            col *= c * scale
            patch = np.empty((rows, ncols), dtype=np.float32)
            patch[:] = (col + self.background * (1.0 - colcov)).astype(np.float32)
        else:
            patch = np.zeros((rows, ncols), dtype=np.float32)
            term = np.empty((rows, ncols), dtype=np.float32)
            for q in range(max(span, 1)):
                w, k = _overlap(k0 + q, s0, s1, self.nu)
                w *= c * scale
                if not np.any(w):
                    continue
                np.take(M, k, axis=1, out=term)
                term *= w.astype(np.float32)
                patch += term
            edge_cols = np.flatnonzero(colcov < 1.0)
            if len(edge_cols):
                patch[:, edge_cols] += (self.background * (1.0 - colcov[edge_cols])).astype(np.float32)
        # partial top/bottom rows: scale the sample part by rowcov, blend the background
        for i in np.flatnonzero(self.rowcov < 1.0):
            bg_col = self.background * (1.0 - colcov)
            patch[i] = self.rowcov[i] * (patch[i] - bg_col) + self.background * (
                1.0 - self.rowcov[i] * colcov
            )
        return Radiance((self.h, self.w), self.background, self.r0, j0, patch, geom)

    def _ortho_supersample(self, geom: FrameGeometry, M: np.ndarray, scale: float, n: int) -> Radiance:
        c = geom.cos_proj
        j0, j1 = self._columns(geom)
        if j1 <= j0:
            return Radiance((self.h, self.w), self.background, 0, 0, None, geom)
        M = np.broadcast_to(M, (len(self.rowcov), M.shape[1]))
        sub = (np.arange(n) + 0.5) / n
        x = (np.arange(j0, j1, dtype=float)[:, None] + sub[None, :]).ravel()
        s = (x - self.w / 2) / c + self.s_max / 2
        inside = (s >= 0.0) & (s < self.s_max)
        k = np.clip(np.floor(s), 0, self.nu - 1).astype(np.intp)
        vals = np.where(inside[None, :], M[:, k] * np.float32(scale), np.float32(0.0))
        ncol = j1 - j0
        sample = vals.reshape(M.shape[0], ncol, n).mean(axis=2)
        colcov = inside.reshape(ncol, n).mean(axis=1)
        ry = np.arange(self.r0, self.r1, dtype=float)[:, None] + sub[None, :]
        rowcov = ((ry >= self.top) & (ry < self.bottom)).mean(axis=1)
        cov = rowcov[:, None] * colcov[None, :]
        patch = rowcov[:, None] * sample + self.background * (1.0 - cov)
        return Radiance((self.h, self.w), self.background, self.r0, j0, patch.astype(np.float32), geom)

    def _pinhole(self, geom: FrameGeometry) -> Radiance:
        c, s = geom.cos_proj, geom.sin_proj
        D, f = self.scene.geometry.distance_mm, self._focal()
        bbox = self.bbox_px(geom.stage_deg)
        assert bbox is not None
        xl, xr, yt, yb = bbox
        j0, j1 = max(int(math.floor(xl)), 0), min(int(math.ceil(xr)), self.w)
        r0, r1 = max(int(math.floor(yt)), 0), min(int(math.ceil(yb)), self.h)
        if j1 <= j0 or r1 <= r0:
            return Radiance((self.h, self.w), self.background, 0, 0, None, geom)
        # columns: exact coverage and box filter along u
        xb = np.arange(j0, j1 + 1, dtype=float) - self.w / 2
        ub = D * xb / (f * c - xb * s)
        sb = np.clip(ub / self.p + self.s_max / 2, 0.0, self.s_max)
        xc = np.arange(j0, j1, dtype=float) + 0.5 - self.w / 2
        denom = f * c - xc * s
        colwidth_tex = np.diff(D * xb / (f * c - xb * s)) / self.p  # texels per pixel (unclipped)
        colcov = np.minimum(np.diff(sb) / colwidth_tex, 1.0)
        # rows: coverage of the slanted top/bottom edge at the column centre
        half = self.H * denom / (2 * D * c)  # half height in px at each column
        yr = np.arange(r0, r1, dtype=float) - self.h / 2
        rowcov = np.clip(
            np.minimum(yr[:, None] + 1.0, half[None, :]) - np.maximum(yr[:, None], -half[None, :]), 0, 1
        )
        # texel row of each pixel centre
        yc = yr + 0.5
        v_mm = D * c * yc[:, None] / denom[None, :]
        tex_row = np.clip(
            np.floor(v_mm / self.p + self.h / 2).astype(np.intp) - self.r0, 0, len(self.rowcov) - 1
        )
        kl = np.minimum(np.floor(sb[:-1]), self.nu - 1).astype(np.intp)
        kr = np.minimum(np.floor(sb[1:]), self.nu - 1).astype(np.intp)
        il = self.K0[tex_row, kl[None, :]] + (sb[:-1] - kl)[None, :] * self.base[tex_row, kl[None, :]]
        ir = self.K0[tex_row, kr[None, :]] + (sb[1:] - kr)[None, :] * self.base[tex_row, kr[None, :]]
        width = np.diff(sb)
        boxed = np.divide(ir - il, width[None, :], out=np.zeros_like(il), where=width[None, :] > 0)
        # per-pixel angles (P1)
        r = np.sqrt(f * f + xc[None, :] ** 2 + yc[:, None] ** 2)
        cos_r = denom[None, :] / r
        theta_r = np.degrees(np.arccos(np.clip(cos_r, 0.0, 1.0)))
        th = math.radians(geom.stage_deg)
        lt = np.array([-math.sin(th), 0.0])  # L in the tangent basis (t_u, e_y)
        vt_u = (-f * s - xc[None, :] * c) / r
        vt_v = -yc[:, None] / r
        dot = lt[0] * vt_u
        norm = abs(lt[0]) * np.hypot(vt_u, vt_v)
        cos_between = np.divide(dot, norm, out=np.ones_like(dot * vt_v), where=norm > 1e-15)
        phi_r = np.degrees(np.arccos(np.clip(-cos_between, -1.0, 1.0)))
        mult = None
        if self.slope_map:
            u_c = D * xc / denom
            mult = slope_multiplier(self.scene.texture, u_c[None, :], v_mm, self.W, self.H, self.scene.seed)
        if geom.lit:
            fpix = model_factor(self.scene.material, geom.theta_i, theta_r, phi_r, multiplier=mult)
            _check_finite(fpix, geom)
        else:
            fpix = np.zeros_like(theta_r)
        cov = rowcov * colcov[None, :]
        patch = cov * boxed * fpix + self.background * (1.0 - cov)
        return Radiance((self.h, self.w), self.background, r0, j0, patch.astype(np.float32), geom)


def _running_integral(M: np.ndarray) -> np.ndarray:
    """K[r, k] = sum_{j<k} M[r, j] (texel width 1), with K[:, 0] = 0: shape (rows, cols + 1)."""
    K = np.zeros((M.shape[0], M.shape[1] + 1))
    np.cumsum(M, axis=1, out=K[:, 1:])
    return K


def _overlap(k: np.ndarray, s0: np.ndarray, s1: np.ndarray, nu: int) -> tuple[np.ndarray, np.ndarray]:
    """Length of [s0, s1] inside texel k (0 beyond the last texel) and k clamped for indexing."""
    w = np.clip(np.minimum(k + 1.0, s1) - np.maximum(k, s0), 0.0, None)
    w[k >= nu] = 0.0
    return w, np.minimum(k, nu - 1)


def _check_finite(value: np.ndarray | float, geom: FrameGeometry) -> None:
    if not np.all(np.isfinite(value)):
        raise ValueError(
            f"scene.material: the model is not finite at theta_i = {geom.theta_i} deg, "
            f"theta_r = {geom.theta_r} deg"
        )


@functools.lru_cache(maxsize=8)
def _renderer_for(scene_json: str, rig: RigGeometry) -> Renderer:
    return Renderer(SceneConfig.model_validate_json(scene_json), rig)


def renderer(scene: SceneConfig, rig: RigGeometry = COLOCATED) -> Renderer:
    """A (cached) Renderer for `scene` seen by `rig` (the config's [geometry])."""
    return _renderer_for(scene.model_dump_json(), rig)


def render(
    scene: SceneConfig,
    angle_deg: float,
    antialias: str | None = None,
    supersampling: int | None = None,
    rig: RigGeometry = COLOCATED,
) -> Radiance:
    """The frame at stage angle `angle_deg` (degrees) in sparse form (see `Radiance`)."""
    return renderer(scene, rig).radiance(angle_deg, antialias, supersampling)


def render_radiance(
    scene: SceneConfig,
    angle_deg: float,
    antialias: str | None = None,
    supersampling: int | None = None,
    rig: RigGeometry = COLOCATED,
) -> np.ndarray:
    """Expected photo-electron rate (e-/s) of every pixel at stage angle `angle_deg` (float32, H x W).

    Sample pixels follow eq. G2 of `sim.scene` (E * albedo * texture * f(theta)/f(0)), blended with
    the background `light.background_e_per_s` by their exact coverage (eq. R2). At 90 deg (edge-on)
    the frame is background only.
    """
    return render(scene, angle_deg, antialias, supersampling, rig).to_array()


def sample_bbox_px(
    scene: SceneConfig, angle_deg: float, rig: RigGeometry = COLOCATED
) -> tuple[float, float, float, float] | None:
    """(x_left, x_right, y_top, y_bottom) of the sample in pixel-edge coordinates; None when unseen."""
    return renderer(scene, rig).bbox_px(angle_deg)


def true_slope_map(scene: SceneConfig, shape: tuple[int, int]) -> np.ndarray:
    """The ground-truth RMS slope m(u, v) (eq. S1 of `sim.texture`) on a (rows, cols) grid.

    Cell (i, j) is centred at v = -H/2 + (i + 0.5) H / rows, u = -W/2 + (j + 0.5) W / cols: row 0 is
    the top of the sample, column 0 its left edge as seen at 0 deg (the sample's bounding box in the
    0 deg frame, see `sample_bbox_px`). Without a slope map every cell holds the material's slope.
    """
    rows, cols = int(shape[0]), int(shape[1])
    if rows <= 0 or cols <= 0:
        raise ValueError(f"true_slope_map: shape must be positive (got {shape!r})")
    W, H = scene.sample.width_mm, scene.sample.height_mm
    u = -W / 2 + (np.arange(cols) + 0.5) * W / cols
    v = -H / 2 + (np.arange(rows) + 0.5) * H / rows
    m0 = base_slope(scene.material)
    return m0 * slope_multiplier(scene.texture, u[None, :], v[:, None], W, H, scene.seed)
