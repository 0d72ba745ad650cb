"""Sub-pixel refinement of a traced path on the raw frame: profile fits, penalised smoothing, end fits."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import scipy.linalg as sla
from scipy.ndimage import median_filter

from ..shape import arclength, contour_length, resample
from .kernels import (_banded_criterion_kernel, _end_fit_kernel, _fit_errors_kernel, _gauss_fit_kernel, _lambda_search_kernel,
                      _mean_shift_kernel, _strip_kernel)
from .params import _MAD_SIGMA, CenterlineParams


_SBEV = sla.get_lapack_funcs("sbev", dtype=np.float64)


@lru_cache(maxsize=64)
def _difference_penalty_banded(n: int, order: int) -> np.ndarray:
    """Upper banded form ``(order + 1, n)`` of ``D^T D``, ``D`` the ``order``-th difference."""
    d = np.diff(np.eye(n), order, axis=0)
    p = d.T @ d
    ab = np.zeros((order + 1, n))
    for k in range(order + 1):
        ab[order - k, k:] = np.diagonal(p, k)
    ab.setflags(write=False)
    return ab


def smooth_points(points: np.ndarray, sigmas: np.ndarray | None = None, method: str = "sure",
                  scale: float = 1.0, order: int = 3, dof_penalty: float = 3.0,
                  refine_lambda: bool = True, lam_hint: float | None = None) -> tuple[np.ndarray, dict]:
    """Penalised least-squares smoothing of an ordered 2D point sequence.

    Minimises ``sum w_i |p_i - z_i|^2 + lambda sum |z_{i-1} - 2 z_i + z_{i+1}|^2``
    (roughly uniformly spaced points; the penalty is the discrete bending
    energy), with ``w_i = 1 / sigma_i^2`` and ``lambda`` chosen by

    - ``"sure"``: minimum of Stein's unbiased risk estimate
      ``RSS_w - n + 2 tr H``, which needs the errors ``sigma_i`` in absolute
      terms (each point is assumed to scatter along one direction, the
      normal, with standard deviation ``sigma_i``);
    - ``"gcv"``: minimum of ``n RSS_w / (n - tr H)^2`` (only the relative
      sizes of ``sigma_i`` matter).

    ``tr H = sum_k 1 / (1 + lambda mu_k)`` with ``mu_k`` the eigenvalues of
    ``W^-1/2 D^T D W^-1/2`` (banded, computed once); each trial lambda costs
    one banded solve.

    Returns
    -------
    smoothed : (n, 2) array
    info : dict
        ``lam``, ``trace`` (effective degrees of freedom), ``rss_w``.
    """
    p = np.ascontiguousarray(points, dtype=float)
    n = len(p)
    if sigmas is None:
        sigmas = np.ones(n)
    sigmas = np.asarray(sigmas, dtype=float)
    if n < order + 2 or method == "none":
        return p.copy(), {"lam": 0.0, "trace": float(n), "rss_w": 0.0}
    w = 1.0 / np.maximum(sigmas, 1e-6) ** 2
    w = np.clip(w, w.max() * 1e-6, None)
    penalty = _difference_penalty_banded(n, order)
    # eigenvalues of W^-1/2 P W^-1/2 in banded storage
    s = 1.0 / np.sqrt(w)
    scaled = penalty.copy()
    for k in range(order + 1):
        scaled[order - k, k:] *= s[k:] * s[: n - k]
    try:
        mu, _, status = _SBEV(scaled, compute_v=0, lower=0)
        mu = np.clip(mu, 0.0, None) if status == 0 else None
    except (np.linalg.LinAlgError, ValueError):
        mu = None
    wp = w[:, None] * p
    mu_values = mu if mu is not None else np.zeros(0)
    sure = method == "sure"

    def criterion(log_lam: float) -> tuple[float, np.ndarray, float, float]:
        lam = 10.0**log_lam
        # banded Cholesky solve and score, compiled (see _banded_criterion_kernel)
        value, z, tr, rss, status = _banded_criterion_kernel(penalty, w, p, wp, lam, mu_values,
                                                             mu is not None, sure, float(dof_penalty))
        if status == 0:
            return value, z, tr, rss
        # not positive definite in floating point: scipy's solver, scored the same way
        z = sla.solveh_banded(lam * penalty + np.pad(w[None, :], ((order, 0), (0, 0))), wp)
        rss = float(np.sum(w[:, None] * (p - z) ** 2))
        tr = float(np.sum(1.0 / (1.0 + lam * mu))) if mu is not None else float(order)
        if sure:
            value = rss - n + dof_penalty * tr
        else:
            value = n * rss / max(n - 0.5 * dof_penalty * tr, 1e-9) ** 2
        return value, z, tr, rss

    # A coarse scan of log10(lambda) over a wide bracket around the scale where
    # penalty and data weights balance (the criterion can be flat at both
    # ends), then a golden-section search around its best point; compiled
    # as a whole (_lambda_search_kernel), or step by step below where a
    # trial matrix is not positive definite in floating point.
    hinted = lam_hint is not None and lam_hint > 0
    n_golden = (9 if lam_hint is None else 7) if refine_lambda else 0
    if hinted:
        grid, bracket = np.zeros(0), np.array([math.log10(lam_hint) - 1.5, math.log10(lam_hint) + 1.5])
    else:
        centre = math.log10(_median_of(w))
        grid, bracket = np.linspace(centre - 4.0, centre + 10.0, 8), np.zeros(2)
    z, best, tr, rss, status = _lambda_search_kernel(penalty, w, p, wp, mu_values, mu is not None, sure,
                                                     float(dof_penalty), grid, bracket, n_golden,
                                                     math.log10(scale))
    if status == 0:
        return z, {"lam": 10.0**best, "trace": tr, "rss_w": rss, "n": n}
    if hinted:
        # a previous pass on nearly the same data: search near its lambda
        a, b = bracket
    else:
        values = [criterion(g)[0] for g in grid]
        k = int(np.argmin(values))
        a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    golden = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - golden * (b - a), a + golden * (b - a)
    fc, fd = criterion(c)[0], criterion(d)[0]
    for _ in range(n_golden):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc = criterion(c)[0]
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd = criterion(d)[0]
    best = 0.5 * (a + b) + math.log10(scale)
    _, z, tr, rss = criterion(best)
    return z, {"lam": 10.0**best, "trace": tr, "rss_w": rss, "n": n}


def _tangents_normals(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents (central differences) and left normals ``(-t_c, t_r)``."""
    t = np.empty_like(z)
    if len(z) >= 3:
        t[1:-1] = z[2:] - z[:-2]
    t[0] = z[1] - z[0]
    t[-1] = z[-1] - z[-2]
    norm = np.sqrt(t[:, 0] ** 2 + t[:, 1] ** 2)
    norm[norm == 0] = 1.0
    t /= norm[:, None]
    return t, np.column_stack([-t[:, 1], t[:, 0]])


