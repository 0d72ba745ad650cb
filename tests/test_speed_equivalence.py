"""The fast forms of the segmentation, refinement and table writing against straightforward references.

The speed work of issue 3 replaced several numpy routines by compiled
(numba) loops or by cheaper equivalents. Each test here runs the fast
routine and a plain reference implementation (the former numpy form, or
the library call it replaces) on the same inputs, mostly taken from
rendered frames (actintrack.render: 0.103 um/px, PSF sigma 1.3 px, peak
SNR 10 or at the noise floor), and checks that they agree:

- exactly, where the fast form does the same arithmetic or only selects
  values (labels and statistics, background enlargement, strip pixels,
  medians, CSV text);
- to a few ulps, where only the order of summation or libm's ``exp``
  differ (profile fits, smoothing solves); the tolerances are stated at
  each check.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pandas as pd
import pytest
import scipy.linalg as sla
from scipy.ndimage import median_filter
from scipy.special import ndtr

from actintrack import centerline as C
from actintrack import render, segment as S, shape, synthetic as syn, tables

FRAME = (128, 128)


def _rendered_frames(n: int = 6, snr: float = 10.0, seed: int = 7) -> list:
    """Frames of C shapes and U folds at random angles (and, at snr=None, an empty noise frame)."""
    base = render.RenderParams(shape=FRAME)
    params = render.RenderParams(shape=FRAME, photons_per_um=render.photons_per_um_for_snr(snr, base))
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(n):
        angle = rng.uniform(-np.pi, np.pi)
        if k % 2:
            truth = syn.circular_arc(7.0, turning_angle_rad=rng.uniform(1.0, 4.0), orientation_rad=angle)
        else:
            truth = syn.u_hairpin(7.0, rng.choice([-1.0, 1.0]) * 0.8, orientation_rad=angle)
        truth = truth - shape.center_of_mass(truth) + render.image_center_um(params)
        frames.append(render.render_frame(truth, params, rng))
    frames.append(render.render_frame(None, params, rng))  # noise only: threshold at the noise floor
    return frames


# ---------------------------------------------------------------- segmentation
def _label_objects_reference(mask, min_object_px):
    """The former form: OpenCV's labels and statistics on the box of all foreground."""
    ny, nx = mask.shape
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return np.zeros((ny, nx), np.int32), np.zeros((1, 5), np.int32)
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    n, crop, stats, _ = cv2.connectedComponentsWithStats(mask[r0:r1, c0:c1].astype(np.uint8), connectivity=8,
                                                         ltype=cv2.CV_32S)
    stats = stats.copy()
    stats[1:, 0] += c0
    stats[1:, 1] += r0
    keep = stats[:, 4] >= max(1, min_object_px)
    keep[0] = False
    lut = np.zeros(n, np.int32)
    lut[keep] = np.arange(1, keep.sum() + 1)
    labels = np.zeros((ny, nx), np.int32)
    labels[r0:r1, c0:c1] = lut[crop]
    return labels, np.concatenate([stats[:1], stats[keep]])


@pytest.mark.parametrize("small_box_px", [0, S._SMALL_BOX_PX])
def test_label_objects_matches_opencv_statistics(monkeypatch, small_box_px):
    # Labels and (left, top, width, height, area) must be identical: both the
    # own statistics (small_box_px = 0 forces them) and OpenCV's path.
    monkeypatch.setattr(S, "_SMALL_BOX_PX", small_box_px)
    rng = np.random.default_rng(0)
    masks = []
    for frame in _rendered_frames():
        seg = S.segment_frame(frame)
        masks.append(seg.smoothed > seg.threshold)
        masks.append(seg.smoothed > seg.noise_sigma_smoothed * 2.0)  # many noise specks
    masks += [rng.random((int(rng.integers(3, 50)), int(rng.integers(3, 50)))) < rng.uniform(0.05, 0.9)
              for _ in range(60)]
    corner = np.zeros((20, 20), bool)
    corner[0, :] = corner[:, 0] = True
    masks += [np.ones((9, 9), bool), np.zeros((9, 9), bool), corner]
    for mask in masks:
        for min_px in (0, 1, 5, 20):
            labels, stats = S.label_objects(mask, min_px)
            ref_labels, ref_stats = _label_objects_reference(mask, min_px)
            assert labels.dtype == ref_labels.dtype
            assert np.array_equal(labels, ref_labels)
            assert np.array_equal(stats, ref_stats)


