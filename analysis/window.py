"""The sample window of each frame and its statistics.

Detection (`detect_sample`): smooth, threshold at Otsu's level, open (morphology), keep the
largest connected region, fill its holes. The window is the rectangle of pixels whose centres lie
`margin_px` inside the sample's sub-pixel left and right edges (`sample_edges`, eq. W4) and inside
the outline's rows less the margin (`edge_window`); where the edges cannot be measured, or that
rectangle leaves the region (a pinhole view's slanted top and bottom), the region eroded by a disk
of radius `margin_px` (an exact Euclidean margin). The thresholded region itself is no measure of
the edges: its outline follows the texture row by row and may include a background column (the
demo's 0 deg window sat 7 px from one edge and 8 px from the other, issue 13). The sample rotates
about a vertical axis, so in an orthographic view its projected width is W(theta) = W0 *
cos(theta) about the axis column while its height stays (`predicted_window`). A frame where the
sample is too dark to detect (very rough samples at grazing angles) or where the detection
disagrees with that geometry gets the predicted window; 90 deg gets an empty window. A configured
fixed window shrinks the same way (`fixed_window`).

Statistics (`window_stats`, `add_texture_sampling`): mean, standard deviation, pixel count, clip
fractions, and a standard error from a stated noise model. The sample's texture is a fixed
multiplicative pattern attached to the sample: every angle sees (nearly) the same texels, so the
window mean is f(theta) * T(theta) with T(theta) the texture's mean over the texels in the window,
a common factor that the normalisation and the fits' free scale remove. It is not noise. What is
noise (eq. W1, relative to the reference angle's window):

    se^2(theta) = se_t^2(theta) + se_T^2(theta)                                            (W1)

- se_t, the temporal noise of the mean (shot, read, quantisation; independent between pixels and
  frames): with one frame, the per-pixel variance is measured by a vertical 8th-order binomial
  high-pass, h = binomial(8) with alternating signs, var = mean((h * x)^2) / sum(h^2): white noise
  passes at gain 1 while a texture smoother than ~1 px (no power near the Nyquist frequency) does
  not; the rotation axis is vertical, so the texture never foreshortens along columns. se_t =
  sqrt(var / N). With several frames, the larger of the pooled per-pixel variance across frames
  over N * n_frames and std(frame means) / sqrt(n_frames) (which also sees flicker).
- the texture: the window at theta covers a subset of the reference window's texels. The margin
  is fixed in pixels, so it covers 1 / cos theta texels, and the texels lost are two strips at
  the sample's left and right edges, d = (A_ref - A(theta)) / (2 rows_ref) reference columns
  each (areas in reference pixels: A = pixels * cos(theta_ref) / cos theta). With c_j the
  reference window's column means relative to its mean, the texture mean of the texels kept is
  1 + delta(theta), delta = mean of c_j without d columns at either end, and the window mean is
  divided by it (`add_texture_sampling`):

      mean(theta) <- mean(theta) / (1 + delta(theta))                                      (W2)

  What remains is the edge quantisation: a window edge lies on whole pixels, the sample's edge
  anywhere, so each edge is off by U(-1/2, 1/2) px of its own frame (variance 1/12), in both the
  window and the reference, at both edges. A column of texture has variance var(c_j), so

      se_T^2(theta) / mean^2 = 2 (1 + cos^2 theta_ref / cos^2 theta) / 12 * var(c_j) / N_col^2   (W3)

  with N_col = A_ref / rows_ref (and, if a window holds texels the reference lacks, d^2 more in
  the bracket). W2-W3 are what a window without sub-pixel edges (fixed, or eroded region) gets.
- with sub-pixel edges (eq. W4) each side is trimmed by its own lost texels. The sample's edges
  x_l < x_r in a frame come from its profile p (column means over the region's rows, background b
  the median outside): the first pixel j more than 10 background spreads above b is the edge pixel,
  its coverage c = (p_j - b) / (p_{j+1} - b) (1 if it is the brighter), the edge at j + 1 - c, with
  the standard error c * rms((p_{k+1} - p_k) / p) over the next 8 columns (the texture under the
  edge pixel stood for by its inner neighbour). A window's columns [x0, x1) are the fractions
  xi = (x - x_l) / (x_r - x_l) of the sample's width, the same texels at every angle whatever the
  view. The reference's texture profile c_j runs over every column fully inside its sample (one
  column of safety at each edge, relative to its window's mean), so the window at theta covers
  profile columns [lo, hi] = (xi - xi_profile) W_ref, and

      mean(theta) <- mean(theta) (1 + delta_ref) / (1 + delta(theta)),
      delta = mean of c_j over [lo, hi]                                                     (W4)

  (delta_ref = 0 up to rounding). Its error: the edges' errors in profile columns (theta's and the
  reference's), var(c_j) each, plus for each cut at the fraction f of a column f^2 (1 - f)^2 / 2
  var(c_{j+1} - c_j) (the column taken as uniform: two texels meeting inside it at a uniform random
  phase p err by (T_a - T_b) f (1 - p) or p (1 - f), mean square f^2 (1 - f)^2 / 3 var(T_a - T_b),
  and var(T_a - T_b) ~ 1.5 var(c_{j+1} - c_j)), over N_col^2. On noiseless renders of the demo scene
  the window means follow the model to 6e-7 (was 1.5e-4 with W2-W3, tests/analysis/test_window_edges.py).
- saturated pixels (at most the configured fraction in a valid window) record less than they
  received, so a one-frame window mean adds their expected excess: fraction x the excess of an
  exponential tail fitted to the highest unsaturated pixels (eq. W5, `censored_excess`), and its
  error to se_t. On the demo's 0 deg frame (1.7e-4 of the pixels saturated) it is ~1e-5 of the
  mean, a third of se; left out, the slope's pull over 20 seeds was +0.74, with it +0.26.

The old estimators are kept in the statistics for the report: std / sqrt(N) (`stderr_pixels`),
std(sub-window means) / sqrt(n_sub) (`stderr_subwindows`), std(frame means) / sqrt(n_frames)
(`stderr_frames`). An angle with too few pixels or with clipped pixels is invalid, with its reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

# Class separation (difference of class means over the pooled within-class std) that a detection
# needs: a unimodal Gaussian split by Otsu gives about 2.7, a lit sample on a dark background >> 10.
MIN_SEPARATION = 5.0


@dataclass
class Window:
    """A boolean mask over the frame, its bounding box (x0, y0, x1, y1; x1, y1 exclusive), how
    it was obtained ("detected" | "predicted" | "fixed" | "none") and a note."""

    mask: np.ndarray
    bbox: tuple[int, int, int, int]
    source: str
    note: str = ""
    # the sample's own edges in this frame (`SampleEdges`, sub-pixel); None for a fixed window
    edges: SampleEdges | None = None

    @property
    def pixels(self) -> int:
        """Number of pixels in the window."""
        return int(np.count_nonzero(self.mask))


@dataclass(frozen=True)
class SampleEdges:
    """The sample's left and right edges in one frame (px, continuous: pixel i spans [i, i + 1))
    and their standard errors (px), eq. W4."""

    left: float
    right: float
    se_left: float = 0.0
    se_right: float = 0.0

    @property
    def width(self) -> float:
        """right - left (px)."""
        return self.right - self.left


@dataclass(frozen=True)
class SampleOutline:
    """The detected sample before erosion: axis column (px), width at `theta_deg`, rows; axis and
    width from the sub-pixel edges (eq. W4) where they could be measured, `edges` then holds them."""

    axis_x: float
    width: float
    y0: int
    y1: int
    theta_deg: float
    edges: SampleEdges | None = None

    def width_at(self, theta_deg: float) -> float:
        """Projected width in pixels at theta (deg): W0 cos(theta)."""
        c_ref = np.cos(np.radians(self.theta_deg))
        return float(self.width / max(c_ref, 1e-12) * max(np.cos(np.radians(theta_deg)), 0.0))


def otsu_threshold(values: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold: the level maximising the between-class variance of a histogram of `bins`
    equal bins over [min, max] (float32 values are binned in float32: one pass, no copy to float64).

    A value v falls in bin floor((v - min) * bins / (max - min)), the maximum in the last bin."""
    v = np.asarray(values)
    if v.dtype != np.float32:
        v = v.astype(np.float64)
    v = v.ravel()
    if v.size == 0:
        raise ValueError("otsu_threshold: no finite values")
    # min and max propagate NaN (and are +-inf with an infinite value): both finite, every value is
    lo, hi = float(v.min()), float(v.max())
    if not (math.isfinite(lo) and math.isfinite(hi)):
        v = v[np.isfinite(v)]
        if v.size == 0:
            raise ValueError("otsu_threshold: no finite values")
        lo, hi = float(v.min()), float(v.max())
    return _otsu_level(v, lo, hi, bins)


