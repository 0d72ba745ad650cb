"""Compiled (numba) kernels of the discrete filament model.

The state is ``q = (x0, y0, theta_0 .. theta_{N-2})``: the first node and the
angles of the N - 1 segments, each of length ``h = 1 / (N - 1)``, so that
inextensibility holds exactly. Node ``k`` sits at
``r_k = r_0 + h sum_{j<k} t_j`` with ``t_j = (cos theta_j, sin theta_j)``;
the Jacobian ``J = dr/dq`` has ``dr_k/dr_0 = I`` and
``dr_k/dtheta_j = h n_j`` for ``j < k`` (``n_j = (-sin, cos) theta_j``).

Everything here is O(N^2) at most and written as plain loops; the dense
factorisations are left to LAPACK (scipy) in :mod:`simulation.model`.
All functions are compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "STATUS_OK",
    "STATUS_NOT_SPD",
    "STATUS_NON_FINITE",
    "STATUS_RUNAWAY",
    "positions",
    "node_tangents",
    "local_resistance_blocks",
    "local_resistance_sqrt_blocks",
    "resistance_blockdiag",
    "jt_apply",
    "block_apply",
    "jacobian",
    "nonlocal_mobility",
    "cholesky",
    "cho_solve",
    "assemble",
    "bending_force",
    "add_bending",
    "bending_noise",
    "advance_brownian",
    "advance_deterministic",
    "resolved_state",
    "deterministic_state",
    "SHAPE_FULL",
    "SHAPE_RESOLVED",
    "SHAPE_DETERMINISTIC",
]

#: Status codes returned by the compiled steppers.
STATUS_OK = 0
STATUS_NOT_SPD = 1
STATUS_NON_FINITE = 2
STATUS_RUNAWAY = 3

# Dense kernels may reassociate sums (vectorisation) but must keep NaN/inf semantics,
# so that blow-ups are still detected.
_FAST = {"reassoc", "contract", "arcp", "nsz"}


@njit(cache=True)
def positions(q, n_points, h):
    """Node positions ``(N, 2)`` of the state ``q``."""
    r = np.empty((n_points, 2))
    r[0, 0] = q[0]
    r[0, 1] = q[1]
    for k in range(1, n_points):
        th = q[k + 1]  # segment k-1
        r[k, 0] = r[k - 1, 0] + h * np.cos(th)
        r[k, 1] = r[k - 1, 1] + h * np.sin(th)
    return r


@njit(cache=True)
def node_tangents(q, n_points):
    """Unit tangent at each node: the end segments' at the ends, the bisector inside."""
    tau = np.empty((n_points, 2))
    tau[0, 0] = np.cos(q[2])
    tau[0, 1] = np.sin(q[2])
    last = q[n_points]
    tau[n_points - 1, 0] = np.cos(last)
    tau[n_points - 1, 1] = np.sin(last)
    for k in range(1, n_points - 1):
        ax = np.cos(q[k + 1]) + np.cos(q[k + 2])
        ay = np.sin(q[k + 1]) + np.sin(q[k + 2])
        norm = np.sqrt(ax * ax + ay * ay)
        if norm < 1e-12:  # a segment folded back onto its neighbour: keep the next segment's tangent
            tau[k, 0] = np.cos(q[k + 2])
            tau[k, 1] = np.sin(q[k + 2])
        else:
            tau[k, 0] = ax / norm
            tau[k, 1] = ay / norm
    return tau


@njit(cache=True)
def local_resistance_blocks(tau, weights, c):
    """Per-node resistance ``w_k Lambda_k^{-1}`` (N, 2, 2) of the local slender-body drag.

    ``Lambda = c (I + t t) + 2 (I - t t)``: tangential mobility ``2c``, normal ``c + 2``.
    """
    n = tau.shape[0]
    z = np.empty((n, 2, 2))
    a = 1.0 / (2.0 * c)
    b = 1.0 / (c + 2.0)
    for k in range(n):
        tx, ty = tau[k, 0], tau[k, 1]
        w = weights[k]
        z[k, 0, 0] = w * (a * tx * tx + b * (1.0 - tx * tx))
        z[k, 0, 1] = w * (a - b) * tx * ty
        z[k, 1, 0] = z[k, 0, 1]
        z[k, 1, 1] = w * (a * ty * ty + b * (1.0 - ty * ty))
    return z


