"""``simulate(params) -> Trajectory``: set up the filament, step it, save frames."""

from __future__ import annotations

import math
import time as _time

import numpy as np

from actintrack.shape import center_of_mass, contour_length, resample

from .equilibrium import sample_equilibrium_angles
from .errors import SimulationBlowUpError
from .model import DiscreteFilament
from .params import SimulationParams
from .stepper import GaussianNoise, Integrator
from .trajectory import Trajectory

__all__ = ["simulate", "build_model", "initial_state", "make_rngs"]

#: Saved centrelines must keep their length to this relative tolerance (the
#: angle formulation keeps it to rounding; anything else is a failure).
LENGTH_TOLERANCE = 1e-9


def make_rngs(seed: int):
    """Independent generators for the initial shape and for the noise, from one seed."""
    init_seq, noise_seq = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(init_seq), np.random.default_rng(noise_seq)


def _versions() -> dict:
    """Versions of the libraries that compute a run (the compiled kernels, the random numbers)."""
    import numba

    return {"numpy": np.__version__, "numba": numba.__version__}


def build_model(params: SimulationParams) -> DiscreteFilament:
    """The discrete filament operators for ``params``."""
    return DiscreteFilament(params.n_points, params.slenderness, params.mobility,
                            delta=params.regularization, mubar=params.mubar,
                            flow_matrix=params.flow_rate_matrix)


def initial_state(params: SimulationParams, model: DiscreteFilament, rng: np.random.Generator) -> np.ndarray:
    """Initial ``q``: the given centreline, or a straight/perturbed/thermal filament; centre of mass at 0."""
    n = params.n_points
    if params.initial_centerline is not None:
        r = np.asarray(params.initial_centerline, dtype=float)
        r = resample(r, n) / contour_length(r)
        q = model.state_from_centerline(r)
    else:
        angle = math.radians(params.initial_angle_deg)
        if params.initial_equilibrium and params.brownian:
            theta = sample_equilibrium_angles(rng, n, params.lp_over_l, mean_angle=angle)
        else:
            theta = np.full(n - 1, angle)
        if params.perturbation > 0:
            s_mid = (np.arange(n - 1) + 0.5) / (n - 1)
            coeffs = rng.standard_normal(4)
            bump = sum(coeffs[k] * math.sqrt(2.0) * np.cos((k + 1) * math.pi * s_mid) for k in range(4))
            rms = float(np.sqrt(np.mean(bump**2)))
            if rms > 0:
                theta = theta + params.perturbation * bump / rms
        q = np.concatenate([[0.0, 0.0], theta])
    r = model.positions(q)
    q[:2] -= center_of_mass(r)
    return q


def _check_frame(r: np.ndarray, t: float):
    if not np.all(np.isfinite(r)):
        raise SimulationBlowUpError(f"non-finite positions at t = {t:.6g} relaxation times; use a smaller dt")
    drift = abs(contour_length(r) - 1.0)
    if drift > LENGTH_TOLERANCE:
        raise SimulationBlowUpError(
            f"contour length drifted by {drift:.3g} L at t = {t:.6g} relaxation times; use a smaller dt")


def simulate(params: SimulationParams, progress: bool = False, noise=None) -> Trajectory:
    """Run the simulation described by ``params``.

    Parameters
    ----------
    params : SimulationParams
    progress : bool
        Show a tqdm progress bar (per saved frame).
    noise : object with ``draw(n_steps)``, optional
        Source of the random numbers for the Brownian forces (default: a
        :class:`simulation.stepper.GaussianNoise` seeded from ``params.seed``);
        used to run two time steps on the same Brownian path.

    Returns
    -------
    Trajectory

    Raises
    ------
    SimulationBlowUpError
        If the stepper fails; nothing is returned (or written) in that case.
    """
    if not isinstance(params, SimulationParams):
        raise TypeError("simulate() needs a SimulationParams")
    model = build_model(params)
    init_rng, noise_rng = make_rngs(params.seed)
    q = initial_state(params, model, init_rng)
    model.assemble(q, flow=False)  # fails early and clearly if the mobility is not positive definite
    dt, per_output, n_out = params.steps()
    if params.brownian and noise is None:
        noise = GaussianNoise(noise_rng, params.n_points)
    integrator = Integrator(model, dt, params.kT, noise=noise if params.brownian else None)
    times = np.arange(n_out) * (per_output * dt)
    frames = np.empty((n_out, params.n_points, 2))
    frames[0] = model.positions(q)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_out - 1, unit="frame", desc="simulate", leave=False)
    started = _time.perf_counter()
    try:
        for k in range(1, n_out):
            q = integrator.advance(q, per_output)
            r = model.positions(q)
            _check_frame(r, times[k])
            frames[k] = r
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    wall = _time.perf_counter() - started
    steps = integrator.steps_taken
    info = {
        "scheme": integrator.scheme,
        # Brownian steps: the mobility is that of the shape of these tangent-angle modes
        # (of N - 1; simulation.stepper.RESOLVED_RATE)
        "mobility_resolved_modes": integrator.resolved_modes if params.brownian else None,
        "mobility_resolved_rate": integrator.resolved_rate if params.brownian else None,
        # what else a rerun needs: the Brownian step's options (simulation.stepper.Integrator)
        # and the random streams (simulation.run.make_rngs from params.seed)
        "mobility_shape": integrator.mobility_shape if params.brownian else None,
        "ito_drift": integrator.ito_drift if params.brownian else None,
        "exact_bending_noise": integrator.exact_bending_noise if params.brownian else None,
        "rfd_epsilon": integrator.rfd_epsilon if params.brownian else None,
        "random_streams": ("numpy default_rng (PCG64) on SeedSequence(seed).spawn(2): initial shape, noise; "
                           "noise drawn as (W1, W2, W~) rows per step"),
        "noise_source": type(integrator.noise).__name__ if params.brownian else None,
        "versions": _versions(),
        "dt": dt,
        "dt_strain": dt * params.mubar if params.mubar > 0 else None,
        "steps": steps,
        "steps_per_output": per_output,
        "n_frames": n_out,
        "wall_time_s": wall,
        "steps_per_s": steps / wall if wall > 0 else None,
        "final_bending_energy": model.energy(q),
    }
    return Trajectory(params=params, times=times, centerlines=frames, info=info)
