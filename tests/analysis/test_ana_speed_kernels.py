"""The faster kernels of the window detection, the streamed frames and the report give the same
answers as the straightforward ones they replaced: erosion by a disk = the exact distance
transform thresholded, Otsu's histogram = np.bincount of the same bins, the opening without
padding = the padded opening; a damaged frame is still excluded (by name) when frames are decoded
in the background; the contact sheet is one image with the windows outlined in their colours; the
demo's timing line says what each figure covers."""

from __future__ import annotations

import base64
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from analysis import window as W
from analysis.config import AnalysisConfig
from analysis.frames import FrameRecord
from analysis.models import evaluate
from analysis.pipeline import analyze
from analysis.report import plots
from gonio.commands.demo import timing_line


def _masks(seed: int, count: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        h, w = (int(v) for v in rng.integers(4, 90, 2))
        m = rng.random((h, w)) < rng.uniform(0.3, 0.98)
        if k % 2:  # blobs as well as salt and pepper
            m = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
        out.append(m)
    return out


def _erode_by_distance(mask: np.ndarray, margin: int) -> np.ndarray:
    """The previous erosion: exact Euclidean distance transform of the padded bbox, > margin."""
    out = np.zeros(mask.shape, dtype=bool)
    x0, y0, x1, y1 = W._bbox(mask)
    if x1 <= x0:
        return out
    padded = np.pad(mask[y0:y1, x0:x1], 1, constant_values=False).astype(np.uint8)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    out[y0:y1, x0:x1] = dist > margin
    return out


def test_erosion_by_a_disk_is_the_exact_euclidean_margin():
    for mask in _masks(11, 120):
        for margin in (1, 2, 3, 5, 8, 12):
            assert np.array_equal(W.erode(mask, margin), _erode_by_distance(mask, margin)), margin


def test_otsu_histogram_counts_the_same_bins_as_bincount():
    rng = np.random.default_rng(5)
    for dtype in (np.float32, np.float64):
        v = np.concatenate([rng.normal(0.1, 0.03, 5000), rng.normal(0.7, 0.05, 3000)]).astype(dtype)
        lo, hi = float(v.min()), float(v.max())
        if dtype == np.float32:
            idx = ((v - np.float32(lo)) * np.float32(256 / (hi - lo))).astype(np.int32)
        else:
            idx = ((v - lo) * (256 / (hi - lo))).astype(np.int32)
        expect = np.bincount(np.clip(idx, 0, 255), minlength=256)
        pos = np.subtract(v, v.dtype.type(lo))
        pos *= v.dtype.type(256 / (hi - lo))
        np.minimum(pos, 255, out=pos)
        assert np.array_equal(W._bin_counts(pos, 256), expect.astype(np.float64))
        assert abs(np.mean(v > W.otsu_threshold(v)) - 3 / 8) < 0.005  # the two modes split


def test_opening_without_padding_is_the_padded_opening():
    k5 = np.ones((5, 5), np.uint8)
    for fg in _masks(12, 200):
        padded = cv2.morphologyEx(np.pad(fg, 2, constant_values=False).astype(np.uint8), cv2.MORPH_OPEN, k5)
        direct = cv2.morphologyEx(fg.view(np.uint8), cv2.MORPH_OPEN, k5, borderType=cv2.BORDER_CONSTANT,
                                  borderValue=0)
        assert np.array_equal(padded[2:-2, 2:-2], direct)


def _levels(theta):
    return 0.5 * evaluate("vh-rough", theta, slope=0.55) / evaluate("vh-rough", 0.0, slope=0.55)


def test_a_damaged_frame_is_excluded_by_name_with_streamed_decoding(tmp_path, synth):
    recs = synth.make_session(tmp_path / "s", _levels, seed=7)
    victim = next(r for r in recs if r["angle_deg"] == 30.0)
    Path(victim["path"]).write_bytes(b"not an image")
    window = {"margin_px": 3, "min_pixels": 40}
    cfg = AnalysisConfig.model_validate({"models": ["vh-rough"], "window": window})
    result = analyze([FrameRecord.from_mapping(r) for r in recs], cfg, {"id": "damaged"})
    excluded = [w for w in result.warnings if w.startswith("frame excluded: ")]
    assert len(excluded) == 1 and Path(victim["path"]).name in excluded[0] and "30 deg" in excluded[0]
    m30 = next(m for m in result.measurements if m.angle_deg == 30.0)
    assert not m30.valid and "every frame excluded" in m30.reason
    assert sum(m.valid for m in result.measurements) == 17  # the others (90 deg has no sample pixels)
    p = result.fits["vh-rough"].params["slope"]
    assert p.ci95[0] <= 0.55 <= p.ci95[1]


def _visit(angle: float, valid: bool, shape=(30, 40)):
    thumb = np.full(shape, 0.5, dtype=np.float32)
    mask = np.zeros(shape, dtype=bool)
    mask[5:25, 10:30] = True
    return SimpleNamespace(thumb=thumb, thumb_mask=mask, kind="light", sweep="forward", angle_deg=angle,
                           stats=SimpleNamespace(valid=valid))


def _decode(uri: str) -> np.ndarray:
    assert uri.startswith("data:image/png;base64,")
    img = cv2.imdecode(np.frombuffer(base64.b64decode(uri.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img


def test_contact_sheet_is_one_image_with_the_windows_outlined():
    visits = [_visit(5.0 * k, valid=k != 8) for k in range(9)]  # 7 + 2: two rows
    img = _decode(plots.contact_sheet(visits))
    cell_w, cell_h = 40 + plots.SHEET_PAD, 30 + plots.SHEET_LABEL + plots.SHEET_PAD
    assert img.shape == (2 * cell_h + plots.SHEET_PAD, 7 * cell_w + plots.SHEET_PAD, 3)
    pad = plots.SHEET_PAD

    def cell(k):
        y, x = pad + (k // 7) * cell_h, pad + (k % 7) * cell_w
        return img[y : y + 30, x : x + 40].astype(int)

    first, bad = cell(0), cell(8)
    assert tuple(first[5, 20]) == plots.VALID_BGR and tuple(first[15, 10]) == plots.VALID_BGR  # the outline
    assert tuple(bad[5, 20]) == plots.INVALID_BGR
    grey = round(255 * (0.5 / 0.5) ** (1 / 2.2))  # every thumbnail at the 99.5th percentile: white
    assert np.all(first[15, 15] == grey) and np.all(first[2, 2] == grey)
    assert np.all(img[-2, -2] == 255)  # the empty cells and the margin stay white
    assert _decode(plots.contact_sheet([])).shape[0] > 0


def test_outline_is_the_mask_boundary():
    m = np.zeros((8, 9), dtype=bool)
    m[2:6, 3:8] = True
    ring = plots._outline(m)
    assert ring.sum() == 2 * 5 + 2 * 2 and not ring[3, 4] and ring[2, 3] and ring[5, 7]


def test_demo_timing_line_states_what_each_figure_covers():
    t = {"imports": 0.1, "read": 0.05, "analysis": 0.6, "fits": 0.25, "report": 0.4}
    line = timing_line(t, 10, capture=0.9, total=2.1, after_capture=1.16)
    head, detail = line.splitlines()
    assert head.startswith("demo took 2.1 s: capture 0.90 s, analysis 0.75 s, report 0.40 s")
    assert "imports 0.10 + reading the session 0.05 + frames and windows 0.35 + 10 fits 0.25 s" in detail
    assert "analysis <= 1 s" in detail and "fits ABOVE 0.2 s" in detail
    t["fits"] = 0.15
    assert "fits <= 0.2 s" in timing_line(t, 10, 0.9, 2.0, 1.16)
    assert "map 3.00 s" in timing_line({**t, "map": 3.0}, 10, 0.9, 5.0, 4.2)


@pytest.mark.parametrize("margin", [0, -1])
def test_erosion_without_margin_copies(margin):
    m = np.eye(5, dtype=bool)
    out = W.erode(m, margin)
    assert np.array_equal(out, m) and out is not m


def test_analyze_session_timings_add_up(tmp_path, capture_scene):
    from gonio.commands.analyze import analyze_session

    small = ["scene.sensor.width=320", "scene.sensor.height=240"]
    session = capture_scene("sim-sandpaper.toml", tmp_path / "s", small)
    t0 = time.perf_counter()
    rep = analyze_session(session, tmp_path / "r", models="corrected-bk,lambert")
    wall = time.perf_counter() - t0
    t = rep.timings
    assert set(t) >= {"imports", "read", "analysis", "fits", "report", "cpu_analysis", "cpu_report"}
    assert "map" not in t and all(v >= 0.0 for v in t.values())
    assert t["fits"] == pytest.approx(sum(f.seconds for f in rep.fits.values()))
    assert t["fits"] <= t["analysis"]
    assert t["analysis"] == pytest.approx(rep.result.seconds, abs=0.05)
    assert t["imports"] + t["read"] + t["analysis"] + t["report"] <= wall
    assert rep.html_path is not None and rep.html_path.read_text().count("data:image/png;base64,") >= 4


def test_matplotlib_preload_is_started_once_and_finishes():
    plots.preload_matplotlib()
    plots.preload_matplotlib()
    assert len(plots._PRELOAD) == 1
    plots._PRELOAD[0].join(timeout=120)
    assert not plots._PRELOAD[0].is_alive() and "matplotlib.figure" in sys.modules
    assert plots.png_uri(plots.figure(2.0, 1.0)).startswith("data:image/png;base64,")


def test_matplotlib_imported_without_set_docstrings_then_restored():
    """The gonio commands' matplotlib import skips the artists' `set()` property tables and restores
    matplotlib.artist.kwdoc after: a class defined later gets its full docstring (fresh process)."""
    import subprocess

    code = ("from analysis.report import plots\nplots._import_without_set_docstrings()\n"
            "import matplotlib.artist as a, matplotlib.lines as l\n"
            "class A(a.Artist): pass\n"
            "print(a.kwdoc.__name__, 'Properties:' in (l.Line2D.set.__doc__ or ''), "
            "'Properties:' in A.set.__doc__, plots.png_uri(plots.figure(2.0, 1.0))[:22])")
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=root).stdout.split()
    assert out == ["kwdoc", "False", "True", "data:image/png;base64,"]


@pytest.mark.parametrize("f", [2, 3, 5, 7, 8, 10])
def test_detection_block_means_are_numpys_mean_bit_for_bit(f):
    """register._reduce (slice adds for f < 8) against the reshape mean it replaces, on a
    lognormal image whose sides are no multiple of f (edge remainders dropped)."""
    from analysis.maps.register import _reduce

    rng = np.random.default_rng(f)
    img = (rng.lognormal(size=(203, 331)) * 900.0).astype(np.float32)
    h, w = (203 // f) * f, (331 // f) * f
    ref = img[:h, :w].reshape(h // f, f, w // f, f).mean(axis=(1, 3))
    got = _reduce(img, f)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, ref)


def _numpy_entry_weights(vals, smooth, gain, floor_var, snr_min):
    """The numpy weights of roughness_map._fit_pixels before the compiled pass (Eq. N2)."""
    vals = vals.astype(np.float64)
    sm = smooth.astype(np.float64)
    with np.errstate(invalid="ignore"):
        ok = sm > 0
    np.copyto(sm, 1.0, where=~ok)
    var = sm * gain
    var += floor_var
    s2 = sm * sm
    ok &= s2 >= (snr_min * snr_min) * var
    with np.errstate(invalid="ignore"):
        ok &= vals > 0
    w = np.divide(s2, var, out=s2)
    w[~ok] = 0.0
    log_i = np.log(np.where(ok, vals, 1.0))
    var /= sm
    var /= sm
    var *= 0.5
    var[~ok] = 0.0
    log_i += var
    peak = w.max(axis=0)
    w /= np.where(peak > 0, peak, 1.0)
    return w, log_i


def test_compiled_map_weights_are_the_numpy_weights_bit_for_bit():
    """scan_kernel.entry_weights (+ np.log) against the numpy passes it replaces, on float32
    slices with masked (NaN), non-positive, low-signal entries and one all-masked pixel."""
    from analysis.maps.scan_kernel import entry_weights

    rng = np.random.default_rng(21)
    smooth = rng.lognormal(3.0, 1.5, size=(19, 3000)).astype(np.float32)
    vals = (smooth * rng.normal(1.0, 0.2, size=smooth.shape)).astype(np.float32)
    vals[rng.random(vals.shape) < 0.02] = np.nan
    vals[rng.random(vals.shape) < 0.02] = -1.0
    smooth[rng.random(smooth.shape) < 0.01] = np.nan
    smooth[:, 7] = np.nan
    big_v, big_s = np.vstack([vals, vals]), np.vstack([smooth, smooth])
    for v, s in ((vals, smooth), (big_v[::2, 100:2100], big_s[::2, 100:2100])):  # strided slices too
        ref_w, ref_y = _numpy_entry_weights(v, s, 0.7, 4.0, 5.0)
        w, y, corr = (np.empty(v.shape) for _ in range(3))
        entry_weights(v, s, 0.7, 4.0, 25.0, w, y, corr)
        np.log(y, out=y)
        y += corr
        assert 0.05 < np.mean(ref_w == 0) < 0.9  # the cuts are exercised
        np.testing.assert_array_equal(w, ref_w)
        np.testing.assert_array_equal(y, ref_y)


def test_map_and_window_analysis_decode_each_frame_once(tmp_path, capture_scene, monkeypatch):
    """`gonio analyze --map`: the window analysis reuses the frames the map decoded (one decode
    per frame file), and its report is the one a separate decode gives."""
    import json

    import analysis.frames as frames_mod
    import analysis.maps.session as map_session
    from gonio.commands.analyze import analyze_session

    small = ["scene.sensor.width=320", "scene.sensor.height=240", "plan.step=10.0"]
    session = capture_scene("sim-sandpaper.toml", tmp_path / "s", small)
    alone = analyze_session(session, tmp_path / "alone", models="corrected-bk")
    calls: list[str] = []
    real = frames_mod.load_frame

    def counted(record, *args, **kw):
        calls.append(str(record.path))
        return real(record, *args, **kw)

    monkeypatch.setattr(frames_mod, "load_frame", counted)  # the pipeline's (load_frame_checked)
    monkeypatch.setattr(map_session, "load_frame", counted)  # the map's
    both = analyze_session(session, tmp_path / "both", models="corrected-bk", map_model="corrected-bk")
    assert calls and len(calls) == len(set(calls))  # every file decoded, none twice
    keep = ("fits", "measurements", "visits")
    a = json.loads((tmp_path / "alone" / "report.json").read_text())
    b = json.loads((tmp_path / "both" / "report.json").read_text())
    for key in keep:
        if key in a:
            assert _without_seconds(a[key]) == _without_seconds(b[key]), key
    assert alone.fits["corrected-bk"].params == both.fits["corrected-bk"].params  # the fitted values


def _without_seconds(obj):
    if isinstance(obj, dict):
        return {k: _without_seconds(v) for k, v in obj.items() if k != "seconds"}
    if isinstance(obj, list):
        return [_without_seconds(v) for v in obj]
    return obj


@pytest.mark.parametrize("seed", range(6))
def test_a_rectangular_windows_statistics_from_its_box_are_the_gathered_ones_bit_for_bit(seed):
    """A window that fills its box is read by copying the box, not through the mask: the mean,
    standard deviation and sub-window means are those of the masked gather, bit for bit."""
    rng = np.random.default_rng(seed)
    h, w = (int(v) for v in rng.integers(20, 300, 2))
    img = (rng.gamma(3.0, 1.0, (h, w)) * 1e-3).astype(np.float32)
    x0, y0 = (int(v) for v in rng.integers(0, 8, 2))
    x1, y1 = w - int(rng.integers(0, 8)), h - int(rng.integers(0, 8))
    mask = np.zeros((h, w), bool)
    mask[y0:y1, x0:x1] = True
    win = W.Window(mask, (x0, y0, x1, y1), "detected")
    inner = mask[y0:y1, x0:x1]
    box = img[y0:y1, x0:x1]
    n = int(inner.sum())
    assert W._mean_std(box, inner, n, True) == W._mean_std(box, inner, n, False)
    full = W.subwindow_means(img, win, 4, full=True)
    gathered = W.subwindow_means(img, win, 4, full=False)
    assert full.tobytes() == gathered.tobytes()


@pytest.mark.parametrize("seed", range(8))
def test_the_censored_tail_preselection_keeps_the_k_largest(seed):
    """eq. W5's tail: the candidates above a sampled level hold the same k largest values as a
    partition of every pixel below the saturation level (both branches: few and many candidates)."""
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(500, 300_000))
    values = rng.exponential(1.0, n).astype(np.float32).astype(np.float64)
    s = float(np.quantile(values, 0.999))
    below = values < s
    n_below = int(below.sum())
    for k in (100, 200, 5000, n_below // 3, n_below):
        if not 0 < k <= n_below:
            continue
        got = np.sort(W._largest(values, below, s, n_below, k))
        ref = np.sort(np.partition(values[below], n_below - k)[n_below - k :])
        assert got.tobytes() == ref.tobytes()


def _scene(rng: np.random.Generator) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
    """A textured bright sample (with dark holes, sometimes cut by the frame's border) and bright
    blobs of any size on a noisy background; and the boxes of the sample and of every blob."""
    h, w = (int(v) for v in rng.integers(60, 200, 2))
    img = rng.normal(0.05, 0.01, (h, w))
    x0, y0 = int(rng.integers(-10, w // 3)), int(rng.integers(-10, h // 3))
    x1, y1 = int(rng.integers(2 * w // 3, w + 10)), int(rng.integers(2 * h // 3, h + 10))
    img[max(y0, 0) : y1, max(x0, 0) : x1] += rng.uniform(0.5, 1.0) * rng.gamma(20.0, 0.05, (h, w))[
        max(y0, 0) : y1, max(x0, 0) : x1
    ]
    boxes = [(x0, y0, x1, y1)]
    for _ in range(int(rng.integers(0, 4))):  # holes inside, blobs outside (some larger than the sample)
        cx, cy, r = int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(2, max(3, w // 3)))
        yy, xx = np.ogrid[:h, :w]
        img[(xx - cx) ** 2 + (yy - cy) ** 2 <= r * r] = rng.choice([0.05, 0.9])
        boxes.append((cx - r, cy - r, cx + r + 1, cy + r + 1))
    return img.astype(np.float32), boxes


def test_detection_inside_a_box_is_the_whole_frames_region_bit_for_bit():
    """detect_sample(within=box) labels only the box where that provably gives the frame's region:
    the same region and reason as the whole frame's, for boxes that hold, cut or miss the sample,
    and the box is really used in most of these frames."""
    rng = np.random.default_rng(7)
    used = 0
    calls = 0
    real = W._region_in_box

    def counted(*args: object) -> np.ndarray | None:
        nonlocal used
        out = real(*args)
        used += out is not None
        return out

    W._region_in_box = counted
    try:
        for _ in range(300):
            img, boxes = _scene(rng)
            h, w = img.shape
            ref, why = W.detect_sample(img, 50)
            x0, y0 = int(rng.integers(-5, w // 2)), int(rng.integers(-5, h // 2))
            box = (x0, y0, x0 + int(rng.integers(3, w + 10)), y0 + int(rng.integers(3, h + 10)))
            pick = rng.random()
            if ref.any() and pick < 0.5:  # a box around the region, as the pipeline predicts it
                bx0, by0, bx1, by1 = W._bbox(ref)
                m = int(rng.integers(-3, 12))  # some cut the region by a few pixels
                box = (bx0 - m, by0 - m, bx1 + m, by1 + m)
            elif pick < 0.8:  # around the sample or a blob, whichever is the largest region
                bx0, by0, bx1, by1 = boxes[int(rng.integers(0, len(boxes)))]
                m = int(rng.integers(-3, 12))  # some cut the region by a few pixels
                box = (bx0 - m, by0 - m, bx1 + m, by1 + m)
            got, why2 = W.detect_sample(img, 50, box)
            calls += 1
            assert why2 == why
            assert got.tobytes() == ref.tobytes()
    finally:
        W._region_in_box = real
    assert used >= 20, (used, calls)


def test_thumbnail_mask_from_the_bounding_box_is_the_whole_masks_block_any():
    """The thumbnail's block-any over the mask's bounding box only is the whole mask's reshape-any."""
    from analysis.pipeline import _block_any

    rng = np.random.default_rng(11)
    for t in range(200):
        k = int(rng.integers(1, 12))
        h, w = k * int(rng.integers(1, 30)), k * int(rng.integers(1, 30))
        m = np.zeros((h, w), bool)
        if t % 4:
            y0, x0 = int(rng.integers(0, h)), int(rng.integers(0, w))
            m[y0 : int(rng.integers(y0, h)) + 1, x0 : int(rng.integers(x0, w)) + 1] = True
            if t % 3 == 0:
                m &= rng.random((h, w)) < 0.3
        ref = m.reshape(h // k, k, w).any(axis=1).reshape(h // k, w // k, k).any(axis=2)
        assert np.array_equal(_block_any(m, k), ref)


def test_label_sizes_are_the_bincount_of_the_labels():
    """_label_sizes (a count of the mask with one component) against np.bincount of the labels, on
    empty, full and random masks (0/1 and 0/255) with one or several components."""
    rng = np.random.default_rng(13)
    single = 0
    for t in range(600):
        h, w = (int(x) for x in rng.integers(1, 60, 2))
        m = ((rng.random((h, w)) < rng.random() ** 3) * int(rng.choice([1, 255]))).astype(np.uint8)
        if t % 3 == 0:
            m[:] = 0
        if t % 7 == 0:
            m[:] = 1
        n, labels = cv2.connectedComponents(m, connectivity=4)
        single += n == 2
        assert np.array_equal(W._label_sizes(labels, n, m), np.bincount(labels.ravel(), minlength=n))
    assert single >= 50


def _otsu_spec(values: np.ndarray, bins: int = 256) -> float:
    """The previous otsu_threshold: finite values filtered first, np.minimum for the top bin."""
    v = np.asarray(values)
    v = (v if v.dtype == np.float32 else v.astype(np.float64)).ravel()
    v = v[np.isfinite(v)]
    lo, hi = float(v.min()), float(v.max())
    if hi <= lo:
        return lo
    pos = np.subtract(v, v.dtype.type(lo))
    pos *= v.dtype.type(bins / (hi - lo))
    np.minimum(pos, bins - 1, out=pos)
    hist = np.bincount(pos.astype(np.int64), minlength=bins).astype(np.float64)
    edges = lo + np.arange(bins + 1) * (hi - lo) / bins
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    s0 = np.cumsum(hist * centres)
    m0, m1 = s0 / np.maximum(w0, 1.0), (s0[-1] - s0) / np.maximum(w1, 1.0)
    return float(edges[int(np.argmax(w0 * w1 * (m0 - m1) ** 2)) + 1])


def test_otsu_without_its_finiteness_pass_is_the_filtered_threshold():
    """otsu_threshold (min and max propagate NaN and inf, so the finite filter runs only when one of
    them is not finite; OpenCV's minimum) against the previous filter-first definition, float32 and
    float64, with and without NaN and +-inf values; all-NaN raises."""
    rng = np.random.default_rng(17)
    for t in range(300):
        n = int(rng.integers(1, 5000))
        v = rng.normal(rng.uniform(-1, 1), rng.uniform(0.01, 2), n) * 10.0 ** rng.uniform(-8, 8)
        if t % 5 == 0:
            v[: n // 3] += 5.0 * abs(v).max()  # two modes
        if t % 3 == 1:
            v[rng.integers(0, n, int(rng.integers(1, 4)))] = rng.choice([np.nan, np.inf, -np.inf])
        if t % 11 == 0:
            v[:] = v[0]  # constant
        for dtype in (np.float32, np.float64):
            x = v.astype(dtype)
            if not np.isfinite(x).any():
                continue
            assert W.otsu_threshold(x) == _otsu_spec(x), (t, dtype)
    with pytest.raises(ValueError, match="no finite values"):
        W.otsu_threshold(np.full(10, np.nan, np.float32))


def test_detection_reports_a_non_finite_pixel_anywhere():
    """detect_sample checks finiteness on the smoothed frame's min and max: a NaN or an infinite
    pixel anywhere (corners and borders too) still gives 'non-finite pixels' and an empty mask; a
    finite frame is unchanged."""
    rng = np.random.default_rng(19)
    img = np.full((60, 80), 0.05, np.float32)
    img[15:45, 20:60] = 0.8
    img += rng.normal(0, 0.01, img.shape).astype(np.float32)
    ref, why = W.detect_sample(img, 50)
    assert ref.any() and why == ""
    h, w = img.shape
    spots = [(0, 0), (0, w - 1), (h - 1, 0), (h - 1, w - 1), (30, 40), (0, 40), (30, w - 1)]
    spots += [(int(rng.integers(0, h)), int(rng.integers(0, w))) for _ in range(20)]
    for k, (y, x) in enumerate(spots):
        bad = img.copy()
        bad[y, x] = (np.nan, np.inf, -np.inf)[k % 3]
        region, why = W.detect_sample(bad, 50)
        assert why == "non-finite pixels" and not region.any(), (y, x, bad[y, x])


def _sample_edges_spec(image: np.ndarray, region: np.ndarray) -> W.SampleEdges | None:
    """The previous sample_edges: the profile over every column."""
    x0, y0, x1, y1 = W._bbox(region)
    z, k = W.EDGE_ZONE, W.EDGE_LEVEL_PX
    w = image.shape[1]
    if y1 - y0 < 8 or x1 - x0 < 2 * (z + k + 2) or x0 < 2 * z or x1 > w - 2 * z:
        return None
    prof = np.asarray(image[y0 + 2 : y1 - 2]).mean(axis=0, dtype=np.float64)
    outside = np.concatenate([prof[: x0 - z], prof[x1 + z :]])
    bg, spread = float(np.median(outside)), float(np.std(outside))
    n_in = 2 * z + k + 2
    left = W._edge_from_profile(prof[x0 - z : x0 - z + n_in], bg, spread)
    right = W._edge_from_profile(prof[x1 + z - n_in : x1 + z][::-1], bg, spread)
    if left is None or right is None:
        return None
    return W.SampleEdges(x0 - z + left[0], x1 + z - right[0], left[1], right[1])


def test_edges_and_edge_window_from_the_columns_they_use_are_the_whole_frames():
    """sample_edges averages only the columns it uses and edge_window checks the region on its
    rectangle's box: the same edges (bit for bit) and the same window as the whole-frame
    definitions, on textured samples of every width down to the narrowest that has edges, cut
    regions included."""
    rng = np.random.default_rng(23)
    found = 0
    for t in range(150):
        h, w = int(rng.integers(20, 90)), int(rng.integers(40, 160))
        left = float(rng.uniform(2, w / 2))
        right = min(left + float(rng.uniform(20, w)), w - 1.0)
        x = np.arange(w, dtype=float)
        cover = np.clip(np.minimum(x + 1.0, right) - np.maximum(x, left), 0.0, 1.0)
        tex = 1.0 + 0.05 * rng.standard_normal((h, w))
        img = (1000.0 * tex * cover + 5.0 * (1.0 - cover)).astype(np.float32)
        region, _ = W.detect_sample(img, 20)
        if not region.any():
            continue
        if t % 4 == 0:  # a notch: some windows leave the region
            region[int(rng.integers(0, h)), int(rng.integers(0, w))] = False
        got, ref = W.sample_edges(img, region), _sample_edges_spec(img, region)
        assert got == ref, t
        if got is None:
            continue
        found += 1
        rows = (int(rng.integers(0, h // 3)), int(rng.integers(2 * h // 3, h + 1)))
        for margin in (0, 1, 3, 8):
            rect = W._rect_mask(img.shape, got.left + margin, got.right - margin, rows[0] + margin,
                                rows[1] - margin)
            spec = None if not rect.any() or np.any(rect & ~region) else rect
            mask = W.edge_window(img.shape, region, got, rows, margin)
            assert (mask is None) == (spec is None), (t, margin)
            if mask is not None:
                assert np.array_equal(mask, spec)
    assert found >= 50, found


def test_highpass_of_a_box_in_the_frame_is_the_copied_boxs():
    """highpass_noise_variance filters the window's box in place in the frame (OpenCV's constant
    border is the box's own, nothing outside it is read): the same variance and count, bit for bit,
    as on the box copied out, for boxes anywhere (touching the frame's sides too) and masks with
    holes."""
    rng = np.random.default_rng(29)
    for t in range(120):
        h, w = int(rng.integers(12, 200)), int(rng.integers(4, 200))
        img = (rng.random((h, w)) * 10.0 ** rng.uniform(-3, 3)).astype(np.float32)
        y0, x0 = int(rng.integers(0, h - 9)), int(rng.integers(0, w - 1))
        y1, x1 = int(rng.integers(y0 + 9, h + 1)), int(rng.integers(x0 + 1, w + 1))
        mask = np.zeros((h, w), bool)
        mask[y0:y1, x0:x1] = rng.random((y1 - y0, x1 - x0)) < (1.0 if t % 2 else 0.9)
        if not mask.any():
            continue
        bbox = W._bbox(mask)
        got = W.highpass_noise_variance(img, mask, bbox)
        bx0, by0, bx1, by1 = bbox
        box = np.ascontiguousarray(img[by0:by1, bx0:bx1])
        ref = W.highpass_noise_variance(box, mask[by0:by1, bx0:bx1], (0, 0, bx1 - bx0, by1 - by0))
        assert got == ref, t


def test_a_line_plots_png_has_savefigs_pixels():
    """png_uri draws a fixed-margin figure once on its canvas and encodes it with OpenCV (no row
    filters): the same pixels as matplotlib's savefig PNG; a tight-layout figure is savefig's."""
    import io

    def pixels(uri: str) -> np.ndarray:
        data = np.frombuffer(base64.b64decode(uri.split(",", 1)[1]), np.uint8)
        return cv2.imdecode(data, cv2.IMREAD_UNCHANGED)

    x = np.linspace(0.0, 90.0, 50)
    for margins in (plots.MARGINS_IN, None):
        figs = []
        for _ in range(2):
            fig = plots.figure(6.0, 3.0, margins)
            ax = fig.add_subplot(1, 1, 1)
            ax.plot(x, np.cos(np.radians(x)) ** 2, "o-", label="cos²")
            ax.errorbar(x[::7], np.cos(np.radians(x[::7])) ** 2, yerr=0.02, fmt="s", capsize=2)
            ax.set_title("θ")
            ax.grid(alpha=0.3)
            ax.legend()
            figs.append(fig)
        buf = io.BytesIO()
        figs[0].savefig(buf, format="png", dpi=100)
        ref = cv2.imdecode(np.frombuffer(buf.getvalue(), np.uint8), cv2.IMREAD_UNCHANGED)
        got = pixels(plots.png_uri(figs[1]))
        assert got.shape == ref.shape == (300, 600, 4) and np.array_equal(got, ref), margins
