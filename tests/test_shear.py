"""Channel flow, local shear rate, elasto-viscous number and their uncertainties (actintrack.shear)."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from actintrack import shear
from actintrack.cli import main
from actintrack.errors import ActintrackError

PAPER = shear.ChannelGeometry(flow_rate_nl_s=5.0)  # W = 150, H = 500, z = 150 um


def gauss_cross_section_flow(width, height, flow, n=32):
    """Flow rate (nL/s) by Gauss-Legendre quadrature of u over the cross-section.

    z is split into three panels (the two wall layers of thickness min(W, H/3) and the core)
    so that the nodes resolve the boundary layers; the integrand is smooth inside each panel.
    """
    xg, wg = np.polynomial.legendre.leggauss(n)
    y = width / 2 * (xg + 1)
    wy = width / 2 * wg
    layer = min(width, height / 3)
    edges = [0.0, layer, height - layer, height]
    z = np.concatenate([(a + b) / 2 + (b - a) / 2 * xg for a, b in zip(edges[:-1], edges[1:])])
    wz = np.concatenate([(b - a) / 2 * wg for a, b in zip(edges[:-1], edges[1:])])
    u = shear.duct_velocity(y[None, :], z[:, None], width, height, flow)
    return float(wz @ u @ wy) / shear.UM3_PER_NL


@pytest.mark.parametrize("width,height", [(150.0, 500.0), (100.0, 100.0), (400.0, 50.0)])
def test_flow_rate_integral_equals_q(width, height):
    # the series is truncated at 1e-6 of the velocity scale and 32-node Gauss panels integrate the
    # smooth profile to ~1e-11 (checked with 48 and 64 nodes), so the integral must match Q to 1e-6
    q = 5.0
    assert gauss_cross_section_flow(width, height, q) == pytest.approx(q, rel=1e-6)


def test_square_duct_peak_to_mean_ratio():
    # classic result for a square duct: u_max / u_mean = 2.0962 (Shah & London; White, Table 3-2)
    w = 100.0
    q = 3.0
    u_mean = q * shear.UM3_PER_NL / (w * w)
    ratio = shear.duct_velocity(w / 2, w / 2, w, w, q) / u_mean
    assert ratio == pytest.approx(2.0962, abs=2e-4)  # the tabulated value has 5 digits


def test_plane_poiseuille_limit():
    # H >> W: away from the top and bottom walls u -> 6 U_mean y (W - y)/W^2. The slow flow near
    # the end walls removes a share k W/H of the flux, k = 192/pi^5 (1 - 2^-5) zeta(5) = 0.63024,
    # so in the mid-plane u/u_plane = 1/(1 - k W/H) (tanh(n pi H/2W) = 1 to 1e-200 here).
    w, q = 150.0, 5.0
    y = np.linspace(5.0, 145.0, 15)
    k = 192 / np.pi**5 * (1 - 2**-5) * 1.0369277551433699
    for aspect in (100.0, 1000.0):
        h = aspect * w
        u_mean = q * shear.UM3_PER_NL / (w * h)
        plane = 6 * u_mean * y * (w - y) / w**2
        u = shear.duct_velocity(y, h / 2, w, h, q)
        excess = (u / plane - 1.0) * aspect
        # mid-plane corrections are e^(-pi H/2W) small; round-off in u/plane - 1 is ~1e-13 / 6e-3
        assert np.allclose(excess, k / (1 - k / aspect), rtol=1e-6)
    # far from the end walls the profile is plane Poiseuille to the truncation tolerance
    h = 1e4 * w
    u_mean = q * shear.UM3_PER_NL / (w * h)
    plane = 6 * u_mean * y * (w - y) / w**2
    assert np.allclose(shear.duct_velocity(y, 0.3 * h, w, h, q), plane, rtol=1e-4)  # 0.63 W/H = 6.3e-5


def test_symmetry_and_no_slip():
    w, h, q = PAPER.width_um, PAPER.height_um, PAPER.flow_rate_nl_s
    y = np.linspace(0, w, 31)
    z = np.array([0.3, 20.0, 150.0, 250.0])
    u = shear.duct_velocity(y[None, :], z[:, None], w, h, q)
    g = shear.duct_shear_rate(y[None, :], z[:, None], w, h, q)
    # the series is exactly symmetric; round-off only
    assert np.allclose(u, u[:, ::-1], rtol=1e-12, atol=1e-9)
    assert np.allclose(g, -g[:, ::-1], rtol=1e-12, atol=1e-9)
    u_z = shear.duct_velocity(y[None, :], (h - z)[:, None], w, h, q)
    assert np.allclose(u, u_z, rtol=1e-10, atol=1e-9)
    scale = PAPER.max_velocity()
    # no slip: side walls exactly (sin(0) = sin(n pi) = 0), top/bottom walls to the 1e-6 truncation
    assert np.all(np.abs(u[:, 0]) < 1e-9 * scale) and np.all(np.abs(u[:, -1]) < 1e-9 * scale)
    for zw in (0.0, h):
        assert np.all(np.abs(shear.duct_velocity(y, zw, w, h, q)) <= 1e-6 * scale)
    # and approaching a bottom wall the velocity goes to zero continuously
    assert np.all(np.abs(shear.duct_velocity(y, 1e-4, w, h, q)) < 1e-5 * scale)


def test_shear_rate_is_derivative_of_velocity(monkeypatch):
    w, h, q = 150.0, 500.0, 5.0
    y = np.array([3.0, 20.0, 50.0, 74.0, 110.0])
    shear_scale = shear.pressure_gradient_over_viscosity(w, h, q) * w / 2  # plane-Poiseuille wall shear
    analytic = {z: shear.duct_shear_rate(y, z, w, h, q) for z in (10.0, 150.0)}
    # differentiate a velocity series converged far beyond the default: the derivative of a series
    # truncated at 1e-6 of u carries a larger error than the du/dy series itself
    monkeypatch.setattr(shear, "DUCT_RTOL", 1e-12)
    step = 1e-3
    for z, expected in analytic.items():
        numeric = (shear.duct_velocity(y + step, z, w, h, q) - shear.duct_velocity(y - step, z, w, h, q)) / (2 * step)
        # the du/dy series is truncated at 1e-6 of the shear scale; the central difference adds
        # (third derivative) * step^2 / 6 ~ 1e-9 /s and round-off ~1e-14 * 120 um/s / 1e-3 um ~ 1e-9 /s
        assert np.allclose(expected, numeric, rtol=0, atol=1e-6 * shear_scale)


def test_paper_channel_values_are_plausible():
    # filaments move at 20-150 um/s with shear rates 0.5-10 1/s in the paper (Q = 5-7.5 nL/s)
    assert 100.0 < PAPER.max_velocity() < 150.0
    assert PAPER.shear_rate(75.0) == pytest.approx(0.0, abs=1e-9)
    assert 0.5 < PAPER.shear_rate(30.0) < 10.0


def test_inversion_round_trip_both_sides():
    w, h, q, z = 150.0, 500.0, 5.0, 150.0
    y_true = np.array([0.5, 7.0, 30.0, 60.0, 74.9])
    v = shear.duct_velocity(y_true, z, w, h, q)
    lower, upper = shear.y_from_velocity(v, z, w, h, q, side="both")
    # bisection to 7e-11 W plus Newton polish: far below 1e-7 um
    assert np.allclose(lower, y_true, atol=1e-7)
    assert np.allclose(upper, w - y_true, atol=1e-7)
    assert shear.y_from_velocity(float(v[2]), z, w, h, q) == pytest.approx(30.0, abs=1e-7)
    assert shear.y_from_velocity(float(v[2]), z, w, h, q, side="upper") == pytest.approx(120.0, abs=1e-7)
    assert shear.y_from_velocity(PAPER.max_velocity(), z, w, h, q) == pytest.approx(75.0, abs=1e-3)


def test_inversion_refuses_impossible_speeds():
    with pytest.raises(ActintrackError, match="exceeds the maximum"):
        shear.y_from_velocity(PAPER.max_velocity() * 1.01, 150.0, 150.0, 500.0, 5.0)
    with pytest.raises(ActintrackError, match="negative"):
        shear.y_from_velocity(-1.0, 150.0, 150.0, 500.0, 5.0)
    with pytest.raises(ActintrackError, match="side"):
        shear.y_from_velocity(10.0, 150.0, 150.0, 500.0, 5.0, side="left")


def test_bad_geometry_is_refused():
    with pytest.raises(ActintrackError, match="width_um"):
        shear.ChannelGeometry(width_um=0.0, flow_rate_nl_s=5.0)
    with pytest.raises(ActintrackError, match="z_um"):
        shear.ChannelGeometry(z_um=600.0, flow_rate_nl_s=5.0)
    with pytest.raises(ActintrackError, match="y_um"):
        shear.duct_velocity(151.0, 150.0, 150.0, 500.0, 5.0)
    with pytest.raises(ActintrackError, match="flow_rate"):
        shear.duct_velocity(10.0, 150.0, 150.0, 500.0, -5.0)


# ----------------------------------------------------------------------------- stage and tracks

def _stage_table(times, x, y):
    return pd.DataFrame({"time_s": times, "stage_x_um": x, "stage_y_um": y})


def test_channel_y_from_stage_relation_and_interpolation():
    stage = _stage_table([0.0, 1.0, 2.0], [0.0, 50.0, 100.0], [10.0, 12.0, 16.0])
    t = np.array([0.0, 0.5, 1.5, 2.5])
    image_y = np.array([1.0, 2.0, -1.0, 0.0])
    y = shear.channel_y_from_stage(t, image_y, stage, stage_y_offset_um=20.0)
    # channel y = offset + stage_y(t) + image_y; stage_y linear between records; NaN after the record
    assert np.allclose(y[:3], [20 + 10 + 1, 20 + 11 + 2, 20 + 14 - 1])
    assert np.isnan(y[3])
    y_flipped = shear.channel_y_from_stage(t, image_y, stage, stage_y_offset_um=20.0, image_y_sign=-1)
    assert np.allclose(y_flipped[:3], [20 + 10 - 1, 20 + 11 - 2, 20 + 14 + 1])


def test_read_stage_csv_validates(tmp_path):
    good = tmp_path / "stage.csv"
    _stage_table([1.0, 0.0], [5.0, 0.0], [0.0, 0.0]).to_csv(good, index=False)
    table = shear.read_stage_csv(good)
    assert list(table["time_s"]) == [0.0, 1.0]  # sorted by time
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"time_s": [0.0, 1.0], "stage_x_um": [0.0, 1.0]}).to_csv(bad, index=False)
    with pytest.raises(ActintrackError, match="stage_y_um"):
        shear.read_stage_csv(bad)
    with pytest.raises(ActintrackError, match="no such"):
        shear.read_stage_csv(tmp_path / "missing.csv")


def _tracked_filament(y0, geometry, n=40, dt=0.1):
    """A filament advected at the local flow speed, followed by the stage (image position jitters)."""
    rng = np.random.default_rng(3)
    t = np.arange(n) * dt
    speed = float(geometry.velocity(y0))
    stage_x = speed * t - 0.3 * np.sin(t)          # the stage lags a little behind ...
    image_x = 0.3 * np.sin(t) + rng.normal(0, 1e-3, n)  # ... and the image shows the difference
    frames = pd.DataFrame({"frame": np.arange(n), "time_s": t, "filament": 0,
                           "com_x_um": image_x, "com_y_um": np.full(n, 1.5)})
    stage = _stage_table(t, stage_x, np.full(n, y0 - 1.5 - 10.0))
    return frames, stage


def test_shear_rate_along_track_from_stage_and_from_velocity():
    y0 = 33.0
    frames, stage = _tracked_filament(y0, PAPER)
    from_stage = shear.shear_rate_along_track(frames, PAPER, stage=stage, stage_y_offset_um=10.0)
    assert np.allclose(from_stage["channel_y_um"], y0)
    assert np.allclose(from_stage["shear_rate_s"], PAPER.shear_rate(y0))
    from_speed = shear.shear_rate_along_track(frames, PAPER, stage=stage, y_from_velocity_side="lower")
    # the median of central-difference speeds of a sinusoidal lag is the advection speed to
    # ~1e-3 um/s; du/dy ~ 2/s turns that into < 1e-3 um in y
    assert np.allclose(from_speed["channel_y_um"], y0, atol=2e-3)
    with pytest.raises(ActintrackError, match="offset"):
        shear.shear_rate_along_track(frames, PAPER, stage=stage)


# ----------------------------------------------------------------------------- mubar and c

def test_bending_rigidity_units():
    b = shear.bending_rigidity(17.0, 20.0)
    assert b == pytest.approx(1.380649e-23 * 293.15 * 17e-6, rel=1e-12)
    assert b * shear.PN_UM2_PER_N_M2 == pytest.approx(0.0688053, rel=1e-5)  # pN um^2


def test_mubar_and_c_by_hand():
    # L = 10 um, shear 2/s, mu = 5.6 mPa s, lp = 17 um at 20 C, d = 8 nm
    b = 1.380649e-23 * (20 + 273.15) * 17e-6
    mubar = 8 * math.pi * 5.6e-3 * 2.0 * (10e-6) ** 4 / b
    c = -math.log((8e-3 / 10.0) ** 2 * math.e)
    got = shear.elasto_viscous_number(10.0, 2.0)
    assert got.mubar == pytest.approx(mubar, rel=1e-12)
    assert got.mubar == pytest.approx(40910.6, rel=1e-5)
    assert got.c == pytest.approx(c, rel=1e-12)
    assert got.c == pytest.approx(2 * math.log(1250) - 1, rel=1e-12)
    assert got.mubar_over_c == pytest.approx(mubar / c, rel=1e-12)
    assert shear.slenderness_c(10.0) == pytest.approx(c)
    # the sign of the shear rate does not change mubar
    assert shear.elasto_viscous_number(10.0, -2.0).mubar == pytest.approx(mubar)


def test_uncertainty_matches_finite_differences():
    length, rate, s_l, s_g = 12.0, 1.7, 0.5, 0.1
    got = shear.elasto_viscous_number(length, rate, sigma_length_um=s_l, sigma_shear_rate_s=s_g)

    def ratio(length_um, rate_s):
        n = shear.elasto_viscous_number(length_um, rate_s)
        return np.array([n.mubar, n.c, n.mubar_over_c])

    h = 1e-6
    d_l = (ratio(length + h, rate) - ratio(length - h, rate)) / (2 * h)
    d_g = (ratio(length, rate + h) - ratio(length, rate - h)) / (2 * h)
    expected = np.hypot(d_l * s_l, d_g * s_g)
    # first-order propagation is linear in the derivatives; the central differences are accurate to ~1e-9
    assert np.allclose([got.mubar_err, got.c_err, got.mubar_over_c_err], expected, rtol=1e-6)


def test_uncertainty_matches_monte_carlo():
    rng = np.random.default_rng(7)
    length, rate, s_l, s_g = 15.0, 2.0, 0.05, 0.02  # small errors: the linearisation is good to ~1e-3
    n = 200_000
    sample = shear.elasto_viscous_number(rng.normal(length, s_l, n), rng.normal(rate, s_g, n))
    got = shear.elasto_viscous_number(length, rate, sigma_length_um=s_l, sigma_shear_rate_s=s_g)
    # the standard error of a sample std is std / sqrt(2 n) = 0.16 %; allow 1 % (nonlinear terms ~0.1 %)
    assert np.std(sample.mubar) == pytest.approx(got.mubar_err, rel=0.01)
    assert np.std(sample.mubar_over_c) == pytest.approx(got.mubar_over_c_err, rel=0.01)
    assert np.std(sample.c) == pytest.approx(got.c_err, rel=0.01)


def test_add_flow_columns_constant_and_varying_rate():
    t = np.linspace(0.0, 5.0, 11)
    frames = pd.DataFrame({"frame": np.arange(11), "time_s": t, "strain": np.nan, "filament": 0,
                           "status": ["ok"] * 10 + ["touches_border"], "length_um": [10.0] * 10 + [3.0]})
    out = shear.add_flow_columns(frames, 2.0)
    assert np.allclose(out["strain"], 2.0 * t)
    assert np.allclose(out["strain_err"], 0.1 * t)
    # the length is the median over status 'ok' rows, so the bad frame's 3 um is ignored
    assert np.allclose(out["mubar"], shear.elasto_viscous_number(10.0, 2.0).mubar)
    for column in shear.FLOW_COLUMNS:
        assert column in out.columns
    # a rate rising linearly in time: the trapezoid integral is exact, strain = a t + b t^2 / 2
    rate = 1.0 + 0.4 * t
    out = shear.add_flow_columns(frames, rate, length_um=10.0)
    assert np.allclose(out["strain"], t + 0.2 * t**2)
    assert np.allclose(out["mubar"], shear.elasto_viscous_number(10.0, rate).mubar)
    with pytest.raises(ActintrackError, match="shear_rate_s"):
        shear.add_flow_columns(frames, np.ones(3))


def test_add_flow_columns_per_filament():
    frames = pd.DataFrame({"frame": [0, 0, 1, 1], "time_s": [0.0, 0.0, 1.0, 1.0], "filament": [0, 1, 0, 1],
                           "status": "ok", "length_um": [10.0, 20.0, 10.0, 20.0]})
    out = shear.add_flow_columns(frames, 1.0)
    ratio = out.loc[out.filament == 1, "mubar"].to_numpy() / out.loc[out.filament == 0, "mubar"].to_numpy()
    assert np.allclose(ratio, 16.0)  # mubar ~ L^4


# ----------------------------------------------------------------------------- command line

def test_cli_shear_json(capsys):
    rc = main(["shear", "--width-um", "150", "--height-um", "500", "--z-um", "150", "--flow-rate-nl-s", "5",
               "--y-um", "20", "--json", "--length-um", "20"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["velocity_um_s"] == pytest.approx(float(PAPER.velocity(20.0)), rel=1e-12)
    assert out["shear_rate_s"] == pytest.approx(float(PAPER.shear_rate(20.0)), rel=1e-12)
    assert out["y_um"] == 20.0 and out["flow_rate_nl_s"] == 5.0
    n = shear.elasto_viscous_number(20.0, out["shear_rate_s"])
    assert out["mubar"] == pytest.approx(n.mubar) and out["mubar_over_c"] == pytest.approx(n.mubar_over_c)


def test_cli_shear_from_velocity(capsys):
    v = float(PAPER.velocity(40.0))
    assert main(["shear", "--flow-rate-nl-s", "5", "--velocity-um-s", str(v), "--side", "upper", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["y_um"] == pytest.approx(110.0, abs=1e-6)


def test_cli_shear_side_is_the_flow_options_y_from_velocity(capsys):
    # One declaration of the side: the flow options' --y-from-velocity; --side is its deprecated spelling.
    v = float(PAPER.velocity(40.0))
    assert main(["shear", "--flow-rate-nl-s", "5", "--velocity-um-s", str(v), "--y-from-velocity", "upper",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["y_um"] == pytest.approx(110.0, abs=1e-6)  # 150 - 40
    assert main(["shear", "--flow-rate-nl-s", "5", "--velocity-um-s", str(v), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["y_um"] == pytest.approx(40.0, abs=1e-6)  # lower by default
    assert main(["shear", "--flow-rate-nl-s", "5", "--velocity-um-s", str(v), "--side", "upper", "--json"]) == 0
    assert "--side is deprecated" in capsys.readouterr().err
    assert main(["shear", "--flow-rate-nl-s", "5", "--velocity-um-s", str(v), "--side", "upper",
                 "--y-from-velocity", "lower"]) == 2
    assert "give the side once" in capsys.readouterr().err
    assert main(["shear", "--flow-rate-nl-s", "5", "--y-um", "40", "--y-from-velocity", "upper"]) == 2
    assert "--velocity-um-s" in capsys.readouterr().err


@pytest.mark.parametrize("argv,needle", [
    (["--flow-rate-nl-s", "5", "--y-um", "151"], "--y-um"),
    (["--flow-rate-nl-s", "5", "--y-um", "-1"], "--y-um"),
    (["--flow-rate-nl-s", "5", "--y-um", "10", "--width-um", "0"], "--width-um"),
    (["--flow-rate-nl-s", "-5", "--y-um", "10"], "--flow-rate-nl-s"),
    (["--flow-rate-nl-s", "5", "--y-um", "10", "--height-um", "-2"], "--height-um"),
    (["--flow-rate-nl-s", "5", "--velocity-um-s", "1000"], "--velocity-um-s"),
    (["--flow-rate-nl-s", "5", "--y-um", "10", "--length-um", "0"], "--length-um"),
])
def test_cli_shear_bad_input(capsys, argv, needle):
    assert main(["shear", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_old_dict_verb_as_dict_still_works_and_warns():
    # One verb for "to a plain dict": to_dict (docs/vocabulary.md); as_dict stays as a deprecated alias.
    from actintrack.shear import elasto_viscous_number

    numbers = elasto_viscous_number(10.0, 2.0)
    with pytest.warns(DeprecationWarning, match="to_dict"):
        old = numbers.as_dict()
    assert old == numbers.to_dict() and old["mubar"] == numbers.mubar