def _otsu_level(v: np.ndarray, lo: float, hi: float, bins: int) -> float:
    """`otsu_threshold` of the finite 1-D values `v` (float32 or float64) whose min and max are lo
    and hi."""
    if hi <= lo:
        return lo
    scale = bins / (hi - lo)
    pos = np.subtract(v, v.dtype.type(lo))  # >= 0, so truncation below is the floor
    pos *= v.dtype.type(scale)
    _clip_top(pos, bins - 1)
    hist = _bin_counts(pos, bins)
    edges = lo + np.arange(bins + 1) * (hi - lo) / bins
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    s0 = np.cumsum(hist * centres)
    m0 = s0 / np.maximum(w0, 1.0)
    m1 = (s0[-1] - s0) / np.maximum(w1, 1.0)
    between = w0 * w1 * (m0 - m1) ** 2
    return float(edges[int(np.argmax(between)) + 1])


def _clip_top(pos: np.ndarray, top: int) -> None:
    """pos = min(pos, top) in place for finite values: OpenCV's min for a float32 array (SIMD; the
    same values, as a minimum rounds nothing; several times faster than np.minimum), numpy's for
    float64."""
    if pos.dtype == np.float32:
        import cv2  # the elementwise minimum only

        cv2.min(pos, float(top), dst=pos)
    else:
        np.minimum(pos, top, out=pos)


def _bin_counts(pos: np.ndarray, bins: int) -> np.ndarray:
    """Counts of floor(pos) for pos in [0, bins) (float64): OpenCV's histogram of the uint8 bin
    numbers when bins <= 256 (several times faster than np.bincount), else np.bincount."""
    if bins <= 256:
        import cv2  # the histogram kernel only

        idx = pos.astype(np.uint8).reshape(1, -1)
        return cv2.calcHist([idx], [0], None, [bins], [0, bins]).ravel().astype(np.float64)
    return np.bincount(pos.astype(np.int64), minlength=bins).astype(np.float64)


def _label_sizes(labels: np.ndarray, n: int, mask: np.ndarray) -> np.ndarray:
    """Pixels per label of `cv2.connectedComponents(mask)` (n labels, 0 the background; int64):
    with one component its size is the mask's nonzero count (labelling keeps every nonzero pixel,
    one counting pass of the uint8 mask), else np.bincount of the labels (~10x slower)."""
    if n == 2:
        import cv2  # the count only

        fg = int(cv2.countNonZero(mask))
        return np.array([mask.size - fg, fg], dtype=np.int64)
    return np.bincount(labels.ravel(), minlength=n)


def _empty(shape: tuple[int, ...], source: str, note: str) -> Window:
    return Window(np.zeros(shape[:2], dtype=bool), (0, 0, 0, 0), source, note)


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return (0, 0, 0, 0)
    return (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


def disk(radius: int) -> np.ndarray:
    """The structuring element {(dx, dy): dx^2 + dy^2 <= radius^2} (uint8, (2r+1) x (2r+1))."""
    r = int(radius)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx * xx + yy * yy <= r * r).astype(np.uint8)


def erode(mask: np.ndarray, margin_px: int) -> np.ndarray:
    """Keep pixels farther than margin_px from any non-mask pixel (frame border counts as outside).

    Exact Euclidean: a pixel is kept when no background pixel lies within the closed disk of
    radius margin_px about it, which is the erosion by `disk(margin_px)` (the same pixels as an
    exact distance transform thresholded at margin_px, several times cheaper). Only the mask's
    bounding box padded by one pixel of background is processed: the cost grows with the sample,
    not with the frame."""
    if margin_px <= 0:
        return mask.copy()
    import cv2  # image-processing kernels only; no camera is opened

    out = np.zeros(mask.shape[:2], dtype=bool)
    x0, y0, x1, y1 = _bbox(mask)
    if x1 <= x0:
        return out
    padded = np.pad(mask[y0:y1, x0:x1], 1, constant_values=False).astype(np.uint8)
    kept = cv2.erode(padded, disk(margin_px), borderType=cv2.BORDER_CONSTANT, borderValue=0)[1:-1, 1:-1]
    out[y0:y1, x0:x1] = kept.view(bool)
    return out