@njit(cache=True)
def local_resistance_sqrt_blocks(tau, weights, c):
    """Symmetric square roots of :func:`local_resistance_blocks` (for the Brownian forces)."""
    n = tau.shape[0]
    z = np.empty((n, 2, 2))
    a = np.sqrt(1.0 / (2.0 * c))
    b = np.sqrt(1.0 / (c + 2.0))
    for k in range(n):
        tx, ty = tau[k, 0], tau[k, 1]
        w = np.sqrt(weights[k])
        z[k, 0, 0] = w * (a * tx * tx + b * (1.0 - tx * tx))
        z[k, 0, 1] = w * (a - b) * tx * ty
        z[k, 1, 0] = z[k, 0, 1]
        z[k, 1, 1] = w * (a * ty * ty + b * (1.0 - ty * ty))
    return z


@njit(cache=True)
def resistance_blockdiag(q, z, h):
    """``R = J^T Z J`` for a block-diagonal node resistance ``Z`` (local drag).

    With suffix sums ``S_j = sum_{k>j} Z_k``: ``R_00 = sum_k Z_k``,
    ``R_0j = h S_j n_j`` and ``R_ij = h^2 n_i . S_max(i,j) n_j``.
    (Scalar loops throughout: array expressions make numba's compile slow.)
    """
    n = z.shape[0]
    nseg = n - 1
    nq = n + 1
    big_r = np.zeros((nq, nq))
    nx = np.empty(nseg)
    ny = np.empty(nseg)
    ux = np.empty(nseg)
    uy = np.empty(nseg)
    sxx = 0.0
    sxy = 0.0
    syy = 0.0
    for j in range(nseg - 1, -1, -1):
        k = j + 1  # S_j = sum over nodes k > j
        sxx += z[k, 0, 0]
        sxy += z[k, 0, 1]
        syy += z[k, 1, 1]
        nx[j] = -np.sin(q[j + 2])
        ny[j] = np.cos(q[j + 2])
        ux[j] = sxx * nx[j] + sxy * ny[j]
        uy[j] = sxy * nx[j] + syy * ny[j]
        big_r[0, j + 2] = h * ux[j]
        big_r[1, j + 2] = h * uy[j]
        big_r[j + 2, 0] = h * ux[j]
        big_r[j + 2, 1] = h * uy[j]
    big_r[0, 0] = sxx + z[0, 0, 0]
    big_r[0, 1] = sxy + z[0, 0, 1]
    big_r[1, 0] = big_r[0, 1]
    big_r[1, 1] = syy + z[0, 1, 1]
    h2 = h * h
    for j in range(nseg):
        for i in range(j + 1):
            v = h2 * (nx[i] * ux[j] + ny[i] * uy[j])
            big_r[i + 2, j + 2] = v
            big_r[j + 2, i + 2] = v
    return big_r


@njit(cache=True)
def jt_apply(q, v, h):
    """Generalised force ``J^T v`` of node forces ``v`` (N, 2)."""
    n = v.shape[0]
    g = np.zeros(n + 1)
    ax = 0.0
    ay = 0.0
    for k in range(n - 1, 0, -1):
        ax += v[k, 0]
        ay += v[k, 1]
        th = q[k + 1]  # segment k-1 moves nodes k..N-1
        g[k + 1] = h * (-np.sin(th) * ax + np.cos(th) * ay)
    g[0] = ax + v[0, 0]
    g[1] = ay + v[0, 1]
    return g


