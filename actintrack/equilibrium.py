"""Thermal equilibrium of the discrete filament: exact expectations and exact samples.

The simulator samples ``exp(-E / kT)`` with ``E = sum (theta_{m+1} -
theta_m)^2 / (2h)``: the angle increments between neighbouring segments are
independent Gaussians of variance ``h L / lp``. The continuum formulas of the
worm-like chain (paper-notes) are the ``N -> infinity`` limits of the exact
discrete values computed here; the tests compare simulations with the exact
discrete values and report the (small) discretisation difference.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "mode_variances_continuum",
    "mode_variances_discrete",
    "end_to_end_msd_continuum",
    "end_to_end_msd_discrete",
    "tangent_correlation",
    "sample_equilibrium_angles",
]


def mode_variances_continuum(lp_over_l: float, n_modes: int = 5) -> np.ndarray:
    """``<a_n^2> = (L / lp) / (n pi)^2`` for ``a_n = sqrt(2) int_0^1 theta cos(n pi s) ds``."""
    n = np.arange(1, n_modes + 1)
    return (1.0 / lp_over_l) / (n * np.pi) ** 2


def _mode_weights(n_points: int, n_modes: int) -> np.ndarray:
    """``a = sqrt(2) W theta`` for piecewise-constant theta on equal segments (as in ``actintrack.shape``)."""
    nseg = n_points - 1
    edges = np.linspace(0.0, 1.0, nseg + 1)
    n = np.arange(1, n_modes + 1)[:, None]
    sines = np.sin(n * np.pi * edges[None, :])
    return np.sqrt(2.0) * (sines[:, 1:] - sines[:, :-1]) / (n * np.pi)


def mode_variances_discrete(lp_over_l: float, n_points: int, n_modes: int = 5) -> np.ndarray:
    """Exact ``<a_n^2>`` of the discrete chain with ``n_points`` nodes.

    ``theta_j = theta_0 + sum_{i<j} delta_i``; the weights of ``a_n`` sum to zero,
    so ``a_n = sum_i delta_i sum_{j>i} W_nj`` and
    ``<a_n^2> = h (L/lp) sum_i (sum_{j>i} W_nj)^2``.
    """
    w = _mode_weights(n_points, n_modes)
    h = 1.0 / (n_points - 1)
    tail = np.cumsum(w[:, ::-1], axis=1)[:, ::-1][:, 1:]  # sum_{j>i} W_nj, i = 0..nseg-2
    return h / lp_over_l * np.sum(tail**2, axis=1)


def end_to_end_msd_continuum(lp_over_l: float) -> float:
    """``<R^2> / L^2 = 4 lp/L - 8 (lp/L)^2 (1 - exp(-L / (2 lp)))`` (2D worm-like chain)."""
    x = lp_over_l
    return 4.0 * x - 8.0 * x * x * (1.0 - math.exp(-0.5 / x))


def end_to_end_msd_discrete(lp_over_l: float, n_points: int) -> float:
    """Exact ``<R^2> / L^2 = h^2 sum_jk exp(-|j - k| h L / (2 lp))`` of the discrete chain."""
    nseg = n_points - 1
    h = 1.0 / nseg
    lag = np.arange(nseg)
    counts = np.where(lag == 0, nseg, 2 * (nseg - lag))
    return float(h * h * np.sum(counts * np.exp(-lag * h / (2.0 * lp_over_l))))


def tangent_correlation(separation, lp_over_l: float):
    """``<cos(theta(s) - theta(s'))> = exp(-|s - s'| L / (2 lp))``: exact on the grid too."""
    return np.exp(-np.abs(np.asarray(separation, dtype=float)) / (2.0 * lp_over_l))


def sample_equilibrium_angles(rng: np.random.Generator, n_points: int, lp_over_l: float,
                              mean_angle: float = 0.0) -> np.ndarray:
    """Segment angles drawn exactly from equilibrium, shifted to have the given mean."""
    h = 1.0 / (n_points - 1)
    increments = rng.normal(0.0, math.sqrt(h / lp_over_l), n_points - 2)
    theta = np.concatenate([[0.0], np.cumsum(increments)])
    return theta - theta.mean() + mean_angle