def detect_sample(
    image: np.ndarray, min_pixels: int = 200, within: tuple[int, int, int, int] | None = None
) -> tuple[np.ndarray, str]:
    """Sample region (bool mask, not eroded) of a radiance image, or an empty mask and the reason.

    Gaussian smoothing (sigma 1.5 px), Otsu threshold, opening with a 5x5 square, the largest
    connected component, holes filled. Rejects a split whose class separation is below
    MIN_SEPARATION (no sample against the background).

    within: a box (x0, y0, x1, y1) where the sample is expected (the geometry's prediction): the
    smoothing, threshold and class separation are the whole frame's, the opening, labels and hole
    filling only the box's, where that provably gives the whole frame's region (`_region_in_box`);
    otherwise, and without a box, the whole frame's."""
    import cv2  # image-processing kernels only (Gaussian, opening, labels, flood fill)

    img = np.ascontiguousarray(image, dtype=np.float32)
    empty = np.zeros(img.shape[:2], dtype=bool)
    # sigma 1.5 px truncated at 4 sigma (13 taps), mirrored borders: scipy.ndimage.gaussian_filter's
    smooth = cv2.GaussianBlur(img, (13, 13), 1.5, borderType=cv2.BORDER_REFLECT)
    flat = smooth.ravel()
    lo, hi = float(flat.min()), float(flat.max())  # NaN and inf propagate into both
    if math.isfinite(lo) and math.isfinite(hi):
        thr = _otsu_level(flat, lo, hi, 256)  # otsu_threshold(smooth) without its finiteness pass
    else:  # a non-finite pixel smooths to a non-finite value (its own tap weighs > 0); so can overflow
        if not np.all(np.isfinite(img)):
            return empty, "non-finite pixels"
        thr = otsu_threshold(smooth)
    fg = smooth > thr
    n_fg = int(cv2.countNonZero(fg.view(np.uint8)))
    if n_fg == 0 or n_fg == fg.size:
        return empty, "uniform frame: no sample against a background"
    # class means and (population) standard deviations, one masked pass each, float64 accumulation
    mean1, sd1 = cv2.meanStdDev(smooth, mask=fg.view(np.uint8))
    mean0, sd0 = cv2.meanStdDev(smooth, mask=(~fg).view(np.uint8))
    m1, m0, s1, s0 = (float(x[0, 0]) for x in (mean1, mean0, sd1, sd0))
    pooled = float(np.sqrt(0.5 * (s1 * s1 + s0 * s0)))
    if m1 - m0 <= MIN_SEPARATION * pooled:
        return empty, f"low contrast (class separation {(m1 - m0) / max(pooled, 1e-30):.1f} sd)"
    if within is not None:
        region = _region_in_box(fg, n_fg, within, min_pixels)
        if region is not None:
            return region, ""
    # opening with a 5 x 5 square, outside the frame counting as background (both steps)
    u8 = cv2.morphologyEx(fg.view(np.uint8), cv2.MORPH_OPEN, np.ones((5, 5), np.uint8),
                          borderType=cv2.BORDER_CONSTANT, borderValue=0)
    # labels without OpenCV's per-component statistics (several times slower); sizes by counting
    n, labels = cv2.connectedComponents(u8, connectivity=4)
    if n <= 1:
        return empty, "no region left after opening"
    sizes = _label_sizes(labels, n, u8)[1:]
    best = int(np.argmax(sizes)) + 1
    if sizes[best - 1] < min_pixels:
        return empty, f"largest bright region has {int(sizes[best - 1])} px (< {min_pixels})"
    # holes filled: background not 4-connected to the frame border (a ring of background around)
    outside = cv2.copyMakeBorder(cv2.compare(labels, best, cv2.CMP_NE), 1, 1, 1, 1, cv2.BORDER_CONSTANT,
                                 value=255)
    reach = np.zeros((outside.shape[0] + 2, outside.shape[1] + 2), np.uint8)
    cv2.floodFill(outside, reach, (0, 0), 2, flags=4)
    region = (outside[1:-1, 1:-1] != 2)
    return region, ""


# how far the 5 x 5 opening reaches: erosion then dilation, 2 px each
OPEN_REACH = 4


def _region_in_box(
    fg: np.ndarray, n_fg: int, box: tuple[int, int, int, int], min_pixels: int
) -> np.ndarray | None:
    """`detect_sample`'s region from the foreground `fg` (n_fg pixels) labelled only inside `box`,
    or None where that may differ from labelling the whole frame. The same region when:
    - the opening is the frame's inside the box: it is computed over the box grown by its reach
      (OPEN_REACH px), outside the frame counting as background as in the frame's;
    - the box's largest component touches none of the box's border pixels inside the frame (its
      sides on the frame's border lead nowhere), so it is a component of the frame (a 4-connected
      path out of the box crosses that border), and its holes are the frame's (everything outside
      the box is background reaching the frame's border, as the box's padding is in the box);
    - it is strictly larger than every other component of the box, and than the pixels of the box's
      components on its border plus every foreground pixel outside the box (the opening only
      removes pixels): no component of the frame is as large (argmax's first-label tie rule never
      decides)."""
    import cv2  # opening, labels and flood fill

    h, w = fg.shape
    x0, y0 = max(int(box[0]), 0), max(int(box[1]), 0)
    x1, y1 = min(int(box[2]), w), min(int(box[3]), h)
    if x1 - x0 < 3 or y1 - y0 < 3 or (x1 - x0) * (y1 - y0) >= 0.9 * h * w:
        return None  # too small to hold a sample, or too large to save anything
    r = OPEN_REACH
    ex0, ey0, ex1, ey1 = max(x0 - r, 0), max(y0 - r, 0), min(x1 + r, w), min(y1 + r, h)
    grown = np.ascontiguousarray(fg[ey0:ey1, ex0:ex1]).view(np.uint8)
    opened = cv2.morphologyEx(grown, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8),
                              borderType=cv2.BORDER_CONSTANT, borderValue=0)
    u8 = np.ascontiguousarray(opened[y0 - ey0 : y1 - ey0, x0 - ex0 : x1 - ex0])
    n, labels = cv2.connectedComponents(u8, connectivity=4)
    if n <= 1:
        return None
    sizes = _label_sizes(labels, n, u8)
    sizes[0] = 0
    best = int(np.argmax(sizes))
    size = int(sizes[best])
    if size < min_pixels:
        return None
    # the box's border inside the frame (a side on the frame's own border leads nowhere)
    sides = [(y0 > 0, labels[0]), (y1 < h, labels[-1]), (x0 > 0, labels[:, 0]), (x1 < w, labels[:, -1])]
    ring = np.unique(np.concatenate([side for inner, side in sides if inner]))
    if best in ring:
        return None
    others = sizes.copy()
    others[best] = 0
    outside = n_fg - int(cv2.countNonZero(np.ascontiguousarray(fg[y0:y1, x0:x1]).view(np.uint8)))
    if int(others.max()) >= size or int(sizes[ring].sum()) + outside >= size:
        return None
    # holes filled: background not 4-connected to the box's border (a ring of background around)
    out = cv2.copyMakeBorder(cv2.compare(labels, best, cv2.CMP_NE), 1, 1, 1, 1, cv2.BORDER_CONSTANT,
                             value=255)
    reach = np.zeros((out.shape[0] + 2, out.shape[1] + 2), np.uint8)
    cv2.floodFill(out, reach, (0, 0), 2, flags=4)
    region = np.zeros((h, w), dtype=bool)
    region[y0:y1, x0:x1] = out[1:-1, 1:-1] != 2
    return region


