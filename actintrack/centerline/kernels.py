"""Compiled (numba) kernels of the refinement: strips, profile fits, the banded smoothing criterion and its lambda search."""

from __future__ import annotations

import functools
import math

import numpy as np


# The refinement handles a few dozen points per filament and frame, so its
# numpy form spent most of its time in the overhead of many small array
# operations. The loops below do the same arithmetic point by point (same
# formulas, same order of operations within each term), compiled by numba
# on first use and cached on disk (``cache=True``: the compilation, about
# ten seconds for all of them, is paid once per installation; loading the
# cache costs a fraction of a second per process). Sums run sequentially
# instead of numpy's pairwise order and ``exp`` is libm's, so results agree
# with the numpy form to rounding (~1e-15 relative), not bit for bit.
# ``error_model="numpy"``: a division by zero gives inf/NaN as numpy's would
# (the callers test for them), not an exception.


_KERNELS: list = []


def _compiled(fn):
    """Mark ``fn`` as a numba kernel, compiled when the first kernel is called.

    numba is imported only then (importing it costs about 0.1 s). All
    kernels are compiled together, as ``<name>_jit`` in this module, so that
    one kernel can call another by that name.
    """
    _KERNELS.append(fn)
    name = fn.__name__ + "_jit"

    @functools.wraps(fn)
    def call(*args):
        jit = globals().get(name)
        if jit is None:
            _compile_kernels()
            jit = globals()[name]
        return jit(*args)

    call.py_func = fn
    return call


def _compile_kernels() -> None:
    from numba import njit

    for fn in _KERNELS:
        globals()[fn.__name__ + "_jit"] = njit(cache=True, nogil=True, error_model="numpy")(fn)


@_compiled
def _strip_kernel(signal, z, tangents, normals, half, strip_halfwidth, box):
    """Pixels of each point's strip, packed to the front of each row (see :func:`_gather_strips`)."""
    ny, nx = signal.shape
    n = z.shape[0]
    side = 2 * box + 1
    v_all = np.zeros((n, side * side))
    val_all = np.zeros((n, side * side))
    counts = np.zeros(n, np.int64)
    for i in range(n):
        zr, zc = z[i, 0], z[i, 1]
        br, bc = np.int64(np.rint(zr)), np.int64(np.rint(zc))
        t0, t1 = tangents[i, 0], tangents[i, 1]
        n0, n1 = normals[i, 0], normals[i, 1]
        k = 0
        for a in range(-box, box + 1):
            r = br + a
            if r < 0 or r >= ny:
                continue
            rel_r = r - zr
            for b in range(-box, box + 1):
                c = bc + b
                if c < 0 or c >= nx:
                    continue
                rel_c = c - zc
                u = rel_r * t0 + rel_c * t1
                v = rel_r * n0 + rel_c * n1
                if abs(u) <= strip_halfwidth and abs(v) <= half:
                    v_all[i, k] = v
                    val_all[i, k] = signal[r, c]
                    k += 1
        counts[i] = k
    width = max(counts.max() if n else 0, 1)
    used = np.zeros((n, width), np.bool_)
    for i in range(n):
        used[i, :counts[i]] = True
    return v_all[:, :width].copy(), val_all[:, :width].copy(), used, counts


@_compiled
def _mean_shift_kernel(v, values, counts, psf_sigma, limit):
    """Gaussian-weighted centroids iterated to the ridge (see :func:`_mean_shift`)."""
    sw2 = psf_sigma**2
    n = v.shape[0]
    c = np.zeros(n)
    new = np.zeros(n)
    for _ in range(4):
        largest = 0.0
        for i in range(n):
            num = 0.0
            den = 0.0
            for k in range(counts[i]):
                d = v[i, k] - c[i]
                g = np.exp(-(d * d) / (2 * sw2))
                num += v[i, k] * g * values[i, k]
                den += g * values[i, k]
            x = num / den if den > 0 else c[i]
            x = min(max(x, -limit), limit)
            new[i] = x
            largest = max(largest, abs(x - c[i]))
        if largest < 1e-2:
            return new
        c[:] = new
    return c


