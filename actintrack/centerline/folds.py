"""Strands the threshold mask merges, traced on the raw frame's ridges (issue 13).

A hairpin whose arms run 0.4-1 um apart, a hook folded back along its body
and an end curled onto its own body make one thick band in the threshold
mask (made on a blurred frame), whose skeleton runs down the middle of the
band: :func:`actintrack.centerline.detect.trace_path` refuses such objects
(``self_contact``). The raw frame still resolves the strands: its ridges at
the PSF scale (:func:`actintrack.ridge.ridge_points`) give line points on
each arm. This module traces the filament from them:

1. **Chains** (:func:`link_line_points`): line points are linked to their
   nearest neighbour ahead and behind along their own tangent (within
   ``2.5`` px, tangents within 40 deg, both ways agreeing), as Steger links
   his line points; the links form chains.
2. **Candidate paths** (:func:`candidate_paths`): the chains are put in an
   order and orientation that uses every chain of some length, each gap
   bridged by a cubic Hermite connector along the two end tangents
   (across a fold the ridge detector loses its apex). A connector may not
   bend more tightly than ``min_bend_radius_px`` (no filament folds
   tighter: it is what bending costs). The cheapest few (gap plus the
   connector's bending, ``int kappa^2 ds``) are kept, and the previous
   frame's centreline (the prediction, when there is one) is a candidate
   too.
3. **Model fit** (:func:`fit_line_model`): each candidate is the start of a
   least-squares fit of the whole object's light by a blurred line,
   ``b + A int G_sigma(x - c(s)) ds`` (``G`` a 2D Gaussian, ``c`` the
   Catmull-Rom curve through control points 3 px apart), over every pixel
   within ``3 sigma + 2`` px of the curve. Unlike profiles across one
   line, the model holds both arms of a fold, so their overlapping light
   does not pull the arms together (which traces a fold too tight); the
   ends move along their tangents to where the light ends, also where an
   end lies on the body. Gauss-Newton on the normal offsets of the control
   points, the two ends' tangential offsets, ``A``, ``b`` and ``sigma``,
   with a weak second-difference penalty; then the points are smoothed as
   in :func:`actintrack.centerline.refine.refine_centerline` (SURE, with
   the fit's own localisation errors).
4. **Choice and margin**: of the fitted candidates (those that end on the
   same curve count once) the one of least residual sum of squares is the
   trace; its margin is the next one's excess RSS over the residual
   variance (a log-likelihood ratio, twice). ``ok`` needs a margin of at
   least ``fold_min_margin``, both ends located to better than
   ``fold_max_end_sd_px``, the local residuals near the line no more than
   ``fold_max_local_chi2`` times the fitted pixel variance (a strand
   claimed where none is, or traced between two arms, leaves residuals),
   and then every rule
   :func:`~actintrack.centerline.detect.trace_path` applies to a refined
   trace except those the model replaces (the end fit's, and the mask's
   width).
"""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np

from ..ridge import RidgeParams, ridge_points
from ..shape import arclength, contour_length, mean_nearest_distance
from .params import CenterlineParams
from .refine import _smooth_resample, _tangents_normals, _uniform, smooth_points

__all__ = ["link_line_points", "candidate_paths", "fit_line_model", "trace_fold", "windowed_curvature", "end_hooks"]

#: Gauss-Newton iterations per pass, and passes (the control points are
#: made uniform again between passes, after the ends moved).
_ITERATIONS = 8
_PASSES = 3
#: Arclength cut off each end of a chain of line points before joining (px).
_CHAIN_TRIM_PX = 1.5
#: Spacing of the light model's control points (px). 3 px: the fold of a
#: 0.45 um hairpin (7 px round) still has three, and the points' errors are
#: less correlated than at 2 px (on bench_topology's folds, 12 frames,
#: seed 3: 2 px traced the 0.45 um hairpin in 58 % of frames with silent
#: errors, 3 px in 83 % without).
_SPACING = 3.0