# The sample's edge is searched from EDGE_ZONE px outside a detected edge (the detection's blur,
# sigma 1.5 px, moves an edge by at most ~2 px); EDGE_LEVEL_PX inner columns give the texture's
# column-to-column spread.
EDGE_ZONE = 3
EDGE_LEVEL_PX = 8


def _edge_from_profile(prof: np.ndarray, bg: float, spread: float) -> tuple[float, float] | None:
    """(distance from the profile's outer end to the edge, its standard error), px (eq. W4).

    `prof` runs from the outside in: background, then the edge pixel j (the first one more than
    10 background spreads above the background), then the sample. The edge pixel's coverage is
    c = (p_j - bg) / (p_{j+1} - bg), its neighbour inside standing for the texture under it (1 when
    the edge pixel is the brighter); error c * (rms relative difference of adjacent inner columns)."""
    above = np.flatnonzero(prof - bg > 10.0 * spread)
    if above.size == 0 or above[0] + 2 + EDGE_LEVEL_PX > prof.size:
        return None
    j = int(above[0])
    level = prof[j + 1] - bg
    if level <= 10.0 * spread:
        return None
    cov = float(min((prof[j] - bg) / level, 1.0))
    inner = prof[j + 1 : j + 1 + EDGE_LEVEL_PX] - bg
    rel = np.diff(inner) / max(float(np.mean(inner)), 1e-300)
    se = cov * float(np.sqrt(np.mean(rel * rel))) if rel.size else 0.0
    return j + 1 - cov, se


def sample_edges(image: np.ndarray, region: np.ndarray) -> SampleEdges | None:
    """The sample's left and right edges in `image` (sub-pixel, px) from its row-averaged profile
    over a detected (non-eroded) `region` (eq. W4); None when the profile does not allow it (the
    sample touches the frame's side, too narrow, or too faint against the background)."""
    x0, y0, x1, y1 = _bbox(region)
    z, k = EDGE_ZONE, EDGE_LEVEL_PX
    w = image.shape[1]
    if y1 - y0 < 8 or x1 - x0 < 2 * (z + k + 2) or x0 < 2 * z or x1 > w - 2 * z:
        return None
    n_in = 2 * z + k + 2
    rows = np.asarray(image[y0 + 2 : y1 - 2])
    # the column means that are used: outside the sample and its two edge zones (each column's mean
    # is the same whichever columns are averaged with it: numpy sums down each column in row order)
    a, b = x0 - z + n_in, x1 + z - n_in
    if a < b:
        head = rows[:, :a].mean(axis=0, dtype=np.float64)
        tail = rows[:, b:].mean(axis=0, dtype=np.float64)
    else:
        prof = rows.mean(axis=0, dtype=np.float64)
        head, tail = prof[:a], prof[b:]
    # head: columns [0, a), tail: columns [b, w)
    outside = np.concatenate([head[: x0 - z], tail[x1 + z - b :]])
    bg = float(np.median(outside))
    spread = float(np.std(outside))
    left = _edge_from_profile(head[x0 - z : a], bg, spread)
    right = _edge_from_profile(tail[: x1 + z - b][::-1], bg, spread)
    if left is None or right is None:
        return None
    return SampleEdges(x0 - z + left[0], x1 + z - right[0], left[1], right[1])


def outline_of(region: np.ndarray, theta_deg: float, image: np.ndarray | None = None) -> SampleOutline:
    """Axis column, width and rows of a detected (non-eroded) sample region; with the frame
    `image`, axis and width from its sub-pixel edges (eq. W4) where they can be measured."""
    x0, y0, x1, y1 = _bbox(region)
    edges = None if image is None else sample_edges(image, region)
    if edges is None:
        return SampleOutline(axis_x=0.5 * (x0 + x1), width=float(x1 - x0), y0=y0, y1=y1, theta_deg=theta_deg)
    return SampleOutline(
        axis_x=0.5 * (edges.left + edges.right), width=edges.width, y0=y0, y1=y1, theta_deg=theta_deg,
        edges=edges,
    )


def _rect_axes(
    shape: tuple[int, ...], left: float, right: float, y0: float, y1: float
) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) whose pixel centres lie in [y0, y1) and [left, right): `_rect_mask`'s factors."""
    h, w = shape[:2]
    cx = np.arange(w) + 0.5
    cy = np.arange(h) + 0.5
    return (cy >= y0) & (cy < y1), (cx >= left) & (cx < right)


def _rect_mask(shape: tuple[int, ...], left: float, right: float, y0: float, y1: float) -> np.ndarray:
    """Pixels whose centres lie in [left, right) x [y0, y1)."""
    rows, cols = _rect_axes(shape, left, right, y0, y1)
    return rows[:, None] & cols[None, :]


def expected_box(
    outline: SampleOutline, theta_deg: float, shape: tuple[int, ...]
) -> tuple[int, int, int, int]:
    """Where the sample should lie at theta (deg): its predicted width W0 cos(theta) about the axis
    and the outline's rows, widened by 10 % of W0 + 16 px on either side (and 5 % of its height +
    16 px above and below); clipped to the frame. A box for `detect_sample(within=...)`."""
    h, w = shape[:2]
    pad_x = 0.1 * outline.width_at(0.0) + 16.0
    pad_y = 0.05 * (outline.y1 - outline.y0) + 16.0
    half = 0.5 * outline.width_at(theta_deg) + pad_x
    x0 = int(np.floor(outline.axis_x - half))
    x1 = int(np.ceil(outline.axis_x + half))
    y0, y1 = int(np.floor(outline.y0 - pad_y)), int(np.ceil(outline.y1 + pad_y))
    return max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)


def predicted_window(
    shape: tuple[int, ...], outline: SampleOutline, theta_deg: float, margin_px: int
) -> Window:
    """The rectangle the sample occupies at theta (width W0 cos theta about the axis), minus margin."""
    half = 0.5 * outline.width_at(theta_deg)
    mask = _rect_mask(
        shape,
        outline.axis_x - half + margin_px,
        outline.axis_x + half - margin_px,
        outline.y0 + margin_px,
        outline.y1 - margin_px,
    )
    if not mask.any():
        return _empty(
            shape, "predicted", f"projected width {2 * half:.1f} px leaves no pixels inside the margin"
        )
    se = (0.0, 0.0) if outline.edges is None else (outline.edges.se_left, outline.edges.se_right)
    edges = SampleEdges(outline.axis_x - half, outline.axis_x + half, *se)
    return Window(mask, _bbox(mask), "predicted", f"geometry: width {2 * half:.1f} px", edges)


