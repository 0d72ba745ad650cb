"""Shape observables of an ordered filament centreline.

This module is the only place where omega, chi, L_ee, E and the tangent modes
are computed; the image pipeline and the simulator both call it, so an
experiment and a simulation are always measured the same way.

A centreline is an ``(N, 2)`` float array of points ordered from one end to
the other, in micrometres once calibrated (any consistent length unit works:
every observable below is either a length in that unit or dimensionless).
The polyline through the points *is* the filament: integrals along it are
computed exactly for straight segments, and derivatives of the tangent angle
are taken at segment midpoints, so a circular arc sampled at any resolution
gives its exact bending energy.

Definitions follow ``docs/conventions`` (shared with the paper):

- ``G_ij = (1/L) int (r_i - rbar_i)(r_j - rbar_j) ds``
- ``omega = 1 - 4 l1 l2 / (l1 + l2)^2`` from the eigenvalues of ``G``
- ``chi``: angle of the principal eigenvector from +x, wrapped to (-pi/2, pi/2]
- ``energy = (L / 2) int kappa^2 ds`` (E in units of B / L)
- ``energy_kT = (lp / 2) int kappa^2 ds`` (E in units of kB T)
- ``a_n = sqrt(2) int_0^1 theta(u) cos(n pi u) du`` with ``u = s / L``
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "as_centerline",
    "segment_lengths",
    "arclength",
    "contour_length",
    "end_to_end",
    "center_of_mass",
    "gyration_tensor",
    "sphericity",
    "orientation",
    "omega_chi",
    "tangent_angles",
    "curvature",
    "bending_energy",
    "tangent_modes",
    "resample",
    "shape_observables",
    "OBSERVABLE_NAMES",
]

#: Keys of :func:`shape_observables`, in the order of the frames table.
OBSERVABLE_NAMES = (
    "length_um",
    "end_to_end_um",
    "omega",
    "chi_rad",
    "energy",
    "energy_kT",
    "com_x_um",
    "com_y_um",
    "n_points",
)


def as_centerline(points) -> np.ndarray:
    """Validate and return a centreline as a float ``(N, 2)`` array.

    Raises
    ------
    ValueError
        If the array is not ``(N, 2)`` with ``N >= 2``, holds non-finite
        values, or has zero total length.
    """
    r = np.asarray(points, dtype=float)
    if r.ndim != 2 or r.shape[1] != 2 or r.shape[0] < 2:
        raise ValueError(f"a centreline must be an (N, 2) array with N >= 2, got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("a centreline must hold finite coordinates only")
    if not np.any(segment_lengths(r) > 0):
        raise ValueError("a centreline must have non-zero length")
    return r


def segment_lengths(r: np.ndarray) -> np.ndarray:
    """Lengths of the ``N - 1`` segments of the polyline."""
    r = np.asarray(r, dtype=float)
    d = r[1:] - r[:-1]  # np.diff's arithmetic, without its per-call overhead (called thousands of times a movie)
    return np.hypot(d[:, 0], d[:, 1])


def arclength(r: np.ndarray) -> np.ndarray:
    """Arclength ``s`` at each point, starting at 0."""
    h = segment_lengths(r)
    s = np.empty(h.size + 1)
    s[0] = 0.0
    np.cumsum(h, out=s[1:])
    return s


def contour_length(r: np.ndarray) -> float:
    """Contour length ``L`` of the polyline."""
    return float(segment_lengths(r).sum())


def end_to_end(r: np.ndarray) -> float:
    """End-to-end distance ``|r(L) - r(0)|``."""
    r = np.asarray(r, dtype=float)
    return float(np.hypot(*(r[-1] - r[0])))


def mean_nearest_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance from the points of ``a`` to the nearest points of ``b`` (same units)."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(np.asarray(b, dtype=float)).query(np.asarray(a, dtype=float))
    return float(np.mean(d))


def center_of_mass(r: np.ndarray) -> np.ndarray:
    """Arclength-weighted centre of mass ``(1/L) int r ds`` of the polyline."""
    r = np.asarray(r, dtype=float)
    h = segment_lengths(r)
    mid = 0.5 * (r[1:] + r[:-1])
    return (h[:, None] * mid).sum(axis=0) / h.sum()


def gyration_tensor(r: np.ndarray) -> np.ndarray:
    """Gyration tensor ``G_ij = (1/L) int (r_i - rbar_i)(r_j - rbar_j) ds``.

    The integral is exact for the polyline: on a segment from ``a`` to ``b``
    of length ``h``, ``int r r^T ds = h [(a a^T + b b^T)/3 + (a b^T + b a^T)/6]``.
    """
    r = np.asarray(r, dtype=float)
    rbar = center_of_mass(r)
    q = r - rbar  # shifting first keeps the subtraction well conditioned
    a, b = q[:-1], q[1:]
    h = segment_lengths(r)
    second = (
        np.einsum("k,ki,kj->ij", h, a, a) + np.einsum("k,ki,kj->ij", h, b, b)
    ) / 3.0 + (np.einsum("k,ki,kj->ij", h, a, b) + np.einsum("k,ki,kj->ij", h, b, a)) / 6.0
    return second / h.sum()


def _wrap_half_turn(angle: float) -> float:
    """Wrap an axis angle to (-pi/2, pi/2]."""
    wrapped = (angle + np.pi / 2) % np.pi - np.pi / 2
    if wrapped <= -np.pi / 2 + 1e-15:
        wrapped += np.pi
    return float(wrapped)


def omega_chi(r: np.ndarray) -> tuple[float, float]:
    """Sphericity ``omega`` and orientation ``chi`` (rad) from ``G``.

    ``omega = 1 - 4 l1 l2 / (l1 + l2)^2``: 1 for a straight rod, 0 for a
    shape as wide as it is long. ``chi`` is the angle of the eigenvector of
    the largest eigenvalue from +x, counter-clockwise, in (-pi/2, pi/2].
    For an isotropic ``G`` (omega = 0) ``chi`` is undefined and NaN.
    """
    g = gyration_tensor(r)
    trace = g[0, 0] + g[1, 1]
    det = g[0, 0] * g[1, 1] - g[0, 1] ** 2
    if trace <= 0:
        return float("nan"), float("nan")
    omega = float(np.clip(1.0 - 4.0 * det / trace**2, 0.0, 1.0))
    # The principal axis of a symmetric 2x2 matrix, in closed form: no
    # eigenvector sign or ordering ambiguity to resolve.
    anisotropy = np.hypot(g[0, 0] - g[1, 1], 2 * g[0, 1])
    if anisotropy <= 1e-14 * trace:
        return omega, float("nan")
    chi = 0.5 * np.arctan2(2 * g[0, 1], g[0, 0] - g[1, 1])
    return omega, _wrap_half_turn(chi)


def sphericity(r: np.ndarray) -> float:
    """Sphericity ``omega`` (see :func:`omega_chi`)."""
    return omega_chi(r)[0]


def orientation(r: np.ndarray) -> float:
    """Orientation ``chi`` in radians (see :func:`omega_chi`)."""
    return omega_chi(r)[1]


def tangent_angles(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unwrapped tangent angle of each segment and the arclength of its midpoint.

    Returns
    -------
    s_mid : (N-1,) array
        Arclength of the segment midpoints.
    theta : (N-1,) array
        Angle of each segment from +x, unwrapped so that it is continuous.
    """
    r = np.asarray(r, dtype=float)
    d = r[1:] - r[:-1]
    h = np.hypot(d[:, 0], d[:, 1])
    keep = h > 0  # repeated points carry no direction
    d, h = d[keep], h[keep]
    theta = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    s_mid = np.cumsum(h) - 0.5 * h
    return s_mid, theta