def link_line_points(rc: np.ndarray, tangent: np.ndarray, max_gap_px: float = 2.5,
                     max_turn_deg: float = 40.0) -> list:
    """Chains of line points (ordered index arrays).

    Each point's neighbour ahead (along its tangent) and behind is the
    nearest point within ``max_gap_px`` whose tangent is within
    ``max_turn_deg`` of its own and that lies within 50 deg of its tangent
    line; a link is kept when both points chose it. Points 4-6 px apart
    across two arms are never linked (the gap), nor a tip touching a body
    at an angle (the tangents).
    """
    from scipy.spatial import cKDTree

    n = len(rc)
    if n < 2:
        return [np.arange(n)] if n else []
    pairs = cKDTree(rc).query_pairs(max_gap_px, output_type="ndarray")
    if not len(pairs):
        return [np.array([k]) for k in range(n)]
    i, j = pairs[:, 0], pairs[:, 1]
    d = rc[j] - rc[i]
    dist = np.hypot(d[:, 0], d[:, 1])
    u = d / np.maximum(dist, 1e-9)[:, None]
    cos_t = np.abs(np.sum(tangent[i] * tangent[j], axis=1))
    along_i = np.sum(u * tangent[i], axis=1)
    along_j = np.sum(u * tangent[j], axis=1)
    cos_side = math.cos(math.radians(50.0))
    good = (cos_t >= math.cos(math.radians(max_turn_deg))) & (np.abs(along_i) >= cos_side) & (
        np.abs(along_j) >= cos_side)
    i, j, dist, along_i, along_j, cos_t = i[good], j[good], dist[good], along_i[good], along_j[good], cos_t[good]
    cost = dist * (2.0 - cos_t)
    # choice[k, side]: best neighbour of k on side 0 (ahead) / 1 (behind)
    # best[k, side]: nearest neighbour of k ahead (side 0) / behind (side 1)
    # along k's own tangent
    best = np.full((n, 2), -1, dtype=int)
    best_cost = np.full((n, 2), np.inf)
    for a, b, side, c in zip(np.concatenate([i, j]), np.concatenate([j, i]),
                             np.concatenate([along_i < 0, along_j > 0]).astype(int), np.concatenate([cost, cost])):
        if c < best_cost[a, side]:
            best_cost[a, side], best[a, side] = c, b
    neighbours = [set() for _ in range(n)]
    for a in range(n):
        for b in best[a]:
            if b >= 0 and a in best[b]:
                neighbours[a].add(int(b))
                neighbours[int(b)].add(a)
    seen = np.zeros(n, bool)
    chains = []
    # open chains from their ends first, then the closed ones (cut anywhere)
    order = [k for k in range(n) if len(neighbours[k]) <= 1] + list(range(n))
    for start in order:
        if seen[start]:
            continue
        chain, prev, cur = [start], -1, start
        seen[start] = True
        while True:
            nxt = [b for b in neighbours[cur] if b != prev and not seen[b]]
            if not nxt:
                break
            prev, cur = cur, nxt[0]
            seen[cur] = True
            chain.append(cur)
        chains.append(np.asarray(chain))
    return chains


def _end_direction(points: np.ndarray, reach_px: float = 4.0) -> np.ndarray:
    """Unit direction out of the last point of a polyline (chord over ``reach_px``)."""
    s = arclength(points)
    k = int(np.searchsorted(s, s[-1] - reach_px))
    k = min(max(k, 0), len(points) - 2)
    d = points[-1] - points[k]
    return d / max(math.hypot(d[0], d[1]), 1e-9)


def _hermite(p0, t0, p1, t1, n: int = 12) -> tuple[np.ndarray, float]:
    """Cubic Hermite connector from ``p0`` (leaving along ``t0``) to ``p1`` (arriving along ``t1``).

    The tangent magnitude is the gap, doubled for a U turn (a single cubic
    near a half circle of that diameter). Returns the points (ends
    included) and the largest curvature (1/px).
    """
    gap = math.hypot(*(p1 - p0))
    m = gap * (1.0 + 0.5 * (1.0 - float(np.dot(t0, t1))))
    u = np.linspace(0.0, 1.0, n)[:, None]
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
    pts = h00 * p0 + h10 * m * t0 + h01 * p1 + h11 * m * t1
    d1 = (6 * u**2 - 6 * u) * p0 + (3 * u**2 - 4 * u + 1) * m * t0 + (-6 * u**2 + 6 * u) * p1 + (3 * u**2 - 2 * u) * m * t1
    d2 = (12 * u - 6) * p0 + (6 * u - 4) * m * t0 + (-12 * u + 6) * p1 + (6 * u - 2) * m * t1
    cross = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    speed = np.maximum(np.hypot(d1[:, 0], d1[:, 1]), 1e-9)
    return pts, float(np.max(cross / speed**3))


