"""Observables at the optical resolution (actintrack.resolution) against known truth and against `process`."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from actintrack import resolution, shape
from actintrack.errors import ActintrackError


def _from_theta(theta_fn, length, n=2001):
    s = np.linspace(0.0, length, n)
    mid = 0.5 * (s[1:] + s[:-1])
    h = length / (n - 1)
    th = theta_fn(mid)
    return np.vstack([[0.0, 0.0], np.cumsum(h * np.column_stack([np.cos(th), np.sin(th)]), axis=0)])


def test_low_pass_removes_fine_bending_by_the_gaussian_transfer_function():
    # theta = a sin(k s): a Gaussian low-pass of width w multiplies the
    # amplitude by exp(-(k w)^2 / 2), so E by exp(-(k w)^2) (away from the
    # ends; over 20 wavelengths the ends' share is a few %, hence 5 %).
    res = resolution.DEFAULT_RESOLUTION
    w = res.smoothing_um
    length = 10.0
    for wavelength in (0.8, 1.5, 3.0):
        k = 2 * math.pi / wavelength
        r = _from_theta(lambda s: 0.05 * np.sin(k * s), length)
        ratio = shape.bending_energy(resolution.resolved_centerline(r, res)) / shape.bending_energy(r)
        assert ratio == pytest.approx(math.exp(-(k * w) ** 2), rel=0.05), wavelength


def test_low_pass_keeps_length_centre_and_resolved_bending():
    # A circular arc (constant curvature) is only changed within a few widths
    # of its ends: E of a 10 um arc turning 2 rad (E = Theta^2 / 2 = 2) drops
    # by about 2 w / L (the curvature falls to half at each end over ~w).
    res = resolution.DEFAULT_RESOLUTION
    r = _from_theta(lambda s: 0.2 * s, 10.0, n=65)
    q = resolution.resolved_centerline(r, res)
    assert shape.contour_length(q) == pytest.approx(10.0, rel=1e-12)
    np.testing.assert_allclose(shape.center_of_mass(q), shape.center_of_mass(r), atol=1e-12)
    energy = shape.bending_energy(q)
    assert 2.0 * (1 - 4 * res.smoothing_um / 10.0) < energy < 2.0
    # a straight rod stays straight
    rod = np.column_stack([np.linspace(0, 8, 30), np.zeros(30)])
    assert shape.bending_energy(resolution.resolved_centerline(rod, res)) < 1e-20


def test_bad_resolution_is_refused():
    with pytest.raises(ActintrackError, match="psf_sigma_px"):
        resolution.OpticalResolution(psf_sigma_px=0.0)
    with pytest.raises(ActintrackError, match="lp/L"):
        resolution.thermal_levels(-1.0, 10.0)


def test_thermal_levels_follow_equipartition_at_the_resolution():
    # E of thermal shapes is (L / lp) / 2 per mode: with the same seed the
    # draws at lp/L = 4 are those at 1 with every angle increment halved, and
    # the low-pass is linear in the angles, so E scales by exactly 1/4 (5 %
    # allows for the tiny nonlinearity of rebuilding the curve). The resolved
    # level is far below the raw chain's (N - 2) (L/lp) / 2 = 31 (a fifth).
    one = resolution.thermal_levels(1.0, 10.0, n_samples=400)
    four = resolution.thermal_levels(4.0, 10.0, n_samples=400)
    assert one["energy_median"] == pytest.approx(4 * four["energy_median"], rel=0.05)
    assert one["energy_median"] < 0.2 * (64 - 2) / 2
    assert one["max_energy_per_turn"] > one["energy_p95"] > one["energy_median"]
    assert one["min_omega_per_turn"] < one["omega_p05"] < one["omega_median"] < four["omega_median"]


def _traced_vs_table(mubar_over_c, lp_over_l, strain, seed, tmp_path):
    simulation = pytest.importorskip("simulation")
    from actintrack import process, render

    c = 13.26
    params = simulation.SimulationParams(mubar=mubar_over_c * c, lp_over_l=lp_over_l, c=c, n_points=64,
                                         duration=strain, output_interval=0.25, seed=seed,
                                         initial_equilibrium=True, length_um=10.0)
    traj = simulation.simulate(params)
    table = traj.frames_table(resolution=resolution.DEFAULT_RESOLUTION)
    shapes = [r - shape.center_of_mass(r) for r in traj.centerlines_um()]
    rp = render.RenderParams(shape=(128, 128), photons_per_um=1.0)  # 0.103 um/px, PSF sigma 1.3 px
    rp = dataclasses.replace(rp, photons_per_um=render.photons_per_um_for_snr(10.0, rp, shapes[:1]))
    movie = tmp_path / f"m{mubar_over_c:g}_{lp_over_l:g}.tif"
    render.render_movie(shapes, rp, movie, time_s=traj.strain, seed=seed, shear_rate_s=1.0,
                        origin_um=render.origin_for_center(rp, (0.0, 0.0)))
    res = process.process_movie(movie, out=tmp_path / movie.stem, quiet=True, overlay=False)
    traced = res.frames[(res.frames["filament"] == 0) & (res.frames["status"] == "ok")]
    both = traced.merge(table, on="frame", suffixes=("", "_sim"))
    assert len(both) >= 0.9 * len(table), "process lost more than 10 % of the frames"
    d_energy = np.median(np.abs(both["energy"] - both["energy_sim"]))
    d_omega = np.median(np.abs(both["omega"] - both["omega_sim"]))
    d_energy_raw = np.median(np.abs(both["energy"] - both["energy_raw"]))
    return d_energy, float(np.median(both["energy"])), d_omega, d_energy_raw


def _check_agreement(mubar_over_c, lp_over_l, strain, tmp_path):
    # The target: median |dE| < 15 % + 0.5 (B/L), median |d omega| < 0.02.
    # Seeds differ from those of the calibration (resolution's docstring).
    d_e, median_e, d_o, d_raw = _traced_vs_table(mubar_over_c, lp_over_l, strain, 11, tmp_path)
    print(f"mubar/c {mubar_over_c:g} lp/L {lp_over_l:g}: median |dE| {d_e:.3f} (bound {0.15 * median_e + 0.5:.3f}, "
          f"raw {d_raw:.2f}), median |d omega| {d_o:.4f}")
    assert d_e < 0.15 * median_e + 0.5, (d_e, median_e)
    assert d_o < 0.02
    # ... and the raw chain's E is not on the movie's scale (the reason for it all)
    assert d_raw > 0.15 * median_e + 0.5


@pytest.mark.parametrize("mubar_over_c,lp_over_l", [(30.0, 1.0), (1e4, 4.0)])
def test_traced_movie_and_simulation_tables_agree(mubar_over_c, lp_over_l, tmp_path):
    _check_agreement(mubar_over_c, lp_over_l, 10.0, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("mubar_over_c", [30.0, 1e3, 1e4])
@pytest.mark.parametrize("lp_over_l", [1.0, 2.0, 4.0])
def test_traced_movie_and_simulation_tables_agree_on_the_grid(mubar_over_c, lp_over_l, tmp_path):
    _check_agreement(mubar_over_c, lp_over_l, 25.0, tmp_path)


def test_trajectory_tables_keep_the_raw_values():
    simulation = pytest.importorskip("simulation")
    params = simulation.SimulationParams(mubar=30 * 13.26, lp_over_l=1.0, c=13.26, n_points=32, duration=1.0,
                                         output_interval=0.25, seed=2, initial_equilibrium=True, length_um=10.0)
    traj = simulation.simulate(params)
    raw = traj.frames_table()
    seen = traj.frames_table(resolution=resolution.DEFAULT_RESOLUTION)
    for name, raw_name in (("energy", "energy_raw"), ("omega", "omega_raw"), ("chi_rad", "chi_raw_rad")):
        np.testing.assert_allclose(seen[raw_name], raw[name], rtol=1e-12)
    for k in range(traj.n_frames):
        obs = resolution.resolved_observables(traj.centerlines_um()[k], lp_um=10.0)
        assert seen["energy"].iloc[k] == pytest.approx(obs["energy"], rel=1e-12)
    assert (seen["energy"] < seen["energy_raw"]).all()
    pd.testing.assert_series_equal(seen["length_um"], raw["length_um"])
