"""Linearisations of the simulator and independent references for them.

- :func:`relaxation_rates`: decay rates of small bending perturbations of a
  straight filament without flow, from the discrete model itself (generalised
  eigenvalues of ``A v = lambda R v``).
- :func:`nonlocal_relaxation_rates_reference`: the same rates for the
  continuum operator ``Lambda + K``, by a Rayleigh-Ritz method independent of
  the simulator's discretisation (free-free beam modes plus rigid modes; ``K``
  acts on Legendre polynomials of a straight rod as ``-2 H_n``, ``H_n`` the
  harmonic numbers, normal component).
- :func:`growth_rates`: eigenvalues of the numerically linearised right-hand
  side of the simulator about a straight filament in a linear flow, classified
  into the C mode (even displacement), S mode and rigid modes.
- :func:`buckling_threshold`: ``mubar / c`` at which the C (or S) mode of a
  filament held along the compressional axis becomes unstable, for the
  simulator's operator (local or non-local).
- :func:`continuum_threshold_local`: the same threshold for the continuum
  local-drag equations by Chebyshev collocation (independent of the simulator):
  ``lambda y = (mubar/2) y - (c+2)[y'''' - (sigma y')'] + (c-2) sigma' y'``,
  ``sigma = (mubar / 8c)(s^2 - 1/4)``, free ends.

Times are in relaxation times ``8 pi mu L^4 / B`` throughout.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq

from actintrack.theory import _chebyshev  # one Chebyshev matrix for the theory and this check

from .model import DiscreteFilament, straight_state
from .params import FLOW_PRESETS

__all__ = [
    "free_free_betas",
    "local_relaxation_rates",
    "relaxation_rates",
    "nonlocal_relaxation_rates_reference",
    "discrete_mode",
    "growth_rates",
    "buckling_threshold",
    "continuum_threshold_local",
]


def free_free_betas(n_modes: int) -> np.ndarray:
    """Roots ``beta_n`` of ``cos(b) cosh(b) = 1`` (free-free beam), n = 1..n_modes."""
    out = []
    for k in range(1, n_modes + 1):
        guess = (k + 0.5) * math.pi
        out.append(brentq(lambda b: math.cos(b) - 1.0 / math.cosh(b), guess - 0.6, guess + 0.6, xtol=1e-14))
    return np.array(out)


def local_relaxation_rates(c: float, n_modes: int = 4) -> np.ndarray:
    """``(c + 2) beta_n^4``: bending relaxation rates with local drag (continuum)."""
    return (c + 2.0) * free_free_betas(n_modes) ** 4


def relaxation_rates(n_points: int, c: float, mobility: str = "nonlocal", delta: float | None = None,
                     n_modes: int = 4) -> np.ndarray:
    """Bending relaxation rates of the discrete model about a straight filament (no flow)."""
    delta = 1.0 / (n_points - 1) if delta is None else delta
    model = DiscreteFilament(n_points, c, mobility, delta=delta)
    big_r = model.resistance(straight_state(n_points))
    rates = np.sort(sla.eigh(model.A, big_r, eigvals_only=True))
    return rates[3:3 + n_modes]  # two translations and the rotation have rate 0


def discrete_mode(n_points: int, c: float, mode: int = 1, mobility: str = "nonlocal",
                  delta: float | None = None) -> np.ndarray:
    """Angle profile (N-1,) of bending eigenmode ``mode`` of the discrete model (max |value| 1)."""
    delta = 1.0 / (n_points - 1) if delta is None else delta
    model = DiscreteFilament(n_points, c, mobility, delta=delta)
    big_r = model.resistance(straight_state(n_points))
    w, v = sla.eigh(model.A, big_r)
    order = np.argsort(w)
    vec = v[:, order[2 + mode]][2:]
    return vec / np.max(np.abs(vec))


def _beam_mode(beta: float, s: np.ndarray) -> np.ndarray:
    sig = (math.cosh(beta) - math.cos(beta)) / (math.sinh(beta) - math.sin(beta))
    # cosh(bs) - sig sinh(bs), written with exponentials to avoid cancellation
    return (0.5 * ((1 - sig) * np.exp(beta * s) + (1 + sig) * np.exp(-beta * s))
            + np.cos(beta * s) - sig * np.sin(beta * s))


@lru_cache(maxsize=32)
def _nonlocal_reference(c: float, n_basis: int, n_legendre: int, n_quad: int) -> tuple:
    x, wq = np.polynomial.legendre.leggauss(n_quad)
    s = 0.5 * (x + 1.0)
    w = 0.5 * wq
    betas = free_free_betas(n_basis)
    basis = np.array([np.ones_like(s), s - 0.5] + [_beam_mode(b, s) for b in betas])
    basis /= np.sqrt((basis**2 * w).sum(axis=1))[:, None]
    harmonic = np.concatenate([[0.0], np.cumsum(1.0 / np.arange(1, n_legendre + 1))])
    gram = np.zeros((n_basis + 2, n_basis + 2))
    for n in range(n_legendre + 1):
        coeff = np.zeros(n + 1)
        coeff[n] = 1.0
        p = np.polynomial.legendre.legval(x, coeff)
        proj = (basis * p * w).sum(axis=1)
        mobility = c + 2.0 - 2.0 * harmonic[n]  # normal mobility of Lambda + K on P_n
        if mobility <= 0:
            raise ValueError(f"c = {c} is too small: the continuum operator is not positive at degree {n}")
        gram += (2 * n + 1) / mobility * np.outer(proj, proj)  # resistance <phi_i, M^{-1} phi_j>
    stiffness = np.diag(np.concatenate([[0.0, 0.0], betas**4]))
    rates = np.sort(sla.eigh(stiffness, gram, eigvals_only=True))[2:]
    return tuple(rates)


def nonlocal_relaxation_rates_reference(c: float, n_modes: int = 4) -> np.ndarray:
    """Relaxation rates of ``y_t = -(Lambda + K)[y_ssss]`` (normal displacements, free ends).

    Rayleigh-Ritz in 18 beam modes plus translation and rotation, with the
    resistance ``(Lambda + K)^{-1}`` diagonal in Legendre polynomials
    (``c + 2 - 2 H_n``, 120 degrees); converged to better than 1e-5 for the
    first four modes (changing the basis sizes moves them by less than that).
    """
    rates = _nonlocal_reference(float(c), 18, 120, 600)
    return np.array(rates[:n_modes])


# ---------------------------------------------------------------------- flows
def _linearised_angles(model: DiscreteFilament, eps: float = 1e-7) -> np.ndarray:
    """Jacobian of d(theta)/dt with respect to theta at the straight state along x."""
    q0 = straight_state(model.n_points, 0.0)
    n = model.n_points - 1
    jac = np.empty((n, n))
    for j in range(n):
        e = np.zeros(model.nq)
        e[2 + j] = eps
        jac[:, j] = (model.velocity(q0 + e)[2:] - model.velocity(q0 - e)[2:]) / (2 * eps)
    return jac


def growth_rates(mubar: float, n_points: int, c: float, mobility: str = "local", flow: str = "compression",
                 delta: float | None = None) -> dict:
    """Linear growth rates about a straight filament along x in a planar flow preset.

    Returns a dict with ``C`` (largest rate among modes with odd angle
    perturbation, i.e. even displacement: the C shape), ``S`` (largest among
    even, non-uniform angle perturbations) and ``rotation`` (uniform angle).
    """
    delta = 1.0 / (n_points - 1) if delta is None else delta
    model = DiscreteFilament(n_points, c, mobility, delta=delta, mubar=mubar, flow_matrix=FLOW_PRESETS[flow])
    jac = _linearised_angles(model)
    n = jac.shape[0]
    flip = np.eye(n)[::-1]
    odd = 0.5 * (np.eye(n) - flip)
    even = 0.5 * (np.eye(n) + flip)
    # restrict to each symmetry class (the straight state is symmetric, so they decouple)
    def rates_in(projector):
        u, sv, _ = np.linalg.svd(projector)
        basis = u[:, sv > 0.5]
        return np.linalg.eigvals(basis.T @ jac @ basis)
    odd_rates = rates_in(odd)
    even_rates = rates_in(even)
    uniform = np.ones(n) / math.sqrt(n)
    rotation = float(uniform @ jac @ uniform)
    # drop the rotation from the even class: its eigenvector is (nearly) uniform
    even_sorted = sorted(even_rates, key=lambda z: -z.real)
    s_rates = [z for z in even_sorted if abs(z.real - rotation) > 1e-6 * max(1.0, abs(rotation))]
    return {
        "C": float(max(z.real for z in odd_rates)),
        "S": float(s_rates[0].real) if s_rates else float("nan"),
        "rotation": rotation,
    }


def buckling_threshold(c: float, n_points: int = 64, mobility: str = "local", mode: str = "C",
                       bracket=(150.0, 3000.0), delta: float | None = None) -> float:
    """``mubar / c`` where the ``mode`` ('C' or 'S') growth rate in planar compression crosses 0."""
    def rate(x):
        return growth_rates(x * c, n_points, c, mobility, "compression", delta)[mode]

    lo, hi = bracket
    grid = np.geomspace(lo, hi, 12)
    values = [rate(x) for x in grid]
    for a, b, fa, fb in zip(grid[:-1], grid[1:], values[:-1], values[1:]):
        if fa < 0 <= fb:
            return float(brentq(rate, a, b, xtol=1e-9 * b, rtol=1e-10))
    raise ValueError(f"no {mode}-mode threshold in mubar/c = {lo}..{hi}")


def _continuum_c_rate(mubar: float, c: float, n: int = 48) -> float:
    d, x = _chebyshev(n)
    s = 0.5 * x  # s in [-1/2, 1/2]
    d1 = 2.0 * d
    d2 = d1 @ d1
    d3 = d2 @ d1
    d4 = d3 @ d1
    sigma = mubar / (8.0 * c) * (s**2 - 0.25)
    dsigma = mubar / (4.0 * c) * s
    op = (0.5 * mubar * np.eye(n + 1) - (c + 2.0) * (d4 - np.diag(sigma) @ d2 - np.diag(dsigma) @ d1)
          + (c - 2.0) * np.diag(dsigma) @ d1)
    mass = np.eye(n + 1)
    for row, bc in ((0, d2[0]), (1, d3[0]), (n - 1, d3[n]), (n, d2[n])):  # y'' = y''' = 0 at both ends
        op[row] = bc
        mass[row] = 0.0
    w, v = sla.eig(op, mass)
    keep = np.flatnonzero(np.isfinite(w) & (np.abs(w) < 1e7 + 10 * mubar))
    even = [k for k in keep if np.linalg.norm(v[:, k] + v[::-1, k]) > np.linalg.norm(v[:, k] - v[::-1, k])]
    # the rigid translation y = const grows at exactly mubar/2: drop the even eigenvalue closest to it
    translation = min(even, key=lambda k: abs(w[k] - 0.5 * mubar))
    return max(w[k].real for k in even if k != translation)


def continuum_threshold_local(c: float) -> float:
    """C-mode threshold ``mubar / c`` of the continuum local-drag problem (Chebyshev, 48 points)."""
    return float(brentq(lambda x: _continuum_c_rate(x * c, c), 150.0, 800.0, xtol=1e-8))
