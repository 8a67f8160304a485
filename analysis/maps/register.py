"""Resample every frame into the sample's own coordinates (u, v).

The sample rotates about a vertical axis, so at stage angle θ its image is W0·cos θ pixels wide and
H pixels high (orthographic view): pixel (u, v) of the sample is a different image pixel at every
angle. With the sample's box at angle θ given by its edges x0 < x1, y0 < y1 (continuous pixel
coordinates: pixel i covers [i, i + 1)), the sample point (u, v) ∈ [0, 1]² lies at

    x = x0 + u (x1 − x0),     y = y0 + v (y1 − y0)                                             (R1)

and every output pixel samples the frame there by bilinear interpolation (cv2.remap, float32).
An inset (fraction of the sample, the same at every angle) keeps the output away from the edge
pixels, which mix sample and background: a margin of `margin_px` image pixels at the narrowest
usable angle. Masked pixels (saturated, clipped) are carried through as NaN: any output pixel with
a masked pixel among its interpolation neighbours is masked.

Boxes come from the caller, or from `analysis.window.locate_windows` (detected per frame, the
geometry W0 cos θ where detection fails) refined to sub-pixel edges from the column and row
profiles (`refine_box`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SampleBox:
    """Sample edges in continuous image coordinates [px] (pixel i spans [i, i + 1)) and its source."""

    x0: float
    y0: float
    x1: float
    y1: float
    source: str = "given"

    @property
    def width(self) -> float:
        """x1 − x0 [px]."""
        return self.x1 - self.x0

    @property
    def height(self) -> float:
        """y1 − y0 [px]."""
        return self.y1 - self.y0


def _edge_coverage(profile: np.ndarray, lo: int, hi: int) -> tuple[float, float] | None:
    """Sub-pixel edges of the bright run [lo, hi) of a 1-D profile from the partial coverage of the
    edge pixels: coverage c = (p − background) / (local sample level − background), and an edge at
    e leaves Σ c = (lo + 2) − e over the four pixels [lo − 2, lo + 2)."""
    n = profile.size
    if hi - lo < 10 or lo < 3 or hi > n - 3:
        return None
    outside = np.concatenate([profile[: max(lo - 3, 0)], profile[min(hi + 3, n) :]])
    if outside.size < 2:
        return None
    bg = float(np.median(outside))
    fg_l = float(np.median(profile[lo + 2 : lo + 5]))
    fg_r = float(np.median(profile[hi - 5 : hi - 2]))
    spread = float(np.std(outside)) + 1e-12
    if fg_l - bg < 10 * spread or fg_r - bg < 10 * spread:
        return None
    cl = np.clip((profile[lo - 2 : lo + 2] - bg) / (fg_l - bg), 0.0, 1.0)
    cr = np.clip((profile[hi - 2 : hi + 2] - bg) / (fg_r - bg), 0.0, 1.0)
    return (lo + 2) - float(cl.sum()), (hi - 2) + float(cr.sum())


def refine_box(image: np.ndarray, bbox: tuple[int, int, int, int], source: str = "detected") -> SampleBox:
    """Sub-pixel edges of an integer bounding box (x0, y0, x1, y1; exclusive ends) of a bright
    sample on a darker background; keeps the integer edges where the profile is too weak."""
    x0, y0, x1, y1 = bbox
    img = np.asarray(image)  # profiles accumulate in float64; the frame is not copied
    ex = (float(x0), float(x1))
    ey = (float(y0), float(y1))
    if y1 - y0 > 6:
        cols = img[y0 + 3 : y1 - 3].mean(axis=0, dtype=np.float64)
        ex = _edge_coverage(cols, x0, x1) or ex
    if x1 - x0 > 6:
        rows = img[:, x0 + 3 : x1 - 3].mean(axis=1, dtype=np.float64)
        ey = _edge_coverage(rows, y0, y1) or ey
    return SampleBox(ex[0], ey[0], ex[1], ey[1], source)


# Frames are detected at a reduced size (block means, the shorter side >= this many pixels) and
# their edges refined at full resolution: detection's filters and labelling cost ~50 ms per 2 MP
# frame at full size.
DETECT_PIXELS = 400


def _reduce(image: np.ndarray, f: int) -> np.ndarray:
    """f x f block means of an image (edge remainders dropped), float32.

    Bit for bit `x.reshape(h/f, f, w/f, f).mean(axis=(1, 3))`: numpy sums each block row's f
    pixels in order, then the f row sums in order, then divides by f²; for f < 8 (where numpy's
    inner sum is sequential, no pairwise blocks) the same additions run as whole-array slice adds,
    4-10x faster than numpy's reduction over two strided axes (~25 ms per 2 MP frame at f = 3;
    tests/analysis/test_ana_speed_kernels.py)."""
    if f <= 1:
        return np.asarray(image)
    h, w = (image.shape[0] // f) * f, (image.shape[1] // f) * f
    x = np.asarray(image[:h, :w], dtype=np.float32).reshape(h // f, f, w // f, f)
    if f >= 8:
        return x.mean(axis=(1, 3))
    rows = x[..., 0].copy()
    for j in range(1, f):
        rows += x[..., j]
    out = rows[:, 0].copy()
    for i in range(1, f):
        out += rows[:, i]
    out /= f * f
    return out


def _full_edge(profile: np.ndarray, coarse: int, f: int, rising: bool) -> int:
    """Integer edge at full resolution near `coarse` (a reduced edge times f): the first pixel of
    the bright run, searched within ±2f pixels, where the profile crosses the half level between
    the background and the sample level there."""
    n = profile.size
    if coarse <= 0 or coarse >= n:  # the sample runs off the frame: the border is the edge
        return min(max(coarse, 0), n)
    lo, hi = max(coarse - 2 * f, 0), min(coarse + 2 * f, n)
    seg = profile[lo:hi]
    if seg.size < 2:
        return coarse
    half = 0.5 * (float(seg.min()) + float(seg.max()))
    above = seg > half
    if rising:
        k = np.flatnonzero(above)
        return lo + int(k[0]) if k.size else coarse
    k = np.flatnonzero(above)
    return lo + int(k[-1]) + 1 if k.size else coarse


def _full_bbox(image: np.ndarray, bbox: tuple[int, int, int, int], f: int) -> tuple[int, int, int, int]:
    """A reduced-size bbox (x0, y0, x1, y1; exclusive ends) as integer edges of the full image."""
    x0, y0, x1, y1 = (int(v) * f for v in bbox)
    img = np.asarray(image)
    if y1 - y0 > 6 * f and x1 - x0 > 6 * f:
        cols = img[y0 + 3 * f : y1 - 3 * f].mean(axis=0, dtype=np.float64)
        rows = img[:, x0 + 3 * f : x1 - 3 * f].mean(axis=1, dtype=np.float64)
        x0, x1 = _full_edge(cols, x0, f, True), _full_edge(cols, x1, f, False)
        y0, y1 = _full_edge(rows, y0, f, True), _full_edge(rows, y1, f, False)
    return x0, y0, x1, y1


def detect_boxes(
    images: Sequence[np.ndarray], angles_deg: Sequence[float], min_pixels: int = 200
) -> list[SampleBox | None]:
    """One sample box per frame (None: no sample visible, e.g. edge-on), from the issue-5 detector
    `analysis.window.locate_windows` (margin 0) on frames reduced by block means to a shorter side
    of about DETECT_PIXELS, the integer edges found again at full resolution (half-level crossing
    within ±2 reduced pixels) and refined to sub-pixel edges when detected. angles_deg: the angle
    between the sample normal and the camera (`RigGeometry.view_deg`), which sets the expected width."""
    from analysis.window import locate_windows

    if not images:
        return []
    f = max(1, min(images[0].shape[:2]) // DETECT_PIXELS)
    small = [_reduce(im, f) for im in images]
    windows, _ = locate_windows(
        small, list(angles_deg), mode="auto", margin_px=0, min_pixels=max(1, min_pixels // (f * f))
    )
    boxes: list[SampleBox | None] = [
        refine_box(img, _full_bbox(img, win.bbox, f), "detected") if win.source == "detected" else None
        for img, win in zip(images, windows, strict=True)
    ]
    # frames where detection failed: the geometry W0 cos θ about the axis of the most frontal
    # detected box (continuous edges at full resolution)
    views = np.asarray(angles_deg, dtype=np.float64)
    found = [k for k, b in enumerate(boxes) if b is not None]
    ref = min(found, key=lambda k: abs(views[k])) if found else None
    for k, win in enumerate(windows):
        if win.pixels == 0 or win.source == "detected":
            continue
        if ref is None:
            x0, y0, x1, y1 = (v * f for v in win.bbox)
            boxes[k] = SampleBox(float(x0), float(y0), float(x1), float(y1), win.source)
            continue
        rb = boxes[ref]
        assert rb is not None
        w0 = rb.width / max(float(np.cos(np.radians(views[ref]))), 1e-9)
        half = 0.5 * w0 * max(float(np.cos(np.radians(views[k]))), 0.0)
        axis = 0.5 * (rb.x0 + rb.x1)
        boxes[k] = SampleBox(axis - half, rb.y0, axis + half, rb.y1, win.source)
    return boxes


def inset_fraction(boxes: Sequence[SampleBox], margin_px: float) -> tuple[float, float]:
    """(inset_u, inset_v): margin_px image pixels at the narrowest (lowest) box, as a sample fraction."""
    if margin_px <= 0:
        return 0.0, 0.0
    wmin = min(b.width for b in boxes)
    hmin = min(b.height for b in boxes)
    iu = min(margin_px / max(wmin, 1e-9), 0.45)
    iv = min(margin_px / max(hmin, 1e-9), 0.45)
    return iu, iv


def register(
    images: Sequence[np.ndarray],
    boxes: Sequence[SampleBox],
    shape: tuple[int, int],
    inset: tuple[float, float] = (0.0, 0.0),
    masks: Sequence[np.ndarray | None] | None = None,
) -> np.ndarray:
    """Stack (J, nv, nu) float32 of the frames resampled at sample coordinates (Eq. R1).

    shape = (nv, nu) output rows and columns; inset = (iu, iv) fractions cut from each side;
    masks: per frame a bool array (True = bad pixel) or None; bad pixels come out as NaN."""
    import cv2  # image resampling; a pure-analysis dependency (no camera is opened)

    nv, nu = shape
    if nv < 1 or nu < 1:
        raise ValueError(f"register: output shape {shape} has no pixels")
    iu, iv = inset
    u = iu + (np.arange(nu) + 0.5) / nu * (1.0 - 2.0 * iu)
    v = iv + (np.arange(nv) + 0.5) / nv * (1.0 - 2.0 * iv)
    out = np.empty((len(images), nv, nu), dtype=np.float32)
    # the coordinate maps in two buffers reused for every frame, and each frame resampled straight
    # into its plane of the stack: fresh (nv, nu) arrays cost their page faults every frame
    map_x, map_y = np.empty((nv, nu), dtype=np.float32), np.empty((nv, nu), dtype=np.float32)
    for j, (img, box) in enumerate(zip(images, boxes, strict=True)):
        # cv2.remap addresses pixel centres at integer coordinates: continuous x maps to x − 0.5
        mx = (box.x0 + u * box.width - 0.5).astype(np.float32)
        my = (box.y0 + v * box.height - 0.5).astype(np.float32)
        np.copyto(map_x, mx[None, :])
        np.copyto(map_y, my[:, None])
        src = np.ascontiguousarray(img, dtype=np.float32)
        plane = out[j]
        got = cv2.remap(src, map_x, map_y, cv2.INTER_LINEAR, plane, cv2.BORDER_REPLICATE)
        if not np.shares_memory(got, plane):  # OpenCV gave a new array after all
            plane[...] = got
        bad = None if masks is None else masks[j]
        if bad is not None and _any_under(bad, mx, my):
            spread = cv2.remap(
                np.ascontiguousarray(bad, dtype=np.float32),
                map_x,
                map_y,
                interpolation=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            out[j][spread > 0] = np.nan
    return out


def _any_under(bad: np.ndarray, mx: np.ndarray, my: np.ndarray) -> bool:
    """Whether a bad pixel lies among the bilinear neighbours of any output pixel: inside the
    frame rectangle that the remap coordinates mx (columns) and my (rows) reach (floor .. floor + 1,
    clamped to the frame as BORDER_REPLICATE does). Bad pixels elsewhere (the background) cannot
    reach the stack, so their remap is skipped."""
    h, w = bad.shape
    r0 = min(max(int(np.floor(my.min())), 0), h - 1)
    r1 = min(max(int(np.floor(my.max())) + 2, 1), h)
    c0 = min(max(int(np.floor(mx.min())), 0), w - 1)
    c1 = min(max(int(np.floor(mx.max())) + 2, 1), w)
    return bool(np.any(bad[r0:r1, c0:c1]))


def block_mean(stack: np.ndarray, block: int) -> np.ndarray:
    """Mean over block × block tiles of a (J, nv, nu) stack. The last row and column of tiles also
    take the remainder (nv mod block rows, nu mod block columns); a sample narrower than the block
    is one tile. A tile with any NaN (masked) pixel is NaN."""
    if block < 1:
        raise ValueError(f"--map-block must be >= 1, got {block}")
    if block == 1:
        return stack
    _, nv, nu = stack.shape
    ev = np.arange(max(1, nv // block)) * block
    eu = np.arange(max(1, nu // block)) * block
    s = np.add.reduceat(np.add.reduceat(stack.astype(np.float64), ev, axis=1), eu, axis=2)
    cv = np.diff(np.append(ev, nv))
    cu = np.diff(np.append(eu, nu))
    return (s / (cv[:, None] * cu[None, :])[None]).astype(np.float32)