def curvature(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed curvature ``kappa = d theta / ds`` at the segment midpoints.

    Second-order finite differences of the tangent angle on the (possibly
    non-uniform) midpoint grid; positive for counter-clockwise turning.

    Returns
    -------
    s_mid, kappa : arrays of length ``N - 1``
    """
    s_mid, theta = tangent_angles(r)
    if theta.size < 2:
        return s_mid, np.zeros_like(theta)
    edge = 2 if theta.size >= 3 else 1
    return s_mid, np.gradient(theta, s_mid, edge_order=edge)


def bending_energy(r: np.ndarray, lp: float | None = None) -> float:
    """Bending energy ``E / (B / L) = (L/2) int kappa^2 ds``.

    Each segment carries the curvature at its midpoint over its own length,
    so the integral covers the whole contour (an arc sampled with any number
    of points gives exactly ``Theta^2 / 2`` for total turning ``Theta``).

    Parameters
    ----------
    r : (N, 2) array
        Ordered centreline.
    lp : float, optional
        Persistence length in the units of ``r``. If given, return the
        energy in kB T instead: ``(lp / 2) int kappa^2 ds``.
    """
    r = np.asarray(r, dtype=float)
    _, kappa = curvature(r)
    h = segment_lengths(r)
    h = h[h > 0]
    integral = float(np.sum(kappa**2 * h))
    scale = h.sum() if lp is None else float(lp)
    return 0.5 * scale * integral


def resample(r: np.ndarray, n_points: int) -> np.ndarray:
    """Resample the polyline at ``n_points`` points uniform in arclength."""
    r = np.asarray(r, dtype=float)
    if n_points < 2:
        raise ValueError("n_points must be at least 2")
    s = arclength(r)
    keep = np.empty(s.size, dtype=bool)
    keep[0] = True
    np.greater(s[1:], s[:-1], out=keep[1:])
    s, r = s[keep], r[keep]
    target = np.linspace(0.0, s[-1], n_points)
    return np.column_stack([np.interp(target, s, r[:, 0]), np.interp(target, s, r[:, 1])])


def tangent_modes(r: np.ndarray, n_modes: int = 5) -> np.ndarray:
    """Cosine-mode amplitudes of the tangent angle.

    ``a_n = sqrt(2) int_0^1 theta(u) cos(n pi u) du`` for ``n = 1..n_modes``,
    with ``u = s / L`` and ``theta`` piecewise constant on segments (the
    integral over each segment is exact). For a thermal 2D filament
    ``<a_n^2> = (L / lp) / (n pi)^2``; multiply by ``sqrt(L)`` for the
    unnormalised amplitudes of Gittes et al. (1993).
    """
    r = np.asarray(r, dtype=float)
    h = segment_lengths(r)
    keep = h > 0
    h = h[keep]
    _, theta = tangent_angles(r)
    edges = np.concatenate([[0.0], np.cumsum(h)]) / h.sum()
    n = np.arange(1, n_modes + 1)[:, None]
    # int_{u0}^{u1} cos(n pi u) du = [sin(n pi u1) - sin(n pi u0)] / (n pi)
    sines = np.sin(n * np.pi * edges[None, :])
    weights = (sines[:, 1:] - sines[:, :-1]) / (n * np.pi)
    return np.sqrt(2.0) * weights @ theta


def shape_observables(r, lp: float | None = None) -> dict:
    """All per-frame observables of one centreline, keyed as in the frames table.

    Parameters
    ----------
    r : (N, 2) array
        Ordered centreline in micrometres.
    lp : float, optional
        Persistence length in micrometres; without it ``energy_kT`` is NaN.

    Returns
    -------
    dict
        ``length_um, end_to_end_um, omega, chi_rad, energy, energy_kT,
        com_x_um, com_y_um, n_points``.
    """
    r = as_centerline(r)
    omega, chi = omega_chi(r)
    com = center_of_mass(r)
    return {
        "length_um": contour_length(r),
        "end_to_end_um": end_to_end(r),
        "omega": omega,
        "chi_rad": chi,
        "energy": bending_energy(r),
        "energy_kT": bending_energy(r, lp=lp) if lp is not None else float("nan"),
        "com_x_um": float(com[0]),
        "com_y_um": float(com[1]),
        "n_points": int(r.shape[0]),
    }