def _enlarge_reference(grid, block, shape_yx):
    """The former form: np.pad's odd reflection (edge repeat for one tile), cv2.resize, crop."""
    ny, nx = shape_yx
    ext = np.asarray(grid, np.float32)
    for axis in (0, 1):
        widths = [(0, 0), (0, 0)]
        widths[axis] = (1, 1)
        mode = {"mode": "reflect", "reflect_type": "odd"} if ext.shape[axis] >= 2 else {"mode": "edge"}
        ext = np.pad(ext, widths, **mode)
    by, bx = min(block, ny), min(block, nx)
    big = cv2.resize(ext, (ext.shape[1] * bx, ext.shape[0] * by), interpolation=cv2.INTER_LINEAR)
    return big[by:by + ny, bx:bx + nx]


def test_background_enlargement_is_unchanged():
    # Same float32 arithmetic (2 * edge - next), so exact equality.
    rng = np.random.default_rng(1)
    for grid_shape in [(1, 1), (1, 6), (6, 1), (2, 2), (5, 7), (21, 21)]:
        grid = rng.normal(100, 30, grid_shape).astype(np.float32)
        for block, out in [(8, (grid_shape[0] * 8 + 3, grid_shape[1] * 8 + 5)), (24, (120, 130))]:
            fast = S._enlarge(grid, block, out)
            assert fast.flags["C_CONTIGUOUS"]
            assert np.array_equal(fast, _enlarge_reference(grid, block, out))
            assert np.array_equal(S._enlarge(grid, block, out, contiguous=False), fast)


def test_segment_frame_matches_its_steps():
    # segment_frame subtracts a background view with OpenCV: the smoothed
    # frame must equal the public steps' numpy result bit for bit.
    for frame in _rendered_frames(3):
        seg = S.segment_frame(frame)
        image = S.as_float_image(frame)
        blurred = S.gaussian_blur(image, 1.0)
        smoothed, background = S.subtract_background(blurred)
        assert np.array_equal(seg.smoothed, smoothed)
        assert np.array_equal(seg.background, background)
        assert np.array_equal(seg.image, image) and seg.float_image_of(frame) is seg.image
        assert seg.float_image_of(frame.copy()) is None  # reused only for that very frame
    small = np.arange(12, dtype=np.float32).reshape(3, 4)
    assert np.array_equal(S.subtract_images(small, small[::-1]), small - small[::-1])


# ------------------------------------------------------------------ refinement
def _refinement_inputs(seed: int = 3):
    """(signal, z, tangents, normals) of the detected filament in each rendered frame, z jittered."""
    rng = np.random.default_rng(seed)
    cases = []
    for frame in _rendered_frames(4):
        seg = S.segment_frame(frame)
        signal = S.as_float_image(frame) - seg.background
        for det in C.detect_filaments(frame, segmentation=seg):
            if det.points_rc is None:
                continue
            z = C._uniform(det.points_rc + rng.normal(0, 0.3, det.points_rc.shape), 2.0)
            if len(z) > 4:
                z[:2] = z[:2] + [[200.0, 0.0], [-200.0, 0.0]]  # two points outside the frame
            t, nrm = C._tangents_normals(z)
            cases.append((signal, z, t, nrm))
    assert len(cases) >= 3
    return cases