def candidate_paths(chains: list, max_join_px: float, min_radius_px: float, max_candidates: int = 3,
                    max_chains: int = 6) -> list:
    """Paths through every chain, cheapest first: [(points, cost)].

    ``chains`` are ordered (K_i, 2) point arrays. Each gap between the end
    of one chain and the start of the next is at most ``max_join_px`` and
    bridged by :func:`_hermite`, which may not bend more tightly than
    ``min_radius_px``. Cost: the gaps' lengths plus each connector's
    ``int kappa^2 ds`` in px (a U turn of radius r costs ``pi / r``). With
    more than ``max_chains`` chains only the longest are ordered (the rest
    are left to the light checks).
    """
    chains = sorted(chains, key=lambda c: -contour_length(c) if len(c) > 1 else 0.0)[:max_chains]
    n = len(chains)
    if n == 0:
        return []
    if n == 1:
        return [(chains[0], 0.0)]
    ends = []  # per (chain, reversed): start point, direction into the chain at the start; end, direction out
    for c in chains:
        fwd = (c[0], -_end_direction(c[::-1]), c[-1], _end_direction(c))
        rev = (c[-1], -_end_direction(c), c[0], _end_direction(c[::-1]))
        ends.append((fwd, rev))
    join = {}
    for (a, ra), (b, rb) in itertools.product(itertools.product(range(n), (0, 1)), repeat=2):
        if a == b:
            continue
        _, _, p0, t0 = ends[a][ra]
        p1, t1, _, _ = ends[b][rb]
        gap = math.hypot(*(p1 - p0))
        if gap > max_join_px:
            continue
        pts, kmax = _hermite(p0, t0, p1, t1)
        if kmax * min_radius_px > 1.0:
            continue
        seg = np.hypot(*np.diff(pts, axis=0).T)
        bend = 0.0
        if len(pts) >= 3:
            d = np.diff(pts, axis=0)
            ang = np.diff(np.unwrap(np.arctan2(d[:, 1], d[:, 0])))
            bend = float(np.sum(ang**2 / np.maximum(0.5 * (seg[1:] + seg[:-1]), 1e-9)))
        join[(a, ra, b, rb)] = (gap + bend, pts)
    found = []

    def extend(seq, used, cost):
        if len(seq) == n:
            if seq[0][0] < seq[-1][0]:  # a path and its reverse are one
                found.append((cost, list(seq)))
            return
        a, ra = seq[-1]
        for b in range(n):
            if b in used:
                continue
            for rb in (0, 1):
                j = join.get((a, ra, b, rb))
                if j is not None:
                    extend(seq + [(b, rb)], used | {b}, cost + j[0])

    for a in range(n):
        for ra in (0, 1):
            extend([(a, ra)], {a}, 0.0)
    found.sort(key=lambda item: item[0])
    out = []
    for cost, seq in found[:max_candidates]:
        parts = []
        for k, (a, ra) in enumerate(seq):
            c = chains[a] if ra == 0 else chains[a][::-1]
            if k:
                prev, rprev = seq[k - 1]
                parts.append(join[(prev, rprev, a, ra)][1][1:-1])
            parts.append(c)
        out.append((np.vstack(parts), cost))
    return out


def _catmull_rom_matrix(k: int, sub: int) -> np.ndarray:
    """(S, k) matrix taking control points to the Catmull-Rom curve sampled ``sub`` times per segment.

    Tangents as in :func:`actintrack.centerline.refine._smooth_resample`
    (central differences, one-sided at the ends), so the fitted model and
    the reported centreline are one curve.
    """
    tang = np.zeros((k, k))
    for i in range(1, k - 1):
        tang[i, i + 1], tang[i, i - 1] = 0.5, -0.5
    tang[0, 1], tang[0, 0] = 1.0, -1.0
    tang[-1, -1], tang[-1, -2] = 1.0, -1.0
    u = np.arange(sub) / sub
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
    rows = []
    eye = np.eye(k)
    for seg in range(k - 1):
        a, b = eye[seg], eye[seg + 1]
        rows.append(h00[:, None] * a + h10[:, None] * tang[seg] + h01[:, None] * b + h11[:, None] * tang[seg + 1])
    rows.append(eye[-1][None, :])
    return np.vstack(rows)


