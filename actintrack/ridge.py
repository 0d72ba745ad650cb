"""Line points of bright ridges at the PSF scale (Steger's curvilinear detector).

The threshold mask of :mod:`actintrack.segment` is made on a blurred image
and merges strands that the raw image still resolves (the arms of a tight
hairpin 0.4-1 um apart, a hook lying beside its body). The Hessian of the
raw frame at a small scale separates them. For every pixel

1. the image (raw frame minus background) is smoothed with a Gaussian of
   ``sigma_px`` (``cv2.GaussianBlur``) and its gradient ``g`` and Hessian
   ``H`` are taken by central differences (together: Gaussian derivatives);
2. the eigenvector ``n`` of ``H`` with the most negative eigenvalue
   ``lambda_n`` is the line's normal, ``-lambda_n`` its *ridge strength*;
3. along ``n`` the second-order Taylor expansion has its maximum at
   ``t = -(n . g) / lambda_n``; the pixel is a *line point* when that
   maximum lies inside the pixel (``|t n_r|, |t n_c| <= 1/2``), which thins
   the ridge to one point across and places it to sub-pixel accuracy
   (Steger 1998, "An unbiased detector of curvilinear structures");
4. hysteresis on the strength: line points above ``low`` noise sigmas are
   kept in 8-connected pieces that hold at least one point above ``high``.

Two Gaussian lines of the PSF's width ``sigma_psf`` a distance ``d`` apart
give two ridges when ``d > 2 sqrt(sigma_psf^2 + sigma_px^2)`` (where the
second derivative midway changes sign): 3.3 px (0.34 um at 0.103 um/px) for
the default 1 px scale and a 1.3 px PSF, below the tightest hairpin arms
(0.45 um) the benchmarks hold.

The noise of the strength is that of a second derivative of white noise,
computed exactly for the filter used (its impulse response), so the
thresholds are in units of the frame's own noise sigma and mean the same at
any gain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

__all__ = ["RidgeParams", "RidgePoints", "ridge_points", "hessian_noise_gain"]


@dataclass(frozen=True)
class RidgeParams:
    """Parameters of the ridge detector.

    Attributes
    ----------
    sigma_px : float
        Scale of the Gaussian derivatives (px). Smaller separates closer
        strands, larger is less noisy.
    high_snr : float
        A piece of line points is kept only if its strongest point exceeds
        this many noise sigmas of the ridge strength.
    low_snr : float
        Line points weaker than this many noise sigmas are dropped.
    """

    sigma_px: float = 1.0
    high_snr: float = 6.0
    low_snr: float = 3.0


@dataclass
class RidgePoints:
    """Line points of one image crop.

    Attributes
    ----------
    mask : 2D bool array
        Line-point pixels of the crop (after hysteresis).
    rc : (M, 2) array
        Sub-pixel positions of the line points (px, frame coordinates).
    tangent : (M, 2) array
        Unit tangents (row, col) of the line at each point (sign arbitrary).
    strength : (M,) array
        Ridge strength ``-lambda_n`` over its noise sigma.
    pixel_rc : (M, 2) int array
        The pixel (frame coordinates) each point belongs to.
    """

    mask: np.ndarray
    rc: np.ndarray
    tangent: np.ndarray
    strength: np.ndarray
    pixel_rc: np.ndarray


def _derivatives(image: np.ndarray, sigma: float):
    """Gradient and Hessian of the Gaussian-smoothed image (central differences), interior pixels."""
    smooth = cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    s = smooth
    gr = 0.5 * (s[2:, 1:-1] - s[:-2, 1:-1])
    gc = 0.5 * (s[1:-1, 2:] - s[1:-1, :-2])
    hrr = s[2:, 1:-1] - 2.0 * s[1:-1, 1:-1] + s[:-2, 1:-1]
    hcc = s[1:-1, 2:] - 2.0 * s[1:-1, 1:-1] + s[1:-1, :-2]
    hrc = 0.25 * (s[2:, 2:] - s[2:, :-2] - s[:-2, 2:] + s[:-2, :-2])
    return gr, gc, hrr, hcc, hrc


@lru_cache(maxsize=16)
def hessian_noise_gain(sigma_px: float) -> float:
    """Noise sigma of the ridge strength per unit white-noise sigma of the image.

    The strength at a pixel is, to leading order, one second derivative
    across the line; its noise is the root sum of squares of that filter's
    impulse response (the average over directions of ``d^2/dr^2``, which is
    isotropic for a Gaussian: take the row derivative).
    """
    half = int(math.ceil(5 * sigma_px)) + 2
    delta = np.zeros((2 * half + 1, 2 * half + 1), dtype=np.float64)
    delta[half, half] = 1.0
    _, _, hrr, _, _ = _derivatives(delta, sigma_px)
    return float(np.sqrt(np.sum(hrr**2)))


def ridge_points(signal: np.ndarray, box, noise_sigma: float, params: RidgeParams | None = None,
                 margin_px: int | None = None) -> RidgePoints:
    """Line points of the bright ridges inside a box of the frame.

    Parameters
    ----------
    signal : 2D array
        Frame minus background (counts).
    box : (r0, c0, r1, c1)
        Region of interest (``r1``/``c1`` exclusive); the derivatives are
        taken on it plus a margin, so the box's own points are unaffected by
        the crop.
    noise_sigma : float
        White-noise sigma of ``signal`` (counts).
    params : RidgeParams, optional
    margin_px : int, optional
        Extra pixels around the box (default ``4 sigma + 2``).

    Returns
    -------
    RidgePoints
        ``mask`` covers the box; positions are in frame coordinates.
    """
    params = params or RidgeParams()
    sigma = float(params.sigma_px)
    ny, nx = signal.shape
    r0, c0, r1, c1 = (int(v) for v in box)
    m = int(math.ceil(4 * sigma)) + 2 if margin_px is None else int(margin_px)
    R0, C0, R1, C1 = max(0, r0 - m), max(0, c0 - m), min(ny, r1 + m), min(nx, c1 + m)
    crop = np.ascontiguousarray(signal[R0:R1, C0:C1], dtype=np.float32)
    out_shape = (r1 - r0, c1 - c0)
    empty = RidgePoints(np.zeros(out_shape, bool), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                        np.zeros((0, 2), int))
    if crop.shape[0] < 3 or crop.shape[1] < 3:
        return empty
    gr, gc, hrr, hcc, hrc = _derivatives(crop, sigma)
    # eigenvalues of [[hrr, hrc], [hrc, hcc]]; lam_n the more negative
    mean = 0.5 * (hrr + hcc)
    root = np.sqrt((0.5 * (hrr - hcc)) ** 2 + hrc**2)
    lam_n = mean - root
    lam_t = mean + root
    # normal: eigenvector of lam_n, (hrc, lam_n - hrr) or (lam_n - hcc, hrc)
    use_a = np.abs(hrr - lam_n) < np.abs(hcc - lam_n)
    nr = np.where(use_a, lam_n - hcc, hrc)
    nc = np.where(use_a, hrc, lam_n - hrr)
    norm = np.hypot(nr, nc)
    norm = np.where(norm > 0, norm, 1.0)
    nr, nc = nr / norm, nc / norm
    scale = max(noise_sigma, 1e-12) * hessian_noise_gain(sigma)
    strength = np.where((lam_n < 0) & (-lam_n > np.abs(lam_t)), -lam_n, 0.0) / scale
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -(nr * gr + nc * gc) / lam_n
    dr, dc = t * nr, t * nc
    inside = (np.abs(dr) <= 0.5) & (np.abs(dc) <= 0.5) & np.isfinite(t)
    weak = inside & (strength >= params.low_snr)
    # interior of the crop -> rows/cols of the crop offset by 1
    n_lab, lab = cv2.connectedComponents(weak.astype(np.uint8), connectivity=8)
    if n_lab <= 1:
        return empty
    strong_labels = np.unique(lab[weak & (strength >= params.high_snr)])
    keep = np.isin(lab, strong_labels[strong_labels > 0])
    # restrict to the box
    br0, bc0 = r0 - R0 - 1, c0 - C0 - 1
    box_keep = np.zeros_like(keep)
    box_keep[max(br0, 0):br0 + out_shape[0], max(bc0, 0):bc0 + out_shape[1]] = True
    keep &= box_keep
    mask = np.zeros(out_shape, dtype=bool)
    rr, cc = np.nonzero(keep)
    mask[rr - br0, cc - bc0] = True
    pix = np.column_stack([rr + R0 + 1, cc + C0 + 1])
    rc = pix + np.column_stack([dr[rr, cc], dc[rr, cc]])
    tangent = np.column_stack([-nc[rr, cc], nr[rr, cc]])
    return RidgePoints(mask, rc, tangent, strength[rr, cc], pix)
