"""Shape observables at the optical resolution: what ``process`` would report for a filmed filament.

A simulated centreline holds every bending mode of its chain, down to the
grid scale; a movie resolves only the modes above the optical resolution. The
image stage (Gaussian PSF, then the centreline tracer of
:mod:`actintrack.centerline`, whose smoothing is chosen by SURE against the
pixel noise) acts on the tangent angle like a Gaussian low-pass in arclength.
This module applies that low-pass to a centreline, so that a simulation's
energy and omega are on the scale of the experiment's (one scale, no
per-series baselines), and computes the thermal level of the observables at
that resolution from exact equilibrium samples of the discrete worm-like
chain (:mod:`actintrack.equilibrium`).

Calibration (how ``smoothing_psf`` was measured)
------------------------------------------------
Simulated trajectories (N = 64, L = 10 um, non-local, seed 3; mubar/c = 30,
1e3, 1e4; lp/L = 1, 2, 4) were rendered with :mod:`actintrack.render` at
0.103 um/px, PSF sigma 1.3 px, peak SNR 10 and traced by ``process``. The
traced per-frame E matches that of the tangent angle smoothed by a Gaussian
of 0.20-0.26 um (the stiffer the filament, the more SURE smooths), i.e.
1.5-1.9 PSF sigmas; 0.22 um (1.6 sigma) gives median |dE| of 0.3-0.8 B/L
over all seven cases (median E 1.1-13.7). ``tests/test_resolution.py``
checks the equivalence on other seeds. omega is insensitive to the
filter (median |d omega| < 2e-3 raw or filtered): it is set by the lowest
modes, which the microscope resolves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from . import shape
from .errors import ActintrackError

__all__ = [
    "OpticalResolution",
    "DEFAULT_RESOLUTION",
    "resolved_centerline",
    "resolved_observables",
    "thermal_samples",
    "thermal_levels",
]


@dataclass(frozen=True)
class OpticalResolution:
    """The resolution of the image stage, as a low-pass of the tangent angle.

    Attributes
    ----------
    pixel_size_um : float
        Pixel size in the sample plane (um per pixel; 0.103 for the paper's
        63x objective and sCMOS camera).
    psf_sigma_px : float
        Standard deviation of the Gaussian PSF (pixels).
    smoothing_psf : float
        Width (standard deviation) of the Gaussian low-pass of the tangent
        angle that reproduces the traced centreline, in PSF sigmas (1.6:
        measured for ``process`` at peak SNR about 10, module docstring).
    """

    pixel_size_um: float = 0.103
    psf_sigma_px: float = 1.3
    smoothing_psf: float = 1.6

    def __post_init__(self):
        for name in ("pixel_size_um", "psf_sigma_px", "smoothing_psf"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ActintrackError(f"OpticalResolution.{name}: must be a positive number, got {value!r}")

    @property
    def smoothing_um(self) -> float:
        """Standard deviation of the tangent-angle low-pass, in um."""
        return self.smoothing_psf * self.psf_sigma_px * self.pixel_size_um

    def to_dict(self) -> dict:
        return {"pixel_size_um": self.pixel_size_um, "psf_sigma_px": self.psf_sigma_px,
                "smoothing_psf": self.smoothing_psf, "smoothing_um": self.smoothing_um}


#: The paper's microscope (0.103 um/px, PSF sigma 1.3 px) traced by ``process``.
DEFAULT_RESOLUTION = OpticalResolution()

#: Points of the fine polyline per smoothing width (the low-pass is applied on
#: a grid 4x finer than its width, so the polyline's corners are smoothed, not aliased).
_POINTS_PER_WIDTH = 4


def resolved_centerline(centerline_um, resolution: OpticalResolution = DEFAULT_RESOLUTION) -> np.ndarray:
    """The centreline as the image stage sees it (um in, um out).

    The polyline is resampled uniformly in arclength at a spacing of a quarter
    of the low-pass width (or finer), its tangent angle smoothed by the
    Gaussian of :attr:`OpticalResolution.smoothing_um` (``nearest`` at the
    ends: a free end keeps its direction), and the curve rebuilt from the
    smoothed angle with the same arclength, the same centre of mass and the
    same start direction convention. Length is kept exactly; only bending
    below the resolution is removed.
    """
    r = shape.as_centerline(centerline_um)
    length = shape.contour_length(r)
    width = resolution.smoothing_um
    n_seg = max(int(math.ceil(_POINTS_PER_WIDTH * length / width)), r.shape[0] - 1, 2)
    fine = shape.resample(r, n_seg + 1)
    _, theta = shape.tangent_angles(fine)
    h = length / theta.size
    smooth = gaussian_filter1d(theta, width / h, mode="nearest")
    steps = h * np.column_stack([np.cos(smooth), np.sin(smooth)])
    out = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    return out - shape.center_of_mass(out) + shape.center_of_mass(r)


def resolved_observables(centerline_um, resolution: OpticalResolution = DEFAULT_RESOLUTION,
                         lp_um: float | None = None) -> dict:
    """:func:`actintrack.shape.shape_observables` of the resolved centreline.

    ``n_points`` stays that of the given centreline (the one stored in the
    centrelines table).
    """
    r = shape.as_centerline(centerline_um)
    obs = shape.shape_observables(resolved_centerline(r, resolution), lp=lp_um)
    obs["n_points"] = int(r.shape[0])
    return obs


def thermal_samples(lp_over_l: float, length_um: float, *, resolution: OpticalResolution = DEFAULT_RESOLUTION,
                    n_points: int = 64, n_samples: int = 1000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame E (B/L) and omega of ``n_samples`` exact equilibrium shapes seen at the resolution.

    See :func:`thermal_levels` for the parameters; deterministic for a given ``seed``.
    """
    from .equilibrium import sample_equilibrium_angles

    if not (isinstance(lp_over_l, (int, float)) and math.isfinite(lp_over_l) and lp_over_l > 0):
        raise ActintrackError(f"thermal_levels: lp/L must be a positive number, got {lp_over_l!r}")
    if n_points < 3 or n_samples < 1:
        raise ActintrackError("thermal_levels: need n_points >= 3 and n_samples >= 1")
    rng = np.random.default_rng(seed)
    h = length_um / (n_points - 1)
    energy = np.empty(n_samples)
    omega = np.empty(n_samples)
    for k in range(n_samples):
        theta = sample_equilibrium_angles(rng, n_points, lp_over_l)
        r = np.vstack([[0.0, 0.0], np.cumsum(h * np.column_stack([np.cos(theta), np.sin(theta)]), axis=0)])
        q = resolved_centerline(r, resolution)
        energy[k] = shape.bending_energy(q)
        omega[k] = shape.omega_chi(q)[0]
    return energy, omega