def fit_line_model(signal: np.ndarray, path: np.ndarray, noise_sigma: float, allowed: np.ndarray,
                   offset_rc, sigma0: float = 1.5, spacing_px: float = _SPACING, sub: int = 4,
                   reg: float = 0.05, model_error: float = 0.0) -> dict | None:
    """Least-squares fit of a blurred line along a starting curve to the light around it.

    Parameters
    ----------
    signal : 2D array
        Frame minus background (counts).
    path : (M, 2) array
        Starting curve (px).
    noise_sigma : float
        Background noise sigma (counts).
    allowed : 2D bool array
        Pixels (of the crop at ``offset_rc``) the fit may use (this object's
        neighbourhood, not other objects').
    sigma0 : float
        Starting PSF sigma (px).
    spacing_px : float
        Spacing of the control points (px).
    sub : int
        Samples of the curve per control segment (for the line integral).
    reg : float
        Weight of the control points' squared second differences (px^2)
        against the residuals in units of the noise variance: weak, to keep
        the fit conditioned, not to shape it (the SURE smoothing does).
    model_error : float
        Relative error of the blurred-line model itself (see
        ``CenterlineParams.fold_model_error``): ``(model_error * model)^2``
        is added to each pixel's variance in the local residuals.

    Returns
    -------
    dict or None
        ``points`` (control points), ``sigmas`` (their normal localisation
        errors, px), ``end_sd_px`` (of the two ends along their tangents),
        ``amplitude`` (peak of the line's profile), ``psf_sigma_px``, ``rss``,
        ``residual_var`` (per pixel), ``background_var`` (residual variance
        of the pixels further than ``3 sigma`` from the line),
        ``shot_noise_gain`` (variance per unit of model), ``max_local_chi2``
        (see ``CenterlineParams.fold_max_local_chi2``), ``n_pixels``. None
        when the fit fails.
    """
    r0, c0 = (int(v) for v in offset_rc)
    h, w = allowed.shape
    z = _uniform(np.asarray(path, dtype=float), spacing_px)
    sigma = float(sigma0)
    amp, base = None, 0.0
    img = np.asarray(signal, dtype=np.float64)
    result = None
    for outer in range(_PASSES):
        if outer:
            z = _uniform(z, spacing_px)
        k = len(z)
        if k < 4:
            return None
        mat = _catmull_rom_matrix(k, sub)
        # the pixels within reach of the current curve
        canvas = np.zeros((h, w), np.uint8)
        dense = mat @ z - (r0, c0)
        pts = np.rint(dense).astype(np.int32)[:, ::-1].reshape(-1, 1, 2)
        cv2.polylines(canvas, [pts], False, 1, 1)
        reach = int(math.ceil(3.0 * sigma + 2.0))
        near = cv2.dilate(canvas, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach + 1, 2 * reach + 1)))
        use = (near > 0) & allowed
        pr, pc = np.nonzero(use)
        if len(pr) < 3 * k:
            return None
        values = img[pr + r0, pc + c0]
        xr, xc = (pr + r0).astype(float), (pc + c0).astype(float)
        if amp is None:
            amp = max(float(np.percentile(values, 95)), noise_sigma) * math.sqrt(2 * math.pi) * sigma
        lam = 1e-3
        prev_cost = None
        for _ in range(_ITERATIONS):
            c = mat @ z
            seg = np.hypot(*np.diff(c, axis=0).T)
            wts = np.zeros(len(c))
            wts[:-1] += 0.5 * seg
            wts[1:] += 0.5 * seg
            dr = xr[:, None] - c[None, :, 0]
            dc = xc[:, None] - c[None, :, 1]
            d2 = dr**2 + dc**2
            g = np.exp(-0.5 * d2 / sigma**2) / (2 * math.pi * sigma**2)
            line = g @ wts
            model = base + amp * line
            res = (values - model) / noise_sigma
            t, nrm = _tangents_normals(z)
            wm = wts[:, None] * mat
            grr = ((g * dr) @ wm) / sigma**2
            gcc = ((g * dc) @ wm) / sigma**2
            j_norm = amp * (grr * nrm[:, 0] + gcc * nrm[:, 1])
            j_end0 = amp * (grr[:, 0] * -t[0, 0] + gcc[:, 0] * -t[0, 1])
            j_end1 = amp * (grr[:, -1] * t[-1, 0] + gcc[:, -1] * t[-1, 1])
            j_sig = amp * ((g * (d2 / sigma**3 - 2.0 / sigma)) @ wts)
            jac = np.column_stack([j_norm, j_end0, j_end1, line, np.ones(len(values)), j_sig]) / noise_sigma
            # second differences of the control points, linearised in the normal offsets
            d2z = z[:-2] - 2 * z[1:-1] + z[2:]
            reg_rows = np.zeros((2 * (k - 2), jac.shape[1]))
            for q in range(k - 2):
                for off, coef in ((0, 1.0), (1, -2.0), (2, 1.0)):
                    reg_rows[2 * q, q + off] += coef * nrm[q + off, 0]
                    reg_rows[2 * q + 1, q + off] += coef * nrm[q + off, 1]
            sq = math.sqrt(reg)
            full_j = np.vstack([jac, sq * reg_rows])
            full_r = np.concatenate([res, -sq * d2z.ravel()])
            cost = float(full_r @ full_r)
            if prev_cost is not None and cost > prev_cost:
                # step rejected: back to the last state, damped more
                z, amp, base, sigma = back
                lam *= 10.0
                if lam > 1e6:
                    break
                continue
            lam = max(lam / 3.0, 1e-6)
            prev_cost = cost
            result = (z.copy(), amp, base, sigma, jac, res, g, wts, values, xr, xc, c)
            back = (z.copy(), amp, base, sigma)
            a_mat = full_j.T @ full_j
            a_mat[np.diag_indices_from(a_mat)] *= 1.0 + lam
            try:
                step = np.linalg.solve(a_mat, full_j.T @ full_r)
            except np.linalg.LinAlgError:
                return None
            step[:k] = np.clip(step[:k], -1.0, 1.0)
            step[k:k + 2] = np.clip(step[k:k + 2], -2.0, 2.0)
            z = z + step[:k, None] * nrm
            z[0] = z[0] - step[k] * t[0]
            z[-1] = z[-1] + step[k + 1] * t[-1]
            amp = amp + step[k + 2]
            base = base + step[k + 3]
            sigma = float(np.clip(sigma + step[k + 4], 0.6, 4.0))
        if result is None:
            return None
        z, amp, base, sigma = result[0].copy(), result[1], result[2], result[3]
    z, amp, base, sigma, jac, res, g, wts, values, xr, xc, c = result
    n_par = jac.shape[1]
    rss = float(res @ res) * noise_sigma**2
    resid_var = rss / max(len(values) - n_par, 1)
    try:
        cov = np.linalg.inv(jac.T @ jac) * (resid_var / noise_sigma**2)
    except np.linalg.LinAlgError:
        return None
    diag = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    k = len(z)
    from scipy.spatial import cKDTree

    dist, nearest = cKDTree(c).query(np.column_stack([xr, xc]))
    raw = res * noise_sigma
    far = dist > 3.0 * sigma
    line_model = amp * result[6] @ wts
    # pixel variance a + b * model (background plus the line's shot noise),
    # a from the pixels away from the line, b from the rest (least squares)
    var_a = float(np.mean(raw[far] ** 2)) if far.sum() > 10 else noise_sigma**2
    bright = line_model > 0.2 * np.max(line_model)
    var_b = 0.0
    if bright.sum() > 10:
        var_b = max(float(np.sum((raw[bright] ** 2 - var_a) * line_model[bright]) /
                          np.sum(line_model[bright] ** 2)), 0.0)
    positive_model = np.clip(line_model, 0.0, None)
    chi2 = raw**2 / (var_a + var_b * positive_model + (model_error * positive_model) ** 2)
    # per control point: the pixels whose nearest curve sample lies within
    # +-1 control spacing of it and within 1.5 sigma of the line (where a
    # missed, added or misplaced strand leaves its light)
    owner = np.rint(nearest / sub).astype(int)
    close = dist <= 1.5 * sigma
    sums = np.bincount(owner[close], weights=chi2[close], minlength=k)
    counts = np.bincount(owner[close], minlength=k).astype(float)
    win = np.ones(3)
    local = np.convolve(sums, win, "same") / np.maximum(np.convolve(counts, win, "same"), 1.0)
    local[np.convolve(counts, win, "same") < 8] = 0.0
    return {"points": z, "sigmas": diag[:k], "end_sd_px": (float(diag[k]), float(diag[k + 1])),
            "amplitude": float(amp / (math.sqrt(2 * math.pi) * sigma)), "psf_sigma_px": float(sigma),
            "baseline": float(base), "rss": rss, "residual_var": resid_var,
            "background_var": var_a, "shot_noise_gain": var_b, "max_local_chi2": float(np.max(local)),
            "n_pixels": int(len(values))}