@njit(cache=True)
def block_apply(z, v):
    """Apply a block-diagonal (N, 2, 2) matrix to node vectors (N, 2)."""
    n = v.shape[0]
    out = np.empty((n, 2))
    for k in range(n):
        out[k, 0] = z[k, 0, 0] * v[k, 0] + z[k, 0, 1] * v[k, 1]
        out[k, 1] = z[k, 1, 0] * v[k, 0] + z[k, 1, 1] * v[k, 1]
    return out


@njit(cache=True)
def jacobian(q, n_points, h):
    """The dense Jacobian ``J = dr/dq`` (2N, N+1), rows ordered (x_0, y_0, x_1, ...)."""
    nq = n_points + 1
    jac = np.zeros((2 * n_points, nq))
    for k in range(n_points):
        jac[2 * k, 0] = 1.0
        jac[2 * k + 1, 1] = 1.0
    for j in range(n_points - 1):
        nx = -h * np.sin(q[j + 2])
        ny = h * np.cos(q[j + 2])
        for k in range(j + 1, n_points):
            jac[2 * k, j + 2] = nx
            jac[2 * k + 1, j + 2] = ny
    return jac


@njit(cache=True)
def nonlocal_mobility(r, tau, s, weights, c, delta):
    """Dense mobility (2N, 2N) from node forces to node velocities: ``u = U0 - M F``.

    Discretises ``Lambda[f] + K[f]`` with the trapezoid rule (``f_k = F_k / w_k``):

    - local part ``Lambda_k / w_k``, ``Lambda = c (I + t t) + 2 (I - t t)``;
    - Stokeslet pairs ``(I + R R / |R|^2) / sqrt(|R|^2 + delta^2)`` for ``k != l``;
    - the subtraction ``-(I + t_k t_k) / w_k sum_{l != k} w_l / sqrt((s_k - s_l)^2 + delta^2)``
      on the diagonal (the integrand of ``K`` is bounded with a zero-mean jump at
      ``s' = s``, whose value there is taken as 0: the trapezoid rule on each side).
    """
    n = r.shape[0]
    m = np.zeros((2 * n, 2 * n))
    d2 = delta * delta
    for k in range(n):
        tx, ty = tau[k, 0], tau[k, 1]
        sub = 0.0
        for l in range(n):
            if l != k:
                ds = s[k] - s[l]
                sub += weights[l] / np.sqrt(ds * ds + d2)
        wk = weights[k]
        # Lambda - sub (I + t t) = (c + 2 - sub) I + (c - 2 - sub) t t
        diag_i = (c + 2.0 - sub) / wk
        diag_t = (c - 2.0 - sub) / wk
        m[2 * k, 2 * k] = diag_i + diag_t * tx * tx
        m[2 * k, 2 * k + 1] = diag_t * tx * ty
        m[2 * k + 1, 2 * k] = diag_t * tx * ty
        m[2 * k + 1, 2 * k + 1] = diag_i + diag_t * ty * ty
        for l in range(k + 1, n):
            rx = r[k, 0] - r[l, 0]
            ry = r[k, 1] - r[l, 1]
            rr = rx * rx + ry * ry
            inv = 1.0 / np.sqrt(rr + d2)
            if rr > 0.0:
                gxx = (1.0 + rx * rx / rr) * inv
                gxy = (rx * ry / rr) * inv
                gyy = (1.0 + ry * ry / rr) * inv
            else:
                gxx = inv
                gxy = 0.0
                gyy = inv
            m[2 * k, 2 * l] = gxx
            m[2 * k, 2 * l + 1] = gxy
            m[2 * k + 1, 2 * l] = gxy
            m[2 * k + 1, 2 * l + 1] = gyy
            m[2 * l, 2 * k] = gxx
            m[2 * l, 2 * k + 1] = gxy
            m[2 * l + 1, 2 * k] = gxy
            m[2 * l + 1, 2 * k + 1] = gyy
    return m