@_compiled
def _gauss_fit_kernel(v, values, counts, psf_sigma, c0, limit):
    """Gauss-Newton fits of every profile (see :func:`_gaussian_fits`).

    Returns the centres, amplitudes, the information ``sum jperp^2`` of the
    centre, the model Gaussian ``g`` and the projected Jacobian ``jperp`` of
    the last iteration (per pixel), and the pooled squared residuals (with
    their degrees-of-freedom factor) and positive model values of the used
    pixels, point by point, for the noise model.
    """
    s2 = psf_sigma**2
    n, width = v.shape
    c = c0.copy()
    amp = np.zeros(n)
    base = np.zeros(n)
    info = np.zeros(n)
    step = np.zeros(n)
    g = np.zeros((n, width))
    jperp = np.zeros((n, width))
    for _ in range(4):
        largest = 0.0
        for i in range(n):
            m = counts[i]
            n_used = float(m)
            sg = 0.0
            sgg = 0.0
            sy = 0.0
            sgy = 0.0
            for k in range(m):
                x = v[i, k] - c[i]
                gk = np.exp(-(x * x) / (2 * s2))
                g[i, k] = gk
                sg += gk
                sgg += gk * gk
                sy += values[i, k]
                sgy += gk * values[i, k]
            det = n_used * sgg - sg * sg
            ok = det > 1e-12
            if not ok:
                det = 1.0
            a = (n_used * sgy - sg * sy) / det if ok else 0.0
            b = (sgg * sy - sg * sgy) / det if ok else 0.0
            # Gauss-Newton step in c with A and b eliminated (the c-column
            # orthogonalised against g and 1)
            jc_g = 0.0
            jc_1 = 0.0
            for k in range(m):
                jc = a * g[i, k] * (v[i, k] - c[i]) / s2
                jc_g += jc * g[i, k]
                jc_1 += jc
            coef_g = (n_used * jc_g - sg * jc_1) / det if ok else 0.0
            coef_1 = (sgg * jc_1 - sg * jc_g) / det if ok else 0.0
            info_cc = 0.0
            num = 0.0
            for k in range(m):
                jc = a * g[i, k] * (v[i, k] - c[i]) / s2
                jp = jc - coef_g * g[i, k] - coef_1
                jperp[i, k] = jp
                info_cc += jp * jp
                num += jp * (values[i, k] - a * g[i, k] - b)
            st = num / info_cc if info_cc > 0 else 0.0
            st = min(max(st, -0.5), 0.5)
            amp[i] = a
            base[i] = b
            info[i] = info_cc
            step[i] = st
            largest = max(largest, abs(st))
        for i in range(n):
            c[i] = min(max(c[i] + step[i], -limit), limit)
        if largest < 2e-3:
            break
    total = 0
    for i in range(n):
        total += counts[i]
    r2 = np.zeros(total)
    model_pos = np.zeros(total)
    j = 0
    for i in range(n):
        n_used = float(counts[i])
        dof_factor = n_used / max(n_used - 3, 1.0) if n_used > 3 else 1.0
        for k in range(counts[i]):
            r = values[i, k] - (amp[i] * g[i, k] + base[i])
            r2[j] = r**2 * dof_factor
            model_pos[j] = max(amp[i] * g[i, k], 0.0)
            j += 1
    return c, amp, info, g, jperp, r2, model_pos


@_compiled
def _fit_errors_kernel(g, jperp, counts, amp, info, a_var, b_var):
    """``sqrt(sum jperp^2 var) / sum jperp^2`` with ``var = a + b * max(A g, 0)`` per point."""
    n = g.shape[0]
    sig = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for k in range(counts[i]):
            var_pix = a_var + b_var * max(amp[i] * g[i, k], 0.0)
            acc += jperp[i, k] ** 2 * var_pix
        sig[i] = np.sqrt(acc) / info[i]
    return sig


@_compiled
def _banded_criterion_kernel(penalty, w, p, wp, lam, mu, use_mu, sure, dof_penalty):
    """One trial of :func:`smooth_points`: solve ``(W + lam P) z = W p`` and score it.

    ``P`` in LAPACK's upper banded storage (``penalty[kd + i - j, j] = P[i, j]``);
    a banded Cholesky factorisation ``U^T U`` then two triangular solves.
    Returns ``(value, z, trace, rss, status)``; ``status != 0``: the matrix
    was not positive definite (the caller falls back to scipy).
    """
    kd = penalty.shape[0] - 1
    n = w.shape[0]
    u = np.empty((kd + 1, n))
    for j in range(n):
        for r in range(kd + 1):
            u[r, j] = lam * penalty[r, j]
        u[kd, j] += w[j]
    z = np.empty((n, 2))
    for j in range(n):
        lo = max(0, j - kd)
        s = u[kd, j]
        for k in range(lo, j):
            s -= u[kd + k - j, j] ** 2
        if not s > 0.0:
            return np.nan, z, np.nan, np.nan, j + 1
        d = np.sqrt(s)
        u[kd, j] = d
        for i in range(j + 1, min(n, j + kd + 1)):
            s = u[kd + j - i, i]
            for k in range(max(0, i - kd), j):
                s -= u[kd + k - j, j] * u[kd + k - i, i]
            u[kd + j - i, i] = s / d
    for col in range(2):
        # U^T y = W p (forward), then U z = y (backward)
        for j in range(n):
            s = wp[j, col]
            for k in range(max(0, j - kd), j):
                s -= u[kd + k - j, j] * z[k, col]
            z[j, col] = s / u[kd, j]
        for j in range(n - 1, -1, -1):
            s = z[j, col]
            for i in range(j + 1, min(n, j + kd + 1)):
                s -= u[kd + j - i, i] * z[i, col]
            z[j, col] = s / u[kd, j]
    rss = 0.0
    for j in range(n):
        for col in range(2):
            rss += w[j] * (p[j, col] - z[j, col]) ** 2
    if use_mu:
        tr = 0.0
        for k in range(mu.shape[0]):
            tr += 1.0 / (1.0 + lam * mu[k])
    else:
        tr = float(kd)
    if sure:
        value = rss - n + dof_penalty * tr
    else:
        value = n * rss / max(n - 0.5 * dof_penalty * tr, 1e-9) ** 2
    return value, z, tr, rss, 0