def windowed_curvature(points: np.ndarray, window_px: float) -> float:
    """Largest mean curvature (1/px) over any stretch of ``window_px`` of arclength (turn over length)."""
    pts = np.asarray(points, dtype=float)
    d = np.diff(pts, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    keep = seg > 1e-9
    d, seg = d[keep], seg[keep]
    if len(d) < 3:
        return 0.0
    theta = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    mid = np.concatenate([[0.0], np.cumsum(seg)])[:-1] + 0.5 * seg  # arclength of each segment's middle
    j = np.searchsorted(mid, mid + window_px)
    valid = j < len(mid)
    if not valid.any():
        return float(abs(theta[-1] - theta[0]) / max(mid[-1] - mid[0], 1e-9))
    i = np.flatnonzero(valid)
    return float(np.max(np.abs(theta[j[i]] - theta[i]) / (mid[j[i]] - mid[i])))


def _third_difference_scale(points: np.ndarray, sigmas: np.ndarray) -> float:
    """How much the fitted points scatter along their normals beyond their stated errors (>= 1).

    The linearised errors of the light model ignore that neighbouring
    control points share pixels (their errors are anticorrelated, a zigzag
    the data hardly constrain); SURE trusting them under-smooths, and the
    straight stretches come out wavy (E 10-50 high on a J hook). For
    independent errors the normal component of the third difference
    ``z_{i+2} - 3 z_{i+1} + 3 z_i - z_{i-1}`` has variance ``20 sigma^2``,
    while a curve of slowly varying curvature leaves almost none (the MAD
    ignores a fold's apex); only ever used to widen the errors.
    """
    z = np.asarray(points, dtype=float)
    if len(z) < 12:
        return 1.0
    _, nrm = _tangents_normals(z)
    d3 = z[3:] - 3.0 * z[2:-1] + 3.0 * z[1:-2] - z[:-3]
    e = np.sum(d3 * nrm[1:-2], axis=1) / np.maximum(0.5 * (sigmas[1:-2] + sigmas[2:-1]), 1e-9)
    mad = float(np.median(np.abs(e - np.median(e))))
    return max(1.0, 1.482602218505602 * mad / math.sqrt(20.0))


def _trim(points: np.ndarray, cut_px: float) -> np.ndarray:
    """A polyline with ``cut_px`` of arclength cut off at each end (unchanged when that leaves too little)."""
    s = arclength(points)
    keep = (s >= cut_px) & (s <= s[-1] - cut_px)
    return points[keep] if keep.sum() >= 3 else points


def trace_fold(signal: np.ndarray, mask_crop: np.ndarray, offset_rc, noise_sigma: float,
               params: CenterlineParams, prior_rc: np.ndarray | None = None,
               allowed_crop: np.ndarray | None = None) -> tuple[np.ndarray | None, dict]:
    """Centreline of an object whose strands the mask merged, from the raw frame's ridges.

    Parameters
    ----------
    signal : 2D array
        Frame minus background (counts), the whole frame.
    mask_crop : 2D bool array
        The object's mask in its bounding box at ``offset_rc``.
    noise_sigma : float
        Background noise sigma (counts).
    params : CenterlineParams
    prior_rc : (N, 2) array, optional
        The previous frame's centreline of this filament (px): a candidate
        start, and where it runs the trace chosen must run too.
    allowed_crop : 2D bool array, optional
        Pixels of the crop the light model may use (default: the mask grown
        by ``4 sigma``, clipped to the crop grown by that much).

    Returns
    -------
    points or None
        Centreline at ``spacing_px`` (not yet judged by the light and shape
        rules of ``trace_path``), or None where no candidate could be fitted
        with a clear margin and located ends.
    info : dict
        ``fold_candidates``, ``fold_margin`` (RSS excess of the next
        candidate over the residual variance; inf for a single one),
        ``fold_end_sd_px``, ``fold_max_local_chi2``, ``psf_sigma_px``,
        ``amplitude``, ``snr``, ``fold_refused`` (why, when None).
    """
    info: dict = {}
    r0, c0 = (int(v) for v in offset_rc)
    pad = 8
    ny, nx = signal.shape
    R0, C0 = max(0, r0 - pad), max(0, c0 - pad)
    R1, C1 = min(ny, r0 + mask_crop.shape[0] + pad), min(nx, c0 + mask_crop.shape[1] + pad)
    grown = np.zeros((R1 - R0, C1 - C0), np.uint8)
    grown[r0 - R0:r0 - R0 + mask_crop.shape[0], c0 - C0:c0 - C0 + mask_crop.shape[1]] = mask_crop
    ridge_region = cv2.dilate(grown, np.ones((3, 3), np.uint8)).astype(bool)
    if allowed_crop is None:
        allowed = cv2.dilate(grown, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (11, 11))).astype(bool)
    else:
        allowed = allowed_crop
    ridges = ridge_points(signal, (R0, C0, R1, C1), noise_sigma,
                          RidgeParams(sigma_px=params.ridge_sigma_px, high_snr=params.ridge_high_snr,
                                      low_snr=params.ridge_low_snr))
    if len(ridges.rc) < 4:
        info["fold_refused"] = "no ridge"
        return None, info
    local = ridges.pixel_rc - (R0, C0)
    inside = ridge_region[local[:, 0], local[:, 1]]
    rc, tangent = ridges.rc[inside], ridges.tangent[inside]
    chains = [rc[c] for c in link_line_points(rc, tangent) if len(c) >= 3]
    chains = [c for c in chains if contour_length(c) >= params.fold_min_chain_px]
    psf = params.psf_sigma_px or 1.5
    # The ridges of two arms closer than a few PSF sigmas bend towards each
    # other where the arms meet (their light adds up between them): the
    # last line points before a gap are pulled inwards. The chains are
    # trimmed there, and a connector may be as tight as 0.25 px in radius;
    # the fitted trace must still keep to min_bend_radius_px
    # (judge_trace).
    chains = [_trim(c, _CHAIN_TRIM_PX) for c in chains]
    starts = candidate_paths(chains, params.fold_max_join_px, 0.25, max_candidates=params.fold_candidates)
    starts = [p for p, _ in starts if contour_length(p) >= params.min_length_px]
    if prior_rc is not None and len(prior_rc) >= 4:
        starts.append(np.asarray(prior_rc, dtype=float))
    info["fold_chains"] = len(chains)
    if not starts:
        info["fold_refused"] = "no path through the ridges"
        return None, info
    fits = []
    for start in starts:
        fit = fit_line_model(signal, start, noise_sigma, allowed, (R0, C0), sigma0=psf,
                             model_error=params.fold_model_error)
        if fit is not None:
            fits.append(fit)
    if not fits:
        info["fold_refused"] = "no fit"
        return None, info
    fits.sort(key=lambda f: f["rss"])
    best = fits[0]
    # candidates that converged onto the same curve are one explanation
    others = [f for f in fits[1:] if mean_nearest_distance(f["points"], best["points"]) > 1.0
              or mean_nearest_distance(best["points"], f["points"]) > 1.0]
    margin = (others[0]["rss"] - best["rss"]) / best["residual_var"] if others else math.inf
    info["fold_candidates"] = len(fits)
    info["fold_margin"] = round(margin, 1) if math.isfinite(margin) else margin
    _record_fit(best, noise_sigma, info)
    if margin < params.fold_min_margin:
        info["fold_refused"] = "margin"
        return None, info
    points = finish_fit(best, noise_sigma, params, info)
    if points is None:
        return None, info
    # Fits that lie on the same pixels as the best (one explanation for the
    # margin) and whose light it does not beat by the margin: the light
    # cannot tell them from it. They may still run those pixels in another
    # order: where an end curls onto its body, "body, curl, tip at the body"
    # and "body, tip, curl backwards, end at the body" cover the same
    # pixels, the second turning a corner at the contact that one filament
    # cannot (detect._trace_merged_strands judges them only then).
    info["_fold_alternatives"] = [
        f for f in fits[1:] if all(f is not o for o in others)
        and (f["rss"] - best["rss"]) / best["residual_var"] < params.fold_min_margin
        and (not others or (others[0]["rss"] - f["rss"]) / best["residual_var"] >= params.fold_min_margin)]
    return points, info