# ---------------------------------------------------------------------- linear algebra
@njit(cache=True, fastmath=_FAST)
def cholesky(a):
    """Lower Cholesky factor of a symmetric matrix; ``(L, ok)``, ok False if not positive definite.

    Written out (single-threaded) rather than calling LAPACK: the matrices are
    small (N+1 or 2N), and threaded BLAS on a busy machine is erratic.
    """
    n = a.shape[0]
    low = np.zeros((n, n))
    for j in range(n):
        acc = a[j, j]
        for k in range(j):
            acc -= low[j, k] * low[j, k]
        if not (acc > 0.0):  # also catches NaN
            return low, False
        d = np.sqrt(acc)
        low[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, n):
            acc = a[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            low[i, j] = acc * inv
    return low, True


@njit(cache=True, fastmath=_FAST)
def cho_solve(low, b):
    """Solve ``L L^T x = b``."""
    n = low.shape[0]
    y = np.empty(n)
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= low[i, k] * y[k]
        y[i] = acc / low[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, n):
            acc -= low[k, i] * x[k]
        x[i] = acc / low[i, i]
    return x


@njit(cache=True, fastmath=_FAST)
def _forward(low, b):
    """Solve ``L y = b``."""
    n = low.shape[0]
    y = np.empty(n)
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= low[i, k] * y[k]
        y[i] = acc / low[i, i]
    return y


@njit(cache=True, fastmath=_FAST)
def _forward_jacobian(low, q, n_points, h):
    """``X = L^{-1} J`` exploiting that column theta_j of J vanishes on nodes 0..j.

    Row ``i`` of ``X`` (node ``i // 2``) is non-zero only in its first
    ``2 + i // 2`` columns, so the solve and ``X^T X`` cost a fraction of dense ones.
    """
    nrow = 2 * n_points
    nq = n_points + 1
    x = np.zeros((nrow, nq))
    nx = np.empty(n_points - 1)
    ny = np.empty(n_points - 1)
    for j in range(n_points - 1):
        nx[j] = -h * np.sin(q[j + 2])
        ny[j] = h * np.cos(q[j + 2])
    row = np.empty(nq)
    for i in range(nrow):
        node = i // 2
        width = 2 + node
        for col in range(width):
            row[col] = 0.0
        if i % 2 == 0:
            row[0] = 1.0
            for j in range(node):
                row[j + 2] = nx[j]
        else:
            row[1] = 1.0
            for j in range(node):
                row[j + 2] = ny[j]
        for k in range(i):
            lik = low[i, k]
            if lik != 0.0:
                wk = 2 + k // 2
                for col in range(wk):
                    row[col] -= lik * x[k, col]
        inv = 1.0 / low[i, i]
        for col in range(width):
            x[i, col] = row[col] * inv
    return x


@njit(cache=True, fastmath=_FAST)
def _gram_jacobian(x, n_points):
    """``X^T X`` for the structured ``X`` of :func:`_forward_jacobian`."""
    nq = n_points + 1
    out = np.zeros((nq, nq))
    for i in range(x.shape[0]):
        width = 2 + i // 2
        for a in range(width):
            xa = x[i, a]
            if xa != 0.0:
                for b in range(a, width):
                    out[a, b] += xa * x[i, b]
    for a in range(nq):
        for b in range(a):
            out[a, b] = out[b, a]
    return out


@njit(cache=True, fastmath=_FAST)
def _xt_apply(x, v, n_points):
    """``X^T v`` for the structured ``X``."""
    nq = n_points + 1
    out = np.zeros(nq)
    for i in range(x.shape[0]):
        width = 2 + i // 2
        vi = v[i]
        for a in range(width):
            out[a] += x[i, a] * vi
    return out


@njit(cache=True, fastmath=_FAST)
def _matvec(a, x):
    n, m = a.shape
    out = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for j in range(m):
            acc += a[i, j] * x[j]
        out[i] = acc
    return out


# ---------------------------------------------------------------------- model assembly
@njit(cache=True)
def assemble(q, n_points, h, s, weights, c, delta, nonlocal_, mubar, flow, want_flow, noise, want_noise):
    """Resistance ``R = J^T M^{-1} J``, flow force ``J^T M^{-1} U0`` and Brownian force ``J^T M^{-1/2} W``.

    Returns ``(R, f_flow, f_noise, ok)``; ``ok`` is False when the non-local
    mobility is not positive definite. ``f_flow``/``f_noise`` are zeros unless requested.
    """
    nq = n_points + 1
    tau = node_tangents(q, n_points)
    f_flow = np.zeros(nq)
    f_noise = np.zeros(nq)
    need_flow = want_flow and mubar != 0.0
    if not nonlocal_:
        z = local_resistance_blocks(tau, weights, c)
        big_r = resistance_blockdiag(q, z, h)
        if need_flow:
            r = positions(q, n_points, h)
            u = np.empty((n_points, 2))
            for k in range(n_points):
                u[k, 0] = mubar * (flow[0, 0] * r[k, 0] + flow[0, 1] * r[k, 1])
                u[k, 1] = mubar * (flow[1, 0] * r[k, 0] + flow[1, 1] * r[k, 1])
            f_flow = jt_apply(q, block_apply(z, u), h)
        if want_noise:
            zs = local_resistance_sqrt_blocks(tau, weights, c)
            f_noise = jt_apply(q, block_apply(zs, noise.reshape(n_points, 2)), h)
        return big_r, f_flow, f_noise, True
    r = positions(q, n_points, h)
    m = nonlocal_mobility(r, tau, s, weights, c, delta)
    low, ok = cholesky(m)
    if not ok:
        return np.zeros((nq, nq)), f_flow, f_noise, False
    x = _forward_jacobian(low, q, n_points, h)
    big_r = _gram_jacobian(x, n_points)
    if need_flow:
        u = np.empty(2 * n_points)
        for k in range(n_points):
            u[2 * k] = mubar * (flow[0, 0] * r[k, 0] + flow[0, 1] * r[k, 1])
            u[2 * k + 1] = mubar * (flow[1, 0] * r[k, 0] + flow[1, 1] * r[k, 1])
        f_flow = _xt_apply(x, _forward(low, u), n_points)
    if want_noise:
        # X^T W has covariance X^T X = R
        f_noise = _xt_apply(x, noise, n_points)
    return big_r, f_flow, f_noise, True


@njit(cache=True)
def bending_force(q, h):
    """``A q``: the gradient of ``E = sum (theta_{m+1} - theta_m)^2 / (2h)`` (zero on x0, y0)."""
    nq = q.shape[0]
    g = np.zeros(nq)
    inv_h = 1.0 / h
    for m in range(2, nq - 1):
        d = (q[m + 1] - q[m]) * inv_h
        g[m] -= d
        g[m + 1] += d
    return g


@njit(cache=True)
def add_bending(big_r, factor, h):
    """``R + factor A`` (``A`` is tridiagonal on the angles)."""
    out = big_r.copy()
    nq = big_r.shape[0]
    a = factor / h
    for m in range(2, nq - 1):
        out[m, m] += a
        out[m + 1, m + 1] += a
        out[m, m + 1] -= a
        out[m + 1, m] -= a
    return out


@njit(cache=True)
def bending_noise(w2, h, nq):
    """``D^T W2`` with ``D = (difference of neighbouring angles) / sqrt(h)``, so ``D^T D = A``."""
    g = np.zeros(nq)
    scale = 1.0 / np.sqrt(h)
    for m in range(w2.shape[0]):
        g[m + 2] -= w2[m] * scale
        g[m + 3] += w2[m] * scale
    return g


# ---------------------------------------------------------------------- time steps
@njit(cache=True)
def _runaway(q_old, q_new, joint_limit, turn_limit):
    nq = q_new.shape[0]
    for i in range(nq):
        if not np.isfinite(q_new[i]):
            return STATUS_NON_FINITE
    mean_turn = 0.0
    for i in range(2, nq):
        mean_turn += q_new[i] - q_old[i]
    mean_turn /= nq - 2
    if abs(mean_turn) > turn_limit:
        return STATUS_RUNAWAY
    for i in range(2, nq - 1):
        change = (q_new[i + 1] - q_old[i + 1]) - (q_new[i] - q_old[i])
        if abs(change) > joint_limit:
            return STATUS_RUNAWAY
    return STATUS_OK


@njit(cache=True)
def _with_angles(q, angles, n_points, h):
    """The state with segment angles ``angles`` whose mean node position is that of ``q``.

    The first node is moved so that the filament stays where ``q`` is (the
    flow is sampled where the filament is).
    """
    nq = q.shape[0]
    nseg = n_points - 1
    out = np.empty(nq)
    shift_x = 0.0
    shift_y = 0.0
    for i in range(nseg):
        out[2 + i] = angles[i]
        # node k sits at x0 + h sum_{i<k} t_i: segment i moves nodes i+1..N-1
        weight = h * (nseg - i) / n_points
        shift_x += weight * (np.cos(q[2 + i]) - np.cos(angles[i]))
        shift_y += weight * (np.sin(q[2 + i]) - np.sin(angles[i]))
    out[0] = q[0] + shift_x
    out[1] = q[1] + shift_y
    return out


@njit(cache=True)
def resolved_state(q, proj, n_points, h):
    """The resolved-mode shape: angles projected by ``proj``, centre of the nodes kept.

    ``proj`` is the orthogonal projector onto the tangent-angle cosine modes
    whose bending relaxation the step resolves.
    """
    nseg = n_points - 1
    angles = np.empty(nseg)
    for i in range(nseg):
        acc = 0.0
        for j in range(nseg):
            acc += proj[i, j] * q[2 + j]
        angles[i] = acc
    return _with_angles(q, angles, n_points, h)


@njit(cache=True)
def deterministic_state(q, thermal, n_points, h):
    """``q`` without the thermal part ``thermal`` of its unresolved angle modes (centre of the nodes kept)."""
    nseg = n_points - 1
    angles = np.empty(nseg)
    for i in range(nseg):
        angles[i] = q[2 + i] - thermal[2 + i]
    return _with_angles(q, angles, n_points, h)


#: How a Brownian step chooses the shape on which it evaluates the mobility and the flow force.
SHAPE_FULL = 0        # the state itself
SHAPE_RESOLVED = 1    # the resolved cosine modes of the state only
SHAPE_DETERMINISTIC = 2  # the state less the thermal part of its unresolved modes


@njit(cache=True)
def advance_brownian(q, thermal, increment, n_steps, dt, kT, w1, w2, wt, eps, drift_factor, bending_noise_factor,
                     joint_limit, turn_limit, shape_mode, proj,
                     n_points, h, s, weights, c, delta, nonlocal_, mubar, flow):
    """``n_steps`` modified-backward-Euler steps with the RFD drift; ``(q, thermal, increment, steps_done, status)``.

    ``drift_factor`` and ``bending_noise_factor`` are 1 (0 switches the Ito
    drift, or the extra bending noise ``dt sqrt(kT) D^T W2``, off: only to show
    that the equipartition tests detect either missing).

    Each step (see :mod:`simulation.stepper`)::

        (R + dt A) dq = -dt A q + dt f_flow + sqrt(2 kT dt) J^T M^{-1/2} W1 + dt sqrt(kT) D^T W2
        q_new = q + dq + (dt kT / eps) P_+ (R - R_+) P W~,   P = (R + dt A)^{-1},  R_+ = R(S + eps proj W~)

    ``R``, ``f_flow`` and the Brownian force are evaluated on the shape ``S``
    chosen by ``shape_mode``: :data:`SHAPE_FULL` ``S = q`` (and ``R_+ =
    R(q + eps W~)``); :data:`SHAPE_RESOLVED` the angles projected by ``proj``
    onto the modes the step resolves (:func:`resolved_state`);
    :data:`SHAPE_DETERMINISTIC` ``q`` less ``thermal``, the part of its
    unresolved modes that the noise put there (:func:`deterministic_state`),
    carried from step to step by the same linear step,
    ``thermal_new = (I - proj) [P (R thermal + noise terms) + drift]``: the
    noise-driven part of the unresolved modes; what is left of them is
    their deterministic response (to the flow, and to the resolved modes).
    With :data:`SHAPE_DETERMINISTIC` the shape is moreover taken half a
    step ahead along the previous step's noise-free increment
    ``increment = P (-dt A S + dt f_flow)`` (zero on the first step): the
    flow force and mobility at the step's midpoint, which makes the
    explicit flow term second order (SBDF2 extrapolates the same way); the
    increment carries no noise, so the mobility still depends on the past
    only through smooth (deterministic) terms.

    ``wt`` holds one or more RFD directions per step (``K (N - 1)`` numbers); the
    drift is their average (K > 1 lowers the estimator's variance).
    """
    nq = n_points + 1
    nseg = n_points - 1
    amp1 = np.sqrt(2.0 * kT * dt)
    amp2 = bending_noise_factor * dt * np.sqrt(kT)
    scale = drift_factor * dt * kT / eps
    smooth = shape_mode != SHAPE_FULL
    rhs = np.empty(nq)
    noise_rhs = np.empty(nq)
    direction = np.zeros(nq)
    q_plus = np.empty(nq)
    q_new = np.empty(nq)
    thermal = thermal.copy()
    increment = increment.copy()
    q_det = q
    for step in range(n_steps):
        if shape_mode == SHAPE_RESOLVED:
            q_res = resolved_state(q, proj, n_points, h)
        elif shape_mode == SHAPE_DETERMINISTIC:
            q_det = deterministic_state(q, thermal, n_points, h)
            q_res = q_det.copy()
            for i in range(nq):
                q_res[i] += 0.5 * increment[i]
        else:
            q_res = q
        big_r, f_flow, f_noise, ok = assemble(q_res, n_points, h, s, weights, c, delta, nonlocal_, mubar, flow,
                                              True, w1[step], True)
        if not ok:
            return q, thermal, increment, step, STATUS_NOT_SPD
        low, ok = cholesky(add_bending(big_r, dt, h))
        if not ok:
            return q, thermal, increment, step, STATUS_NOT_SPD
        a_q = bending_force(q, h)
        d_w = bending_noise(w2[step], h, nq)
        for i in range(nq):
            noise_rhs[i] = amp1 * f_noise[i] + amp2 * d_w[i]
            rhs[i] = -dt * a_q[i] + dt * f_flow[i] + noise_rhs[i]
        dq = cho_solve(low, rhs)
        n_dir = wt.shape[1] // nseg
        corr = np.zeros(nq)
        for kdir in range(n_dir):
            for i in range(nq):
                direction[i] = 0.0 if i < 2 else wt[step, kdir * nseg + i - 2]
            if smooth:
                # R depends on q only through the resolved angles: move those
                for i in range(nq):
                    q_plus[i] = q_res[i]
                for i in range(2, nq):
                    acc = 0.0
                    for j in range(2, nq):
                        acc += proj[i - 2, j - 2] * direction[j]
                    q_plus[i] += eps * acc
            else:
                for i in range(nq):
                    q_plus[i] = q[i] + eps * direction[i]
            r_plus, _f1, _f2, ok = assemble(q_plus, n_points, h, s, weights, c, delta, nonlocal_, mubar, flow,
                                            False, w1[step], False)
            if not ok:
                return q, thermal, increment, step, STATUS_NOT_SPD
            low_plus, ok = cholesky(add_bending(r_plus, dt, h))
            if not ok:
                return q, thermal, increment, step, STATUS_NOT_SPD
            y = cho_solve(low, direction)
            for i in range(nq):
                r_plus[i, i] = big_r[i, i] - r_plus[i, i]
                for j in range(i):
                    d = big_r[i, j] - r_plus[i, j]
                    r_plus[i, j] = d
                    r_plus[j, i] = d
            c_k = cho_solve(low_plus, _matvec(r_plus, y))
            for i in range(nq):
                corr[i] += c_k[i] / n_dir
        for i in range(nq):
            q_new[i] = q[i] + dq[i] + scale * corr[i]
        status = _runaway(q, q_new, joint_limit, turn_limit)
        if status != STATUS_OK:
            return q, thermal, increment, step, status
        if shape_mode == SHAPE_DETERMINISTIC:
            # the noise-driven part of the new state: the step is linear in its right-hand
            # side, q_new = P (R q + dt f_flow + noise terms) + drift, so the old noise-driven
            # part propagates as P R thermal; keep its unresolved modes
            carried = _matvec(big_r, thermal)
            for i in range(nq):
                carried[i] += noise_rhs[i]
            moved = cho_solve(low, carried)
            for i in range(nq):
                moved[i] += scale * corr[i]
            for i in range(2, nq):
                acc = moved[i]
                for j in range(2, nq):
                    acc -= proj[i - 2, j - 2] * moved[j]
                thermal[i] = acc
            thermal[0] = 0.0
            thermal[1] = 0.0
            a_det = bending_force(q_det, h)
            for i in range(nq):
                carried[i] = dt * (f_flow[i] - a_det[i])
            increment = cho_solve(low, carried)
        q = q_new.copy()
    return q, thermal, increment, n_steps, STATUS_OK


@njit(cache=True)
def advance_deterministic(q, q_prev, have_prev, n_steps, dt, joint_limit, turn_limit,
                          n_points, h, s, weights, c, delta, nonlocal_, mubar, flow):
    """``n_steps`` SBDF2 steps (the first backward Euler unless ``have_prev``); ``(q, q_prev, steps, status)``.

    SBDF2: ``(3 R* + 2 dt A)(q_new - q*) = -2 R* (q - q_prev) + 2 dt (f_flow* - A q*)`` with
    everything starred at ``q* = 2 q - q_prev``.
    """
    nq = n_points + 1
    dummy = np.zeros(2 * n_points)
    q_star = np.empty(nq)
    diff = np.empty(nq)
    q_new = np.empty(nq)
    for step in range(n_steps):
        if have_prev:
            for i in range(nq):
                q_star[i] = 2.0 * q[i] - q_prev[i]
                diff[i] = q[i] - q_prev[i]
        else:
            for i in range(nq):
                q_star[i] = q[i]
                diff[i] = 0.0
        big_r, f_flow, _fn, ok = assemble(q_star, n_points, h, s, weights, c, delta, nonlocal_, mubar, flow,
                                          True, dummy, False)
        if not ok:
            return q, q_prev, step, STATUS_NOT_SPD
        a_q = bending_force(q_star, h)
        if have_prev:
            rhs = _matvec(big_r, diff)
            for i in range(nq):
                rhs[i] = -2.0 * rhs[i] + 2.0 * dt * (f_flow[i] - a_q[i])
                for j in range(nq):
                    big_r[i, j] *= 3.0
            low, ok = cholesky(add_bending(big_r, 2.0 * dt, h))
        else:
            rhs = np.empty(nq)
            for i in range(nq):
                rhs[i] = dt * (f_flow[i] - a_q[i])
            low, ok = cholesky(add_bending(big_r, dt, h))
        if not ok:
            return q, q_prev, step, STATUS_NOT_SPD
        dq = cho_solve(low, rhs)
        for i in range(nq):
            q_new[i] = q_star[i] + dq[i]
        status = _runaway(q, q_new, joint_limit, turn_limit)
        if status != STATUS_OK:
            return q, q_prev, step, status
        q_prev = q.copy()
        q = q_new.copy()
        have_prev = True
    return q, q_prev, n_steps, STATUS_OK
