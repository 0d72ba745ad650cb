"""Theory of the transitions (actintrack.theory): buckling thresholds and the J-shape model."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import integrate

from actintrack.cli import main
from actintrack import theory

# ----------------------------------------------------------------------------- linear stability


def test_large_c_thresholds_match_becker_shelley():
    # 306.4 (C) and 1548.8 (S) in mubar/c, leading order in large c; the brief asks for 0.5 %
    # and the notes quote four digits, so also check them to their last digit
    t = theory.buckling_thresholds()
    assert t.c_mode == pytest.approx(306.4, rel=5e-3)
    assert t.s_mode == pytest.approx(1548.8, rel=5e-3)
    assert t.c_mode == pytest.approx(306.4, abs=0.05)
    assert t.s_mode == pytest.approx(1548.8, abs=0.05)


@pytest.mark.parametrize("c,c_mode,s_mode", [(10.0, 350.9, None), (15.0, 336.5, 1642.3), (20.0, 329.2, None)])
def test_finite_c_thresholds_match_notes(c, c_mode, s_mode):
    t = theory.buckling_thresholds(c)
    assert t.c_mode == pytest.approx(c_mode, rel=5e-3)
    assert t.c_mode == pytest.approx(c_mode, abs=0.05)  # the notes give one decimal
    if s_mode is not None:
        assert t.s_mode == pytest.approx(s_mode, abs=0.05)


def test_thresholds_approach_large_c_limit():
    values = [theory.c_mode_threshold(c) for c in (10.0, 100.0, 1e4)]
    assert values[0] > values[1] > values[2] > theory.c_mode_threshold()
    assert values[2] == pytest.approx(theory.c_mode_threshold(), rel=1e-3)  # O(1/c) corrections


def test_collocation_is_converged():
    # Chebyshev collocation converges spectrally: 24, 32 and 40 points agree to ~1e-7
    base = theory.buckling_thresholds(None, n_points=32)
    for n in (24, 40):
        other = theory.buckling_thresholds(None, n_points=n)
        assert other.c_mode == pytest.approx(base.c_mode, rel=1e-6)
        assert other.s_mode == pytest.approx(base.s_mode, rel=1e-6)


def test_no_flow_modes_are_free_free_beam_modes():
    # without flow the shape modes relax at -beta_n^4 (units (c+2)/tau), beta_1 = 4.7300 (even),
    # beta_2 = 7.8532 (odd): an independent check of the operator and of the free-end conditions
    rates = theory.compression_growth_rates(0.0, c=15.0)
    assert rates["even"][0] == pytest.approx(-4.730041**4, rel=1e-6)
    assert rates["odd"][0] == pytest.approx(-7.853205**4, rel=1e-6)
    assert rates["even"][1] == pytest.approx(-10.995608**4, rel=1e-6)


@pytest.mark.parametrize("c", [None, 15.0])
def test_growth_rate_changes_sign_at_threshold(c):
    t = theory.buckling_thresholds(c)
    below = theory.compression_growth_rates(0.99 * t.c_mode, c)
    above = theory.compression_growth_rates(1.01 * t.c_mode, c)
    assert below["even"][0] < 0 < above["even"][0]
    assert above["odd"][0] < 0  # the S mode is still stable there
    below = theory.compression_growth_rates(0.99 * t.s_mode, c)
    above = theory.compression_growth_rates(1.01 * t.s_mode, c)
    assert below["odd"][0] < 0 < above["odd"][0]


def test_bad_slenderness_is_refused():
    with pytest.raises(ValueError):
        theory.buckling_thresholds(1.5)


# ----------------------------------------------------------------------------- J-shape model

LENGTH_UM = 20.0
C_20UM = theory.slenderness_from_aspect(LENGTH_UM)  # 14.648 for d = 8 nm


def test_uturn_threshold_is_near_paper_value():
    # the paper reports mubar_c2/c ~ 1700; the notes expect a careful re-derivation within ~10 %.
    # The value depends on c through ln(2L/d)/c: 1808 for the paper's U-turn filament (L = 20 um,
    # c = 14.65), 1787 at L = 40 um, 1555 as c -> infinity (and 1880 for a 4 um filament, c = 11.4,
    # where U turns are not observed).
    for c in (C_20UM, 16.03):
        value = theory.uturn_threshold(c).mubar_over_c
        assert abs(value / 1700.0 - 1.0) < 0.10
    large = theory.uturn_threshold()
    assert large.mubar_over_c == pytest.approx(2.0 / large.eps_c)
    assert abs(large.mubar_over_c / 1700.0 - 1.0) < 0.10


def test_uturn_threshold_is_a_saddle_node():
    th = theory.uturn_threshold()
    eps_c = th.eps_c
    # no J shape just below the threshold (eps larger = mubar smaller), one just above
    assert theory._pick_jshape(theory.jshape_roots(eps_c * 1.002)) is None
    roots = theory.jshape_roots(eps_c * 0.99)
    picked = theory._pick_jshape(roots)
    assert picked is not None
    # near the fold the two solutions are born together: two roots close to the fold point
    near = [rp for rp in roots if abs(rp[0] - th.radius_over_l) < 0.02 and abs(rp[1] - th.phi_rad) < 0.2]
    assert len(near) == 2
    # and the Jacobian of the two conditions is singular at the fold
    jac = theory._complex_step_jacobian(lambda x: theory.jshape_residuals(x[0], x[1], eps_c),
                                        np.array([th.radius_over_l, th.phi_rad]))
    assert abs(np.linalg.det(jac)) < 1e-8 * np.abs(jac).max() ** 2


def test_jshape_solution_satisfies_equations():
    for mubar_over_c in (2500.0, 1e4, 1e5):
        sol = theory.jshape_solution(mubar_over_c * C_20UM, c=C_20UM)
        assert sol.exists
        res = theory.jshape_residuals(sol.radius_over_l, sol.phi_rad, sol.eps)
        # Newton converged to machine precision (residuals are O(R) ~ 0.1 in size)
        assert np.max(np.abs(res)) < 1e-10
        st = theory.jshape_state(sol.radius_over_l, sol.phi_rad, sol.eps)
        assert st.t1_velocity == pytest.approx(st.t1_tension, abs=1e-10)
        assert st.t_end == pytest.approx(st.t1_tension / 2, abs=1e-10)


def test_no_jshape_below_threshold():
    below = theory.jshape_solution(0.9 * theory.uturn_threshold(C_20UM).mubar, c=C_20UM)
    assert not below.exists and math.isnan(below.radius_over_l)
    above = theory.jshape_solution(1.05 * theory.uturn_threshold(C_20UM).mubar, c=C_20UM)
    assert above.exists


def test_jshape_trends_for_actin():
    mubars = np.array([1.2, 2.0, 5.0, 20.0, 80.0]) * theory.uturn_threshold(C_20UM).mubar
    sols = [theory.jshape_solution(m, length_um=LENGTH_UM) for m in mubars]
    phi = np.array([s.phi_rad for s in sols])
    radius = np.array([s.fold_radius_um(LENGTH_UM) for s in sols])
    ratio = np.array([s.v_snake_over_shear_rate_r for s in sols])
    # the paper: phi decreases with mubar, and so does the fold radius
    assert np.all(np.diff(phi) < 0) and np.all(np.diff(radius) < 0)
    # R = 0.7-1.5 um in the U-turn regime of the experiments (mubar ~ 1e5-2e6 for L = 20 um)
    sol = theory.jshape_solution(2.1e6, length_um=LENGTH_UM)  # the paper's U-turn movie
    assert 0.7 < sol.fold_radius_um(LENGTH_UM) < 1.5
    # V_snake/(shear rate R) stays between 0.15 and 0.35 over two decades of mubar
    assert np.all((ratio > 0.15) & (ratio < 0.35))


def test_physical_sign_in_printed_geometry_has_no_j_shape():
    # with c.v_rel = -f^e and the printed geometry (arm in the extensional quadrant) no solution
    # has 0 < phi < pi/2: the paper's sign describes the mirror-image J (see the derivation note)
    for eps in (1e-2, 1e-3, 1e-4):
        assert theory._pick_jshape(theory.jshape_roots(eps, force_sign=-1.0)) is None


# ----------------------------------------------------------------------------- symbolic derivation

@pytest.fixture(scope="module")
def derivation():
    return theory.derive_jshape_model()


def _numeric(expr, values, theta=None):
    """Evaluate a sympy expression at numbers; undetermined functions become fixed test functions."""
    import sympy as sp

    sym = values["__symbols__"]
    th = sym["theta"]
    concrete = {sp.Function("T"): sp.Lambda(th, sp.exp(th / 3) * sp.cos(2 * th) + th**2),
                sp.Function("v"): sp.Lambda(th, sp.sin(3 * th) - th / 5),
                sp.Function("sigma"): sp.Lambda(th, sp.cosh(th) / 7 + th**3)}
    out = expr
    if hasattr(out, "replace"):
        for f, lam in concrete.items():
            out = out.replace(f, lam)
        out = out.doit()
    # 40-digit inputs and arithmetic: an exact identity then leaves ~1e-35 of the terms' size
    subs = {sym[k]: sp.Float(v, 40) for k, v in values.items() if k != "__symbols__"}
    if theta is not None:
        subs[th] = theta if isinstance(theta, sp.Basic) else sp.Float(theta, 40)
    return complex(sp.N(out.subs(subs) if hasattr(out, "subs") else out, 40))


def _random_point(rng, derivation, theta=True):
    sym = derivation["symbols"]
    radius = rng.uniform(0.02, 0.25)
    values = {"__symbols__": sym, "R": radius, "phi": rng.uniform(-1.2, 1.2), "eps": rng.uniform(1e-5, 1e-2),
              "l": 1 - math.pi * radius, "y_c": rng.uniform(-0.3, 0.3), "s0": rng.uniform(0, 0.5),
              "T1": rng.uniform(-1, 1)}
    if theta:
        values["theta"] = rng.uniform(0, math.pi)
    return values


def test_derivation_identities_hold(derivation):
    # every identity of the derivation (geometry, balances, ODE, particular solution, total
    # derivative) must vanish at random points; 40-digit evaluation, so 1e-20 is far above round-off
    import sympy as sp

    rng = np.random.default_rng(11)
    for name, expr in derivation["checks"].items():
        for _ in range(3):
            values = _random_point(rng, derivation)
            for entry in sp.Matrix(expr):
                assert abs(_numeric(entry, values)) < 1e-20, name


def test_derived_coefficients_match_numeric_model(derivation):
    rng = np.random.default_rng(5)
    for _ in range(5):
        values = _random_point(rng, derivation, theta=False)
        radius, phi, eps = values["R"], values["phi"], values["eps"]
        st = theory.jshape_state(radius, phi, eps)
        values["y_c"] = st.y_c
        values["l"] = st.arm_length
        assert _numeric(derivation["y_c_value"], values).real == pytest.approx(st.y_c, rel=1e-12, abs=1e-14)
        for key, attr in (("C1", "c1"), ("C2", "c2"), ("alpha1", "alpha1"), ("beta1", "beta1"),
                          ("alpha2", "alpha2"), ("beta2", "beta2"), ("T1_velocity", "t1_velocity"),
                          ("T1_tension", "t1_tension")):
            assert _numeric(derivation[key], values).real == pytest.approx(getattr(st, attr), rel=1e-10, abs=1e-13), key
        t_end = _numeric(derivation["T_arc"], values, theta=math.pi).real
        assert t_end == pytest.approx(st.t_end, rel=1e-10, abs=1e-13)


def test_ode_solution_and_boundary_conditions(derivation):
    import sympy as sp

    sym = derivation["symbols"]
    th = sym["theta"]
    v = derivation["v_perp"]
    ode_residual = 2 * sp.diff(v, th, 2) - v - derivation["ode_rhs"]
    rng = np.random.default_rng(2)
    for _ in range(4):
        values = _random_point(rng, derivation, theta=False)
        for theta in rng.uniform(0, math.pi, 3):
            assert abs(_numeric(ode_residual, values, theta)) < 1e-20
        # v continuous with the arm at O, tension-free end at B
        v_arm_at_o = derivation["v_perp_arm"].subs(sym["s0"], sym["l"])
        assert abs(_numeric(v - v_arm_at_o, values, 0.0)) < 1e-20
        assert abs(_numeric(derivation["tension_arc"], values, sp.pi)) < 1e-20
        # the numeric arc profile is the same function
        prof = theory.jshape_arc_profile(np.array([0.3, 1.7]), values["R"], values["phi"], values["eps"])
        values_geo = dict(values, y_c=theory.jshape_state(values["R"], values["phi"], values["eps"]).y_c)
        for k, theta in enumerate((0.3, 1.7)):
            assert prof["v_perp"][k] == pytest.approx(_numeric(v, values_geo, theta).real, rel=1e-10, abs=1e-13)
            assert prof["tangential"][k] == pytest.approx(_numeric(derivation["T_arc"], values_geo, theta).real,
                                                          rel=1e-10, abs=1e-13)
            assert prof["tension"][k] == pytest.approx(_numeric(derivation["tension_arc"], values_geo, theta).real,
                                                       rel=1e-10, abs=1e-13)


def test_energy_integral_closed_form_matches_quadrature(derivation):
    # int r_t . f^e ds by direct quadrature of the numeric profiles (arm + arc) must equal the
    # closed form obtained by writing the arc integrand as a total derivative
    rng = np.random.default_rng(9)
    for _ in range(4):
        radius, phi, eps = rng.uniform(0.03, 0.25), rng.uniform(0.05, 1.2), rng.uniform(1e-4, 5e-3)
        st = theory.jshape_state(radius, phi, eps)
        t1 = st.t1_tension
        arm = st.arm_length

        def arm_integrand(s0):
            # c.v_rel = f^e and f^e = -sigma_s t on the arm: r_t . f^e = T1 v_par_rel (c_par = 1)
            return t1 * (t1 + ((arm - s0) * math.sin(phi) - st.y_c) * math.cos(phi))

        def arc_integrand(theta):
            p = theory.jshape_arc_profile(theta, radius, phi, eps)
            tangential, v = p["tangential"], p["v_perp"]
            return radius * (tangential * (tangential + p["v_par_f"]) + 2 * v * (v + p["v_perp_f"]))

        quadrature = integrate.quad(arm_integrand, 0, arm, epsabs=1e-14)[0] + \
            integrate.quad(arc_integrand, 0, math.pi, epsabs=1e-14)[0]
        values = {"__symbols__": derivation["symbols"], "R": radius, "phi": phi, "eps": eps, "l": arm,
                  "y_c": st.y_c, "T1": t1}
        closed = _numeric(derivation["energy_rate"], values).real
        assert closed == pytest.approx(quadrature, rel=1e-8, abs=1e-12)
        # and the closed form is (eps/R^2)(T1 - T(pi)), so the energy balance reads T(pi) = T1/2
        assert closed == pytest.approx(eps / radius**2 * (t1 - st.t_end), rel=1e-10, abs=1e-13)


# ----------------------------------------------------------------------------- command line

def test_cli_theory_json(capsys):
    assert main(["theory", "--length-um", "20", "--mu-bar", "2.1e6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("c_mode_threshold_mubar_over_c", "s_mode_threshold_mubar_over_c", "uturn_threshold_mubar_over_c",
                "c_mode_threshold_mubar_over_c_large_c", "s_mode_threshold_mubar_over_c_large_c",
                "fold_radius_um", "phi_rad", "v_snake_over_shear_rate_r"):
        assert key in out
    assert out["c"] == pytest.approx(C_20UM)
    assert out["c_mode_threshold_mubar_over_c"] == pytest.approx(theory.c_mode_threshold(C_20UM))
    assert out["c_mode_threshold_mubar_over_c_large_c"] == pytest.approx(306.4, abs=0.05)
    sol = theory.jshape_solution(2.1e6, length_um=20.0)
    assert out["fold_radius_um"] == pytest.approx(sol.fold_radius_um(20.0))
    assert out["phi_rad"] == pytest.approx(sol.phi_rad)


def test_cli_theory_without_c_gives_large_c(capsys):
    assert main(["theory", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["c"] is None
    assert out["c_mode_threshold_mubar_over_c"] == out["c_mode_threshold_mubar_over_c_large_c"]
    assert "fold_radius_um" not in out


@pytest.mark.parametrize("argv", [["--c", "1"], ["--mu-bar", "1e5"], ["--length-um", "-3"],
                                  ["--mu-bar-over-c", "3000"]])
def test_cli_theory_bad_input(capsys, argv):
    assert main(["theory", *argv]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
