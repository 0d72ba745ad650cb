"""Filament centrelines of known shape, and kinematic sequences of them.

These are the project's ground truth: the renderer (:mod:`actintrack.render`)
turns them into microscopy images, and the image pipeline, the persistence
length estimator and the comparison tools are tested against them.

Every generator returns an ``(N, 2)`` float array in micrometres, ordered
from one end of the filament (arclength ``s = 0``) to the other
(``s = L``), in the lab frame of ``docs/conventions`` (x to the right, y up,
angles counter-clockwise from +x, in radians).

How a shape is discretised
--------------------------
A shape is defined by its tangent angle ``theta(s)`` on ``[0, L]``. The
centreline has ``n_points`` points joined by ``n_points - 1`` straight
segments of *equal* length ``h = L / (n_points - 1)``, so it is uniformly
sampled in arclength and its polyline length (what
:func:`actintrack.shape.contour_length` measures) is exactly ``L``. Each
segment points along the exact chord ``int exp(i theta(s)) ds`` of the ideal
curve over its arclength interval, stretched to length ``h``. For a circular
arc of radius ``R`` this is a regular polygon with side ``h`` whose vertices
lie on a circle of radius ``h / (2 sin(h / 2R)) = R (1 + h^2 / 24 R^2 + ...)``;
vertices stay within about ``h^2 / 24 R`` of the ideal curve (under 1 nm
for ``h = 0.1 um`` and ``R = 0.5 um``), far below a pixel. The bending energy
of :func:`actintrack.shape.bending_energy` of an arc with total turning
``Theta`` is ``Theta^2 / 2`` to this same accuracy.

Placement
---------
``center_um`` is the filament's arclength-weighted centre of mass (the
``com_x_um, com_y_um`` of the frames table), not the centre of a circle.

Signs
-----
A positive radius (or turning angle) bends counter-clockwise as ``s``
increases, i.e. positive curvature in :func:`actintrack.shape.curvature`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .errors import ActintrackError
from .shape import center_of_mass

__all__ = [
    "DEFAULT_N_POINTS",
    "centerline_from_curvature",
    "straight_rod",
    "circular_arc",
    "c_shape",
    "j_shape",
    "u_hairpin",
    "s_shape",
    "alpha_loop",
    "worm_like_chain",
    "worm_like_chains",
    "ShapeSequence",
    "rotation_angles",
    "tumbling_rod_sequence",
    "c_buckle_sequence",
    "u_turn_sequence",
    "thermal_sequence",
]

#: Points per centreline unless a generator is told otherwise.
DEFAULT_N_POINTS = 101

#: Largest tangent turning allowed within one segment (rad); beyond it the
#: polyline no longer resembles the curve and more points are needed.
_MAX_TURN_PER_SEGMENT = 0.5


# ---------------------------------------------------------------- validation
def _positive(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ActintrackError(f"{name}: must be a number, got {value!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ActintrackError(f"{name}: must be a positive finite number, got {value}")
    return value


def _finite(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ActintrackError(f"{name}: must be a number, got {value!r}") from None
    if not math.isfinite(value):
        raise ActintrackError(f"{name}: must be finite, got {value}")
    return value


def _count(name: str, value, minimum: int) -> int:
    try:
        bad = isinstance(value, bool) or int(value) != value or value < minimum
    except (TypeError, ValueError):
        bad = True
    if bad:
        raise ActintrackError(f"{name}: must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _point(name: str, value) -> np.ndarray:
    p = np.asarray(value, dtype=float)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise ActintrackError(f"{name}: must be a finite (x, y) pair in um, got {value!r}")
    return p


def _rng(rng) -> np.random.Generator:
    """Accept a numpy Generator, or a seed for a fresh one."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer, np.random.SeedSequence)):
        if rng is None:
            raise ActintrackError("rng: pass a numpy Generator or an integer seed (no hidden global state)")
        return np.random.default_rng(rng)
    raise ActintrackError(f"rng: must be a numpy Generator or an integer seed, got {type(rng).__name__}")


# ------------------------------------------------------------ the discretiser
def _place(r: np.ndarray, center_um) -> np.ndarray:
    """Translate a centreline so its centre of mass sits at ``center_um``."""
    return r - center_of_mass(r) + _point("center_um", center_um)