def edge_window(
    shape: tuple[int, ...], region: np.ndarray, edges: SampleEdges, rows: tuple[int, int], margin_px: int
) -> np.ndarray | None:
    """The detected window (eq. W4): the pixels whose centres lie `margin_px` inside the sample's
    sub-pixel edges and inside `rows` less the margin, a rectangle whose columns map exactly onto
    the sample's texels; None when that rectangle leaves the detected region (a sample that is no
    rectangle, e.g. the slanted top and bottom of a pinhole view)."""
    m = float(margin_px)
    in_rows, in_cols = _rect_axes(shape, edges.left + m, edges.right - m, rows[0] + m, rows[1] - m)
    r, c = np.flatnonzero(in_rows), np.flatnonzero(in_cols)  # each a run of consecutive indices
    if r.size == 0 or c.size == 0 or not region[r[0] : r[-1] + 1, c[0] : c[-1] + 1].all():
        return None  # empty, or it leaves the region (checked on the rectangle's box only)
    return in_rows[:, None] & in_cols[None, :]


def fixed_window(shape: tuple[int, ...], fixed: Sequence[int], theta_deg: float) -> Window:
    """The configured (x, y, width, height) of the 0 deg frame, shrunk about its centre column by
    cos(theta). No extra margin: the configured window is the interior the user chose."""
    x, y, w, h = (float(v) for v in fixed)
    half = 0.5 * w * max(float(np.cos(np.radians(theta_deg))), 0.0)
    mask = _rect_mask(shape, x + 0.5 * w - half, x + 0.5 * w + half, y, y + h)
    if not mask.any():
        return _empty(shape, "fixed", "fixed window is empty at this angle or outside the frame")
    return Window(mask, _bbox(mask), "fixed", f"fixed window, width {2 * half:.1f} px")


def choose_window(
    image: np.ndarray,
    theta_deg: float,
    outline: SampleOutline | None,
    margin_px: int,
    min_pixels: int,
    detection: tuple[np.ndarray, str] | None = None,
) -> Window:
    """Detected window when the detection agrees with the geometry, else the predicted one.

    Agreement: width within 10 % + 4 px of W0 cos(theta) and axis within 5 % of W0 + 4 px.
    detection: `detect_sample(image, min_pixels)` when the caller has already made it (not redone)."""
    if outline is not None and np.cos(np.radians(theta_deg)) * outline.width_at(0.0) < 1.0:
        return _empty(image.shape, "none", "sample edge-on: projected width below one pixel")
    region, why = detection if detection is not None else detect_sample(image, min_pixels)
    if region.any():
        found = outline_of(region, theta_deg)
        if outline is None:
            ok, note = True, "detected"
        else:
            expect = outline.width_at(theta_deg)
            ok = abs(found.width - expect) <= 0.1 * expect + 4 and abs(found.axis_x - outline.axis_x) <= (
                0.05 * outline.width_at(0.0) + 4
            )
            note = (
                "detected"
                if ok
                else (f"detection (width {found.width:.0f} px) disagrees with geometry ({expect:.0f} px)")
            )
        if ok:
            edges = sample_edges(image, region) if margin_px > 0 else None
            mask = None
            if edges is not None:
                rows = (outline.y0, outline.y1) if outline is not None else (found.y0, found.y1)
                mask = edge_window(image.shape, region, edges, rows, margin_px)
            if mask is None:  # no sub-pixel edges, no margin, or no rectangle: the eroded region
                mask, edges = erode(region, margin_px), None
            if mask.any():
                return Window(mask, _bbox(mask), "detected", note, edges)
            why = f"sample narrower than the {margin_px} px margin"
        else:
            why = note
    if outline is None:
        return _empty(image.shape, "none", f"sample not found: {why}")
    win = predicted_window(image.shape, outline, theta_deg, margin_px)
    win.note = f"{win.note}; detection not used ({why})"
    return win


def locate_windows(
    images: Sequence[np.ndarray],
    angles_deg: Sequence[float],
    mode: str = "auto",
    margin_px: int = 8,
    min_pixels: int = 200,
    fixed: Sequence[int] | None = None,
) -> tuple[list[Window], SampleOutline | None]:
    """One window per image. auto: the sample outline is detected on the most frontal frame in
    which it is found, then each frame gets `choose_window`; fixed: `fixed_window`."""
    if len(images) != len(angles_deg):
        raise ValueError("locate_windows: images and angles differ in length")
    if mode == "fixed":
        if fixed is None:
            raise ValueError("window mode 'fixed' needs window.fixed = [x, y, width, height]")
        return [fixed_window(im.shape, fixed, a) for im, a in zip(images, angles_deg, strict=True)], None
    order = np.argsort(np.abs(np.asarray(angles_deg, dtype=np.float64)), kind="stable")
    outline = None
    for i in order:
        if np.cos(np.radians(angles_deg[i])) < 0.2:
            break
        region, _ = detect_sample(images[i], min_pixels)
        if region.any():
            # sub-pixel edges for windows with a margin; margin 0 (the maps' boxes, which refine
            # their own edges) keeps the whole-pixel outline
            outline = outline_of(region, float(angles_deg[i]), images[i] if margin_px > 0 else None)
            break
    windows = [
        choose_window(im, float(a), outline, margin_px, min_pixels)
        for im, a in zip(images, angles_deg, strict=True)
    ]
    return windows, outline


def window_mean(image: np.ndarray, mask: np.ndarray) -> float:
    """Mean of `image` over the window mask (float64 accumulation); 0 pixels -> ValueError."""
    n = int(np.count_nonzero(mask))
    if n == 0:
        raise ValueError("window_mean: empty window")
    return float(np.sum(image[mask], dtype=np.float64) / n)


def _pixels(image: np.ndarray, mask: np.ndarray, full: bool) -> np.ndarray:
    """The pixels of `image` under `mask` (same shape) in row-major order, as `image[mask]` gives
    them; `full`: the mask is all True (a rectangular window's box), a plain copy instead of a
    masked gather (the same values in the same order, so every sum over them is the same)."""
    return image.ravel() if full else image[mask]


