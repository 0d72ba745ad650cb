"""Measurements behind the physics checks (used by the tests and the benchmarks).

- :func:`measure_equilibrium`: a free Brownian filament without flow; mode
  variances, ``<R^2>`` and tangent correlations with batch-means standard errors.
- :func:`turn_events`: the times at which the end-to-end vector passes the
  gradient direction (a tumble, or the middle of a U turn), with what the
  filament looked like then.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from actintrack.shape import bending_energy, center_of_mass, end_to_end, resample, tangent_modes

from .equilibrium import (
    end_to_end_msd_discrete,
    mode_variances_discrete,
    sample_equilibrium_angles,
    tangent_correlation,
)
from .model import DiscreteFilament, straight_state
from .stepper import GaussianNoise, Integrator

__all__ = ["EquilibriumMeasurement", "measure_equilibrium", "batch_mean", "turn_events"]


def batch_mean(x, n_batches: int = 20) -> tuple[float, float]:
    """Mean and its standard error by batch means (robust to time correlation)."""
    x = np.asarray(x, dtype=float)
    means = np.array([b.mean() for b in np.array_split(x, n_batches)])
    return float(x.mean()), float(means.std(ddof=1) / math.sqrt(n_batches))


@dataclass
class EquilibriumMeasurement:
    """Measured and exact equilibrium statistics of a run (see :func:`measure_equilibrium`)."""

    mode_variance: np.ndarray          # <a_n^2>, n = 1..n_modes
    mode_variance_se: np.ndarray
    mode_variance_exact: np.ndarray    # exact for the discrete chain
    msd: float                         # <R^2> / L^2
    msd_se: float
    msd_exact: float
    correlation_separations: np.ndarray
    correlation: np.ndarray            # <cos(theta(s) - theta(s'))>
    correlation_se: np.ndarray
    correlation_exact: np.ndarray
    energy: float                      # <E> (discrete bending energy, units of B/L)
    energy_se: float
    energy_exact: float                # (N - 2) kT / 2: equipartition over the joints
    samples: int
    steps: int
    dt: float

    def z_scores(self) -> dict:
        """(measured - exact) / standard error of every statistic."""
        return {
            "modes": (self.mode_variance - self.mode_variance_exact) / self.mode_variance_se,
            "msd": (self.msd - self.msd_exact) / self.msd_se,
            "correlation": (self.correlation - self.correlation_exact) / self.correlation_se,
            "energy": (self.energy - self.energy_exact) / self.energy_se,
        }


def measure_equilibrium(n_points: int, c: float, mobility: str, lp_over_l: float, dt: float, n_steps: int,
                        sample_every: int, seed: int = 0, n_modes: int = 4, ito_drift: bool = True,
                        separations=(0.25, 0.5, 1.0), rfd_directions: int = 1,
                        **integrator_options) -> EquilibriumMeasurement:
    """Run a free filament (no flow) from an exact equilibrium sample and measure its statistics.

    Parameters
    ----------
    n_points, c, mobility : model (the kernel regularisation is one segment)
    lp_over_l : float
    dt : float
        Step in relaxation times.
    n_steps, sample_every : int
        Steps in all and between samples.
    separations : arclength separations (units of L, multiples of the segment length
        are used) for the tangent correlation.
    """
    model = DiscreteFilament(n_points, c, mobility, delta=1.0 / (n_points - 1))
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    kT = 1.0 / lp_over_l
    integrator = Integrator(model, dt, kT, GaussianNoise(rng, n_points, rfd_directions), ito_drift=ito_drift,
                            **integrator_options)
    q = straight_state(n_points)
    q[2:] = sample_equilibrium_angles(rng, n_points, lp_over_l)
    nseg = n_points - 1
    lags = np.array([max(1, int(round(s * nseg))) for s in separations])
    lags = np.minimum(lags, nseg - 1)
    modes, msd, corr, energy = [], [], [], []
    for _ in range(n_steps // sample_every):
        q = integrator.advance(q, sample_every)
        r = model.positions(q)
        modes.append(tangent_modes(r, n_modes) ** 2)
        msd.append(end_to_end(r) ** 2)
        energy.append(model.energy(q))
        theta = q[2:]
        corr.append([np.mean(np.cos(theta[lag:] - theta[:-lag])) for lag in lags])
    modes, msd, corr = np.array(modes), np.array(msd), np.array(corr)
    mv = [batch_mean(modes[:, n]) for n in range(n_modes)]
    cv = [batch_mean(corr[:, k]) for k in range(len(lags))]
    m_msd, se_msd = batch_mean(msd)
    m_e, se_e = batch_mean(energy)
    return EquilibriumMeasurement(
        mode_variance=np.array([m for m, _ in mv]),
        mode_variance_se=np.array([s for _, s in mv]),
        mode_variance_exact=mode_variances_discrete(lp_over_l, n_points, n_modes),
        msd=m_msd, msd_se=se_msd, msd_exact=end_to_end_msd_discrete(lp_over_l, n_points),
        correlation_separations=lags / nseg,
        correlation=np.array([m for m, _ in cv]),
        correlation_se=np.array([s for _, s in cv]),
        correlation_exact=tangent_correlation(lags / nseg, lp_over_l),
        energy=m_e, energy_se=se_e, energy_exact=0.5 * (n_points - 2) * kT,
        samples=len(msd), steps=integrator.steps_taken, dt=dt,
    )


def turn_events(trajectory, window: float = 1.5, coarse_points: int = 9) -> list[dict]:
    """Passages of the end-to-end vector through the gradient direction (+-y), one per turn.

    For each passage (flickers within ``window`` strain units are merged) it
    reports: ``strain``; ``chi_at_passage`` (|chi| when the end-to-end vector is
    vertical: near pi/2 for a tumble or C buckle, small for a U turn);
    ``max_abs_chi``, ``min_end_to_end`` (units of L), ``min_omega`` and ``max_coarse_energy``
    (bending energy of the centreline resampled at ``coarse_points`` points, E in
    B/L: the shape's bending without the grid-scale thermal part) within
    ``window`` of it. All observables come from :mod:`actintrack.shape`.
    """
    frames = trajectory.frames_table(length_um=1.0)
    strain = frames["strain"].to_numpy()
    chi = frames["chi_rad"].to_numpy()
    lee = frames["end_to_end_um"].to_numpy()
    omega = frames["omega"].to_numpy()
    r = trajectory.centerlines
    coarse = np.array([bending_energy(resample(x, coarse_points)) for x in r])
    ee = r[:, -1] - r[:, 0]
    phi = np.unwrap(np.arctan2(ee[:, 1], ee[:, 0]))
    branch = np.floor((phi - 0.5 * np.pi) / np.pi)
    crossings = np.flatnonzero(np.diff(branch) != 0)
    events = []
    for i in crossings:
        if events and strain[i] - events[-1]["strain"] < window:
            continue
        near = np.abs(strain - strain[i]) <= window
        events.append({
            "strain": float(strain[i]),
            "chi_at_passage": float(abs(chi[i])),
            "max_abs_chi": float(np.nanmax(np.abs(chi[near]))),
            "min_end_to_end": float(lee[near].min()),
            "min_omega": float(omega[near].min()),
            "max_coarse_energy": float(coarse[near].max()),
        })
    return events


def brownian_vs_deterministic(params, lp_over_l: float = 1e9, **integrator_options) -> dict:
    """The Brownian scheme at a tiny noise against the deterministic SBDF2 run, at the same step.

    Both runs start from the initial state of ``params`` (its seed's perturbation)
    and step at ``params``' step; the Brownian one at ``kT = 1 / lp_over_l``
    (``integrator_options`` go to its :class:`simulation.stepper.Integrator`).
    In the small-noise limit the two must agree to the Brownian scheme's
    (first-order) time-stepping error.

    Returns
    -------
    dict
        ``shape_difference``: the largest node distance (units of L) between the
        two centrelines, each less its centre of mass, over the saved frames
        (advection turns an offset in y into a growing one in x, so positions
        are compared as shapes); ``max_energy`` (brownian, deterministic: the
        largest bending energy of the saved centrelines, B/L, from
        :func:`actintrack.shape.bending_energy`); ``min_end_to_end`` (both, units
        of L); ``resolved_modes`` (of N - 1) and ``steps``.
    """
    from dataclasses import replace

    from .run import build_model, initial_state, make_rngs

    det_params = replace(params, lp_over_l=math.inf)
    model = build_model(det_params)
    dt, per_output, n_out = det_params.steps()
    init_rng, noise_rng = make_rngs(params.seed)
    q0 = initial_state(det_params, model, init_rng)
    brownian = Integrator(model, dt, 1.0 / lp_over_l, noise=GaussianNoise(noise_rng, params.n_points),
                          **integrator_options)
    deterministic = Integrator(model, dt, 0.0)
    shapes = {"b": [], "d": []}
    for label, integrator in (("b", brownian), ("d", deterministic)):
        q = q0.copy()
        shapes[label].append(model.positions(q))
        for _ in range(1, n_out):
            q = integrator.advance(q, per_output)
            shapes[label].append(model.positions(q))
    rb, rd = np.array(shapes["b"]), np.array(shapes["d"])
    centred = lambda rs: np.array([r - center_of_mass(r) for r in rs])  # noqa: E731
    energy = lambda rs: float(max(bending_energy(r) for r in rs))  # noqa: E731
    lee = lambda rs: float(np.min(np.hypot(*(rs[:, -1] - rs[:, 0]).T)))  # noqa: E731
    return {
        "shape_difference": float(np.max(np.hypot(*(centred(rb) - centred(rd)).transpose(2, 0, 1)))),
        "max_energy": (energy(rb), energy(rd)),
        "min_end_to_end": (lee(rb), lee(rd)),
        "resolved_modes": brownian.resolved_modes,
        "steps": brownian.steps_taken,
    }
