"""Synthetic fluorescence microscopy of filaments, with ground truth.

Coordinates
-----------
The convention is defined once, in :mod:`actintrack.coords`, and used here
through it: x along image columns, left to right; y *up*, i.e. along rows
in reverse; pixel centres at integer indices; pixel points are
``(row, col)``. With pixel size ``a`` (um), image height ``ny`` and
``origin_um`` the lab position of the centre of the bottom-left pixel
(row ``ny - 1``, column 0)::

    col = (x - origin_x) / a
    row = (ny - 1) - (y - origin_y) / a

so a point with larger y appears at a *smaller* row. :func:`um_to_px` and
:func:`px_to_um` are the same functions taking a :class:`RenderParams`.

Image model
-----------
A filament is a line of fluorescent emitters, ``photons_per_um`` photons
per micrometre of contour per frame, blurred by a Gaussian PSF of standard
deviation ``psf_sigma_px``. The expected photon count of a pixel is that
blurred line density at the pixel's centre times the pixel area: along each
straight segment of the polyline the Gaussian is integrated analytically
(an error-function difference along the segment times a Gaussian across
it), which is exact for the polyline. Two approximations remain, both far
below 1 %: the PSF is cut at 6 sigma (a loss of ``exp(-18) = 1.5e-8``), and
point sampling of a Gaussian on the unit pixel grid sums to 1 only up to
aliasing, ``2 exp(-2 pi^2 sigma^2)`` (``4e-15`` at sigma = 1.3 px; hence
``psf_sigma_px >= 0.6``, where it is ``1.6e-3``). Because values are
sampled at pixel centres rather than integrated over each pixel's area
(which would widen the PSF by ``1/12 px^2`` in variance),
``psf_sigma_px`` is the effective PSF, pixel integration included.

Then, per pixel: expected photons ``E = illumination * (signal +
background)``; counts ``n ~ Poisson(E)``; value ``offset + gain * n +
Normal(0, read_noise)``, rounded and clipped to ``[0, 2^bit_depth - 1]``,
stored as uint16. With ``noise=False`` the value is ``offset + gain * E``,
rounded and clipped.

Peak SNR
--------
``gain * S_max / sqrt(gain^2 * B + read_noise^2 + 1/12)``: the largest
expected signal above background (ADU) divided by the standard deviation
of a background pixel (ADU, shot noise of the background, read noise and
the rounding to integers, variance 1/12), with ``B`` the expected
background at the brightest pixel.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.special import erf

from . import coords
from .errors import ActintrackError
from .synthetic import ShapeSequence
from .tables import (atomic_write, CENTERLINES_COLUMNS, FRAMES_COLUMNS, centerline_rows, centerlines_table,
                     empty_frame_row, file_checksum, frame_row, frames_table, read_meta, read_table,
                     write_meta, write_table)

__all__ = [
    "COORDINATE_CONVENTION",
    "RenderParams",
    "example_movie",
    "DebrisBlob",
    "DebrisSegment",
    "MovieTruth",
    "um_to_px",
    "px_to_um",
    "image_center_um",
    "origin_for_center",
    "signal_photons",
    "background_photons",
    "background_noise_adu",
    "render_frame",
    "peak_snr",
    "photons_per_um_for_snr",
    "render_movie",
    "truth_paths",
    "load_truth",
]

COORDINATE_CONVENTION = (
    "actintrack.coords: x along columns (left to right), y up; pixel centres at integer indices; "
    "col = (x - origin_x) / pixel_size, row = (ny - 1) - (y - origin_y) / pixel_size; "
    "origin_um is the lab position of the centre of the bottom-left pixel"
)

#: The PSF is cut this many standard deviations from the line.
_PSF_CUTOFF_SIGMAS = 6.0
#: Segments are split into pieces at most this long (px) before rendering,
#: which keeps every piece's window small; the split is exact.
_MAX_PIECE_PX = 1.0


# ------------------------------------------------------------------ params
@dataclasses.dataclass(frozen=True)
class RenderParams:
    """Camera, optics and sample brightness of a synthetic movie.

    Attributes
    ----------
    pixel_size_um : float
        Size of a pixel in the sample plane (um per pixel).
    psf_sigma_px : float
        Standard deviation of the Gaussian PSF (pixels, >= 0.6).
    photons_per_um : float
        Expected photons detected per frame per um of filament (the signal).
    background_photons : float
        Expected background photons per pixel per frame.
    offset_adu : float
        Camera offset (ADU) added to every pixel.
    gain_adu_per_photon : float
        Camera gain (ADU per detected photon).
    read_noise_adu : float
        Gaussian read noise (ADU rms).
    shape : (ny, nx)
        Image size in pixels (rows, columns).
    illumination_corner : float
        Uneven illumination: relative excitation at the image corners (1 =
        flat). The profile is Gaussian about the image centre,
        ``illumination_corner ** (rho^2)`` with ``rho`` the distance from
        the centre over the centre-to-corner distance; it scales the signal
        and the (fluorescent) background alike.
    background_gradient_per_px : (gx, gy)
        Linear background ramp (photons per pixel, per pixel) along +x and
        +y (y up), zero at the image centre; the background is clipped at 0.
    bit_depth : int
        Camera bit depth; values are clipped to ``2**bit_depth - 1`` and
        stored as uint16 (1-16).
    noise : bool
        If False, render the expected image (no shot or read noise).
    seed : int
        Default seed of :func:`render_movie`.
    """

    pixel_size_um: float = 0.103
    psf_sigma_px: float = 1.3
    photons_per_um: float = 1500.0
    background_photons: float = 20.0
    offset_adu: float = 100.0
    gain_adu_per_photon: float = 2.0
    read_noise_adu: float = 3.0
    shape: tuple[int, int] = (128, 128)
    illumination_corner: float = 1.0
    background_gradient_per_px: tuple[float, float] = (0.0, 0.0)
    bit_depth: int = 16
    noise: bool = True
    seed: int = 0

    def __post_init__(self):
        def positive(name):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.number)) and math.isfinite(value) and value > 0):
                raise ActintrackError(f"RenderParams.{name}: must be a positive number, got {value!r}")

        def non_negative(name):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.number)) and math.isfinite(value) and value >= 0):
                raise ActintrackError(f"RenderParams.{name}: must be a non-negative number, got {value!r}")

        for name in ("pixel_size_um", "psf_sigma_px", "gain_adu_per_photon"):
            positive(name)
        for name in ("photons_per_um", "background_photons", "offset_adu", "read_noise_adu"):
            non_negative(name)
        if self.psf_sigma_px < 0.6:
            raise ActintrackError(
                f"RenderParams.psf_sigma_px: {self.psf_sigma_px} px is below 0.6 px, where sampling "
                "at pixel centres stops conserving the photon count to 0.2 %")
        try:
            ny, nx = (int(v) for v in self.shape)
        except (TypeError, ValueError):
            raise ActintrackError(f"RenderParams.shape: must be (ny, nx), got {self.shape!r}") from None
        if ny < 1 or nx < 1 or (ny, nx) != tuple(self.shape):
            raise ActintrackError(f"RenderParams.shape: must be two positive integers, got {self.shape!r}")
        object.__setattr__(self, "shape", (ny, nx))
        if not (0 < self.illumination_corner <= 1):
            raise ActintrackError(
                f"RenderParams.illumination_corner: must be in (0, 1], got {self.illumination_corner!r}")
        gradient = tuple(float(v) for v in self.background_gradient_per_px)
        if len(gradient) != 2 or not all(math.isfinite(v) for v in gradient):
            raise ActintrackError("RenderParams.background_gradient_per_px: must be two finite numbers")
        object.__setattr__(self, "background_gradient_per_px", gradient)
        if isinstance(self.bit_depth, bool) or int(self.bit_depth) != self.bit_depth or not 1 <= self.bit_depth <= 16:
            raise ActintrackError(f"RenderParams.bit_depth: must be an integer in 1..16, got {self.bit_depth!r}")
        if not isinstance(self.noise, (bool, np.bool_)):
            raise ActintrackError(f"RenderParams.noise: must be True or False, got {self.noise!r}")
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ActintrackError(f"RenderParams.seed: must be a non-negative integer, got {self.seed!r}")

    @property
    def ny(self) -> int:
        """Image height (rows)."""
        return self.shape[0]

    @property
    def nx(self) -> int:
        """Image width (columns)."""
        return self.shape[1]

    @property
    def max_adu(self) -> int:
        """Largest value the camera records."""
        return 2 ** int(self.bit_depth) - 1


# ------------------------------------------------------------ debris
@dataclasses.dataclass(frozen=True)
class DebrisBlob:
    """A compact bright object (a clump, a bead): a Gaussian spot.

    Attributes
    ----------
    center_um : (x, y)
        Position (um, lab frame).
    photons : float
        Expected photons per frame, in total.
    size_um : float
        Standard deviation of the object's own extent (um); it is convolved
        with the PSF, so 0 renders a point source.
    """

    center_um: tuple[float, float]
    photons: float
    size_um: float = 0.0

    def __post_init__(self):
        center = tuple(float(v) for v in self.center_um)
        if len(center) != 2 or not all(math.isfinite(v) for v in center):
            raise ActintrackError(f"DebrisBlob.center_um: must be (x, y), got {self.center_um!r}")
        object.__setattr__(self, "center_um", center)
        if not (math.isfinite(self.photons) and self.photons >= 0):
            raise ActintrackError(f"DebrisBlob.photons: must be >= 0, got {self.photons!r}")
        if not (math.isfinite(self.size_um) and self.size_um >= 0):
            raise ActintrackError(f"DebrisBlob.size_um: must be >= 0, got {self.size_um!r}")


@dataclasses.dataclass(frozen=True)
class DebrisSegment:
    """A short rod or fragment that is not a filament of interest.

    Attributes
    ----------
    points_um : sequence of (x, y)
        Its polyline (um, lab frame), at least two points.
    photons_per_um : float
        Expected photons per um per frame (may exceed a filament's).
    """

    points_um: tuple
    photons_per_um: float

    def __post_init__(self):
        pts = np.asarray(self.points_um, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
            raise ActintrackError("DebrisSegment.points_um: must be at least two finite (x, y) points")
        object.__setattr__(self, "points_um", tuple(map(tuple, pts.tolist())))
        if not (math.isfinite(self.photons_per_um) and self.photons_per_um >= 0):
            raise ActintrackError(f"DebrisSegment.photons_per_um: must be >= 0, got {self.photons_per_um!r}")


_DEBRIS = (DebrisBlob, DebrisSegment)


# ------------------------------------------------------------ convention
def um_to_px(points_um, params: RenderParams, origin_um=(0.0, 0.0)) -> np.ndarray:
    """Lab positions ``(x, y)`` in um to pixel points ``(row, col)``.

    :func:`actintrack.coords.um_to_px` with the pixel size and image height
    of ``params``; ``origin_um`` is the lab position of the centre of the
    bottom-left pixel. Accepts ``(2,)`` or ``(N, 2)`` and returns the same shape.
    """
    p = np.asarray(points_um, dtype=float)
    out = coords.um_to_px(p.reshape(-1, 2), params.pixel_size_um, params.ny, tuple(origin_um))
    return out.reshape(p.shape)


def px_to_um(points_px, params: RenderParams, origin_um=(0.0, 0.0)) -> np.ndarray:
    """Pixel points ``(row, col)`` to lab positions ``(x, y)`` in um; inverse of :func:`um_to_px`."""
    p = np.asarray(points_px, dtype=float)
    out = coords.px_to_um(p.reshape(-1, 2), params.pixel_size_um, params.ny, tuple(origin_um))
    return out.reshape(p.shape)


def _col_row(points_um, params: RenderParams, origin_um) -> np.ndarray:
    """Pixel positions as ``(col, row)``, the (x-like, y-like) order the
    rendering geometry below works in."""
    return um_to_px(points_um, params, origin_um)[..., ::-1]


def image_center_um(params: RenderParams, origin_um=(0.0, 0.0)) -> np.ndarray:
    """Lab position (um) of the image centre."""
    ny, nx = params.shape
    return px_to_um([(ny - 1) / 2, (nx - 1) / 2], params, origin_um)


def origin_for_center(params: RenderParams, center_um) -> np.ndarray:
    """The ``origin_um`` that puts the lab point ``center_um`` at the image centre."""
    return np.asarray(center_um, dtype=float) - image_center_um(params)


# ------------------------------------------------------------ rendering
def _as_filaments(centerlines) -> list[np.ndarray]:
    """One frame's filaments as a list of (N, 2) arrays: accepts None, an
    (N, 2) array, an (M, N, 2) array, or a sequence of (N, 2) arrays."""
    if centerlines is None:
        return []
    if isinstance(centerlines, np.ndarray):
        if centerlines.size == 0:
            return []
        if centerlines.ndim == 2:
            items = [centerlines]
        elif centerlines.ndim == 3:
            items = list(centerlines)
        else:
            raise ActintrackError(f"centerlines: expected (N, 2) or (M, N, 2), got shape {centerlines.shape}")
    else:
        items = list(centerlines)
        if not items:
            return []
        first = np.asarray(items[0], dtype=float)
        if first.ndim == 1:  # a single centreline given as a list of points
            items = [np.asarray(items, dtype=float)]
    out = []
    for k, item in enumerate(items):
        r = np.asarray(item, dtype=float)
        if r.ndim != 2 or r.shape[1] != 2 or len(r) < 2 or not np.all(np.isfinite(r)):
            raise ActintrackError(f"centerlines: filament {k} must be a finite (N, 2) array with N >= 2")
        out.append(r)
    return out


def _add_polyline(flat: np.ndarray, points_px: np.ndarray, photons_per_px: float, sigma: float,
                  ny: int, nx: int) -> None:
    """Add the expected photons of a blurred polyline (``(col, row)`` points)
    to ``flat`` (ny * nx)."""
    a, b = points_px[:-1], points_px[1:]
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length > 0
    a, d, length = a[keep], d[keep], length[keep]
    if not len(a):
        return
    # Split into pieces of at most _MAX_PIECE_PX; the integral is additive.
    pieces = np.maximum(1, np.ceil(length / _MAX_PIECE_PX).astype(int))
    index = np.repeat(np.arange(len(a)), pieces)
    within = np.arange(index.size) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    frac = within / pieces[index]
    start = a[index] + d[index] * frac[:, None]
    step = d[index] / pieces[index][:, None]
    ell = length[index] / pieces[index]
    tangent = step / ell[:, None]

    cut = _PSF_CUTOFF_SIGMAS * sigma
    width = int(np.ceil(_MAX_PIECE_PX + 2 * cut)) + 2
    offsets = np.arange(width)
    scale = photons_per_px / (2.0 * np.sqrt(2.0 * np.pi) * sigma)
    root2s = np.sqrt(2.0) * sigma
    chunk = max(1, (1 << 20) // (width * width))
    for lo in range(0, len(start), chunk):
        p0 = start[lo:lo + chunk]
        t = tangent[lo:lo + chunk]
        e = ell[lo:lo + chunk]
        end = p0 + t * e[:, None]
        c0 = np.floor(np.minimum(p0[:, 0], end[:, 0]) - cut).astype(int)
        r0 = np.floor(np.minimum(p0[:, 1], end[:, 1]) - cut).astype(int)
        cols = c0[:, None, None] + offsets[None, None, :]
        rows = r0[:, None, None] + offsets[None, :, None]
        dx = cols - p0[:, 0, None, None]
        dy = rows - p0[:, 1, None, None]
        along = dx * t[:, 0, None, None] + dy * t[:, 1, None, None]
        across = dy * t[:, 0, None, None] - dx * t[:, 1, None, None]
        value = scale * np.exp(-0.5 * (across / sigma) ** 2) * (
            erf(along / root2s) - erf((along - e[:, None, None]) / root2s))
        inside = (cols >= 0) & (cols < nx) & (rows >= 0) & (rows < ny)
        inside = np.broadcast_to(inside, value.shape)
        target = np.broadcast_to(rows * nx + cols, value.shape)
        flat += np.bincount(target[inside], weights=value[inside], minlength=ny * nx)


def _add_blob(flat: np.ndarray, center_px: np.ndarray, photons: float, sigma: float,
              ny: int, nx: int) -> None:
    cut = _PSF_CUTOFF_SIGMAS * sigma
    c = np.arange(max(0, int(np.floor(center_px[0] - cut))), min(nx, int(np.ceil(center_px[0] + cut)) + 1))
    r = np.arange(max(0, int(np.floor(center_px[1] - cut))), min(ny, int(np.ceil(center_px[1] + cut)) + 1))
    if not (c.size and r.size):
        return
    gx = np.exp(-0.5 * ((c - center_px[0]) / sigma) ** 2)
    gy = np.exp(-0.5 * ((r - center_px[1]) / sigma) ** 2)
    patch = photons / (2 * np.pi * sigma**2) * gy[:, None] * gx[None, :]
    image = flat.reshape(ny, nx)
    image[r[0]:r[-1] + 1, c[0]:c[-1] + 1] += patch


def _illumination(params: RenderParams) -> np.ndarray | float:
    if params.illumination_corner == 1.0:
        return 1.0
    ny, nx = params.shape
    rows, cols = np.mgrid[0:ny, 0:nx]
    cy, cx = (ny - 1) / 2, (nx - 1) / 2
    corner2 = max(cy**2 + cx**2, 1e-12)
    rho2 = ((rows - cy) ** 2 + (cols - cx) ** 2) / corner2
    return params.illumination_corner ** rho2


def background_photons(params: RenderParams) -> np.ndarray:
    """Expected background photons per pixel (illumination and gradient included)."""
    ny, nx = params.shape
    gx, gy = params.background_gradient_per_px
    background = np.full((ny, nx), float(params.background_photons))
    if gx or gy:
        rows, cols = np.mgrid[0:ny, 0:nx]
        # +y is up, so y - y_centre = (ny - 1) / 2 - row in pixels.
        background += gx * (cols - (nx - 1) / 2) + gy * ((ny - 1) / 2 - rows)
        np.maximum(background, 0.0, out=background)
    return background * _illumination(params)


def signal_photons(centerlines, params: RenderParams, origin_um=(0.0, 0.0),
                   extra_objects=None, *, photons_per_um: float | None = None) -> np.ndarray:
    """Expected signal photons per pixel of one frame (illumination included).

    Parameters
    ----------
    centerlines
        The frame's filaments in um: None or ``[]`` (empty frame), one
        ``(N, 2)`` array, or a sequence of them.
    params : RenderParams
    origin_um : (x, y)
        Lab position of the bottom-left pixel centre (see module docstring).
    extra_objects : sequence of DebrisBlob / DebrisSegment, optional
        Debris drawn with its own brightness.
    photons_per_um : float, optional
        Filament brightness instead of ``params.photons_per_um``.
    """
    ny, nx = params.shape
    a = params.pixel_size_um
    sigma = params.psf_sigma_px
    brightness = params.photons_per_um if photons_per_um is None else float(photons_per_um)
    flat = np.zeros(ny * nx)
    for r in _as_filaments(centerlines):
        _add_polyline(flat, _col_row(r, params, origin_um), brightness * a, sigma, ny, nx)
    for obj in extra_objects or ():
        if isinstance(obj, DebrisBlob):
            spread = np.hypot(sigma, obj.size_um / a)
            _add_blob(flat, _col_row(np.asarray(obj.center_um), params, origin_um), obj.photons, spread, ny, nx)
        elif isinstance(obj, DebrisSegment):
            _add_polyline(flat, _col_row(np.asarray(obj.points_um), params, origin_um),
                          obj.photons_per_um * a, sigma, ny, nx)
        else:
            raise ActintrackError(
                f"extra_objects: expected DebrisBlob or DebrisSegment, got {type(obj).__name__}")
    return flat.reshape(ny, nx) * _illumination(params)


def background_noise_adu(params: RenderParams, background=None) -> np.ndarray | float:
    """Standard deviation (ADU) of a background pixel: shot, read and rounding noise."""
    b = params.background_photons if background is None else background
    g = params.gain_adu_per_photon
    return np.sqrt(g * g * b + params.read_noise_adu**2 + 1.0 / 12.0)


def _digitise(expected: np.ndarray, params: RenderParams, rng: np.random.Generator | None,
              noise: bool) -> np.ndarray:
    if noise:
        counts = rng.poisson(expected).astype(float)
        adu = params.offset_adu + params.gain_adu_per_photon * counts
        if params.read_noise_adu > 0:
            adu += params.read_noise_adu * rng.standard_normal(expected.shape)
    else:
        adu = params.offset_adu + params.gain_adu_per_photon * expected
    return np.clip(np.rint(adu), 0, params.max_adu).astype(np.uint16)


def _frame_and_snr(centerlines, params, rng, origin_um, extra_objects, noise):
    signal = signal_photons(centerlines, params, origin_um, extra_objects)
    background = background_photons(params)
    if noise and rng is None:
        raise ActintrackError("render_frame: a noisy frame needs rng (a numpy Generator)")
    frame = _digitise(signal + background, params, rng, noise)
    filaments_only = signal if not extra_objects else signal_photons(centerlines, params, origin_um)
    return frame, _snr(filaments_only, background, params)


def _snr(signal: np.ndarray, background: np.ndarray, params: RenderParams) -> float:
    if not np.any(signal > 0):
        return float("nan")
    peak = np.unravel_index(np.argmax(signal), signal.shape)
    return float(params.gain_adu_per_photon * signal[peak] / background_noise_adu(params, background[peak]))


def render_frame(centerline_um, params: RenderParams, rng: np.random.Generator | None = None,
                 origin_um=(0.0, 0.0), extra_objects=None, noise: bool | None = None) -> np.ndarray:
    """Render one frame.

    Parameters
    ----------
    centerline_um
        The frame's filaments in um: None or ``[]`` for an empty frame, one
        ``(N, 2)`` array, or a sequence of them.
    params : RenderParams
    rng : numpy.random.Generator, optional
        Noise source; needed unless the frame is noise-free.
    origin_um : (x, y)
        Lab position of the centre of the bottom-left pixel (um).
    extra_objects : sequence of DebrisBlob / DebrisSegment, optional
        Debris in this frame.
    noise : bool, optional
        Override ``params.noise``.

    Returns
    -------
    (ny, nx) uint16 array
    """
    use_noise = params.noise if noise is None else bool(noise)
    return _frame_and_snr(centerline_um, params, rng, origin_um, extra_objects, use_noise)[0]


def peak_snr(centerlines, params: RenderParams, origin_um=(0.0, 0.0)) -> float:
    """Peak SNR of a rendering of these filaments (debris excluded); NaN for none.

    ``gain * S_max / sqrt(gain^2 B + read_noise^2 + 1/12)`` with ``S_max`` the
    largest expected signal (photons) of a pixel and ``B`` the expected
    background at that pixel.
    """
    return _snr(signal_photons(centerlines, params, origin_um), background_photons(params), params)


def photons_per_um_for_snr(snr: float, params: RenderParams, centerlines=None,
                           origin_um=(0.0, 0.0)) -> float:
    """Filament brightness (photons per um) that gives a requested peak SNR.

    The SNR is proportional to the brightness, so this is exact for the
    rendering it refers to: by default an infinitely long straight line
    through pixel centres, in the image centre (peak signal
    ``photons_per_um * pixel_size / (sqrt(2 pi) psf_sigma_px)`` photons),
    or, when ``centerlines`` is given, that very rendering. A line between
    pixel rows peaks lower (by 7 % at half a pixel for sigma = 1.3 px); a
    curved one higher.
    """
    target = float(snr)
    if not (math.isfinite(target) and target > 0):
        raise ActintrackError(f"snr: must be positive, got {snr!r}")
    background = background_photons(params)
    if centerlines is None:
        ny, nx = params.shape
        centre = (ny // 2, nx // 2)
        per_unit = (params.pixel_size_um / (np.sqrt(2 * np.pi) * params.psf_sigma_px)
                    * float(np.broadcast_to(_illumination(params), (ny, nx))[centre]))
        b = background[centre]
    else:
        signal = signal_photons(centerlines, params, origin_um, photons_per_um=1.0)
        if not np.any(signal > 0):
            raise ActintrackError("photons_per_um_for_snr: the centrelines do not reach the image")
        peak = np.unravel_index(np.argmax(signal), signal.shape)
        per_unit, b = signal[peak], background[peak]
    return float(target * background_noise_adu(params, b) / (params.gain_adu_per_photon * per_unit))


# ------------------------------------------------------------ movies
@dataclasses.dataclass(frozen=True, eq=False)
class MovieTruth:
    """Ground truth of a synthetic movie.

    Attributes
    ----------
    frames : pandas.DataFrame
        The frames table (columns ``tables.FRAMES_COLUMNS``) of the true
        centrelines in um; frames without a filament have one row with
        status ``no_filament``.
    centerlines : pandas.DataFrame
        The true centrelines (columns ``tables.CENTERLINES_COLUMNS``).
    meta : dict
        Render parameters, seed, shape parameters, calibration.
    paths : dict
        Files written (``movie``, ``frames``, ``centerlines``, ``meta``), or
        empty when nothing was written.
    """

    frames: pd.DataFrame
    centerlines: pd.DataFrame
    meta: dict
    paths: dict


def truth_paths(movie_path) -> dict:
    """Where :func:`render_movie` writes the truth of ``movie_path``."""
    path = Path(movie_path)
    stem = path.stem
    return {"movie": path,
            "frames": path.with_name(f"{stem}_truth_frames.csv"),
            "centerlines": path.with_name(f"{stem}_truth_centerlines.csv"),
            "meta": path.with_name(f"{stem}_truth_meta.json")}


def load_truth(movie_path) -> MovieTruth:
    """Read the truth files written next to a synthetic movie."""
    paths = truth_paths(movie_path)
    return MovieTruth(read_table(paths["frames"]), read_table(paths["centerlines"]),
                      read_meta(paths["meta"]), paths)


def _extras_per_frame(extra_objects, n_frames: int) -> Callable[[int], list]:
    if extra_objects is None:
        return lambda k: []
    if callable(extra_objects):
        return lambda k: list(extra_objects(k) or [])
    items = list(extra_objects)
    if all(isinstance(obj, _DEBRIS) for obj in items):
        return lambda k: items
    if len(items) != n_frames:
        raise ActintrackError(
            f"extra_objects: give one list of debris for all frames, or one per frame "
            f"({n_frames}), got {len(items)} entries")

    def per_frame(k):
        item = items[k]
        if item is None:
            return []
        return [item] if isinstance(item, _DEBRIS) else list(item)

    return per_frame


def _near_border(filaments, params: RenderParams, origin_um) -> bool:
    """Whether the blurred filament reaches within 3 PSF sigmas of the image edge."""
    margin = 3 * params.psf_sigma_px
    ny, nx = params.shape
    for r in filaments:
        p = _col_row(r, params, origin_um)
        if (p[:, 0].min() < margin or p[:, 0].max() > nx - 1 - margin
                or p[:, 1].min() < margin or p[:, 1].max() > ny - 1 - margin):
            return True
    return False


def render_movie(centerlines, params: RenderParams | None = None, path=None,
                 frame_interval_s: float | None = None, *, time_s=None, extra_objects=None,
                 seed: int | None = None, origin_um=(0.0, 0.0), shear_rate_s: float | None = None,
                 lp_um: float | None = None, shape_parameters: dict | None = None,
                 return_stack: bool | None = None):
    """Render a movie of filaments and its ground truth; optionally write both.

    Parameters
    ----------
    centerlines : ShapeSequence or sequence
        One entry per frame: None or ``[]`` (no filament), an ``(N, 2)``
        array in um, or a sequence of them (several filaments; list position
        is the filament id, so put the filament of interest first). A
        :class:`~actintrack.synthetic.ShapeSequence` also brings its time
        axis, shear rate and parameters.
    params : RenderParams, optional
        Defaults to ``RenderParams()``.
    path : path-like, optional
        Where to write the movie (``.tif``): an ImageJ hyperstack, axes TYX,
        uint16, with calibration (resolution ``1 / pixel_size_um`` pixels
        per um, unit ``um``, ``finterval`` in s). Frames are rendered and
        written one at a time. The truth goes next to it:
        ``<stem>_truth_frames.csv``, ``<stem>_truth_centerlines.csv`` and
        ``<stem>_truth_meta.json``.
    frame_interval_s : float, optional
        Time between frames (s). Default: the sequence's, else 1 s.
    time_s : array, optional
        Time of each frame (s), instead of a uniform axis.
    extra_objects : optional
        Debris: one sequence of :class:`DebrisBlob` / :class:`DebrisSegment`
        for every frame, a list with one such sequence (or None) per frame,
        or a callable ``frame -> sequence``. Debris is not in the truth
        tables (it is not a filament); the meta records it.
    seed : int, optional
        Seed of the noise (default ``params.seed``). Frame ``k`` draws from
        its own stream (``SeedSequence(seed).spawn``), so a frame's noise does
        not depend on the frames before it.
    origin_um : (x, y)
        Lab position of the centre of the bottom-left pixel (um); the truth
        is in this lab frame, as a pipeline reading the movie with the same
        origin reports it. Use :func:`origin_for_center` to centre a shape.
    shear_rate_s : float, optional
        Shear rate (1/s) for the strain column (default: the sequence's;
        NaN when unknown).
    lp_um : float, optional
        Persistence length (um) for the ``energy_kT`` column.
    shape_parameters : dict, optional
        Recorded in the meta (default: the sequence's parameters).
    return_stack : bool, optional
        Return the ``(T, ny, nx)`` uint16 stack. Default: only when nothing
        is written, so a long movie written to disk is never held in memory.

    Returns
    -------
    stack : (T, ny, nx) uint16 array or None
    truth : MovieTruth
    """
    params = RenderParams() if params is None else params
    if not isinstance(params, RenderParams):
        raise ActintrackError(f"params: expected RenderParams, got {type(params).__name__}")
    if isinstance(centerlines, ShapeSequence):
        frames = list(centerlines.centerlines)
        if time_s is None:
            time_s = centerlines.time_s
        if shear_rate_s is None and math.isfinite(centerlines.shear_rate_s):
            shear_rate_s = centerlines.shear_rate_s
        if shape_parameters is None:
            shape_parameters = centerlines.parameters
    else:
        frames = list(centerlines)
    n_frames = len(frames)
    if n_frames == 0:
        raise ActintrackError("render_movie: no frames to render")
    if time_s is None:
        dt = 1.0 if frame_interval_s is None else float(frame_interval_s)
        if not (math.isfinite(dt) and dt > 0):
            raise ActintrackError(f"frame_interval_s: must be positive, got {frame_interval_s!r}")
        time_s = np.arange(n_frames) * dt
    time_s = np.asarray(time_s, dtype=float)
    if time_s.shape != (n_frames,) or not np.all(np.isfinite(time_s)):
        raise ActintrackError(f"time_s: must hold one finite time per frame ({n_frames})")
    if n_frames > 1 and not np.all(np.diff(time_s) > 0):
        raise ActintrackError("time_s: must increase")
    if frame_interval_s is None:
        frame_interval_s = float(np.mean(np.diff(time_s))) if n_frames > 1 else 1.0
    frame_interval_s = float(frame_interval_s)
    seed = params.seed if seed is None else seed
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ActintrackError(f"seed: must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    shear = float("nan") if shear_rate_s is None else float(shear_rate_s)
    extras_of = _extras_per_frame(extra_objects, n_frames)
    streams = np.random.SeedSequence(seed).spawn(n_frames)
    origin = tuple(float(v) for v in origin_um)
    if return_stack is None:
        return_stack = path is None

    frame_rows, line_pieces, snrs, near_border, debris = [], [], [], [], {}
    kept = []

    def generate():
        for k, item in enumerate(frames):
            filaments = _as_filaments(item)
            extras = extras_of(k)
            if extras:
                debris[k] = [dataclasses.asdict(obj) | {"type": type(obj).__name__} for obj in extras]
            rng = np.random.default_rng(streams[k])
            frame, snr = _frame_and_snr(filaments, params, rng, origin, extras, params.noise)
            t = float(time_s[k])
            strain = shear * t
            if not filaments:
                frame_rows.append(empty_frame_row(k, 0, "no_filament", time_s=t, strain=strain))
            for fid, r in enumerate(filaments):
                frame_rows.append(frame_row(k, fid, r, time_s=t, strain=strain, lp_um=lp_um))
                line_pieces.append(centerline_rows(k, fid, r))
            if math.isfinite(snr):
                snrs.append(snr)
            if _near_border(filaments, params, origin):
                near_border.append(k)
            if return_stack:
                kept.append(frame)
            yield frame

    paths = {}
    if path is not None:
        movie_path = Path(path)
        if movie_path.suffix.lower() not in (".tif", ".tiff"):
            raise ActintrackError(f"{movie_path}: the movie must be a .tif or .tiff file")
        paths = truth_paths(movie_path)
        _write_hyperstack(movie_path, generate(), n_frames, params, frame_interval_s)
    else:
        for _ in generate():
            pass

    frames_df = frames_table(frame_rows)[FRAMES_COLUMNS]
    lines_df = centerlines_table(line_pieces)[CENTERLINES_COLUMNS]
    meta = {
        "kind": "synthetic_movie_truth",
        "movie": None if path is None else Path(path).name,
        "movie_checksum": None,
        "n_frames": n_frames,
        "shape_tyx": [n_frames, params.ny, params.nx],
        "dtype": "uint16",
        "frame_interval_s": frame_interval_s,
        "pixel_size_um": params.pixel_size_um,
        "calibration_source": "render parameters (also in the TIFF: resolution, unit 'um', finterval)",
        "coordinate_convention": COORDINATE_CONVENTION,
        "origin_um": list(origin),
        "seed": seed,
        "noise_streams": "numpy SeedSequence(seed).spawn(n_frames), one default_rng per frame",
        "render_params": params,
        "shear_rate_s": shear,
        "lp_um": lp_um,
        "shape_parameters": shape_parameters or {},
        "debris": {str(k): v for k, v in debris.items()},
        "peak_snr": ({"min": float(np.min(snrs)), "median": float(np.median(snrs)),
                      "max": float(np.max(snrs))} if snrs else None),
        "frames_near_border": near_border,
        "truth_note": ("rows describe the true filament whether or not it is fully in view; "
                       "frames_near_border lists frames where it comes within 3 PSF sigmas of the edge"),
    }
    if path is not None:
        meta["movie_checksum"] = file_checksum(paths["movie"])
        write_table(frames_df, paths["frames"])
        write_table(lines_df, paths["centerlines"])
        write_meta(paths["meta"], meta)
    stack = np.stack(kept) if return_stack else None
    return stack, MovieTruth(frames_df, lines_df, meta, paths)


def _write_hyperstack(path: Path, frames, n_frames: int, params: RenderParams,
                      frame_interval_s: float) -> None:
    """Write frames (an iterator) as an ImageJ TYX hyperstack, atomically."""
    import tifffile

    per_um = 1.0 / params.pixel_size_um
    atomic_write(path, lambda tmp: tifffile.imwrite(
        tmp, frames, shape=(n_frames, params.ny, params.nx), dtype=np.uint16,
        imagej=True, resolution=(per_um, per_um),
        metadata={"axes": "TYX", "unit": "um", "finterval": frame_interval_s}))


def example_movie(path, *, n_frames: int = 12, length_um: float = 6.0, frame_interval_s: float = 0.1,
                  seed: int = 1):
    """A small rendered movie of a rod tumbling once (96 x 96 px, 0.103 um/px), for examples and quick checks.

    Parameters
    ----------
    path : path-like
        Where the ImageJ TIFF is written.
    n_frames, length_um, frame_interval_s, seed
        Frames, rod length (um), time between frames (s), noise seed.

    Returns
    -------
    ShapeSequence
        The truth (:func:`actintrack.synthetic.tumbling_rod_sequence`); its
        ``shear_rate_s`` is the rate the tumble follows.

    Examples
    --------
    >>> import pathlib, tempfile, tifffile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     rod = example_movie(pathlib.Path(tmp) / "rod.tif", n_frames=3)
    ...     shape = tifffile.imread(pathlib.Path(tmp) / "rod.tif").shape
    >>> shape, rod.kind
    ((3, 96, 96), 'tumbling_rod')
    """
    from .synthetic import tumbling_rod_sequence

    params = RenderParams(shape=(96, 96), seed=seed)
    rod = tumbling_rod_sequence(length_um, n_frames=n_frames, frame_interval_s=frame_interval_s,
                                center_um=image_center_um(params))
    render_movie(rod, params, path, frame_interval_s=frame_interval_s)
    return rod
