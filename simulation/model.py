"""The discrete filament: state, bending energy, mobility, resistance, forces.

Model (dimensionless: lengths in L, time in 8 pi mu L^4 / B, forces in B / L^2):

- generalised coordinates ``q = (x0, y0, theta_0..theta_{N-2})`` (see
  :mod:`simulation.kernels`), so the N - 1 segments keep their length h exactly;
- bending energy ``E(q) = sum_m (theta_{m+1} - theta_m)^2 / (2h) = q^T A q / 2``,
  the discrete ``(1/2) int kappa^2 ds`` (exactly quadratic in ``q``: ``A`` is constant);
- node velocities ``u = U0(r) - M F`` for node forces ``F = +dE/dr`` (plus the
  tension's), with ``M`` the trapezoid-rule discretisation of ``Lambda + K``
  (slender-body theory, c > 0), positive definite. ``F`` is the force the
  fluid exerts on the filament: the drag ``-M^{-1} (u - U0)``, which balances
  the elastic force ``-dE/dr`` on each (massless) element; the filament
  exerts ``-F`` (its elastic force) on the fluid, the force whose Stokeslets
  give ``u - U0 = M (-F)``. This is the sign that makes bending dissipative
  (the "sign trap" in the notes);
- constrained dynamics in ``q``: ``R dq/dt = -A q + J^T M^{-1} U0 (+ noise)``,
  ``R = J^T M^{-1} J``; the tension is the Lagrange multiplier eliminated by
  working in ``q``.

The Brownian dynamics in ``q`` is
``dq = [N(-A q + f_flow) + kT div N] dt + sqrt(2 kT) N^{1/2} dW`` with
``N = R^{-1}``, whose equilibrium density (flat measure in ``q``) is
``exp(-E / kT)``: the discrete worm-like chain with independent angle
increments of variance ``h L / lp``.
"""

from __future__ import annotations

import math

import numpy as np

from . import kernels
from .errors import SimulationBlowUpError

__all__ = ["DiscreteFilament", "bending_matrix", "difference_operator", "straight_state"]


def difference_operator(n_points: int) -> np.ndarray:
    """``D / sqrt(h)``, (N-2, N+1): bending strain per segment pair, so that ``A = D^T D``."""
    h = 1.0 / (n_points - 1)
    nseg = n_points - 1
    d = np.zeros((nseg - 1, n_points + 1))
    for m in range(nseg - 1):
        d[m, m + 2] = -1.0
        d[m, m + 3] = 1.0
    return d / math.sqrt(h)


def bending_matrix(n_points: int) -> np.ndarray:
    """The constant matrix ``A`` of the bending energy ``E = q^T A q / 2`` (zero on x0, y0)."""
    d = difference_operator(n_points)
    return d.T @ d


def straight_state(n_points: int, angle_rad: float = 0.0, center=(0.0, 0.0)) -> np.ndarray:
    """State of a straight filament at ``angle_rad`` centred at ``center``."""
    q = np.empty(n_points + 1)
    q[2:] = angle_rad
    q[0] = center[0] - 0.5 * math.cos(angle_rad)
    q[1] = center[1] - 0.5 * math.sin(angle_rad)
    return q


