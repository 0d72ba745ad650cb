"""The C mode's linear response through a flip (actintrack.theory.flip_mode_gain) against known truth."""

import math

import numpy as np
import pytest
import scipy.integrate

from actintrack.theory import c_mode_galerkin, compression_growth_rates, flip_mode_gain

SWEEP_C = 13.261797660592693  # L = 10 um, d = 8 nm: the sweeps' slenderness


def test_galerkin_basis_is_the_free_free_beam():
    # even free-free beam wavenumbers (tan(b/2) + tanh(b/2) = 0), textbook values
    g = c_mode_galerkin(SWEEP_C, 3)
    assert g.betas == pytest.approx([4.730041, 10.995608, 17.278760], abs=2e-6)


@pytest.mark.parametrize("c", [SWEEP_C, None])
@pytest.mark.parametrize("eta", [100.0, 600.0, 1000.0])
def test_galerkin_rates_match_the_collocation_stability_problem(c, eta):
    # Two independent discretisations of the same operator A0 + eta A1: the beam-mode Galerkin
    # (4 modes, trapezoid quadrature) and the Chebyshev collocation of the threshold computation.
    # 1e-4 relative: the Galerkin truncation and quadrature error measured at 4 modes is ~1e-6.
    g = c_mode_galerkin(c, 4)
    rates = np.sort(np.linalg.eigvals(-np.diag(g.betas**4) + eta * g.coupling).real)[::-1][:2]
    assert rates == pytest.approx(compression_growth_rates(eta, c, 2)["even"], rel=1e-4, abs=1e-2)


def _one_mode_gain_by_quadrature(mubar_over_c, c, start, angles):
    """Closed form of the scalar Lyapunov equation dv/dt = 2 k(t) v + 2 along the rotation.

    With d theta/dt = -r sin^2 theta and k = -beta^4 - (mubar/c) sin(2 theta) M:
    K(theta) = int k dt = (-beta^4 cot(theta) + 2 (mubar/c) M ln|sin theta|) / r + const, and
    v = exp(2K) [v0 exp(-2K0) + int 2 exp(-2K) dt], the integral done by adaptive quadrature.
    """
    g = c_mode_galerkin(c, 1)
    beta4, m = g.betas[0] ** 4, g.coupling[0, 0]
    r = mubar_over_c * c / (c + 2.0)

    def big_k(theta):
        return (-beta4 / math.tan(theta) + 2.0 * mubar_over_c * m * math.log(abs(math.sin(theta)))) / r

    v0 = 1.0 / beta4
    out = []
    for theta in angles:
        # dt = d theta / (-r sin^2 theta); integrate 2 exp(2 (K(theta) - K(x))) dt from start to theta
        integral, _ = scipy.integrate.quad(
            lambda x: 2.0 * math.exp(2.0 * (big_k(theta) - big_k(x))) / (r * math.sin(x) ** 2), theta, start,
            limit=400, epsabs=0.0, epsrel=1e-11)
        v = v0 * math.exp(2.0 * (big_k(theta) - big_k(start))) + integral
        out.append(math.sqrt(v / v0))
    return np.array(out)


@pytest.mark.parametrize("mubar_over_c", [100.0, 600.0])
def test_lyapunov_integration_matches_the_closed_form_for_one_mode(mubar_over_c):
    start = -math.radians(2.0)
    f = flip_mode_gain(mubar_over_c, SWEEP_C, n_modes=1, start_rad=start, n_angles=9)
    truth = _one_mode_gain_by_quadrature(mubar_over_c, SWEEP_C, start, f.angle_rad[1:])
    # the ODE runs at rtol 1e-8; 1e-6 leaves room for the quadrature's own error
    assert f.gain[1:] == pytest.approx(truth, rel=1e-6)
    assert f.gain[0] == pytest.approx(1.0, abs=1e-12)


def test_no_flow_keeps_equilibrium():
    # without compression the modes stay at equipartition whatever the rotation
    f = flip_mode_gain(1e-3, SWEEP_C)
    assert np.max(np.abs(f.gain - 1.0)) < 1e-3


def test_gain_is_of_order_one_below_and_large_above_the_threshold():
    # The sweep's flows: at mubar/c = 100 (0.3 of the threshold 340 at this c) thermal bending is
    # barely amplified; at 600 (1.8 times it) by a finite factor of order 10, not without bound.
    low, high = flip_mode_gain(100.0, SWEEP_C), flip_mode_gain(600.0, SWEEP_C)
    assert 1.0 < low.peak < 1.3
    assert 5.0 < high.peak < 15.0
    peak_angle = high.angle_rad[np.argmax(high.gain)]
    assert -math.pi / 2 < peak_angle < -math.pi / 4  # the buckle peaks late in the compressional quadrant


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="mubar_over_c"):
        flip_mode_gain(0.0, SWEEP_C)
    with pytest.raises(ValueError, match="angles"):
        flip_mode_gain(100.0, SWEEP_C, start_rad=0.1)
    with pytest.raises(ValueError, match="n_modes"):
        c_mode_galerkin(SWEEP_C, 0)