def _record_fit(fit: dict, noise_sigma: float, info: dict) -> None:
    """A light-model fit's figures in the diagnostics: end errors, local residuals, PSF, amplitude, SNR."""
    info["fold_end_sd_px"] = [round(v, 2) for v in fit["end_sd_px"]]
    info["fold_max_local_chi2"] = round(fit["max_local_chi2"], 2)
    info["psf_sigma_px"] = fit["psf_sigma_px"]
    info["amplitude"] = fit["amplitude"]
    info["snr"] = fit["amplitude"] / noise_sigma if noise_sigma > 0 else math.inf


def finish_fit(fit: dict, noise_sigma: float, params: CenterlineParams, info: dict) -> np.ndarray | None:
    """The checks of one light-model fit (ends located, local residuals, end hooks) and its smoothed points.

    ``info`` gets the fit's ``fold_end_sd_px``, ``fold_max_local_chi2``,
    ``psf_sigma_px``, ``amplitude``, ``snr`` and, when a check fails (None
    returned), ``fold_refused``.
    """
    _record_fit(fit, noise_sigma, info)
    if max(fit["end_sd_px"]) > params.fold_max_end_sd_px:
        info["fold_refused"] = "ends"
        return None
    if not fit["max_local_chi2"] <= params.fold_max_local_chi2:
        info["fold_refused"] = "residuals"
        return None
    sigmas = fit["sigmas"] * _third_difference_scale(fit["points"], fit["sigmas"])
    z, _ = smooth_points(fit["points"], sigmas, method=params.smoothing, scale=params.smoothing_scale,
                         order=params.smoothing_order, dof_penalty=params.dof_penalty)
    points = _smooth_resample(z, params.spacing_px)
    hooked = end_hooks(points, info["psf_sigma_px"])
    if hooked:
        info["fold_end_hooks"] = hooked
        info["fold_refused"] = "end hook"
        return None
    return points