def _vertex_curvature(z: np.ndarray) -> np.ndarray:
    """Signed curvature at the vertices (turning angle over mean segment length)."""
    d = np.diff(z, axis=0)
    h = np.hypot(d[:, 0], d[:, 1])
    theta = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    kappa = np.zeros(len(z))
    if len(z) >= 3:
        kappa[1:-1] = np.diff(theta) / np.maximum(0.5 * (h[1:] + h[:-1]), 1e-9)
        kappa[0], kappa[-1] = kappa[1], kappa[-2]
    return kappa


def _remap(image: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` at float positions (edges replicated)."""
    shape = rows.shape
    map_x = np.ascontiguousarray(cols.reshape(1, -1), dtype=np.float32)
    map_y = np.ascontiguousarray(rows.reshape(1, -1), dtype=np.float32)
    out = cv2.remap(image, map_x, map_y, interpolation=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(shape).astype(float)


@dataclass
class _Profiles:
    offsets: np.ndarray      # (n,) normal offsets of the ridge (px)
    sigmas: np.ndarray       # (n,) their standard errors from the image noise (px)
    amplitudes: np.ndarray   # (n,) ridge amplitude (counts above background)
    v: np.ndarray            # (n, M) normal coordinate of each pixel used
    values: np.ndarray       # (n, M) pixel values (signal)
    used: np.ndarray         # (n, M) bool, pixel inside the point's strip


def _gather_strips(signal: np.ndarray, z: np.ndarray, tangents: np.ndarray, normals: np.ndarray,
                   half: float, strip_halfwidth: float):
    """Pixels of each point's strip: normal coordinate ``v``, values and a use mask.

    The strip of point ``i`` holds the pixels with ``|u| <= strip_halfwidth``
    along its tangent and ``|v| <= half`` along its normal, at their exact
    positions (no interpolation: a bilinear profile is piecewise linear
    between pixel centres, which pulls estimates towards them by amounts that
    vary slowly along a tilted line and look like real bends). Each row
    holds the point's pixels in raster order of the square around
    ``rint(z_i)``, packed to the front; the rest of the row is zeros with
    ``used`` False.
    """
    box = int(math.ceil(math.hypot(half, strip_halfwidth)))
    v, values, used, _ = _strip_kernel(signal, np.ascontiguousarray(z, dtype=float),
                                       np.ascontiguousarray(tangents, dtype=float),
                                       np.ascontiguousarray(normals, dtype=float),
                                       float(half), float(strip_halfwidth), box)
    return v, values, used


def _mean_shift(v: np.ndarray, values: np.ndarray, used: np.ndarray, psf_sigma: float,
                limit: float) -> np.ndarray:
    """Gaussian-weighted centroid of each profile, iterated to the ridge.

    Up to four rounds over all points; it stops early when no centroid moved
    by 0.01 px or more.
    """
    counts = used.sum(axis=1).astype(np.int64)
    return _mean_shift_kernel(v, values, counts, float(psf_sigma), float(limit))


def _gaussian_fits(v: np.ndarray, values: np.ndarray, used: np.ndarray, psf_sigma: float,
                   c0: np.ndarray, noise_sigma: float, limit: float):
    """Least-squares fit of ``A exp(-(v - c)^2 / 2 s^2) + b`` to every profile (s fixed).

    Gauss-Newton, up to four rounds over all profiles (they stop when no
    step reaches 0.002 px), with ``A`` and ``b`` eliminated in closed form for
    each centre (variable projection to first order: the c-column of the
    Jacobian orthogonalised against ``g`` and 1). Least squares is unbiased on
    the irregular pixel positions of a strip (a centroid is not). Returns the
    centres, their standard errors and the amplitudes; failed fits get an
    infinite error.

    Localisation errors: the pixel variance is modelled as
    ``var = a + b * model`` (background noise plus shot noise of the
    filament's own light), fitted to the pooled squared residuals of all the
    fits (:func:`_noise_model`), and propagated through the fit (sandwich
    formula for the eliminated-parameter direction ``jperp``):
    ``var(c) = sum jperp^2 var / (sum jperp^2)^2``.
    """
    counts = used.sum(axis=1).astype(np.int64)
    c, amp, info_cc, g, jperp, r2, m = _gauss_fit_kernel(v, values, counts, float(psf_sigma),
                                                          np.asarray(c0, dtype=float), float(limit))
    a_var, b_var = _noise_model(r2, m, noise_sigma)
    sig = _fit_errors_kernel(g, jperp, counts, amp, info_cc, float(a_var), float(b_var))
    bad = ~np.isfinite(sig) | (amp <= 0) | (np.abs(c) >= limit) | (info_cc <= 0)
    return c, np.where(bad, np.inf, sig), amp


def _noise_model(r2: np.ndarray, model: np.ndarray, noise_sigma: float) -> tuple[float, float]:
    """Fit ``E[r^2] = a + b * model`` to squared residuals (a, b >= 0).

    Residuals more than ~5 sigma from the fit (debris, a neighbour's light)
    are dropped once and the fit repeated. Falls back to the background noise
    alone when the data cannot support the fit.
    """
    floor = 0.25 * noise_sigma**2
    if r2.size < 20:
        return max(noise_sigma**2, floor), 0.0
    a, b = float(np.mean(r2)), 0.0
    keep = np.ones(r2.size, dtype=bool)
    for _ in range(2):
        x, y = model[keep], r2[keep]
        k = x.size
        sx, sy, sxx, sxy = x.sum(), y.sum(), float(x @ x), float(x @ y)
        det = k * sxx - sx * sx
        if k < 10 or det <= 1e-12 * max(k * sxx, 1e-300):
            b, a = 0.0, float(np.mean(y)) if k else a
        else:
            b = (k * sxy - sx * sy) / det
            a = (sy - b * sx) / k
            if b < 0:
                b, a = 0.0, sy / k
        a = max(a, floor)
        keep = r2 < 25.0 * (a + b * model)
    return float(a), float(b)


def _measure_profiles(signal: np.ndarray, z: np.ndarray, tangents: np.ndarray, normals: np.ndarray,
                      psf_sigma: float, noise_sigma: float, strip_halfwidth: float,
                      fit_sigma: bool = False, rough_start: bool = True) -> tuple[_Profiles, float]:
    """Ridge offsets across the line at each point, with errors and amplitudes.

    A mean shift (Gaussian-weighted centroid) finds each ridge roughly; if
    ``fit_sigma``, the pooled ridge-aligned profiles give the PSF sigma;
    then a least-squares Gaussian fit per point gives the offset, its error
    and the amplitude. Returns the profiles and the fitted sigma (NaN if not
    fitted).
    """
    half = max(3.0, 2.5 * psf_sigma + 1.0)
    v, values, used = _gather_strips(signal, z, tangents, normals, half, strip_halfwidth)
    limit = 0.6 * half
    c0 = _mean_shift(v, values, used, psf_sigma, limit) if rough_start else np.zeros(len(z))
    fitted = float("nan")
    if fit_sigma:
        rough = _Profiles(c0, np.zeros_like(c0), np.zeros_like(c0), v, values, used)
        # a couple of hundred pixels pin sigma down to a few per cent
        every = np.zeros(len(c0), dtype=bool)
        every[:: max(1, len(c0) // 16)] = True
        fitted = _fit_profile_sigma(rough, every)[0]
        if math.isfinite(fitted):
            psf_sigma = float(np.clip(fitted, 0.7, 4.0))
    c, sig, amp = _gaussian_fits(v, values, used, psf_sigma, c0, noise_sigma, limit)
    return _Profiles(c, sig, amp, v, values, used), fitted


def _fit_profile_sigma(profiles: _Profiles, reliable: np.ndarray) -> tuple[float, float, float]:
    """Sigma, amplitude and offset of the pooled, ridge-aligned profiles."""
    x = (profiles.v - profiles.offsets[:, None])[reliable]
    y = profiles.values[reliable]
    keep = profiles.used[reliable]
    x, y = x[keep], y[keep]
    if x.size < 10:
        return float("nan"), float("nan"), float("nan")
    n = x.size
    sy, syy = y.sum(), float(y @ y)
    best = None
    lo, hi, step = 0.6, 5.0, 0.2
    for _ in range(2):
        sigmas = np.arange(lo, hi + 1e-9, step)
        g = np.exp(-(x[None, :] ** 2) / (2 * sigmas[:, None] ** 2))  # (S, P)
        sg, sgg, sgy = g.sum(1), (g * g).sum(1), g @ y
        det = n * sgg - sg**2
        det = np.where(det > 1e-12, det, np.inf)
        amp = (n * sgy - sg * sy) / det
        base = (sgg * sy - sg * sgy) / det
        # residual sum of squares of the linear fit, in closed form
        rss = syy - amp * sgy - base * sy
        k = int(np.argmin(np.where(amp > 0, rss, np.inf)))
        best = (float(sigmas[k]), float(amp[k]), float(base[k]))
        lo, hi, step = max(0.6, best[0] - step), best[0] + step, 0.02
    return best


def _sample_along(signal: np.ndarray, curve: np.ndarray, at_end: str, psf_sigma: float,
                  inside: float, outside: float, step: float = 0.5):
    """Intensity along the curve near one end, continued along its end tangent.

    Returns arclength offsets ``s`` (0 at the end, positive outwards), the
    samples, the end point, the outward tangent and whether the outward
    window left the image.
    """
    pts = curve if at_end == "last" else curve[::-1]
    sc = arclength(pts)
    total = sc[-1]
    end = pts[-1]
    # tangent from the last ~3 px of the curve
    back = min(3.0, 0.5 * total)
    p_back = np.array([np.interp(total - back, sc, pts[:, 0]), np.interp(total - back, sc, pts[:, 1])])
    t = end - p_back
    t = t / max(np.hypot(*t), 1e-9)
    normal = np.array([-t[1], t[0]])
    s = np.arange(-min(inside, total), outside + 1e-9, step)
    on_curve = s <= 0
    centre = np.empty((len(s), 2))
    centre[on_curve, 0] = np.interp(total + s[on_curve], sc, pts[:, 0])
    centre[on_curve, 1] = np.interp(total + s[on_curve], sc, pts[:, 1])
    centre[~on_curve] = end + s[~on_curve, None] * t
    # average across the line with Gaussian weights of the PSF's width
    w_off = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    w = np.exp(-(w_off**2) / (2 * psf_sigma**2))
    w /= w.sum()
    rows = centre[:, 0, None] + w_off[None, :] * normal[0]
    cols = centre[:, 1, None] + w_off[None, :] * normal[1]
    ny, nx = signal.shape
    outside_pts = centre[~on_curve]
    left_image = bool(np.any((outside_pts[:, 0] < 0) | (outside_pts[:, 0] > ny - 1)
                             | (outside_pts[:, 1] < 0) | (outside_pts[:, 1] > nx - 1)))
    values = _remap(signal, rows, cols) @ w
    return s, values, end, t, left_image


def fit_end(signal: np.ndarray, curve: np.ndarray, at_end: str, psf_sigma: float) -> tuple[float, dict]:
    """Where the intensity along the filament falls to half: offset from the curve's end (px).

    Fits ``A Phi((s0 - s) / sigma) + b`` to the profile along the curve and its
    tangent continuation, ``sigma`` the PSF's; ``A`` and ``b`` by linear least
    squares for each ``s0`` of a 0.05 px grid.

    Returns
    -------
    s0 : float
        Positive: extend the end outwards by ``s0``; negative: trim it.
    info : dict
        ``amplitude``, ``baseline``, ``left_image``.
    """
    inside = 3.0 * psf_sigma + 3.0
    outside = 4.0 * psf_sigma + 5.0
    s, y, _, _, left_image = _sample_along(signal, curve, at_end, psf_sigma, inside, outside)
    lo, hi = max(s[0] + psf_sigma, -2.5 * psf_sigma), outside - 1.5 * psf_sigma
    limit = hi
    inner = float(np.mean(y[s <= 0])) if np.any(s <= 0) else 0.0
    outer = float(np.mean(y[s >= limit])) if np.any(s >= limit) else 0.0
    best = None
    for step in (0.25, 0.02):
        grid = np.arange(lo, hi + 1e-9, step)
        fit = _end_fit_grid(grid, s, y, psf_sigma)
        if fit is None:
            break
        best = fit
        lo, hi = best[0] - 1.5 * step, best[0] + 1.5 * step
    # The filament goes on past the window (the skeleton stopped far short
    # of the end): the profile never falls to the background. Report the
    # window's limit so that the caller extends and fits again.
    still_bright = inner > 0 and outer > 0.5 * inner
    if best is None or still_bright or best[2] > 0.5 * max(best[1], 1e-12):
        if still_bright:
            return float(limit), {"amplitude": inner, "baseline": float("nan"), "left_image": left_image,
                                  "at_limit": True}
        if best is None:
            return 0.0, {"amplitude": float("nan"), "baseline": float("nan"), "left_image": left_image,
                         "at_limit": False}
    s0, amp, base = best
    return float(s0), {"amplitude": float(amp), "baseline": float(base), "left_image": left_image,
                       "at_limit": bool(s0 > limit - 1.0)}


def _end_fit_grid(grid: np.ndarray, s: np.ndarray, y: np.ndarray, psf_sigma: float):
    """Best ``(s0, A, b)`` of ``A Phi((s0 - s) / sigma) + b`` over a grid of ``s0`` (None: no fit with ``A > 0``)."""
    k, amp, base = _end_fit_kernel(np.ascontiguousarray(grid, dtype=np.float64), np.ascontiguousarray(s, dtype=np.float64),
                                   np.ascontiguousarray(y, dtype=np.float64), float(psf_sigma))
    if k < 0:
        return None
    return grid[k], amp, base


def _extend_or_trim(curve: np.ndarray, at_end: str, s0: float, step: float) -> np.ndarray:
    """Move one end of a polyline by ``s0`` px along it (extend along the tangent if positive)."""
    pts = curve if at_end == "last" else curve[::-1]
    if s0 > 0:
        sc = arclength(pts)
        back = min(3.0, 0.5 * sc[-1])
        p_back = np.array([np.interp(sc[-1] - back, sc, pts[:, 0]), np.interp(sc[-1] - back, sc, pts[:, 1])])
        t = pts[-1] - p_back
        t = t / max(np.hypot(*t), 1e-9)
        n_new = max(1, int(math.ceil(s0 / step)))
        extra = pts[-1] + np.outer(np.linspace(s0 / n_new, s0, n_new), t)
        pts = np.vstack([pts, extra])
    elif s0 < 0:
        sc = arclength(pts)
        keep_len = max(sc[-1] + s0, 0.25 * sc[-1])
        k = int(np.searchsorted(sc, keep_len))
        last = np.array([np.interp(keep_len, sc, pts[:, 0]), np.interp(keep_len, sc, pts[:, 1])])
        pts = np.vstack([pts[:k], last])
    return pts if at_end == "last" else pts[::-1]


def _uniform(points: np.ndarray, spacing: float, min_points: int = 4) -> np.ndarray:
    """Resample a polyline at (about) ``spacing`` px."""
    length = contour_length(points)
    n = max(min_points, int(round(length / spacing)) + 1)
    return resample(points, n)


def _smooth_resample(points: np.ndarray, spacing: float, oversample: int = 4) -> np.ndarray:
    """Resample at uniform arclength through a cubic (Catmull-Rom) interpolant of the points.

    The points are nearly evenly spaced, so a uniform Catmull-Rom spline
    (tangents from central differences) is smooth enough; it is evaluated
    ``oversample`` times per segment and that dense polyline is resampled.
    """
    p = np.asarray(points, dtype=float)
    seg = np.hypot(*np.diff(p, axis=0).T)
    p = p[np.concatenate([[True], seg > 1e-9])]
    if len(p) < 4:
        return _uniform(p, spacing, 2)
    m = np.empty_like(p)
    m[1:-1] = 0.5 * (p[2:] - p[:-2])
    m[0] = p[1] - p[0]
    m[-1] = p[-1] - p[-2]
    t = (np.arange(oversample) / oversample)[None, :, None]
    h00 = 2 * t**3 - 3 * t**2 + 1
    h10 = t**3 - 2 * t**2 + t
    h01 = -2 * t**3 + 3 * t**2
    h11 = t**3 - t**2
    a, b = p[:-1, None, :], p[1:, None, :]
    ma, mb = m[:-1, None, :], m[1:, None, :]
    dense = (h00 * a + h10 * ma + h01 * b + h11 * mb).reshape(-1, 2)
    dense = np.vstack([dense, p[-1]])
    length = contour_length(dense)
    n = max(2, int(round(length / spacing)) + 1)
    return resample(dense, n)


def _binomial_smooth(points: np.ndarray, passes: int = 2) -> np.ndarray:
    """[1, 2, 1] / 4 smoothing of a polyline's interior points, ends fixed."""
    z = np.asarray(points, dtype=float).copy()
    for _ in range(passes):
        if len(z) < 3:
            break
        z[1:-1] = 0.25 * z[:-2] + 0.5 * z[1:-1] + 0.25 * z[2:]
    return z


def _runs(flags: np.ndarray) -> list:
    """(start, stop) index ranges of consecutive True values."""
    if not flags.any():
        return []
    padded = np.concatenate([[False], flags, [False]])
    d = np.diff(padded.astype(int))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def refine_centerline(signal: np.ndarray, path_rc: np.ndarray, noise_sigma: float,
                      params: CenterlineParams, exclude_rc=()) -> tuple[np.ndarray | None, dict]:
    """Sub-pixel centreline from a skeleton path (see the module notes).

    Parameters
    ----------
    signal : 2D float32 array
        Raw frame minus its background (counts).
    path_rc : (M, 2) array
        Ordered skeleton path (px).
    noise_sigma : float
        Background noise sigma of the raw frame (counts).
    params : CenterlineParams
    exclude_rc : sequence of (2,) points
        Crossings: refinement points within ``2.5 sigma_psf`` are given no
        weight (the other strand's light would pull them).

    Returns
    -------
    points : (N, 2) array or None
        Refined centreline at ``spacing_px``; None if the profiles held no
        signal at all.
    info : dict
        ``psf_sigma_px``, ``amplitude``, ``snr``, ``lam``, ``dof``,
        ``end_shift_px`` (first, last), ``doubled_run_px``, ``left_image``.
    """
    spacing = params.refine_spacing_px
    z = _uniform(np.asarray(path_rc, dtype=float), spacing)
    # The skeleton's pixel staircase scatters by about 0.3 px; a light
    # binomial smoothing is enough for the first normals (the profile fits
    # then measure the true positions).
    z = _uniform(_binomial_smooth(z), spacing)
    psf = params.psf_sigma_px or 1.5
    info: dict = {"left_image": False, "end_shift_px": [0.0, 0.0]}
    exclude = np.asarray(exclude_rc, dtype=float).reshape(-1, 2)
    profile_sigma = float("nan")
    amplitude_ref = float("nan")
    for it in range(params.refine_passes):
        t, nrm = _tangents_normals(z)
        estimate = params.psf_sigma_px is None and it == 0
        prof, fitted = _measure_profiles(signal, z, t, nrm, psf, noise_sigma, 0.5 * spacing,
                                         fit_sigma=estimate, rough_start=(it == 0))
        if estimate and math.isfinite(fitted):
            profile_sigma = fitted
            psf = float(np.clip(fitted, 0.7, 4.0))
        elif it == 0:
            good = np.isfinite(prof.sigmas)
            if good.sum() >= 3:
                profile_sigma = _fit_profile_sigma(prof, good)[0]
        # Where the skeleton cuts a tight fold (its medial axis runs inside a
        # thick apex) the ridge can lie beyond the profile window: walk those
        # points along their normals and measure again.
        shift = np.zeros(len(z))
        limit = 0.6 * max(3.0, 2.5 * psf + 1.0)
        for _ in range(3):
            step = np.where(np.isfinite(prof.offsets), prof.offsets, 0.0)
            move = (np.abs(step) > 0.5 * limit) | (~np.isfinite(prof.sigmas) & (np.abs(step) > 0.25 * limit))
            if not move.any():
                break
            shift[move] += step[move]
            again, _ = _measure_profiles(signal, z + shift[:, None] * nrm, t, nrm, psf, noise_sigma,
                                         0.5 * spacing, rough_start=True)
            prof.offsets = np.where(move, again.offsets, prof.offsets)
            prof.sigmas = np.where(move, again.sigmas, prof.sigmas)
            prof.amplitudes = np.where(move, again.amplitudes, prof.amplitudes)
        prof.offsets = prof.offsets + shift
        finite = np.isfinite(prof.sigmas)
        if finite.sum() < 3:
            return None, info
        # single-strand amplitude: the lower-middle of the distribution, so
        # that a doubled stretch (or a bright blob) does not set it
        amp = prof.amplitudes
        amplitude_ref = _percentile_of(amp[finite], 35.0)
        smooth_amp = _running_median(amp, 5)
        doubled = smooth_amp > params.doubled_ratio * max(amplitude_ref, 1e-12)
        sig = np.where(finite, prof.sigmas, 1e3)
        # A point whose profile happens to be steep claims a tiny error; one
        # such point would pin the curve. No point is trusted more than
        # twice as much (in sigma) as the typical one.
        if finite.any():
            sig = np.maximum(sig, 0.5 * _median_of(sig[finite]))
        if exclude.size:
            d = np.min(np.hypot(z[:, None, 0] - exclude[None, :, 0], z[:, None, 1] - exclude[None, :, 1]), axis=1)
            near_crossing = d < 2.5 * psf + 1.0
            # A doubled stretch reaching a crossing is the other strand
            # still lying within the PSF beyond the junction (a shallow
            # crossing, the partner's end lying on the filament): its
            # profiles are the sum of two lines and their fitted centre lies
            # between them. It gets no weight either; the smoothing bridges
            # it (its null space holds straight lines and arcs).
            for a, b in _runs(doubled):
                if near_crossing[max(a - 1, 0):b + 1].any():
                    near_crossing[max(a - 1, 0):b + 1] = True
            sig = np.where(near_crossing, 1e3, sig)
        # Long bright stretches mean two strands on top of each other (the
        # caller turns that into self_contact). Short ones are left alone: a
        # tight fold is brighter at its apex, and down-weighting it would
        # let the smoothing cut the fold.
        longest = 0.0
        for a, b in _runs(doubled):
            longest = max(longest, (b - a) * spacing)
        info["doubled_run_px"] = longest
        if params.noise_rescale:
            sig = sig * _difference_scale(prof.offsets, sig)
        moved = z + prof.offsets[:, None] * nrm
        z, sinfo = smooth_points(moved, sig, method=params.smoothing, scale=params.smoothing_scale,
                                 order=params.smoothing_order, dof_penalty=params.dof_penalty,
                                 lam_hint=info.get("lam") if it > 0 else None)
        if params.curvature_correction:
            kappa = _vertex_curvature(z)
            _, nrm2 = _tangents_normals(z)
            # ridge bias of a blurred curve, plus the sagitta of the strip
            # (pixels spread evenly over |u| <= spacing / 2: <u^2> = (spacing/2)^2 / 3)
            u2 = (0.5 * spacing) ** 2 / 3.0
            z = z - (0.5 * kappa * (psf**2 + u2))[:, None] * nrm2
        info.update(lam=sinfo["lam"], dof=sinfo["trace"])
        if params.extend_ends and it == 0:
            # the ends move once, after the first pass; the second pass then
            # refines the extended curve (a second end fit moves them by
            # hundredths of a pixel)
            for k, which in enumerate(("first", "last")):
                # A thinned diagonal band can stop 10 px or more short of the
                # mask's end: while the fitted end sits at the far edge of the
                # window, extend and fit again.
                for _ in range(5):
                    s0, einfo = fit_end(signal, z, which, psf)
                    info["left_image"] |= einfo["left_image"]
                    z = _extend_or_trim(z, which, s0, spacing)
                    info["end_shift_px"][k] += s0
                    if not einfo.get("at_limit") or einfo["left_image"]:
                        break
        z = _uniform(z, spacing)
    info["psf_sigma_px"] = profile_sigma
    info["amplitude"] = amplitude_ref
    info["snr"] = amplitude_ref / noise_sigma if noise_sigma > 0 else float("inf")
    return _smooth_resample(z, params.spacing_px), info


def _difference_scale(offsets: np.ndarray, sigmas: np.ndarray) -> float:
    """How much the normal offsets scatter beyond their stated errors (>= 1).

    Offsets are measured from the previous smooth curve, so their second
    differences are dominated by noise; for independent errors
    ``var(e_{i-1} - 2 e_i + e_{i+1}) = 6`` with ``e = offset / sigma``. The MAD
    of the second differences gives the actual scale; it is only ever used
    to widen the errors (a profile fit's linearised error is optimistic at
    low SNR), never to narrow them.
    """
    reliable = sigmas < 1e2
    if reliable.sum() < 12:
        return 1.0
    e = (offsets / sigmas)[reliable]
    d2 = e[2:] - 2.0 * e[1:-1] + e[:-2]
    mad = _median_of(np.abs(d2 - _median_of(d2)))
    return max(1.0, _MAD_SIGMA * mad / math.sqrt(6.0))


def _running_median(x: np.ndarray, width: int) -> np.ndarray:
    """Running median with edge values repeated (what scipy's ``median_filter(mode="nearest")`` gives).

    For an odd width and finite values the median of each window is one of
    its values (an order statistic), taken here from the sorted windows: the
    same numbers as scipy's filter without its per-call overhead on the few
    dozen points of a centreline. Anything else goes to scipy.
    """
    x = np.asarray(x, dtype=float)
    if len(x) < width:
        return x.copy()
    if x.ndim != 1 or width % 2 == 0 or not np.all(np.isfinite(x)):
        return median_filter(x, size=width, mode="nearest")
    half = width // 2
    padded = np.concatenate([np.full(half, x[0]), x, np.full(half, x[-1])])
    windows = np.lib.stride_tricks.sliding_window_view(padded, width)
    return np.sort(windows, axis=1)[:, half]


def _percentile_of(values, q: float) -> float:
    """``float(np.percentile(values, q))`` (its default, linear method), the same number, at a fraction of its overhead.

    numpy takes the sorted data's value at the fractional index ``(n - 1) q / 100``,
    interpolated between its two neighbours ``a`` and ``b`` as ``a + (b - a) g``
    for a fraction ``g < 0.5`` and ``b - (b - a) (1 - g)`` above (the same
    arithmetic here), and NaN when any value is NaN.
    """
    x = np.asarray(values, dtype=float).ravel()
    n = x.size
    if n == 0 or not 0.0 <= q <= 100.0:
        return float(np.percentile(x, q))  # numpy's error
    ordered = np.sort(x)
    if np.isnan(ordered[-1]):
        return float("nan")
    virtual = (n - 1) * (q / 100.0)
    below = int(math.floor(virtual))
    above = min(below + 1, n - 1)
    gamma = virtual - below
    a, b = float(ordered[below]), float(ordered[above])
    if gamma >= 0.5:
        return b - (b - a) * (1.0 - gamma)
    return a + (b - a) * gamma


def _median_of(values) -> float:
    """``float(np.median(values))``, the same number, at a fraction of its overhead.

    numpy's median is the middle value of the sorted data, or the mean
    ``(a + b) / 2`` of the two middle ones for an even count, and NaN when
    any value is NaN; on the few dozen values of a centreline its generic
    machinery costs several times the sort.
    """
    x = np.asarray(values, dtype=float).ravel()
    n = x.size
    if n == 0:
        return float(np.median(x))  # NaN, with numpy's warning
    ordered = np.sort(x)
    if np.isnan(ordered[-1]):
        return float("nan")
    mid = n // 2
    if n % 2:
        return float(ordered[mid])
    return float((ordered[mid - 1] + ordered[mid]) / 2.0)