class DiscreteFilament:
    """Operators of the discrete model for ``n_points`` nodes.

    Parameters
    ----------
    n_points : int
        Number of nodes N.
    c : float
        Slenderness ``-ln(eps^2 e) > 0``.
    mobility : {'nonlocal', 'local'}
    delta : float
        Regularisation length of the non-local kernel (units of L).
    mubar : float
        Flow strength; ``U0 = mubar A r``.
    flow_matrix : (2, 2) array
        The matrix ``A``.
    """

    def __init__(self, n_points: int, c: float, mobility: str = "nonlocal", delta: float = 0.0,
                 mubar: float = 0.0, flow_matrix=None):
        self.n_points = int(n_points)
        self.h = 1.0 / (self.n_points - 1)
        self.nq = self.n_points + 1
        self.c = float(c)
        self.mobility = mobility
        self.delta = float(delta)
        self.mubar = float(mubar)
        self.flow_matrix = np.zeros((2, 2)) if flow_matrix is None else np.asarray(flow_matrix, dtype=float)
        self.s = np.linspace(0.0, 1.0, self.n_points)
        w = np.full(self.n_points, self.h)
        w[0] = w[-1] = 0.5 * self.h
        self.weights = w
        self.A = bending_matrix(self.n_points)
        self.D = difference_operator(self.n_points)

    # ------------------------------------------------------------------ geometry
    def positions(self, q) -> np.ndarray:
        return kernels.positions(np.ascontiguousarray(q, dtype=float), self.n_points, self.h)

    def state_from_centerline(self, r) -> np.ndarray:
        """State whose segments point along those of the polyline ``r`` (N points)."""
        r = np.asarray(r, dtype=float)
        d = np.diff(r, axis=0)
        theta = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        q = np.concatenate([r[0], theta])
        return q

    def energy(self, q) -> float:
        """Discrete bending energy in units of B / L."""
        dth = np.diff(np.asarray(q)[2:])
        return float(0.5 * np.sum(dth * dth) / self.h)

    def flow_velocity(self, r) -> np.ndarray:
        """``U0 = mubar A r`` at the nodes."""
        return self.mubar * (r @ self.flow_matrix.T)

    # ------------------------------------------------------------------ mobility
    def mobility_matrix(self, q) -> np.ndarray:
        """Dense node mobility ``M`` (2N, 2N), ``u = U0 - M F``."""
        q = np.ascontiguousarray(q, dtype=float)
        tau = kernels.node_tangents(q, self.n_points)
        if self.mobility == "local":
            z = kernels.local_resistance_blocks(tau, self.weights, self.c)
            m = np.zeros((2 * self.n_points, 2 * self.n_points))
            for k in range(self.n_points):
                m[2 * k:2 * k + 2, 2 * k:2 * k + 2] = np.linalg.inv(z[k])
            return m
        r = kernels.positions(q, self.n_points, self.h)
        return kernels.nonlocal_mobility(r, tau, self.s, self.weights, self.c, self.delta)

    def assemble(self, q, noise=None, flow=True):
        """Resistance and forces at ``q``.

        Parameters
        ----------
        q : (N+1,) array
        noise : (2N,) array, optional
            Standard normal numbers; if given, also return ``J^T M^{-1/2} noise``
            (a generalised force with covariance ``R``).
        flow : bool
            Whether to compute the flow force ``J^T M^{-1} U0``.

        Returns
        -------
        R : (N+1, N+1) array
        f_flow : (N+1,) array or None
        f_noise : (N+1,) array or None
        """
        q = np.ascontiguousarray(q, dtype=float)
        want_noise = noise is not None
        w = np.ascontiguousarray(noise, dtype=float) if want_noise else np.zeros(2 * self.n_points)
        big_r, f_flow, f_noise, ok = kernels.assemble(
            q, self.n_points, self.h, self.s, self.weights, self.c, self.delta, self.mobility == "nonlocal",
            self.mubar, np.ascontiguousarray(self.flow_matrix, dtype=float), bool(flow), w, want_noise)
        if not ok:
            raise SimulationBlowUpError(
                "the non-local mobility is not positive definite for this shape "
                "(arms closer than the kernel regularisation, or c too small for this N); "
                "use fewer points, a larger kernel_regularization or mobility 'local'")
        return big_r, (f_flow if flow and self.mubar != 0.0 else None), (f_noise if want_noise else None)

    def resistance(self, q) -> np.ndarray:
        return self.assemble(q, flow=False)[0]

    def velocity(self, q) -> np.ndarray:
        """Deterministic ``dq/dt`` at ``q`` (no noise): ``R^{-1}(-A q + f_flow)``."""
        big_r, f_flow, _ = self.assemble(q)
        rhs = -kernels.bending_force(np.ascontiguousarray(q, dtype=float), self.h)
        if f_flow is not None:
            rhs = rhs + f_flow
        low, ok = kernels.cholesky(big_r)
        if not ok:
            raise SimulationBlowUpError("the resistance matrix is not positive definite for this shape")
        return kernels.cho_solve(low, rhs)

    def mobility_divergence(self, q, eps: float = 1e-6) -> np.ndarray:
        """``div N = sum_j dN_ij/dq_j`` by central differences (for checks; O(N) solves)."""
        q = np.asarray(q, dtype=float)
        div = np.zeros(self.nq)
        for j in range(2, self.nq):
            e = np.zeros(self.nq)
            e[j] = eps
            n_plus = np.linalg.inv(self.resistance(q + e))
            n_minus = np.linalg.inv(self.resistance(q - e))
            div += (n_plus[:, j] - n_minus[:, j]) / (2 * eps)
        return div