def end_hooks(points: np.ndarray, psf_sigma: float) -> int:
    """How many ends of a trace bend more sharply than the trace just inside them.

    A free end carries no bending moment, so a filament's curvature does
    not rise towards its end (it falls to zero there; a curl keeps its
    curvature at most). The light model places an end from about half a
    PSF of line, and a fit can bend the last few px into a hook (seen: E
    30-40 high on 0.6 um hairpins, the hook 3 px long). An end hooks when
    the mean curvature over its last ``2 sigma + 1`` px exceeds both twice
    that over the next ``3 (2 sigma + 1)`` px and ``1 / (4 sigma)`` (the
    bend at which :func:`actintrack.centerline.detect.light_beyond_bends`
    starts to look: a 5.4 px radius at a 1.3 px PSF).
    """
    pts = np.asarray(points, dtype=float)
    s = arclength(pts)
    end_px = 2.0 * psf_sigma + 1.0
    if s[-1] < 5.0 * end_px:
        return 0
    count = 0
    for seq in (pts, pts[::-1]):
        ss = arclength(seq)
        n_tip = int(np.count_nonzero(ss <= end_px + 1e-9))
        tip = seq[:n_tip + 1]  # up to the first point beyond: the turn at the window's edge counts
        inner = seq[n_tip:][ss[n_tip:] <= 4.0 * end_px]
        if len(tip) < 3 or len(inner) < 3:
            continue
        k_tip = _mean_curvature(tip)
        k_inner = _mean_curvature(inner)
        if k_tip > 2.0 * k_inner and k_tip * 4.0 * psf_sigma > 1.0:
            count += 1
    return count


def _mean_curvature(points: np.ndarray) -> float:
    """Total turning over arclength of a polyline (1/px)."""
    d = np.diff(points, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    d = d[seg > 1e-9]
    theta = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return float(np.sum(np.abs(np.diff(theta))) / max(np.sum(seg), 1e-9))