def _gather_reference(signal, z, tangents, normals, half, strip_halfwidth):
    """The former vectorised numpy form (pixels of a square, packed by a stable sort)."""
    ny, nx = signal.shape
    box = int(math.ceil(math.hypot(half, strip_halfwidth)))
    dr, dc = np.meshgrid(np.arange(-box, box + 1), np.arange(-box, box + 1), indexing="ij")
    base = np.rint(z).astype(np.int64)
    rows, cols = base[:, 0, None] + dr.ravel(), base[:, 1, None] + dc.ravel()
    inside = (rows >= 0) & (rows < ny) & (cols >= 0) & (cols < nx)
    values = signal[np.clip(rows, 0, ny - 1), np.clip(cols, 0, nx - 1)].astype(float)
    rel_r, rel_c = rows - z[:, 0, None], cols - z[:, 1, None]
    u = rel_r * tangents[:, 0, None] + rel_c * tangents[:, 1, None]
    v = rel_r * normals[:, 0, None] + rel_c * normals[:, 1, None]
    used = inside & (np.abs(u) <= strip_halfwidth) & (np.abs(v) <= half)
    order = np.argsort(~used, axis=1, kind="stable")[:, :max(int(used.sum(1).max()), 1)]
    used = np.take_along_axis(used, order, 1)
    return (np.where(used, np.take_along_axis(v, order, 1), 0.0),
            np.where(used, np.take_along_axis(values, order, 1), 0.0), used)


def _mean_shift_reference(v, values, used, psf_sigma, limit):
    c = np.zeros(v.shape[0])
    for _ in range(4):
        g = np.exp(-((v - c[:, None]) ** 2) / (2 * psf_sigma**2)) * used
        num, den = np.sum(v * g * values, axis=1), np.sum(g * values, axis=1)
        new = np.clip(np.where(den > 0, num / np.where(den > 0, den, 1.0), c), -limit, limit)
        if np.max(np.abs(new - c)) < 1e-2:
            return new
        c = new
    return c


