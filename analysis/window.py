"""The sample window of each frame and its statistics.

Detection (`detect_sample`): smooth, threshold at Otsu's level, open (morphology), keep the
largest connected region, fill its holes and erode it by `margin_px` (erosion by a disk of
that radius, so the margin is exact Euclidean). The sample rotates about a vertical axis, so in an
orthographic view its projected width is W(theta) = W0 * cos(theta) about the axis column while
its height stays (`predicted_window`). A frame where the sample is too dark to detect (very rough
samples at grazing angles) or where the detection disagrees with that geometry gets the predicted
window; 90 deg gets an empty window. A configured fixed window shrinks the same way
(`fixed_window`).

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
  the bracket). se_T is of the order of the temporal term at small angles and dominates the
  oblique ones; without it the true model's reduced chi^2 on simulated sandpaper was 1.7,
  with the texture counted as pixel noise (the old estimators) 0.25 (median of seeds 30-38).

The old estimators are kept in the statistics for the report: std / sqrt(N) (`stderr_pixels`),
std(sub-window means) / sqrt(n_sub) (`stderr_subwindows`), std(frame means) / sqrt(n_frames)
(`stderr_frames`). An angle with too few pixels or with clipped pixels is invalid, with its reason.
"""

from __future__ import annotations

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

    @property
    def pixels(self) -> int:
        """Number of pixels in the window."""
        return int(np.count_nonzero(self.mask))


@dataclass(frozen=True)
class SampleOutline:
    """The detected sample before erosion: axis column (px), width at `theta_deg`, rows."""

    axis_x: float
    width: float
    y0: int
    y1: int
    theta_deg: float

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
    if not np.all(np.isfinite(v)):
        v = v[np.isfinite(v)]
    if v.size == 0:
        raise ValueError("otsu_threshold: no finite values")
    lo, hi = float(v.min()), float(v.max())
    if hi <= lo:
        return lo
    scale = bins / (hi - lo)
    pos = np.subtract(v, v.dtype.type(lo))  # >= 0, so truncation below is the floor
    pos *= v.dtype.type(scale)
    np.minimum(pos, bins - 1, out=pos)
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


def _bin_counts(pos: np.ndarray, bins: int) -> np.ndarray:
    """Counts of floor(pos) for pos in [0, bins) (float64): OpenCV's histogram of the uint8 bin
    numbers when bins <= 256 (several times faster than np.bincount), else np.bincount."""
    if bins <= 256:
        import cv2  # the histogram kernel only

        idx = pos.astype(np.uint8).reshape(1, -1)
        return cv2.calcHist([idx], [0], None, [bins], [0, bins]).ravel().astype(np.float64)
    return np.bincount(pos.astype(np.int64), minlength=bins).astype(np.float64)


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


def detect_sample(image: np.ndarray, min_pixels: int = 200) -> tuple[np.ndarray, str]:
    """Sample region (bool mask, not eroded) of a radiance image, or an empty mask and the reason.

    Gaussian smoothing (sigma 1.5 px), Otsu threshold, opening with a 5x5 square, the largest
    connected component, holes filled. Rejects a split whose class separation is below
    MIN_SEPARATION (no sample against the background)."""
    import cv2  # image-processing kernels only (Gaussian, opening, labels, flood fill)

    img = np.ascontiguousarray(image, dtype=np.float32)
    empty = np.zeros(img.shape[:2], dtype=bool)
    if not np.all(np.isfinite(img)):
        return empty, "non-finite pixels"
    # sigma 1.5 px truncated at 4 sigma (13 taps), mirrored borders: scipy.ndimage.gaussian_filter's
    smooth = cv2.GaussianBlur(img, (13, 13), 1.5, borderType=cv2.BORDER_REFLECT)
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
    # opening with a 5 x 5 square, outside the frame counting as background (both steps)
    u8 = cv2.morphologyEx(fg.view(np.uint8), cv2.MORPH_OPEN, np.ones((5, 5), np.uint8),
                          borderType=cv2.BORDER_CONSTANT, borderValue=0)
    # labels without OpenCV's per-component statistics (several times slower); sizes by counting
    n, labels = cv2.connectedComponents(u8, connectivity=4)
    if n <= 1:
        return empty, "no region left after opening"
    sizes = np.bincount(labels.ravel(), minlength=n)[1:]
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


def outline_of(region: np.ndarray, theta_deg: float) -> SampleOutline:
    """Axis column, width and rows of a detected (non-eroded) sample region."""
    x0, y0, x1, y1 = _bbox(region)
    return SampleOutline(axis_x=0.5 * (x0 + x1), width=float(x1 - x0), y0=y0, y1=y1, theta_deg=theta_deg)


def _rect_mask(shape: tuple[int, ...], left: float, right: float, y0: float, y1: float) -> np.ndarray:
    """Pixels whose centres lie in [left, right) x [y0, y1)."""
    h, w = shape[:2]
    cx = np.arange(w) + 0.5
    cy = np.arange(h) + 0.5
    cols = (cx >= left) & (cx < right)
    rows = (cy >= y0) & (cy < y1)
    return rows[:, None] & cols[None, :]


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
    return Window(mask, _bbox(mask), "predicted", f"geometry: width {2 * half:.1f} px")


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
            mask = erode(region, margin_px)
            if mask.any():
                return Window(mask, _bbox(mask), "detected", note)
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
            outline = outline_of(region, float(angles_deg[i]))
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