def centerline_from_curvature(lengths_um, curvatures_per_um, *, start_angle_rad: float = 0.0,
                              center_um=(0.0, 0.0), n_points: int = DEFAULT_N_POINTS) -> np.ndarray:
    """Centreline of a curve made of pieces of constant curvature.

    Straight pieces have curvature 0, circular arcs ``+-1 / R``. The tangent
    angle is continuous across pieces. See the module docstring for how the
    curve is discretised (equal segments along the exact chords).

    Parameters
    ----------
    lengths_um : sequence of float
        Arclength of each piece (um, >= 0; zero-length pieces are ignored).
        Their sum is the contour length ``L``.
    curvatures_per_um : sequence of float
        Signed curvature of each piece (1/um); positive turns
        counter-clockwise as ``s`` increases.
    start_angle_rad : float
        Tangent angle at ``s = 0`` (rad, from +x, counter-clockwise).
    center_um : (x, y)
        Centre of mass of the result (um).
    n_points : int
        Number of points (>= 2).

    Returns
    -------
    (n_points, 2) array
        Points in um, uniformly spaced in arclength; polyline length ``L``.
    """
    lengths = np.asarray(lengths_um, dtype=float).ravel()
    kappas = np.asarray(curvatures_per_um, dtype=float).ravel()
    if lengths.shape != kappas.shape or lengths.size == 0:
        raise ActintrackError("lengths_um and curvatures_per_um must be non-empty and of the same length")
    if not (np.all(np.isfinite(lengths)) and np.all(np.isfinite(kappas))):
        raise ActintrackError("lengths_um and curvatures_per_um must be finite")
    if np.any(lengths < 0):
        raise ActintrackError(f"lengths_um: piece lengths must be >= 0, got {lengths.tolist()}")
    keep = lengths > 0
    lengths, kappas = lengths[keep], kappas[keep]
    total = float(lengths.sum()) if lengths.size else 0.0
    if total <= 0:
        raise ActintrackError("lengths_um: the total length must be positive")
    n_points = _count("n_points", n_points, 2)
    theta0 = _finite("start_angle_rad", start_angle_rad)

    h = total / (n_points - 1)
    if np.max(np.abs(kappas)) * h > _MAX_TURN_PER_SEGMENT:
        need = int(np.ceil(total * np.max(np.abs(kappas)) / _MAX_TURN_PER_SEGMENT)) + 1
        raise ActintrackError(
            f"n_points: {n_points} points are too few for a bend of radius "
            f"{1 / np.max(np.abs(kappas)):.3g} um on L = {total:.3g} um; use at least {need}")

    # Piece boundaries and the tangent angle where each piece starts.
    bounds = np.concatenate([[0.0], np.cumsum(lengths)])
    bounds[-1] = total
    theta_start = theta0 + np.concatenate([[0.0], np.cumsum(kappas * lengths)[:-1]])

    # Split [0, L] at both the segment grid and the piece boundaries, so that
    # every sub-interval lies in one segment and one piece.
    grid = np.arange(n_points) * h
    grid[-1] = total
    nodes = np.union1d(grid, bounds)
    lo, hi = nodes[:-1], nodes[1:]
    width = hi - lo
    mid = 0.5 * (lo + hi)
    segment = np.clip((mid // h).astype(int), 0, n_points - 2)
    piece = np.clip(np.searchsorted(bounds, mid) - 1, 0, lengths.size - 1)
    kappa = kappas[piece]
    theta_mid = theta_start[piece] + kappa * (mid - bounds[piece])
    # int_lo^hi exp(i theta) ds = width * exp(i theta_mid) * sinc(kappa width / 2), exactly.
    weight = width * np.sinc(kappa * width / (2 * np.pi))
    chord_x = np.bincount(segment, weight * np.cos(theta_mid), minlength=n_points - 1)
    chord_y = np.bincount(segment, weight * np.sin(theta_mid), minlength=n_points - 1)
    norm = np.hypot(chord_x, chord_y)
    steps = h * np.column_stack([chord_x, chord_y]) / norm[:, None]
    r = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    return _place(r, center_um)


# -------------------------------------------------------------------- shapes
def straight_rod(length_um: float, angle_rad: float = 0.0, center_um=(0.0, 0.0),
                 n_points: int = DEFAULT_N_POINTS) -> np.ndarray:
    """A straight rod.

    Parameters
    ----------
    length_um : float
        Contour length ``L`` (um).
    angle_rad : float
        Direction from the first point to the last (rad, from +x,
        counter-clockwise).
    center_um : (x, y)
        Midpoint (= centre of mass) in um.
    n_points : int
        Number of points.
    """
    length = _positive("length_um", length_um)
    return centerline_from_curvature([length], [0.0], start_angle_rad=angle_rad,
                                     center_um=center_um, n_points=n_points)


def circular_arc(length_um: float, *, radius_um: float | None = None,
                 turning_angle_rad: float | None = None, orientation_rad: float = 0.0,
                 center_um=(0.0, 0.0), n_points: int = DEFAULT_N_POINTS) -> np.ndarray:
    """A circular arc (a C shape).

    Give exactly one of ``radius_um`` and ``turning_angle_rad``; they are
    related by ``turning_angle = L / radius``.

    Parameters
    ----------
    length_um : float
        Contour length ``L`` (um).
    radius_um : float, optional
        Signed radius of curvature (um); positive bends counter-clockwise.
        ``inf`` gives a straight rod.
    turning_angle_rad : float, optional
        Signed total turning ``Theta`` of the tangent from ``s = 0`` to
        ``s = L`` (rad), ``|Theta| <= 2 pi``; 0 gives a straight rod. The
        bending energy ``E / (B / L)`` of the arc is ``Theta^2 / 2``.
    orientation_rad : float
        Direction of the tangent at the middle of the arc (``s = L / 2``),
        which by symmetry is also the direction of the chord from the first
        end to the last (rad).
    center_um : (x, y)
        Centre of mass (um); note this is not the centre of the circle.
    n_points : int
        Number of points.
    """
    length = _positive("length_um", length_um)
    if (radius_um is None) == (turning_angle_rad is None):
        raise ActintrackError("circular_arc: give exactly one of radius_um and turning_angle_rad")
    if radius_um is not None:
        radius = float(radius_um)
        if radius == 0 or math.isnan(radius):
            raise ActintrackError(f"radius_um: must be non-zero, got {radius_um}")
        turning = length / radius
    else:
        turning = _finite("turning_angle_rad", turning_angle_rad)
    if abs(turning) > 2 * np.pi + 1e-12:
        raise ActintrackError(f"circular_arc: total turning {turning:.4g} rad exceeds a full circle (2 pi)")
    orientation = _finite("orientation_rad", orientation_rad)
    return centerline_from_curvature([length], [turning / length],
                                     start_angle_rad=orientation - turning / 2,
                                     center_um=center_um, n_points=n_points)


#: A C shape is a circular arc; same parameters as :func:`circular_arc`.
c_shape = circular_arc


def _fold_pieces(length: float, radius: float, fold_start: float, fold_angle: float):
    """Pieces (lengths, curvatures, start-angle offset) of a straight filament
    with one fold of ``fold_angle`` starting at arclength ``fold_start``.

    The fold may be cut by either end (``fold_start < 0`` or
    ``fold_start + |R| fold_angle > L``); the tangent is then the ideal
    ``theta(s) = sign(R) clip((s - fold_start) / |R|, 0, fold_angle)``
    restricted to ``[0, L]``.
    """
    sign = np.sign(radius)
    arc_total = abs(radius) * fold_angle
    arc_lo = min(max(fold_start, 0.0), length)
    arc_hi = min(max(fold_start + arc_total, 0.0), length)
    lengths = [arc_lo, arc_hi - arc_lo, length - arc_hi]
    curvatures = [0.0, sign / abs(radius), 0.0]
    start_offset = sign * (arc_lo - fold_start) / abs(radius) if fold_start < 0 else 0.0
    return lengths, curvatures, start_offset


def j_shape(length_um: float, radius_um: float, arc_angle_rad: float = np.pi, *,
            orientation_rad: float = 0.0, center_um=(0.0, 0.0),
            n_points: int = DEFAULT_N_POINTS) -> np.ndarray:
    """A J shape: a straight arm (from ``s = 0``) followed by a circular arc.

    Parameters
    ----------
    length_um : float
        Contour length ``L`` (um).
    radius_um : float
        Signed radius of the arc (um); positive turns counter-clockwise.
    arc_angle_rad : float
        Angle through which the arc turns (rad, > 0; pi is the J of the
        paper's model, a semicircle). The arc's length is
        ``|R| arc_angle <= L``; the arm has the rest, ``L - |R| arc_angle``.
    orientation_rad : float
        Direction of the straight arm, from its free end (``s = 0``) towards
        the bend (rad). Reverse the array (``r[::-1]``) to put the arc first.
    center_um : (x, y)
        Centre of mass (um).
    n_points : int
        Number of points.
    """
    length = _positive("length_um", length_um)
    radius = _finite("radius_um", radius_um)
    if radius == 0:
        raise ActintrackError("radius_um: must be non-zero")
    angle = _positive("arc_angle_rad", arc_angle_rad)
    arc = abs(radius) * angle
    if arc > length * (1 + 1e-12):
        raise ActintrackError(
            f"j_shape: the arc (|R| x angle = {arc:.4g} um) is longer than the filament ({length:.4g} um)")
    lengths, curvatures, _ = _fold_pieces(length, radius, length - min(arc, length), angle)
    return centerline_from_curvature(lengths, curvatures, start_angle_rad=orientation_rad,
                                     center_um=center_um, n_points=n_points)


def u_hairpin(length_um: float, radius_um: float, fold_start_um: float | None = None, *,
              orientation_rad: float = 0.0, center_um=(0.0, 0.0),
              n_points: int = DEFAULT_N_POINTS) -> np.ndarray:
    """A U hairpin: arm, semicircle of radius ``R``, arm back.

    Parameters
    ----------
    length_um : float
        Contour length ``L`` (um); needs ``L >= pi |R|``.
    radius_um : float
        Signed fold radius (um). Positive: the filament turns
        counter-clockwise, so the second arm lies to the left of the first
        (at ``+2R`` along the normal ``orientation + pi/2``).
    fold_start_um : float, optional
        Arclength ``a`` where the semicircle begins (um). The arms have
        lengths ``a`` and ``L - a - pi |R|``. Default: equal arms,
        ``a = (L - pi |R|) / 2`` (then the end-to-end distance is ``2 |R|``).
        Moving ``a`` moves the fold along the contour. Values in
        ``[-pi |R|, L]`` outside ``[0, L - pi |R|]`` cut the semicircle at an
        end of the filament, which gives the J shapes that begin and end a
        U turn (see :func:`u_turn_sequence`).
    orientation_rad : float
        Direction of the first arm, the one that starts at ``s = 0`` (rad).
        The second arm points the opposite way. It stays the first arm's
        direction even when the fold is cut at ``s = 0``.
    center_um : (x, y)
        Centre of mass (um).
    n_points : int
        Number of points.
    """
    length = _positive("length_um", length_um)
    radius = _finite("radius_um", radius_um)
    if radius == 0:
        raise ActintrackError("radius_um: must be non-zero")
    arc = np.pi * abs(radius)
    if fold_start_um is None:
        if arc > length * (1 + 1e-12):
            raise ActintrackError(
                f"u_hairpin: the semicircle (pi |R| = {arc:.4g} um) is longer than the filament ({length:.4g} um)")
        fold_start = max(0.0, (length - arc) / 2)
    else:
        fold_start = _finite("fold_start_um", fold_start_um)
        if not (-arc - 1e-12 <= fold_start <= length + 1e-12):
            raise ActintrackError(
                f"fold_start_um: must lie in [-pi |R|, L] = [{-arc:.4g}, {length:.4g}] um, got {fold_start:.4g}")
    lengths, curvatures, offset = _fold_pieces(length, radius, fold_start, np.pi)
    return centerline_from_curvature(lengths, curvatures,
                                     start_angle_rad=_finite("orientation_rad", orientation_rad) + offset,
                                     center_um=center_um, n_points=n_points)


def s_shape(length_um: float, radius_um: float, fold_starts_um: tuple[float, float] | None = None, *,
            orientation_rad: float = 0.0, center_um=(0.0, 0.0),
            n_points: int = DEFAULT_N_POINTS) -> np.ndarray:
    """An S shape: two hairpin folds of opposite sense (a Z-like zigzag).

    From ``s = 0``: arm ``a1``, semicircle turning by ``+pi sign(R)``, middle
    arm, semicircle turning by ``-pi sign(R)``, arm ``a2`` (reaching
    ``s = L``). The two outer arms point the same way, the middle arm the
    opposite way.

    Parameters
    ----------
    length_um : float
        Contour length ``L`` (um); needs ``L >= 2 pi |R|``.
    radius_um : float
        Signed radius of both folds (um); the sign is that of the first fold.
    fold_starts_um : (a1, a2), optional
        ``a1``: arclength from ``s = 0`` to the start of the first fold;
        ``a2``: arclength from ``s = L`` back to the start of the second fold
        (um, >= 0). The middle arm has ``L - a1 - a2 - 2 pi |R| >= 0``.
        Default: all three arms equal, ``(L - 2 pi |R|) / 3``.
    orientation_rad : float
        Direction of the first arm (tangent at ``s = 0``), rad.
    center_um : (x, y)
        Centre of mass (um).
    n_points : int
        Number of points.
    """
    length = _positive("length_um", length_um)
    radius = _finite("radius_um", radius_um)
    if radius == 0:
        raise ActintrackError("radius_um: must be non-zero")
    arc = np.pi * abs(radius)
    if fold_starts_um is None:
        a1 = a2 = (length - 2 * arc) / 3
    else:
        if len(fold_starts_um) != 2:
            raise ActintrackError("fold_starts_um: must be a pair (a1, a2)")
        a1 = _finite("fold_starts_um[0]", fold_starts_um[0])
        a2 = _finite("fold_starts_um[1]", fold_starts_um[1])
    middle = length - a1 - a2 - 2 * arc
    if min(a1, a2) < 0 or middle < -1e-12 * length:
        raise ActintrackError(
            f"s_shape: arms a1 = {a1:.4g}, a2 = {a2:.4g} and middle {middle:.4g} um must all be >= 0 "
            f"(L = {length:.4g} um, two folds of pi |R| = {arc:.4g} um)")
    kappa = np.sign(radius) / abs(radius)
    return centerline_from_curvature([a1, arc, max(middle, 0.0), arc, a2], [0.0, kappa, 0.0, -kappa, 0.0],
                                     start_angle_rad=orientation_rad, center_um=center_um,
                                     n_points=n_points)


def alpha_loop(length_um: float, loop_radius_um: float, loop_start_um: float | None = None, *,
               crossing_angle_rad: float = np.pi / 3, orientation_rad: float = 0.0,
               center_um=(0.0, 0.0), n_points: int = DEFAULT_N_POINTS) -> np.ndarray:
    """An alpha loop: a straight filament that loops once and crosses itself.

    From ``s = 0``: an arm in direction ``orientation + crossing_angle / 2``,
    a circular arc of radius ``R`` turning counter-clockwise (clockwise for
    ``R < 0``) by ``2 pi - crossing_angle``, and an arm in direction
    ``orientation - crossing_angle / 2``. The two arms cross each other at
    ``crossing_angle`` a distance ``|R| tan(crossing_angle / 2)`` before the
    arc begins and after it ends (when both arms are that long), which makes
    the Greek letter alpha. The loop is ``2 |R|`` across.

    Parameters
    ----------
    length_um : float
        Contour length ``L`` (um).
    loop_radius_um : float
        Signed radius of the loop (um).
    loop_start_um : float, optional
        Arclength where the arc begins (um); default puts the loop in the
        middle. Moving it moves the loop along the filament.
    crossing_angle_rad : float
        Angle between the arms where they cross (rad, in (0, pi)).
    orientation_rad : float
        Direction of the bisector of the two arms (rad).
    center_um : (x, y)
        Centre of mass (um).
    n_points : int
        Number of points.
    """
    length = _positive("length_um", length_um)
    radius = _finite("loop_radius_um", loop_radius_um)
    if radius == 0:
        raise ActintrackError("loop_radius_um: must be non-zero")
    beta = _finite("crossing_angle_rad", crossing_angle_rad)
    if not 0 < beta < np.pi:
        raise ActintrackError(f"crossing_angle_rad: must lie in (0, pi), got {beta}")
    turning = 2 * np.pi - beta
    arc = abs(radius) * turning
    start = (length - arc) / 2 if loop_start_um is None else _finite("loop_start_um", loop_start_um)
    if start < 0 or start + arc > length * (1 + 1e-12):
        raise ActintrackError(
            f"alpha_loop: the loop ({arc:.4g} um of arc from s = {start:.4g} um) must fit in L = {length:.4g} um")
    sign = np.sign(radius)
    return centerline_from_curvature([start, arc, max(length - start - arc, 0.0)], [0.0, sign / abs(radius), 0.0],
                                     start_angle_rad=_finite("orientation_rad", orientation_rad) + sign * beta / 2,
                                     center_um=center_um, n_points=n_points)


# ------------------------------------------------------- worm-like chain
def worm_like_chains(n_chains: int, length_um: float, lp_um: float, rng, *,
                     n_points: int = DEFAULT_N_POINTS, random_rotation: bool = True,
                     angle_rad: float = 0.0, center_um=(0.0, 0.0)) -> np.ndarray:
    """Many independent 2D worm-like chains, sampled exactly.

    In two dimensions the tangent angle of a worm-like chain is a Brownian
    motion in arclength, ``<(theta(s) - theta(s'))^2> = |s - s'| / lp``. The
    segment angles are that motion sampled at the segment midpoints, so the
    increments between consecutive segments are independent Gaussians of
    variance ``h / lp`` (``h = L / (n_points - 1)``): an exact sample of the
    continuous chain at that resolution, with no equilibration. Then
    ``<a_n^2> = (L / lp) / (n pi)^2`` (:func:`actintrack.shape.tangent_modes`)
    and ``<R^2> = 4 lp L - 8 lp^2 (1 - exp(-L / 2 lp))`` up to
    discretisation corrections of relative order ``(n pi h / L)^2``.

    Parameters
    ----------
    n_chains : int
        Number of chains.
    length_um : float
        Contour length ``L`` (um).
    lp_um : float
        Persistence length ``lp`` (um), with ``<cos(theta(s) - theta(0))> =
        exp(-s / (2 lp))`` in 2D.
    rng : numpy.random.Generator or int
        Source of randomness (an int seeds a new Generator).
    n_points : int
        Points per chain.
    random_rotation : bool
        If True, each chain is rotated by an angle uniform in [0, 2 pi).
        If False, every chain's mean tangent angle (over arclength) is
        ``angle_rad``.
    angle_rad : float
        Mean tangent angle when ``random_rotation`` is False (rad).
    center_um : (x, y)
        Centre of mass of every chain (um).

    Returns
    -------
    (n_chains, n_points, 2) array in um.
    """
    n_chains = _count("n_chains", n_chains, 1)
    length = _positive("length_um", length_um)
    lp = _positive("lp_um", lp_um)
    n_points = _count("n_points", n_points, 2)
    generator = _rng(rng)
    h = length / (n_points - 1)
    steps = generator.standard_normal((n_chains, n_points - 2)) * np.sqrt(h / lp)
    theta = np.concatenate([np.zeros((n_chains, 1)), np.cumsum(steps, axis=1)], axis=1)
    theta -= theta.mean(axis=1, keepdims=True)  # equal segments: the arclength mean
    if random_rotation:
        theta += generator.uniform(0.0, 2 * np.pi, size=(n_chains, 1))
    else:
        theta += _finite("angle_rad", angle_rad)
    d = h * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    r = np.concatenate([np.zeros((n_chains, 1, 2)), np.cumsum(d, axis=1)], axis=1)
    # Arclength-weighted centre of mass of each polyline (equal segments).
    com = 0.5 * (r[:, 1:] + r[:, :-1]).mean(axis=1, keepdims=True)
    return r - com + _point("center_um", center_um)


def worm_like_chain(length_um: float, lp_um: float, rng, *, n_points: int = DEFAULT_N_POINTS,
                    random_rotation: bool = True, angle_rad: float = 0.0,
                    center_um=(0.0, 0.0)) -> np.ndarray:
    """One 2D worm-like chain, sampled exactly (see :func:`worm_like_chains`)."""
    return worm_like_chains(1, length_um, lp_um, rng, n_points=n_points,
                            random_rotation=random_rotation, angle_rad=angle_rad,
                            center_um=center_um)[0]


# ------------------------------------------------------------- sequences
@dataclasses.dataclass(frozen=True, eq=False)
class ShapeSequence:
    """Centrelines over time: the truth of a synthetic movie.

    Attributes
    ----------
    kind : str
        What the sequence shows (``tumbling_rod``, ``c_buckle``, ``u_turn``,
        ``thermal``).
    centerlines : tuple of (N, 2) arrays
        One centreline per frame, in um.
    time_s : (n_frames,) array
        Time of each frame (s), starting at 0.
    parameters : dict
        Every parameter that made the sequence (for meta.json).
    shear_rate_s : float
        Shear rate (1/s) that the kinematics follow, or NaN when none does;
        gives the strain column of the truth table.
    """

    kind: str
    centerlines: tuple
    time_s: np.ndarray
    parameters: dict
    shear_rate_s: float = float("nan")

    def __len__(self) -> int:
        return len(self.centerlines)

    def __iter__(self):
        return iter(self.centerlines)

    def __getitem__(self, index):
        return self.centerlines[index]

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return len(self.centerlines)

    @property
    def frame_interval_s(self) -> float:
        """Time between frames (s)."""
        return float(self.time_s[1] - self.time_s[0]) if len(self.time_s) > 1 else float("nan")


def _time_axis(n_frames, frame_interval_s) -> np.ndarray:
    n = _count("n_frames", n_frames, 2)
    dt = _positive("frame_interval_s", frame_interval_s)
    return np.arange(n) * dt


def rotation_angles(time_s, *, law: str = "cot", angle_start_rad: float = 0.92 * np.pi,
                    angle_end_rad: float | None = None) -> tuple[np.ndarray, float]:
    """Axis angle ``theta(t)`` of a rod rotating clockwise in shear, and the shear rate.

    In the project's flow ``U0 = shear_rate * y * e_x`` a rod rotates
    clockwise (its angle decreases).

    Parameters
    ----------
    time_s : array
        Times (s); the sweep runs from ``time_s[0]`` to ``time_s[-1]``.
    law : {"cot", "uniform"}
        ``"cot"``: the rigid rod in shear (slender-body theory),
        ``cot theta = cot theta0 + shear_rate * t``: slow when aligned with
        the flow, fast across it. Needs ``0 < angle_end < angle_start < pi``.
        ``"uniform"``: constant angular velocity.
    angle_start_rad : float
        ``theta`` at the first time (rad).
    angle_end_rad : float, optional
        ``theta`` at the last time (rad). Default: ``pi - angle_start``
        (cot law; a symmetric flip through the gradient direction) or
        ``angle_start - pi`` (uniform; a half turn).

    Returns
    -------
    theta : array
        Angles (rad) at ``time_s``.
    shear_rate_s : float
        For the cot law, the shear rate (1/s) that makes the sweep take the
        given time; NaN for the uniform law.
    """
    t = np.asarray(time_s, dtype=float)
    t = t - t[0]
    duration = float(t[-1])
    if duration <= 0:
        raise ActintrackError("time_s: the sequence must span a positive time")
    start = _finite("angle_start_rad", angle_start_rad)
    if law == "cot":
        end = np.pi - start if angle_end_rad is None else _finite("angle_end_rad", angle_end_rad)
        if not (0 < end < start < np.pi):
            raise ActintrackError(
                f"law 'cot': need 0 < angle_end_rad < angle_start_rad < pi, got {start:.4g} and {end:.4g}")
        shear_rate = (1 / np.tan(end) - 1 / np.tan(start)) / duration
        theta = np.arctan2(1.0, 1 / np.tan(start) + shear_rate * t)  # branch in (0, pi)
        return theta, float(shear_rate)
    if law == "uniform":
        end = start - np.pi if angle_end_rad is None else _finite("angle_end_rad", angle_end_rad)
        return start + (end - start) * t / duration, float("nan")
    raise ActintrackError(f"law: must be 'cot' or 'uniform', got {law!r}")


def tumbling_rod_sequence(length_um: float, n_frames: int = 40, frame_interval_s: float = 0.1, *,
                          law: str = "cot", angle_start_rad: float = 0.92 * np.pi,
                          angle_end_rad: float | None = None, center_um=(0.0, 0.0),
                          n_points: int = DEFAULT_N_POINTS) -> ShapeSequence:
    """A rigid rod tumbling in shear: its axis sweeps through (about) pi.

    The default (cot law, 0.92 pi to 0.08 pi) starts nearly aligned with the
    flow, flips through the gradient direction at mid-movie and ends aligned
    again: chi runs from -0.08 pi down to -pi/2, jumps to +pi/2 and runs down
    to 0.08 pi, so ``delta chi = chi_max - chi_min`` is nearly pi.

    Parameters
    ----------
    length_um : float
        Contour length (um).
    n_frames : int
        Number of frames.
    frame_interval_s : float
        Time between frames (s).
    law, angle_start_rad, angle_end_rad
        Rotation law and sweep; see :func:`rotation_angles`. The angle is the
        direction from the first point to the last.
    center_um : (x, y)
        Fixed centre of mass (um), as if the stage follows the filament.
    n_points : int
        Points per centreline.
    """
    length = _positive("length_um", length_um)
    time_s = _time_axis(n_frames, frame_interval_s)
    theta, shear_rate = rotation_angles(time_s, law=law, angle_start_rad=angle_start_rad,
                                        angle_end_rad=angle_end_rad)
    frames = tuple(straight_rod(length, float(a), center_um, n_points) for a in theta)
    parameters = {"kind": "tumbling_rod", "length_um": length, "n_frames": int(n_frames),
                  "frame_interval_s": float(frame_interval_s), "law": law,
                  "angle_start_rad": float(theta[0]), "angle_end_rad": float(theta[-1]),
                  "shear_rate_s": shear_rate, "center_um": list(map(float, center_um)),
                  "n_points": int(n_points)}
    return ShapeSequence("tumbling_rod", frames, time_s, parameters, shear_rate)


def _compressional_bump(theta: np.ndarray) -> np.ndarray:
    """1 at the compressional axis (theta = 3 pi / 4 mod pi), falling as
    sin^2 to 0 at the flow and gradient directions, 0 in the extensional
    quadrant (theta in (0, pi/2) mod pi)."""
    phase = np.mod(theta, np.pi)
    return np.where(phase >= np.pi / 2, np.sin(2 * (phase - np.pi / 2)) ** 2, 0.0)


def c_buckle_sequence(length_um: float, n_frames: int = 40, frame_interval_s: float = 0.1, *,
                      max_turning_angle_rad: float = 2.5, law: str = "cot",
                      angle_start_rad: float = 0.96 * np.pi, angle_end_rad: float | None = None,
                      bend_sign: int = 1, center_um=(0.0, 0.0),
                      n_points: int = DEFAULT_N_POINTS) -> ShapeSequence:
    """A C-buckling tumble: a rotating filament that bends while compressed.

    The chord of the filament rotates as in :func:`tumbling_rod_sequence`.
    The shape is a circular arc (:func:`circular_arc`, oriented along the
    chord) whose total turning is
    ``Theta(t) = bend_sign * max_turning * sin^2(2 (theta - pi/2))`` while the
    chord lies in the compressional quadrant (``theta mod pi`` in
    ``[pi/2, pi]``, i.e. chi in [-pi/2, 0]) and 0 in the extensional one: the
    curvature peaks as the filament passes the compressional axis
    (``theta = 3 pi / 4``, chi = -pi/4) and relaxes to straight before the
    gradient direction. The bending energy peaks at ``max_turning^2 / 2``
    (in B / L) if a frame falls on the axis.

    Parameters
    ----------
    length_um : float
        Contour length (um).
    n_frames, frame_interval_s
        Frames and time between them (s).
    max_turning_angle_rad : float
        Total tangent turning of the arc at the compressional axis (rad,
        0 < value <= 2 pi).
    law, angle_start_rad, angle_end_rad
        Rotation law of the chord; see :func:`rotation_angles`. The default
        start, 0.96 pi, is close enough to the flow direction that the
        first frame is nearly straight (total turning 0.09 rad).
    bend_sign : {+1, -1}
        Sense of the bend (+1: counter-clockwise along s).
    center_um : (x, y)
        Fixed centre of mass (um).
    n_points : int
        Points per centreline.
    """
    length = _positive("length_um", length_um)
    max_turn = _positive("max_turning_angle_rad", max_turning_angle_rad)
    if max_turn > 2 * np.pi:
        raise ActintrackError(f"max_turning_angle_rad: must be <= 2 pi, got {max_turn:.4g}")
    if bend_sign not in (1, -1):
        raise ActintrackError(f"bend_sign: must be +1 or -1, got {bend_sign!r}")
    time_s = _time_axis(n_frames, frame_interval_s)
    theta, shear_rate = rotation_angles(time_s, law=law, angle_start_rad=angle_start_rad,
                                        angle_end_rad=angle_end_rad)
    turning = bend_sign * max_turn * _compressional_bump(theta)
    frames = tuple(circular_arc(length, turning_angle_rad=float(b), orientation_rad=float(a),
                                center_um=center_um, n_points=n_points)
                   for a, b in zip(theta, turning))
    parameters = {"kind": "c_buckle", "length_um": length, "n_frames": int(n_frames),
                  "frame_interval_s": float(frame_interval_s), "law": law,
                  "angle_start_rad": float(theta[0]), "angle_end_rad": float(theta[-1]),
                  "shear_rate_s": shear_rate, "max_turning_angle_rad": max_turn,
                  "bend_sign": int(bend_sign), "center_um": list(map(float, center_um)),
                  "n_points": int(n_points), "turning_angle_rad": turning.tolist()}
    return ShapeSequence("c_buckle", frames, time_s, parameters, shear_rate)


def u_turn_sequence(length_um: float, n_frames: int = 48, frame_interval_s: float = 0.1, *,
                    radius_um: float = -1.0, snake_speed_um_s: float | None = None,
                    turn_start_s: float | None = None, orientation_rad: float = 0.0,
                    center_um=(0.0, 0.0), n_points: int = DEFAULT_N_POINTS,
                    shear_rate_s: float | None = None) -> ShapeSequence:
    """A U turn: the end of a straight filament folds over and the fold snakes along it.

    The fold is a semicircle of radius ``|R|`` whose start ``a`` moves along
    the contour from the far end (``s = L``) to the near end at the snaking
    speed: ``a(t) = L - v (t - t0)``, clipped to ``[-pi |R|, L]``, with the
    shape of :func:`u_hairpin` (the fold is cut by the filament's ends while
    it forms and while it unrolls). So the filament is straight along
    ``orientation`` until ``t0``; the end at ``s = L`` curls into a J (for
    ``pi |R| / v``); the hairpin's fold travels back along the filament (for
    ``(L - pi |R|) / v``; the end-to-end distance falls at ``2 v`` to
    ``2 |R|`` halfway and rises again); the end at ``s = 0`` unrolls (for
    ``pi |R| / v``); from ``t0 + (L + pi |R|) / v`` on the filament is
    straight again, pointing the opposite way. The arms stay parallel to
    ``orientation``, so chi stays near it (near 0 by default). The bending
    energy of the ideal curve sits on a plateau ``pi L / (2 |R|)`` (in B / L)
    while the whole semicircle is on the filament;
    :func:`actintrack.shape.bending_energy` of the sampled polyline comes out
    lower by a first-order discretisation error at the two curvature jumps
    (3.5-4 % low for L = 8 um, R = 0.8 um, 61 points; 0.5 % with 481 points).

    Parameters
    ----------
    length_um : float
        Contour length ``L`` (um), ``>= pi |R|``.
    n_frames, frame_interval_s
        Frames and time between them (s).
    radius_um : float
        Signed fold radius (um). The default -1 (clockwise) is the sense of
        tank-treading in the project's flow ``U0 = shear_rate y e_x`` with a
        positive shear rate: material moves along +x on the upper arm and
        -x on the lower one.
    snake_speed_um_s : float, optional
        Speed of the fold along the contour, ``V_snake`` (um/s; then
        ``d L_ee / dt = 2 V_snake`` while the arms are long). Default: the
        turn (duration ``(L + pi |R|) / V_snake``) fills the movie but for
        10 % of the frames, straight, at each end.
    turn_start_s : float, optional
        Time ``t0`` when the fold starts forming (s). Default: after the
        first 10 % of the frames.
    orientation_rad : float
        Direction of the initial straight filament (rad).
    center_um : (x, y)
        Fixed centre of mass (um), as if the stage follows the filament.
    n_points : int
        Points per centreline.
    shear_rate_s : float, optional
        A nominal shear rate (1/s) to record (for the strain column); the
        kinematics do not depend on it.
    """
    length = _positive("length_um", length_um)
    radius = _finite("radius_um", radius_um)
    if radius == 0:
        raise ActintrackError("radius_um: must be non-zero")
    if np.pi * abs(radius) > length:
        raise ActintrackError(
            f"u_turn_sequence: the fold (pi |R| = {np.pi * abs(radius):.4g} um) is longer than L = {length:.4g} um")
    time_s = _time_axis(n_frames, frame_interval_s)
    pad = max(1, round(0.1 * n_frames))
    if turn_start_s is None:
        turn_start = time_s[min(pad, len(time_s) - 1)]
    else:
        turn_start = _finite("turn_start_s", turn_start_s)
    if snake_speed_um_s is None:
        turn_end = time_s[max(len(time_s) - 1 - pad, 0)]
        if turn_end <= turn_start:
            raise ActintrackError("u_turn_sequence: too few frames for the default snaking speed")
        speed = (length + np.pi * abs(radius)) / (turn_end - turn_start)
    else:
        speed = _positive("snake_speed_um_s", snake_speed_um_s)
    arc = np.pi * abs(radius)
    fold_start = np.clip(length - speed * (time_s - turn_start), -arc, length)
    frames = tuple(u_hairpin(length, radius, float(a), orientation_rad=orientation_rad,
                             center_um=center_um, n_points=n_points) for a in fold_start)
    shear = float("nan") if shear_rate_s is None else _positive("shear_rate_s", shear_rate_s)
    parameters = {"kind": "u_turn", "length_um": length, "n_frames": int(n_frames),
                  "frame_interval_s": float(frame_interval_s), "radius_um": radius,
                  "snake_speed_um_s": float(speed), "turn_start_s": float(turn_start),
                  "turn_end_s": float(turn_start + (length + np.pi * abs(radius)) / speed),
                  "orientation_rad": float(orientation_rad),
                  "center_um": list(map(float, center_um)), "n_points": int(n_points),
                  "shear_rate_s": shear,
                  # The ideal curve's plateau; shape.bending_energy of the polyline
                  # is lower by O(h / R) from the curvature jumps at the fold's ends.
                  "ideal_energy_plateau": float(np.pi * length / (2 * abs(radius))),
                  "fold_start_um": fold_start.tolist()}
    return ShapeSequence("u_turn", frames, time_s, parameters, shear)


def thermal_sequence(length_um: float, lp_um: float, rng, n_frames: int = 40,
                     frame_interval_s: float = 0.1, *, angle_rad: float = 0.0,
                     center_um=(0.0, 0.0), n_points: int = DEFAULT_N_POINTS) -> ShapeSequence:
    """Independent worm-like-chain conformations, one per frame.

    As if the frames were much further apart than the filament's slowest
    relaxation time: the input a persistence-length estimate expects. Each
    conformation has mean tangent angle ``angle_rad`` and centre of mass
    ``center_um``; see :func:`worm_like_chains`.
    """
    time_s = _time_axis(n_frames, frame_interval_s)
    chains = worm_like_chains(len(time_s), length_um, lp_um, rng, n_points=n_points,
                              random_rotation=False, angle_rad=angle_rad, center_um=center_um)
    parameters = {"kind": "thermal", "length_um": float(length_um), "lp_um": float(lp_um),
                  "n_frames": int(n_frames), "frame_interval_s": float(frame_interval_s),
                  "angle_rad": float(angle_rad), "center_um": list(map(float, center_um)),
                  "n_points": int(n_points)}
    return ShapeSequence("thermal", tuple(chains), time_s, parameters)
