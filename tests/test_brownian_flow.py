"""The Brownian scheme in flow converges to the deterministic one in the small-noise limit.

At ``lp/L = 1e9`` (thermal energy 1e-9 B/L: noise far below anything the
flow does) the Brownian step must follow the deterministic SBDF2 run at
the same step, at every regime of the phase chart, through buckling and
folding. Before the mobility was taken on the deterministic shape, the
resolved-shape mobility smoothed the flow force and drag of the folds
(these runs, ``mobility_shape="resolved"``: shape difference 0.027-0.029 L at
mubar/c = 1e4-1e5 and 0.096 L at 1e6, min L_ee 0.014 L short at 1e6,
non-local); and with the deterministic shape but the flow force at the
start of the step (first order), the weak C buckle at 1e3 had max E 1.3 %
low (shape difference 0.006 L); both fail this test.

Runs: N = 32, c = 15, from -5 degrees with a 0.05 rad perturbation of the
tangent angle (cosine modes 1-4), 15 strain units (the compressional
quadrant is crossed by strain ~11: a C buckle at 1e3 (min L_ee/L 0.97), a
fold at 1e4 and above (min L_ee/L 0.1-0.28); at 1e2, below the buckling
threshold, the filament tumbles and the perturbation decays), at the
automatic Brownian step ``0.005 / mubar``.
Targets (issue 14): shape difference (each centreline less its centre of
mass) at most 0.02 L, max E within 1 %, min L_ee within 0.01 L. Measured
with the scheme of this file: shape difference <= 0.0027 L, max E within
0.6 % (at 1e3, the weakest buckle; <= 0.06 % elsewhere), min L_ee within
0.0002 L.
"""

import pytest

from simulation import SimulationParams
from simulation.checks import brownian_vs_deterministic

C = 15.0


def _comparison(mu_over_c, mobility, **integrator_options):
    mubar = mu_over_c * C
    p = SimulationParams(mubar=mubar, c=C, n_points=32, mobility=mobility, duration=15.0, output_interval=0.05,
                         initial_angle_deg=-5.0, perturbation=0.05, seed=1, dt=0.005 / mubar)
    return brownian_vs_deterministic(p, lp_over_l=1e9, **integrator_options)


def _meets_targets(r):
    eb, ed = r["max_energy"]
    lb, ld = r["min_end_to_end"]
    return r["shape_difference"] <= 0.02 and abs(eb / ed - 1.0) <= 0.01 and abs(lb - ld) <= 0.01


@pytest.mark.parametrize("mobility", ["local", "nonlocal"])
@pytest.mark.parametrize("mu_over_c", [1e2, 1e3, 1e4, 1e5, 1e6])
def test_brownian_scheme_follows_sbdf2_at_small_noise(mu_over_c, mobility):
    r = _comparison(mu_over_c, mobility)
    assert _meets_targets(r), r


def test_the_comparison_sees_the_resolved_shape_smoothing():
    # the scheme before (mobility and flow force of the resolved modes only) misses the
    # targets where the fold lives in unresolved modes (at 1e6, 21 of 31 modes resolved)
    r = _comparison(1e6, "local", mobility_shape="resolved")
    assert not _meets_targets(r), r
    assert r["shape_difference"] > 0.05