def subwindow_means(
    image: np.ndarray, window: Window, n: int = 4, min_block_px: int = 4, full: bool = False
) -> np.ndarray:
    """Means over an n x n grid of blocks of the window's bounding box (fewer columns or rows when
    the window is narrow, so that a block keeps >= 2 px across); blocks with < min_block_px
    window pixels are dropped. full: the window fills its bounding box (`_pixels`)."""
    x0, y0, x1, y1 = window.bbox
    nx = max(1, min(n, (x1 - x0) // 2))
    ny = max(1, min(n, (y1 - y0) // 2))
    xs = np.linspace(x0, x1, nx + 1).round().astype(int)
    ys = np.linspace(y0, y1, ny + 1).round().astype(int)
    means = []
    for j in range(ny):
        for i in range(nx):
            m = window.mask[ys[j] : ys[j + 1], xs[i] : xs[i + 1]]
            k = m.size if full else int(np.count_nonzero(m))
            if k >= min_block_px:
                block = _pixels(image[ys[j] : ys[j + 1], xs[i] : xs[i + 1]], m, full)
                means.append(float(np.sum(block, dtype=np.float64) / k))
    return np.asarray(means, dtype=np.float64)


# Vertical high-pass for the temporal noise (eq. W1): the 8th difference, binomial(8) with
# alternating signs; its response (2 sin(k/2))^8 is 256 at the Nyquist frequency and ~k^8 below.
HIGHPASS = np.array([1.0, -8.0, 28.0, -56.0, 70.0, -56.0, 28.0, -8.0, 1.0])


@dataclass
class WindowStats:
    """Statistics of one angle's window (radiance in full-scale units per second).

    stderr = sqrt(stderr_temporal^2 + stderr_texture^2) is the standard error of `mean` under the
    noise model W1 (module docstring); stderr_texture is 0 and `mean` uncorrected until
    `add_texture_sampling` (eqs. W2-W3) has compared the window with the reference's.
    column_profile holds this window's relative column means c_j and rows its row count (the
    reference's enter eqs. W2-W3).
    stderr_pixels / _subwindows / _frames are the naive estimators, kept for the report.
    `valid` is False with a `reason` when the angle must not be fitted."""

    mean: float
    std: float
    pixels: int
    frames: int
    stderr: float
    stderr_pixels: float
    stderr_subwindows: float
    stderr_frames: float
    saturated_fraction: float
    black_fraction: float
    valid: bool
    reason: str
    stderr_temporal: float = 0.0
    stderr_texture: float = 0.0
    column_profile: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rows: int = 0
    # eq. W4: the window's columns as fractions of the sample's width in this frame (xi0, xi1), the
    # sample's width (px) and the standard errors of xi0, xi1; None without sub-pixel edges
    span: tuple[float, float] | None = None
    sample_width: float = 0.0
    span_se: tuple[float, float] = (0.0, 0.0)
    # with sub-pixel edges column_profile runs over every fully covered column of the sample (not
    # only the window's, eq. W4); its first column's left edge as a fraction of the sample's width
    profile_origin: float = 0.0


def highpass_noise_variance(
    image: np.ndarray, mask: np.ndarray, bbox: tuple[int, int, int, int] | None = None
) -> tuple[float, int]:
    """Per-pixel temporal noise variance of a single frame over `mask` (eq. W1): the mean of
    (h * x)^2 / sum(h^2) along columns, over the outputs whose whole 9-row support lies in the
    mask; and that number of outputs (0: the window is too short, variance 0). bbox: the mask's
    bounding box when known (a Window's), else found from the mask."""
    import cv2  # the 9-tap column filter

    x0, y0, x1, y1 = _bbox(mask) if bbox is None else bbox
    k = HIGHPASS.size
    if y1 - y0 < k:
        return 0.0, 0
    img = image[y0:y1, x0:x1]  # OpenCV reads the box as a view, no copy (nothing outside it: constant border)
    img = img if img.dtype == np.float32 else img.astype(np.float32)
    kern = HIGHPASS.astype(np.float32).reshape(k, 1)
    acc = cv2.filter2D(img, cv2.CV_32F, kern, anchor=(0, k // 2), borderType=cv2.BORDER_CONSTANT)
    m = np.ascontiguousarray(mask[y0:y1, x0:x1], dtype=np.uint8)
    # outputs whose 9 rows are all inside: the mask eroded by the column kernel (outside = 0)
    inside = cv2.erode(m, np.ones((k, 1), np.uint8), anchor=(0, k // 2), borderType=cv2.BORDER_CONSTANT,
                       borderValue=0)
    count = int(cv2.countNonZero(inside))
    if count == 0:
        return 0.0, 0
    # sum of squares over the mask in float64, without a gathered copy (nor a threaded BLAS dot,
    # which stalls on a busy machine)
    squares = float(cv2.norm(acc, cv2.NORM_L2SQR, mask=inside))
    return squares / (count * float(np.sum(HIGHPASS * HIGHPASS))), count


def temporal_stderr(
    radiance: np.ndarray, frame_images: Sequence[np.ndarray], window: Window, se_frames: float
) -> float:
    """se_t of eq. W1: the temporal standard error of the window mean (module docstring)."""
    n = window.pixels
    nf = len(frame_images)
    if nf >= 2:
        x0, y0, x1, y1 = window.bbox
        m = window.mask[y0:y1, x0:x1]
        stack = np.stack([np.asarray(f[y0:y1, x0:x1], dtype=np.float64)[m] for f in frame_images])
        var_pix = float(np.mean(stack.var(axis=0, ddof=1)))
        return max(float(np.sqrt(var_pix / (n * nf))), se_frames)
    var_pix, count = highpass_noise_variance(radiance, window.mask, window.bbox)
    if count == 0:  # too short for the high-pass: the pixel spread is an upper bound
        vals = radiance[window.mask].astype(np.float64)
        var_pix = float(vals.var(ddof=1)) if n > 1 else 0.0
    return float(np.sqrt(var_pix / n))


# Eq. W5: the upper tail of a window's unsaturated pixels, CENSOR_TAIL_MIN pixels or
# CENSOR_TAIL_PER saturated ones each, gives the mean excess of the saturated ones.
CENSOR_TAIL_MIN = 200
CENSOR_TAIL_PER = 20


def censored_excess(values: np.ndarray, saturated: np.ndarray) -> tuple[float, float]:
    """(mean excess of the saturated pixels over their recorded values, its standard error), in
    the units of `values` (eq. W5).

    A saturated pixel records at most its true value. Below the saturation level s the pixel
    values' upper tail is taken as exponential, density ~ exp(-lambda x) on [u, s) with u the
    k-th largest unsaturated value (k = max(200, 20 n_sat)): lambda by maximum likelihood of the
    truncated exponential, mean(x - u) = 1 / lambda - L / (exp(lambda L) - 1), L = s - u (bisection),
    and a censored pixel's expected excess over s is 1 / lambda; the error of their mean excess is
    sqrt(1 / n_sat + 1 / k) / lambda (each excess spreads by 1 / lambda, lambda by 1 / sqrt(k)).
    A tail that does not fall (mean(x - u) >= L / 2) gives the excess L with error L; saturated
    pixels the tail does not reach (fewer than n_sat / 10 expected above s: a hot pixel) none."""
    n_sat = int(np.count_nonzero(saturated))
    if n_sat == 0 or values.size - n_sat < CENSOR_TAIL_MIN:
        return 0.0, 0.0
    s = float(np.min(values[saturated]))
    below = values < s  # unsaturated and below s: every saturated value is >= s
    n_below = int(np.count_nonzero(below))
    k = min(max(CENSOR_TAIL_MIN, CENSOR_TAIL_PER * n_sat), n_below)
    if k < CENSOR_TAIL_MIN // 2:
        return 0.0, 0.0
    tail = np.sort(_largest(values, below, s, n_below, k))  # sorted: its sums do not depend on the order
    u = float(tail[0])
    L = s - u
    m = float(np.mean(tail - u))
    if L <= 0.0 or m >= 0.5 * L:
        return max(L, 0.0), max(L, 0.0)
    lo, hi = 1e-12 / L, 1e6 / L  # g(lambda) = 1 / lambda - L / expm1(lambda L) falls from L/2 to 0
    for _ in range(200):
        mid = np.sqrt(lo * hi)
        g = 1.0 / mid - L / np.expm1(min(mid * L, 700.0))
        lo, hi = (mid, hi) if g > m else (lo, mid)
    lam = np.sqrt(lo * hi)
    # saturated pixels the tail cannot reach (a hot pixel far above it) are defects, not its end
    expected = k * np.exp(-min(lam * L, 700.0)) / -np.expm1(-min(lam * L, 700.0))
    if expected < 0.1 * n_sat:
        return 0.0, 0.0
    # the excesses themselves vary (sd 1 / lambda each, n_sat of them) and lambda has 1 / sqrt(k)
    return float(1.0 / lam), float(np.sqrt(1.0 / n_sat + 1.0 / k) / lam)


def _largest(values: np.ndarray, below: np.ndarray, s: float, n_below: int, k: int) -> np.ndarray:
    """The k largest of values[below] (in no order; the same multiset as a partition of all of
    them): candidates first taken at or above a level t that a 1-in-16 sample puts below the k-th
    largest, all of them when that leaves fewer than k."""
    step = 16
    if n_below > 4 * step * k:
        sample = values[::step]
        sample = sample[sample < s]
        c = 2 * (k // step) + 16  # ~2 k expected at or above t
        if sample.size > c:
            t = np.partition(sample, sample.size - c)[sample.size - c]
            cand = values[below & (values >= t)]
            if cand.size >= k:  # then every one of the k largest is >= t, so among them
                return np.partition(cand, cand.size - k)[cand.size - k :]
    vals = values[below]
    return np.partition(vals, vals.size - k)[vals.size - k :]


def column_profile(radiance: np.ndarray, window: Window, mean: float) -> tuple[np.ndarray, int]:
    """(c_j, rows) of eqs. W2-W3: the window's column means relative to `mean` (columns with at least
    half the window's rows; float64) and the window's height in rows."""
    x0, y0, x1, y1 = window.bbox
    m = window.mask[y0:y1, x0:x1]
    counts = m.sum(axis=0)
    rows = int(counts.max()) if counts.size else 0
    if rows == 0 or mean <= 0.0:
        return np.zeros(0), rows
    sums = np.einsum("ij,ij->j", radiance[y0:y1, x0:x1], m, dtype=np.float64)  # masked column sums
    keep = counts >= 0.5 * rows
    return sums[keep] / counts[keep] / mean - 1.0, rows


def _kept_mean(prof: np.ndarray, lo: float, hi: float) -> float:
    """Mean of the profile `prof` without `lo` columns (fractional) at the start and `hi` at the
    end; a negative trim extends the profile by its end column's value (texels the profile lacks,
    eq. W4). At least one column is kept."""
    n = prof.size
    pad_lo, pad_hi = max(-lo, 0.0), max(-hi, 0.0)
    lo = min(max(lo, 0.0), n - 1.0)
    hi = min(max(hi, 0.0), n - 1.0 - lo)
    cums = np.concatenate(([0.0], np.cumsum(prof)))
    x = np.arange(n + 1, dtype=np.float64)
    a, b = lo, n - hi
    total = np.interp(b, x, cums) - np.interp(a, x, cums) + pad_lo * prof[0] + pad_hi * prof[-1]
    return float(total / (b - a + pad_lo + pad_hi))


def _trims(s: WindowStats, ref: WindowStats, n: int) -> tuple[float, float, float] | None:
    """(columns of the reference's texture profile left out before and after the window's texels,
    variance of the window's ends in profile columns^2) of eq. W4, or None when either window lacks
    sub-pixel edges."""
    if s.span is None or ref.span is None or s.sample_width <= 0.0 or ref.sample_width <= 0.0:
        return None
    wr = ref.sample_width
    lo = (s.span[0] - ref.profile_origin) * wr
    hi = (s.span[1] - ref.profile_origin) * wr
    var = wr**2 * (s.span_se[0] ** 2 + s.span_se[1] ** 2 + ref.span_se[0] ** 2 + ref.span_se[1] ** 2)
    return lo, n - hi, var


def add_texture_sampling(
    stats: Sequence[WindowStats], angles_deg: Sequence[float], reference_angle_deg: float = 0.0
) -> list[WindowStats]:
    """Eqs. W2-W4 across angles: every window's mean divided by 1 + delta (the reference's texels
    it lost) and its stderr given the edge term, against the valid window nearest the reference
    angle. Returns new statistics (the input is not changed); without a valid reference, or for
    empty windows, they come back as they are."""
    ang = np.asarray(angles_deg, dtype=np.float64)
    if len(stats) != ang.size:
        raise ValueError("add_texture_sampling: stats and angles differ in length")
    ok = [i for i, s in enumerate(stats) if s.valid and s.pixels > 0 and s.mean > 0]
    if not ok:
        return list(stats)
    ref = min(ok, key=lambda i: (abs(ang[i] - reference_angle_deg), i))
    c_ref = max(float(np.cos(np.radians(ang[ref]))), 1e-12)
    prof, rows = stats[ref].column_profile, stats[ref].rows
    if prof.size < 2 or rows <= 0:
        return list(stats)
    n_col = stats[ref].pixels / rows
    var_col = float(prof.var())
    var_step = float(np.mean(np.diff(prof) ** 2))  # a column's spread about its neighbour
    prof_window = prof  # the reference window's own columns (W2), part of a W4 profile
    own = _trims(stats[ref], stats[ref], prof.size)
    if own is not None:
        a, b = int(round(own[0])), prof.size - int(round(own[1]))
        prof_window = prof[a:b] if b - a >= 2 else prof
    out = []
    for s, a in zip(stats, ang, strict=True):
        c = float(np.cos(np.radians(a)))
        if s.pixels == 0 or c <= 0.0:
            out.append(s)
            continue
        trims = _trims(s, stats[ref], prof.size)
        if trims is not None:  # eq. W4: each side's lost texels from the sub-pixel edges
            dl, dr, q = trims
            ref_lo, ref_hi, _ = own  # type: ignore[misc]  # set whenever trims is (both need the reference's edges)
            fac = (1.0 + _kept_mean(prof, ref_lo, ref_hi)) / (1.0 + _kept_mean(prof, dl, dr))
            q *= var_col
            q += (min(dl, 0.0) ** 2 + min(dr, 0.0) ** 2) * var_step  # texels the profile lacks
            for cut in (dl, dr):  # a cut inside a column: its texture assumed uniform there
                frac = cut - np.floor(cut)
                q += (frac * (1.0 - frac)) ** 2 / 2.0 * var_step
        else:  # eqs. W2-W3: the same number lost on either side, edges quantised to whole pixels
            d = (stats[ref].pixels - s.pixels * c_ref / c) / (2.0 * rows)  # lost columns per side
            fac = 1.0 / (1.0 + _kept_mean(prof_window, d, d)) if d > 0 else 1.0
            q = 2.0 * (1.0 + (c_ref / c) ** 2) / 12.0  # edge quantisation (ref columns^2), both windows
            if d < 0:  # the window holds texels the reference does not: their spread instead (W2)
                q += 2.0 * abs(d) ** 2
            q *= var_col
        se_tex = abs(s.mean) * fac * float(np.sqrt(q)) / n_col
        se_t = s.stderr_temporal * fac
        out.append(
            replace(
                s,
                mean=s.mean * fac,
                stderr_temporal=se_t,
                stderr_texture=se_tex,
                stderr=float(np.hypot(se_t, se_tex)),
            )
        )
    return out


def _mean_std(image: np.ndarray, mask: np.ndarray, n: int, full: bool = False) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; 0 for one pixel) of the n pixels of `image`
    under `mask`: the pixels gathered as they are (no float64 copy), both sums accumulated in
    float64, the variance from the deviations (two passes: exact enough with a hot pixel, where
    E[x^2] - E[x]^2 loses digits): the deviations from the one mean in float64, their squares
    summed by one dot product (numpy's std makes three more passes and a second mean; the same
    values to rounding). full: the mask is all True (`_pixels`)."""
    vals = _pixels(image, mask, full)
    mean = float(vals.mean(dtype=np.float64))
    if n <= 1:
        return mean, 0.0
    dev = vals.astype(np.float64)
    dev -= mean
    return mean, math.sqrt(float(np.dot(dev, dev)) / (n - 1))


def window_stats(
    radiance: np.ndarray,
    frame_images: Sequence[np.ndarray],
    saturated: np.ndarray,
    black: np.ndarray,
    window: Window,
    min_pixels: int = 200,
    saturation_limit: float = 0.001,
    black_limit: float = 0.01,
    subwindows: int = 4,
) -> WindowStats:
    """Per-angle statistics over the window (module docstring). Never returns NaN: an empty
    window gives zeros and valid=False with the reason."""
    n = window.pixels
    nf = len(frame_images)
    if n == 0:
        reason = window.note or "empty window"
        # no window to judge: say when the whole frame is clipped, the likely cause
        for mask, limit, what in (
            (saturated, saturation_limit, "saturated"),
            (black, black_limit, "at the sensor floor"),
        ):
            frac = float(np.count_nonzero(mask) / mask.size) if mask.size else 0.0
            if frac > limit:
                reason += f"; {100 * frac:.1f} % of the frame {what}"
        return WindowStats(
            0.0, 0.0, 0, nf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, f"no sample pixels: {reason}"
        )
    # everything below reads only the window's bounding box (the mask is empty outside it)
    x0, y0, x1, y1 = window.bbox
    box = (slice(y0, y1), slice(x0, x1))
    inner = window.mask[box]
    full = n == inner.size  # a rectangular window fills its box: copies, not masked gathers
    mean, std = _mean_std(radiance[box], inner, n, full)
    if not (np.isfinite(mean) and np.isfinite(std)):  # a NaN or inf pixel makes both sums non-finite
        return WindowStats(0.0, 0.0, n, nf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, "non-finite pixel values")
    se_pix = std / np.sqrt(n)
    recorded_mean = mean  # the texture profile (W2) is of what the pixels recorded
    sat_px = _pixels(saturated[box], inner, full)
    se_censor = 0.0
    if nf == 1 and np.any(sat_px):  # eq. W5: what the saturated pixels did not record
        vals = _pixels(radiance[box], inner, full).astype(np.float64)
        excess, se_excess = censored_excess(vals, sat_px)
        frac = float(np.count_nonzero(sat_px)) / n
        mean += frac * excess
        se_censor = frac * se_excess
    subs = subwindow_means(radiance, window, subwindows, full=full)
    se_sub = float(subs.std(ddof=1) / np.sqrt(subs.size)) if subs.size >= 2 else 0.0
    if nf >= 2:
        fm = np.array([window_mean(f[box], inner) for f in frame_images])
        se_fr = float(fm.std(ddof=1) / np.sqrt(nf))
    else:
        se_fr = 0.0
    se_t = float(np.hypot(temporal_stderr(radiance, frame_images, window, se_fr), se_censor))
    sat = float(np.count_nonzero(sat_px) / n)
    blk = float(np.count_nonzero(black[box] if full else black[box][inner]) / n)
    se = se_t
    valid, reason = True, ""
    if n < min_pixels:
        valid, reason = False, f"too few sample pixels ({n} < {min_pixels}): {window.note}"
    elif sat > saturation_limit:
        valid, reason = (
            False,
            f"clipped: {100 * sat:.2f} % of window pixels saturated (limit {100 * saturation_limit:.2f} %)",
        )
    elif blk > black_limit:
        valid, reason = (
            False,
            f"underexposed: {100 * blk:.2f} % of window pixels at the sensor floor "
            f"(limit {100 * black_limit:.2f} %)",
        )
    elif se <= 0.0:
        valid, reason = False, "zero spread: standard error cannot be estimated"
    span, width, span_se, origin = None, 0.0, (0.0, 0.0), 0.0
    profile: np.ndarray | None = None  # eq. W4's over the whole sample, else the window's (W2)
    rows = y1 - y0 if full else 0
    e = window.edges
    if e is not None and e.width > 0.0:
        width = e.width
        span = ((x0 - e.left) / width, (x1 - e.left) / width)
        span_se = (e.se_left / width, e.se_right / width)
        # eq. W4: the texture profile over every column fully inside the sample (one column of
        # safety at either edge), the window's rows, relative to the window's mean
        a = max(int(np.ceil(e.left)) + 1, 0)
        b = min(int(np.floor(e.right)) - 1, radiance.shape[1])
        if b - a >= x1 - x0 and a <= x0 and b >= x1 and mean > 0.0:
            cols = radiance[y0:y1, a:b].mean(axis=0, dtype=np.float64)
            profile, origin = cols / recorded_mean - 1.0, (a - e.left) / width
        else:
            span = None
    if profile is None or not full:  # the window's own column profile (W2-W3) and its rows
        own, rows = column_profile(radiance, window, recorded_mean)
        profile = own if profile is None else profile
    return WindowStats(
        mean, std, n, nf, se, se_pix, se_sub, se_fr, sat, blk, valid, reason, se_t, 0.0, profile, rows,
        span, width, span_se, origin,
    )