def subwindow_means(image: np.ndarray, window: Window, n: int = 4, min_block_px: int = 4) -> np.ndarray:
    """Means over an n x n grid of blocks of the window's bounding box (fewer columns or rows when
    the window is narrow, so that a block keeps >= 2 px across); blocks with < min_block_px
    window pixels are dropped."""
    x0, y0, x1, y1 = window.bbox
    nx = max(1, min(n, (x1 - x0) // 2))
    ny = max(1, min(n, (y1 - y0) // 2))
    xs = np.linspace(x0, x1, nx + 1).round().astype(int)
    ys = np.linspace(y0, y1, ny + 1).round().astype(int)
    means = []
    for j in range(ny):
        for i in range(nx):
            m = window.mask[ys[j] : ys[j + 1], xs[i] : xs[i + 1]]
            k = int(np.count_nonzero(m))
            if k >= min_block_px:
                means.append(
                    float(np.sum(image[ys[j] : ys[j + 1], xs[i] : xs[i + 1]][m], dtype=np.float64) / k)
                )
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


def highpass_noise_variance(image: np.ndarray, mask: np.ndarray) -> tuple[float, int]:
    """Per-pixel temporal noise variance of a single frame over `mask` (eq. W1): the mean of
    (h * x)^2 / sum(h^2) along columns, over the outputs whose whole 9-row support lies in the
    mask; and that number of outputs (0: the window is too short, variance 0)."""
    import cv2  # the 9-tap column filter

    x0, y0, x1, y1 = _bbox(mask)
    k = HIGHPASS.size
    if y1 - y0 < k:
        return 0.0, 0
    img = np.ascontiguousarray(image[y0:y1, x0:x1], dtype=np.float32)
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
    var_pix, count = highpass_noise_variance(radiance, window.mask)
    if count == 0:  # too short for the high-pass: the pixel spread is an upper bound
        vals = radiance[window.mask].astype(np.float64)
        var_pix = float(vals.var(ddof=1)) if n > 1 else 0.0
    return float(np.sqrt(var_pix / n))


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


def _kept_mean(cums: np.ndarray, trim: float) -> float:
    """Mean of the profile whose cumulative sums are `cums` without `trim` columns (fractional)
    at each end."""
    n = cums.size - 1
    trim = min(max(trim, 0.0), 0.5 * (n - 1))
    x = np.arange(n + 1, dtype=np.float64)
    lo, hi = trim, n - trim
    return float((np.interp(hi, x, cums) - np.interp(lo, x, cums)) / (hi - lo))


def add_texture_sampling(
    stats: Sequence[WindowStats], angles_deg: Sequence[float], reference_angle_deg: float = 0.0
) -> list[WindowStats]:
    """Eqs. W2-W3 across angles: every window's mean divided by 1 + delta (the reference's texels
    it lost) and its stderr given the edge-quantisation term, against the valid window nearest the
    reference angle. Returns new statistics (the input is not changed); without a valid
    reference, or for empty windows, they come back as they are."""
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
    cums = np.concatenate(([0.0], np.cumsum(prof)))
    var_col = float(prof.var())
    out = []
    for s, a in zip(stats, ang, strict=True):
        c = float(np.cos(np.radians(a)))
        if s.pixels == 0 or c <= 0.0:
            out.append(s)
            continue
        d = (stats[ref].pixels - s.pixels * c_ref / c) / (2.0 * rows)  # lost columns per side
        fac = 1.0 / (1.0 + _kept_mean(cums, d)) if d > 0 else 1.0
        q = (1.0 + (c_ref / c) ** 2) / 12.0  # edge quantisation (ref columns^2), both windows
        if d < 0:  # the window holds texels the reference does not: their spread instead (W2)
            q += abs(d) ** 2
        se_tex = abs(s.mean) * fac * float(np.sqrt(2.0 * q * var_col)) / n_col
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


def _mean_std(image: np.ndarray, mask: np.ndarray, n: int) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; 0 for one pixel) of the n pixels of `image`
    under `mask`: the pixels gathered as they are (no float64 copy), both sums accumulated in
    float64, the variance from the deviations (two passes: exact enough with a hot pixel, where
    E[x^2] - E[x]^2 loses digits)."""
    vals = image[mask]
    mean = float(vals.mean(dtype=np.float64))
    return mean, (float(vals.std(ddof=1, dtype=np.float64)) if n > 1 else 0.0)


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
    mean, std = _mean_std(radiance[box], inner, n)
    if not (np.isfinite(mean) and np.isfinite(std)):  # a NaN or inf pixel makes both sums non-finite
        return WindowStats(0.0, 0.0, n, nf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, "non-finite pixel values")
    se_pix = std / np.sqrt(n)
    subs = subwindow_means(radiance, window, subwindows)
    se_sub = float(subs.std(ddof=1) / np.sqrt(subs.size)) if subs.size >= 2 else 0.0
    if nf >= 2:
        fm = np.array([window_mean(f[box], inner) for f in frame_images])
        se_fr = float(fm.std(ddof=1) / np.sqrt(nf))
    else:
        se_fr = 0.0
    se_t = temporal_stderr(radiance, frame_images, window, se_fr)
    profile, rows = column_profile(radiance, window, mean)
    sat = float(np.count_nonzero(saturated[box][inner]) / n)
    blk = float(np.count_nonzero(black[box][inner]) / n)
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
    return WindowStats(
        mean, std, n, nf, se, se_pix, se_sub, se_fr, sat, blk, valid, reason, se_t, 0.0, profile, rows
    )