def _gaussian_fits_reference(v, values, used, psf_sigma, c0, noise_sigma, limit):
    """The former vectorised numpy Gauss-Newton fits (all profiles at once)."""
    s2 = psf_sigma**2
    c, weight = c0.copy(), used.astype(float)
    n_used = weight.sum(1)
    for _ in range(4):
        x = v - c[:, None]
        g = np.exp(-(x**2) / (2 * s2)) * weight
        sg, sgg, sy, sgy = g.sum(1), (g * g).sum(1), values.sum(1), (g * values).sum(1)
        det = n_used * sgg - sg**2
        ok = det > 1e-12
        det = np.where(ok, det, 1.0)
        amp = np.where(ok, (n_used * sgy - sg * sy) / det, 0.0)
        base = np.where(ok, (sgg * sy - sg * sgy) / det, 0.0)
        resid = (values - amp[:, None] * g - base[:, None]) * weight
        jc = amp[:, None] * g * x / s2
        jc_g, jc_1 = (jc * g).sum(1), jc.sum(1)
        coef_g = np.where(ok, (n_used * jc_g - sg * jc_1) / det, 0.0)
        coef_1 = np.where(ok, (sgg * jc_1 - sg * jc_g) / det, 0.0)
        jperp = (jc - coef_g[:, None] * g - coef_1[:, None]) * weight
        info = (jperp * jperp).sum(1)
        step = np.clip(np.where(info > 0, (jperp * resid).sum(1) / np.where(info > 0, info, 1.0), 0.0), -0.5, 0.5)
        c = np.clip(c + step, -limit, limit)
        if np.max(np.abs(step)) < 2e-3:
            break
    resid = (values - (amp[:, None] * g + base[:, None])) * weight
    dof = np.where(n_used > 3, n_used / np.maximum(n_used - 3, 1), 1.0)
    a_var, b_var = C._noise_model((resid**2 * dof[:, None])[used], np.clip(amp[:, None] * g, 0, None)[used],
                                  noise_sigma)
    var_pix = a_var + b_var * np.clip(amp[:, None] * g, 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        sig = np.sqrt((jperp**2 * var_pix).sum(1)) / info
    bad = ~np.isfinite(sig) | (amp <= 0) | (np.abs(c) >= limit) | (info <= 0)
    return c, np.where(bad, np.inf, sig), amp


def test_strip_pixels_are_the_same_pixels():
    # Same pixels, same order, same coordinates (the same arithmetic): exact.
    for signal, z, t, nrm in _refinement_inputs():
        v, values, used = C._gather_strips(signal, z, t, nrm, 4.25, 1.0)
        ref = _gather_reference(signal, z, t, nrm, 4.25, 1.0)
        assert v.shape == ref[0].shape
        assert np.array_equal(used, ref[2]) and np.array_equal(values, ref[1]) and np.array_equal(v, ref[0])
        assert not used[:2].any()  # the points moved outside the frame have no pixels


def test_profile_fits_agree_with_the_numpy_form():
    # Only the order of summation (sequential instead of pairwise) and libm's
    # exp differ: centres, errors and amplitudes agree to 1e-12 relative
    # (observed: a few 1e-16); the set of failed fits (infinite errors) is the same.
    for signal, z, t, nrm in _refinement_inputs():
        v, values, used = C._gather_strips(signal, z, t, nrm, 4.25, 1.0)
        c0 = C._mean_shift(v, values, used, 1.3, 2.55)
        np.testing.assert_allclose(c0, _mean_shift_reference(v, values, used, 1.3, 2.55), rtol=0, atol=1e-12)
        fast = C._gaussian_fits(v, values, used, 1.3, c0, 6.0, 2.55)
        ref = _gaussian_fits_reference(v, values, used, 1.3, c0, 6.0, 2.55)
        for a, b in zip(fast, ref):
            assert np.array_equal(np.isfinite(a), np.isfinite(b))
            fin = np.isfinite(b)
            np.testing.assert_allclose(a[fin], b[fin], rtol=1e-12, atol=1e-12)


def _smooth_reference(points, sigmas, lam):
    """scipy's banded solve of (W + lam D3^T D3) z = W p and its SURE terms."""
    n = len(points)
    w = 1.0 / np.maximum(sigmas, 1e-6) ** 2
    w = np.clip(w, w.max() * 1e-6, None)
    d = np.diff(np.eye(n), 3, axis=0)
    z = np.linalg.solve(np.diag(w) + lam * d.T @ d, w[:, None] * points)
    mu = np.clip(np.linalg.eigvalsh(np.diag(w**-0.5) @ d.T @ d @ np.diag(w**-0.5)), 0, None)
    return z, float(np.sum(w[:, None] * (points - z) ** 2)), float(np.sum(1.0 / (1.0 + lam * mu))), w


def test_banded_smoothing_solve_matches_a_dense_solve():
    # A banded Cholesky solve of a well-conditioned SPD system: z agrees with
    # the dense solve to 1e-9 px (condition number below 1e6 here), the
    # trace and the weighted RSS to 1e-9 relative.
    rng = np.random.default_rng(4)
    arc = syn.circular_arc(60.0, turning_angle_rad=2.0)[::3] * 1.0
    for lam in (1e-2, 1.0, 30.0):
        sigmas = rng.uniform(0.05, 0.3, len(arc))
        pts = arc + rng.normal(0, 1, arc.shape) * sigmas[:, None]
        z_ref, rss_ref, tr_ref, w = _smooth_reference(pts, sigmas, lam)
        penalty = C._difference_penalty_banded(len(pts), 3)
        mu = np.clip(np.linalg.eigvalsh(np.diag(w**-0.5) @ np.diff(np.eye(len(pts)), 3, axis=0).T
                                        @ np.diff(np.eye(len(pts)), 3, axis=0) @ np.diag(w**-0.5)), 0, None)
        value, z, tr, rss, status = C._banded_criterion_kernel(penalty, w, pts, w[:, None] * pts, lam, mu, True,
                                                               True, 3.0)
        assert status == 0
        np.testing.assert_allclose(z, z_ref, rtol=0, atol=1e-9)
        assert rss == pytest.approx(rss_ref, rel=1e-9) and tr == pytest.approx(tr_ref, rel=1e-9)
        assert value == pytest.approx(rss - len(pts) + 3.0 * tr, rel=1e-12)
    # not positive definite: reported, not hidden
    bad = C._banded_criterion_kernel(penalty, -w, pts, w[:, None] * pts, 1e-9, mu, True, True, 3.0)
    assert bad[4] != 0


def test_compiled_lambda_search_matches_the_stepwise_search(monkeypatch):
    # The whole search compiled, or trial by trial in Python (the fallback
    # for a matrix that is not positive definite): on a curved, noisy line
    # the criterion has a clear minimum, so both land on the same lambda to
    # 1e-9 relative and the same curve to 1e-9 px.
    rng = np.random.default_rng(5)
    arc = syn.circular_arc(50.0, turning_angle_rad=3.0)[::3]
    sigmas = rng.uniform(0.05, 0.2, len(arc))
    pts = arc + rng.normal(0, 1, arc.shape) * sigmas[:, None]
    results = {}
    for hint in (None, 2.0):
        results[hint] = C.smooth_points(pts, sigmas, lam_hint=hint)
    monkeypatch.setattr(C.refine, "_lambda_search_kernel", lambda *a: (a[2], 0.0, 0.0, 0.0, 1))
    for hint, (z, info) in results.items():
        z_slow, info_slow = C.smooth_points(pts, sigmas, lam_hint=hint)
        assert info["lam"] == pytest.approx(info_slow["lam"], rel=1e-9)
        np.testing.assert_allclose(z, z_slow, rtol=0, atol=1e-9)


def test_exact_medians():
    # Order statistics and (a + b) / 2: the same numbers as numpy and scipy.
    rng = np.random.default_rng(6)
    for n in list(range(1, 30)) + [64, 65]:
        x = rng.normal(0, 1, n) * 10.0 ** rng.integers(-4, 4)
        if n % 3 == 0:
            x = np.round(x, 1)  # ties
        assert C._median_of(x) == float(np.median(x))
        if n >= 5:
            assert np.array_equal(C._running_median(x, 5), median_filter(x, size=5, mode="nearest"))
    x[3] = np.nan
    assert math.isnan(C._median_of(x))


def _end_fit_reference(grid: np.ndarray, s: np.ndarray, y: np.ndarray, psf_sigma: float):
    """The former numpy form of ``refine._end_fit_grid``."""
    model = ndtr((grid[:, None] - s[None, :]) / psf_sigma)  # (G, S)
    n = s.size
    sum_m = model.sum(axis=1)
    sum_mm = (model * model).sum(axis=1)
    sum_y = y.sum()
    sum_my = model @ y
    det = n * sum_mm - sum_m**2
    det = np.where(det > 1e-12, det, np.inf)
    amp = (n * sum_my - sum_m * sum_y) / det
    base = (sum_mm * sum_y - sum_m * sum_my) / det
    # residual sum of squares in closed form
    resid = float(y @ y) - amp * sum_my - base * sum_y
    resid = np.where(amp > 0, resid, np.inf)
    if not np.any(np.isfinite(resid)):
        return None
    k = int(np.argmin(resid))
    return grid[k], amp[k], base[k]


def test_end_fit_kernel_agrees_with_the_numpy_form():
    # The compiled end fit against its former numpy form on the profiles of
    # rendered frames' ends and on pure noise: the same grid point chosen
    # (the residuals differ by rounding only: erfc from libm instead of
    # scipy's ndtr, sums in another order; a tie within 1e-12 relative
    # could pick a neighbour, which no input here has), amplitude and
    # baseline to 1e-9 relative.
    rng = np.random.default_rng(11)
    n_fits = 0
    for trial in range(300):
        sigma = float(rng.uniform(0.9, 2.5))
        s = np.arange(-rng.uniform(3, 12), 4 * sigma + 5 + 1e-9, 0.5)
        end = float(rng.uniform(-2, 4))
        amp = float(rng.choice([0.0, 5.0, 90.0, 2000.0]))
        y = amp * 0.5 * (1 + np.vectorize(math.erf)((end - s) / (math.sqrt(2) * sigma))) + rng.normal(0, 9, s.size)
        for step in (0.25, 0.02):
            grid = np.arange(-2.5 * sigma, 2.5 * sigma + 5, step)
            fast, slow = C.refine._end_fit_grid(grid, s, y, sigma), _end_fit_reference(grid, s, y, sigma)
            assert (fast is None) == (slow is None)
            if fast is None:
                continue
            n_fits += 1
            assert fast[0] == slow[0]
            assert fast[1] == pytest.approx(slow[1], rel=1e-9, abs=1e-9)
            assert fast[2] == pytest.approx(slow[2], rel=1e-9, abs=1e-9)
    assert n_fits > 400


def test_exact_percentile():
    # numpy's linear percentile, the same numbers (the refinement's
    # single-strand amplitude is the 35th percentile of its profile fits).
    rng = np.random.default_rng(7)
    for n in list(range(1, 40)) + [97, 200]:
        x = rng.normal(50, 20, n) * 10.0 ** rng.integers(-3, 3)
        if n % 4 == 0:
            x = np.round(x)  # ties
        for q in (0.0, 5.0, 35.0, 50.0, 95.0, 100.0, float(rng.uniform(0, 100))):
            assert C.refine._percentile_of(x, q) == float(np.percentile(x, q)), (n, q)
    x[2] = np.nan
    assert math.isnan(C.refine._percentile_of(x, 35.0))


def test_refinement_end_to_end_agrees_with_the_numpy_form(monkeypatch):
    # The whole detection with the compiled routines against the same with
    # the numpy reference routines patched in. They differ by rounding only,
    # but the SURE criterion for lambda is flat (the smoothing barely
    # changes over a decade of lambda near its optimum) and the end fit
    # picks from a 0.02 px grid, so rounding can move the curve by up to
    # about 0.02 px: a one-ulp change of the former code's errors moved
    # sample_data/u_turn.tif's lengths by up to 0.0185 px. 0.05 px is a
    # quarter of the localisation error at this SNR, far below the accuracy
    # targets, and would catch any real change of the arithmetic.
    frames = _rendered_frames(4)
    fast = [C.detect_filaments(f) for f in frames]
    monkeypatch.setattr(C.refine, "_gather_strips", _gather_reference)
    monkeypatch.setattr(C.refine, "_mean_shift", _mean_shift_reference)
    monkeypatch.setattr(C.refine, "_gaussian_fits", _gaussian_fits_reference)
    monkeypatch.setattr(C.refine, "_end_fit_grid", _end_fit_reference)
    slow = [C.detect_filaments(f) for f in frames]
    n_compared = 0
    for a_dets, b_dets in zip(fast, slow):
        assert [d.status for d in a_dets] == [d.status for d in b_dets]
        for a, b in zip(a_dets, b_dets):
            if a.points_rc is None:
                continue
            n_compared += 1
            assert abs(a.length_px - b.length_px) < 0.05
            if len(a.points_rc) == len(b.points_rc):
                assert np.max(np.hypot(*(a.points_rc - b.points_rc).T)) < 0.05
    assert n_compared >= 3


# ---------------------------------------------------------------------- tables
def test_numeric_csv_is_pandas_text(monkeypatch):
    # Byte-identical to DataFrame.to_csv(index=False), NaN, inf, -0.0 and
    # extreme magnitudes included, across chunk boundaries (7 rows a chunk
    # here); other tables are left to pandas.
    monkeypatch.setattr(tables, "_CSV_CHUNK_ROWS", 7)
    rng = np.random.default_rng(8)
    for n in (0, 1, 7, 8, 14, 300):
        x = rng.normal(0, 1, n) * 10.0 ** rng.integers(-25, 25, n)
        if n:
            x[rng.random(n) < 0.2] = np.nan
            x[rng.random(n) < 0.05] = np.inf
            x[rng.random(n) < 0.05] = -0.0
        df = pd.DataFrame({"frame": rng.integers(-5, 10**12, n), "s_um": rng.random(n), "x_um": x})
        assert tables._numeric_csv_text(df) == df.to_csv(index=False)
    for odd in ({"a": ["x", "y"]}, {"a,b": [1, 2]}, {"a": np.array([1.0, 2.0], np.float32)}, {"a": [True, False]}):
        assert tables._numeric_csv_text(pd.DataFrame(odd)) is None


def test_written_centerlines_table_reads_back_identically(tmp_path):
    rng = np.random.default_rng(9)
    df = pd.DataFrame({"frame": np.repeat(np.arange(3), 5), "filament": 0, "point": np.tile(np.arange(5), 3),
                       "s_um": rng.random(15), "x_um": rng.normal(0, 10, 15), "y_um": rng.normal(0, 10, 15)})
    path = tables.write_table(df, tmp_path / "c.csv")
    assert path.read_text() == df.to_csv(index=False)
    pd.testing.assert_frame_equal(tables.read_table(path), df)