@_compiled
def _lambda_search_kernel(penalty, w, p, wp, mu, use_mu, sure, dof_penalty, grid, hint_bracket,
                          n_golden, log_scale):
    """The search for lambda of :func:`smooth_points`, every trial compiled.

    ``grid``: the coarse scan of log10(lambda) (empty when ``hint_bracket``,
    the bracket ``(a, b)`` around a previous lambda, is used instead);
    ``n_golden`` golden-section steps; the result is evaluated at the
    bracket's middle plus ``log_scale``. Returns ``(z, log10 lambda, trace,
    rss, status)``; ``status != 0``: a trial matrix was not positive definite
    (the caller then runs the search with scipy's solver).
    """
    if grid.shape[0] > 0:
        best_k = 0
        best_value = np.inf
        for k in range(grid.shape[0]):
            value, _, _, _, status = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0 ** grid[k], mu,
                                                                  use_mu, sure, dof_penalty)
            if status != 0:
                return p, 0.0, 0.0, 0.0, status
            if np.isnan(value):  # np.argmin: the first NaN
                best_k = k
                break
            if k == 0 or value < best_value:
                best_k = k
                best_value = value
        a = grid[max(best_k - 1, 0)]
        b = grid[min(best_k + 1, grid.shape[0] - 1)]
    else:
        a, b = hint_bracket[0], hint_bracket[1]
    golden = (np.sqrt(5.0) - 1.0) / 2.0
    c = b - golden * (b - a)
    d = a + golden * (b - a)
    fc, _, _, _, s1 = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0**c, mu, use_mu, sure, dof_penalty)
    fd, _, _, _, s2 = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0**d, mu, use_mu, sure, dof_penalty)
    if s1 != 0 or s2 != 0:
        return p, 0.0, 0.0, 0.0, 1
    for _ in range(n_golden):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc, _, _, _, st = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0**c, mu, use_mu, sure,
                                                           dof_penalty)
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd, _, _, _, st = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0**d, mu, use_mu, sure,
                                                           dof_penalty)
        if st != 0:
            return p, 0.0, 0.0, 0.0, st
    best = 0.5 * (a + b) + log_scale
    _, z, tr, rss, status = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0**best, mu, use_mu, sure,
                                                         dof_penalty)
    return z, best, tr, rss, status


@_compiled
def _end_fit_kernel(grid, s, y, psf_sigma):
    """Best ``(k, A, b)`` of ``A Phi((grid[k] - s) / sigma) + b`` (see :func:`refine._end_fit_grid`; k = -1: none).

    ``Phi`` is the normal CDF, ``erfc(-x / sqrt 2) / 2``; ``A`` and ``b`` by
    linear least squares for each grid point, its residual sum of squares
    in closed form, the least one with ``A > 0`` chosen (the first of equals).
    """
    n = s.shape[0]
    sum_y = 0.0
    sum_yy = 0.0
    for j in range(n):
        sum_y += y[j]
        sum_yy += y[j] * y[j]
    root2 = np.sqrt(2.0)
    best_k, best_amp, best_base, best_resid = -1, np.nan, np.nan, np.inf
    for k in range(grid.shape[0]):
        sum_m = 0.0
        sum_mm = 0.0
        sum_my = 0.0
        for j in range(n):
            m = 0.5 * math.erfc(-((grid[k] - s[j]) / psf_sigma) / root2)
            sum_m += m
            sum_mm += m * m
            sum_my += m * y[j]
        det = n * sum_mm - sum_m * sum_m
        if not det > 1e-12:
            continue
        amp = (n * sum_my - sum_m * sum_y) / det
        if not amp > 0:
            continue
        base = (sum_mm * sum_y - sum_m * sum_my) / det
        resid = sum_yy - amp * sum_my - base * sum_y
        if resid < best_resid:
            best_k, best_amp, best_base, best_resid = k, amp, base, resid
    return best_k, best_amp, best_base
