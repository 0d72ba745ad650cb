"""Brownian forcing: the simulator samples the worm-like chain's equilibrium at the steps it uses.

Checks (no flow, L/lp = 1): cosine modes of the tangent angle
``<a_n^2> = (L/lp)/(n pi)^2`` (n = 1..4), ``<R^2> = 0.8522 L^2`` and
``<cos(theta(s) - theta(s'))> = exp(-|s - s'|/(2 lp))``, each within 3
standard errors (batch means over 20 batches) of the exact value for the
discrete chain (which differs from the continuum by O(h^2), shown below).
``dt`` is given in units of the slowest bending time ``1/lambda_1``,
``lambda_1 = (c + 2) beta_1^4``; the grid's bending time is ~1e-4 of that at
N = 32, so every step here is far above it.
"""

import math

import numpy as np
import pytest

from simulation.checks import measure_equilibrium
from simulation.equilibrium import (
    end_to_end_msd_continuum,
    end_to_end_msd_discrete,
    mode_variances_continuum,
    mode_variances_discrete,
    sample_equilibrium_angles,
    tangent_correlation,
)
from simulation.params import BETA_1

C = 15.0
LAMBDA_1 = (C + 2) * BETA_1**4


def test_continuum_values_from_the_notes():
    np.testing.assert_allclose(mode_variances_continuum(1.0, 5),
                               [0.101321, 0.025330, 0.011258, 0.006333, 0.004053], atol=1e-6)
    assert end_to_end_msd_continuum(1.0) == pytest.approx(0.852245, abs=1e-6)
    assert tangent_correlation(0.5, 1.0) == pytest.approx(math.exp(-0.25))


def test_discrete_values_converge_to_the_continuum():
    # O(h^2): at N = 2001 the discrete chain is within 1e-6 relative of the continuum
    np.testing.assert_allclose(mode_variances_discrete(1.0, 2001, 4), mode_variances_continuum(1.0, 4), rtol=1e-5)
    assert end_to_end_msd_discrete(1.0, 2001) == pytest.approx(end_to_end_msd_continuum(1.0), rel=1e-6)
    # and at the resolutions used, the difference is small but not negligible against a 1 % SE
    rel = mode_variances_discrete(1.0, 32, 4) / mode_variances_continuum(1.0, 4) - 1
    assert np.all(np.abs(rel) < 0.03)


def test_exact_sampler_matches_the_discrete_expectations():
    from actintrack.shape import tangent_modes
    from simulation.model import DiscreteFilament

    rng = np.random.default_rng(0)
    n, samples = 32, 20000
    model = DiscreteFilament(n, C, "local")
    a = np.empty((samples, 4))
    for k in range(samples):
        q = np.concatenate([[0.0, 0.0], sample_equilibrium_angles(rng, n, 1.0)])
        a[k] = tangent_modes(model.positions(q), 4) ** 2
    se = a.std(axis=0) / math.sqrt(samples)  # independent samples
    assert np.all(np.abs(a.mean(axis=0) - mode_variances_discrete(1.0, n, 4)) < 3 * se)


def _assert_equipartition(m):
    z = m.z_scores()
    assert np.all(np.abs(z["modes"]) < 3), (m.mode_variance / m.mode_variance_exact, z["modes"])
    assert abs(z["msd"]) < 3, (m.msd, m.msd_exact)
    assert np.all(np.abs(z["correlation"]) < 3), (m.correlation, m.correlation_exact)


# At dt lambda_1 = 0.5 the step resolves no bending mode (only the mean angle: the
# mobility is that of the straight filament at the mean angle, and the Ito drift
# vanishes), so these check the sampling at large steps: the extra bending noise
# dt sqrt(kT) D^T W2 that makes the stiff modes exact. Without it they fail
# (exact_bending_noise=False: a_2..a_4 under-sampled, z = -65 to -1000); the Ito
# drift is checked at dt lambda_1 = 1e-2 below.
def test_equipartition_local_fast():
    # dt = 0.5/lambda_1 (about 6000 grid bending times), 3e4 steps: SE of a_1^2 about 2 %
    m = measure_equilibrium(32, C, "local", 1.0, 0.5 / LAMBDA_1, 30000, 2, seed=3)
    _assert_equipartition(m)


def test_equipartition_nonlocal_fast():
    m = measure_equilibrium(32, C, "nonlocal", 1.0, 0.5 / LAMBDA_1, 10000, 2, seed=4)
    _assert_equipartition(m)


def _ito_drift_check(mobility, seed):
    # dt = 1e-2/lambda_1 resolves two bending modes (dt lambda_n <= 0.1 for n <= 2), whose
    # mobility changes with the shape: with the drift the statistics pass (measured |z| <= 1.3);
    # without it a_1^2 comes out high and <R^2> low by 4-4.6 standard errors (measured, seeds
    # 3 / 4: a_1 z = 4.0 / 4.5, <R^2> z = -4.3 / -4.6 local / non-local), beyond the 3 SE of
    # the equipartition check. Both runs use the same noise.
    args = (32, C, mobility, 1.0, 1e-2 / LAMBDA_1, 60000, 5)
    _assert_equipartition(measure_equilibrium(*args, seed=seed))
    z = measure_equilibrium(*args, seed=seed, ito_drift=False).z_scores()
    assert max(abs(z["modes"][0]), abs(z["msd"])) > 3, z


def test_ito_drift_local():
    _ito_drift_check("local", 3)


@pytest.mark.slow
def test_ito_drift_nonlocal():
    _ito_drift_check("nonlocal", 4)


@pytest.mark.slow
@pytest.mark.parametrize("n_points", [32, 64])
@pytest.mark.parametrize("mobility", ["local", "nonlocal"])
@pytest.mark.parametrize("dt_lambda", [0.02, 0.2, 1.0])
def test_equipartition_sweep(n_points, mobility, dt_lambda):
    # about 3000/dt_lambda slowest relaxation times... capped at 4e4 steps. At these steps
    # the step resolves one bending mode (0.02) or none (0.2, 1): what this checks is the
    # sampling at large steps, not the Ito drift (the rows pass without it, measured at
    # N = 32, local: |z| <= 1.8; the drift is checked at 1e-2 above). Without the extra
    # bending noise the rows at 0.2 and 1 fail by far (N = 32, local: a_1 z = -4 / -19,
    # a_4 z = -616 / -1041).
    steps = min(40000, int(3000 / dt_lambda))
    every = max(1, int(round(0.25 / dt_lambda)))
    m = measure_equilibrium(n_points, C, mobility, 1.0, dt_lambda / LAMBDA_1, steps, every, seed=3)
    _assert_equipartition(m)


@pytest.mark.slow
@pytest.mark.parametrize("n_points", [32, 64])
def test_equipartition_intermediate_step(n_points):
    # the steps of flow runs at mubar/c ~ 3e3: dt = 1e-3/lambda_1, >100x the grid time. Before the
    # mobility was taken on the resolved shape, this over-sampled a_1, a_2 by 5-10 % and E by
    # 1-2 % (bench_equilibrium_bias.py keeps the comparison, resolved_rate=None)
    m = measure_equilibrium(n_points, C, "local", 1.0, 1e-3 / LAMBDA_1, 400000, 20, seed=3)
    _assert_equipartition(m)
    assert abs(m.z_scores()["energy"]) < 3, (m.energy, m.energy_exact)