def thermal_levels(lp_over_l: float, length_um: float, *, resolution: OpticalResolution = DEFAULT_RESOLUTION,
                   n_points: int = 64, frames_per_turn: int = 20, n_samples: int = 2000,
                   seed: int = 0) -> dict:
    """The observables of thermal shapes at the optical resolution (no flow).

    Exact equilibrium shapes of the discrete worm-like chain
    (:func:`actintrack.equilibrium.sample_equilibrium_angles`) of ``n_points``
    nodes at ``lp/L``, scaled to ``length_um`` and passed through
    :func:`resolved_centerline`.

    Parameters
    ----------
    lp_over_l : float
        Persistence length over contour length.
    length_um : float
        Contour length (um): the resolution is in um.
    resolution : OpticalResolution
    n_points : int
        Nodes of the chain (the simulation's N).
    frames_per_turn : int
        Independent frames over which the thermal maximum of E (minimum of
        omega) of a turn is taken. A turn's window holds more frames than
        that, but consecutive frames of slow modes are correlated, so this is
        an upper estimate of the thermal max E of a turn (and a lower one of
        its min omega).
    n_samples : int
        Equilibrium shapes drawn.
    seed : int
        Seed of the sampling (the result is deterministic).

    Returns
    -------
    dict
        ``energy_median``, ``energy_p95``, ``energy_p99``, ``omega_median``,
        ``omega_p05``, ``omega_p01`` (per frame), ``max_energy_per_turn`` and
        ``min_omega_per_turn`` (expected extreme over ``frames_per_turn``
        frames), and the inputs.
    """
    if frames_per_turn < 1 or n_samples < frames_per_turn:
        raise ActintrackError("thermal_levels: need 1 <= frames_per_turn <= n_samples")
    energy, omega = thermal_samples(lp_over_l, length_um, resolution=resolution, n_points=n_points,
                                    n_samples=n_samples, seed=seed)
    n_turns = n_samples // frames_per_turn
    blocks_e = energy[:n_turns * frames_per_turn].reshape(n_turns, frames_per_turn)
    blocks_o = omega[:n_turns * frames_per_turn].reshape(n_turns, frames_per_turn)
    return {
        "lp_over_l": float(lp_over_l), "length_um": float(length_um), "n_points": int(n_points),
        "frames_per_turn": int(frames_per_turn), "n_samples": int(n_samples),
        "energy_median": float(np.median(energy)), "energy_p95": float(np.percentile(energy, 95)),
        "energy_p99": float(np.percentile(energy, 99)),
        "omega_median": float(np.median(omega)), "omega_p05": float(np.percentile(omega, 5)),
        "omega_p01": float(np.percentile(omega, 1)),
        "max_energy_per_turn": float(blocks_e.max(axis=1).mean()),
        "min_omega_per_turn": float(blocks_o.min(axis=1).mean()),
    }
