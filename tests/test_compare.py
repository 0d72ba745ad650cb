"""Tests of pipelines.compare and ``actintrack compare``.

End to end: a movie is rendered (actintrack.render, 0.103 um/px, SNR 10) from a
simulation at a known shear rate and frame interval; comparing it with matched
simulations must agree, and comparing a movie rendered from a run at 10x the
mubar (same filament, same stated shear rate) must disagree. The other tests
check the pieces against exact answers (the rigid-rod rotation law, a known
time shift, a known fold position, the duct flow, robust statistics).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from actintrack.cli import main
from actintrack.errors import ActintrackError
from actintrack.render import RenderParams, image_center_um, render_movie
from actintrack.shape import center_of_mass
from actintrack.shear import duct_shear_rate, elasto_viscous_number, slenderness_c
from actintrack.synthetic import tumbling_rod_sequence, u_turn_sequence
from actintrack.tables import frame_row, frames_table
from actintrack.flow import Flow, Physics
from pipelines.compare import (AgreementParams, CompareParams, compare_movie, compare_tables, child_seeds,
                               measure_length, series_from_frames, shear_rate_from_channel)

# The end-to-end case: a 6 um actin filament (lp = 17 um, so lp/L = 2.83) at
# mubar/c = 800, inside the C-buckling regime (threshold 343 at this c), and at
# 10x that mubar (8000, beyond the U-turn threshold of 1858). Short runs (12
# strain units, N = 32, local drag) keep the default suite fast.
LENGTH_UM = 6.0
LP_UM = 17.0
MUBAR_OVER_C = 800.0
STRAIN_PER_FRAME = 0.1
MOVIE_STRAIN = 12.0


def _shear_rate_for(mubar: float, length_um: float) -> float:
    """The shear rate (1/s) that gives ``mubar`` for this length with the default physics."""
    per_unit_rate = elasto_viscous_number(length_um, 1.0, lp_um=LP_UM).mubar
    return mubar / per_unit_rate


def _simulated_movie(path, mubar: float, seed: int):
    """Render a simulation as a stage-tracked movie (filament kept at the image centre)."""
    from simulation import SimulationParams, simulate

    c = slenderness_c(LENGTH_UM)
    params = SimulationParams(mubar=mubar, lp_over_l=LP_UM / LENGTH_UM, c=c, n_points=32, duration=MOVIE_STRAIN,
                              output_interval=STRAIN_PER_FRAME, seed=seed, initial_angle_deg=-15.0,
                              mobility="local", length_um=LENGTH_UM, initial_equilibrium=True)
    trajectory = simulate(params)
    render = RenderParams(pixel_size_um=0.103, shape=(112, 112), photons_per_um=1490.0)
    center = image_center_um(render)
    lines = [r - center_of_mass(r) + center for r in trajectory.centerlines_um()]
    return lines, render


@pytest.fixture(scope="module")
def movies(tmp_path_factory):
    """Two movies of the same filament at the same stated shear rate: one at the matched mubar, one at 10x."""
    folder = tmp_path_factory.mktemp("compare_movies")
    c = slenderness_c(LENGTH_UM)
    mubar = MUBAR_OVER_C * c
    rate = _shear_rate_for(mubar, LENGTH_UM)
    interval = STRAIN_PER_FRAME / rate
    out = {"rate": rate, "mubar": mubar, "interval": interval}
    for name, factor in (("matched", 1.0), ("tenfold", 10.0)):
        lines, render = _simulated_movie(folder / f"{name}.tif", factor * mubar, seed=1000)
        path = folder / f"{name}.tif"
        render_movie(lines, render, path, time_s=np.arange(len(lines)) * interval, shear_rate_s=rate, seed=7)
        out[name] = path
    return out


def _compare(movie, rate, out, **kwargs):
    return compare_movie(movie, flow=Flow(shear_rate_s=rate), seeds=4, n=32, mobility="local", sim_strain=20.0, out=out,
                         quiet=True, process_options={"overlay": False}, report=False, **kwargs)


def test_movie_rendered_from_a_matching_simulation_agrees(movies, tmp_path):
    mc = _compare(movies["matched"], movies["rate"], tmp_path / "out")
    # The length comes from the image pipeline (about 0.3 % on these movies); mubar ~ L^4,
    # so 5 % allows a 1.2 % length error. lp/L ~ 1/L: 2 %.
    assert mc.matched.mubar == pytest.approx(movies["mubar"], rel=0.05)
    assert mc.matched.lp_over_l == pytest.approx(LP_UM / LENGTH_UM, rel=0.02)
    assert mc.matched.expected_regime == "C"
    assert mc.verdict == "agree", mc.comparison.verdict_line
    for score in mc.comparison.scores.values():
        assert score.n_samples >= 100  # the whole movie is covered by the simulations
        assert score.score <= mc.params.agreement.agree_score
    # every series was aligned on a turn event (the C flip: a gradient crossing)
    assert mc.comparison.alignment["aligned"].all()
    assert set(mc.comparison.alignment["event_kind"]) == {"flip"}
    # tables written
    for name in ("series", "scores", "alignment", "turns", "parameters", "meta", "sim0_frames"):
        assert mc.paths[name].exists(), name


def test_movie_rendered_at_ten_times_the_mubar_disagrees(movies, tmp_path):
    mc = _compare(movies["tenfold"], movies["rate"], tmp_path / "out")
    # Same filament, same stated shear rate: the matched numbers are the same as above ...
    assert mc.matched.mubar == pytest.approx(movies["mubar"], rel=0.05)
    # ... but the filament folded (10x mubar) where the matched runs only buckle.
    assert mc.verdict == "disagree", mc.comparison.verdict_line
    failed = [name for name, s in mc.comparison.scores.items() if not s.passed]
    assert "lee" in failed and "omega" in failed


def test_wrong_sign_of_the_shear_rate_disagrees_on_the_sense_of_rotation(movies, tmp_path):
    # the movie turns clockwise (positive shear); told the rate is negative, compare mirrors the
    # experiment, which then turns counter-clockwise against the simulations' clockwise flips
    mc = _compare(movies["matched"], -movies["rate"], tmp_path / "out")
    assert mc.mirrored
    assert mc.verdict == "disagree"
    assert "counter-clockwise" in mc.comparison.verdict_line and "sign of the shear rate" in mc.comparison.verdict_line


def test_rigid_rod_is_aligned_on_its_exact_gradient_crossing():
    # cot(theta) = cot(theta0) + strain: the axis crosses the gradient direction (theta = pi/2)
    # at strain* = -cot(theta0) exactly.
    seq = tumbling_rod_sequence(7.0, n_frames=61, frame_interval_s=0.05, angle_start_rad=0.9 * np.pi)
    rate = seq.shear_rate_s
    frames = frames_table(frame_row(k, 0, r, time_s=float(t), strain=float(rate * t))
                          for k, (r, t) in enumerate(zip(seq.centerlines, seq.time_s)))
    series = series_from_frames(frames, "rod")
    assert len(series.events) == 1
    event = series.events[0]
    assert event.kind == "flip" and event.rule == "gradient_crossing"
    exact = -1.0 / math.tan(0.9 * np.pi)
    # Linear interpolation of the axis between samples 0.05 s * rate = 0.19 strain apart: the
    # axis moves fastest (d theta/d strain = -1) at the crossing, where it is straight to second
    # order, so the error is far below one sample; 0.02 strain is a tenth of the spacing.
    assert event.strain == pytest.approx(exact, abs=0.02)
    assert event.direction == -1  # clockwise, as a positive shear rate turns it
    mirrored = frames.assign(chi_rad=-frames["chi_rad"])
    assert series_from_frames(mirrored, "mirror").events[0].direction == +1


def test_a_fold_is_aligned_on_its_minimum_end_to_end_distance():
    seq = u_turn_sequence(8.0, n_frames=45, frame_interval_s=0.1, radius_um=-0.8)
    rate = 1.0
    frames = frames_table(frame_row(k, 0, r, time_s=float(t), strain=float(rate * t))
                          for k, (r, t) in enumerate(zip(seq.centerlines, seq.time_s)))
    series = series_from_frames(frames, "u")
    folds = [e for e in series.events if e.kind == "fold"]
    assert len(folds) == 1
    lee = (frames["end_to_end_um"] / frames["length_um"]).to_numpy()
    # the reference is the minimum of L_ee/L after a 3-sample running median, which may sit one
    # sample (0.1 strain here) beside the raw minimum when the bottom of the dip is flat
    assert folds[0].strain == pytest.approx(float(frames["strain"].iloc[int(np.argmin(lee))]), abs=0.1 + 1e-9)


def _sim_tables(seed, mubar_over_c=800.0, duration=14.0, n=24):
    from simulation import SimulationParams, simulate

    c = slenderness_c(LENGTH_UM)
    p = SimulationParams(mubar=mubar_over_c * c, lp_over_l=LP_UM / LENGTH_UM, c=c, n_points=n, duration=duration,
                         output_interval=0.1, seed=seed, initial_angle_deg=-15.0, mobility="local",
                         length_um=LENGTH_UM, initial_equilibrium=True)
    t = simulate(p)
    return t.frames_table(), t.centerlines_table()


def test_a_table_against_itself_shifted_in_time_recovers_the_shift_and_agrees_exactly():
    frames, lines = _sim_tables(11)
    shifted = frames.copy()
    shifted["strain"] = shifted["strain"] + 2.5
    cmp = compare_tables(frames, shifted, a_label="run", b_labels=["shifted"])
    align = cmp.alignment.set_index("series")
    assert align.loc["shifted", "offset"] - align.loc["run", "offset"] == pytest.approx(2.5, abs=1e-9)
    for s in cmp.scores.values():
        assert s.score == pytest.approx(0.0, abs=1e-9)  # identical samples after alignment
        assert math.isnan(s.leave_one_out)  # one compared table: no ensemble
    assert cmp.verdict == "agree"


def test_ensemble_mean_is_the_mean_of_the_aligned_members_and_leave_one_out_is_reported():
    reference = _sim_tables(21, duration=12.0)[0]
    members = [_sim_tables(s, duration=24.0)[0] for s in (22, 23, 24)]
    cmp = compare_tables(reference, members, a_label="r0", b_labels=["r1", "r2", "r3"])
    series, align = cmp.series, cmp.alignment.set_index("series")
    # longer members, each aligned on its own flip: most reference samples are covered by all three
    assert (series["omega_n"] == 3).mean() > 0.8
    # the ensemble mean at a sample is the mean of the members interpolated at the same aligned strain
    row = series[series["omega_n"] == 3].iloc[len(series) // 3]
    values = []
    for label, m in zip(["r1", "r2", "r3"], members):
        at = row["aligned_strain"] + align.loc[label, "offset"]
        values.append(np.interp(at, m["strain"], m["omega"]))
    assert row["omega_mean"] == pytest.approx(np.mean(values), abs=1e-12)
    assert np.all(series["omega_sd"].dropna() >= 0)
    for s in cmp.scores.values():
        assert np.isfinite(s.leave_one_out) and s.leave_one_out > 0


def test_too_little_overlap_is_inconclusive():
    frames, _ = _sim_tables(31, duration=6.0)
    # members that cover only the first strain unit of a 6-strain reference (17 % < min_coverage 50 %)
    cut = frames[frames["strain"] < 1.0]
    cmp = compare_tables(frames, [cut, cut.copy()], b_labels=["c1", "c2"])
    assert max(s.coverage for s in cmp.scores.values()) < AgreementParams().min_coverage
    assert cmp.verdict == "inconclusive"
    assert "covered" in cmp.verdict_line


def test_measure_length_is_robust_to_mis_segmented_frames():
    rows = []
    for k in range(41):
        # 6 um rods whose length alternates by +-0.05 um, and 5 frames with a spurious 3 um spur (9 um)
        true = np.column_stack([np.linspace(0, 6.0 + (0.05 if k % 2 else -0.05), 30), np.zeros(30)])
        r = true if k % 10 else np.vstack([true, true[-1] + [[0.0, 3.0]]])
        rows.append(frame_row(k, 0, r, time_s=0.1 * k))
    frames = frames_table(rows)
    length, err, n = measure_length(frames, sigma_length_um=0.5)
    assert n == 41
    # 20 frames at 6.05, 16 at 5.95, 5 at 8.95: the median is 6.05 whatever the spurs' lengths
    assert length == pytest.approx(6.05, abs=1e-9)
    # deviations: 20 x 0, 16 x 0.1, 5 x 2.9, so MAD = 0.1; statistical error
    # 1.2533 * 1.4826 * 0.1 / sqrt(41) = 0.029, in quadrature with the systematic 0.5
    assert err == pytest.approx(math.hypot(0.5, 1.2533 * 1.4826 * 0.1 / math.sqrt(41)), rel=1e-9)


def test_shear_rate_from_channel_is_the_duct_gradient_with_propagated_error():
    rate, err, source = shear_rate_from_channel(width_um=150, height_um=500, z_um=150, flow_rate_nl_s=5,
                                                y_um=40, sigma_shear_rate_s=0.1, sigma_y_um=2.0)
    assert rate == pytest.approx(float(duct_shear_rate(40, 150, 150, 500, 5)), rel=1e-12)
    curvature = (float(duct_shear_rate(40.5, 150, 150, 500, 5)) - float(duct_shear_rate(39.5, 150, 150, 500, 5)))
    assert err == pytest.approx(math.hypot(0.1, curvature * 2.0), rel=1e-3)
    assert source["kind"] == "channel" and source["velocity_um_s"] > 0
    with pytest.raises(ActintrackError, match="y_um"):
        shear_rate_from_channel(width_um=150, height_um=500, z_um=150, flow_rate_nl_s=5, y_um=200)


def test_negative_shear_rate_mirrors_the_experiment():
    from pipelines.compare import _mirror, _wrap_axis

    frames, lines = _sim_tables(41, duration=4.0)
    mirrored, mlines = _mirror(frames, lines)
    # chi -> -chi as an axis angle (pi/2 and -pi/2 are the same axis)
    assert np.allclose(_wrap_axis(mirrored["chi_rad"] + frames["chi_rad"]), 0.0, atol=1e-12)
    assert np.allclose(mlines["y_um"], -lines["y_um"])
    assert np.allclose(mirrored["omega"], frames["omega"])


def test_child_seeds_are_reproducible_and_distinct():
    a, b = child_seeds(0, 5), child_seeds(0, 5)
    assert a == b and len(set(a)) == 5
    assert child_seeds(1, 5) != a


@pytest.mark.parametrize("kwargs, message", [
    ({}, "shear rate is needed"),
    ({"flow": Flow(shear_rate_s=1.0), "flow_rate_nl_s": 5.0, "y_um": 30.0}, "not both"),
    ({"flow_rate_nl_s": 5.0}, "y_um"),
    ({"flow": Flow(shear_rate_s=0.0)}, "non-zero"),
])
def test_compare_movie_rejects_bad_shear_input(tmp_path, kwargs, message):
    movie = tmp_path / "m.tif"
    movie.write_bytes(b"not really")
    with pytest.raises(ActintrackError, match=message):
        compare_movie(movie, out=tmp_path / "o", quiet=True, **kwargs)


def test_compare_params_reject_bad_values():
    # The library names its Python parameters (the command line shows them as --seeds, --n, --viscosity).
    with pytest.raises(ActintrackError, match="seeds"):
        CompareParams(seeds=0)
    with pytest.raises(ActintrackError, match="n_points"):
        CompareParams(n_points=4)
    with pytest.raises(ActintrackError, match="viscosity_pa_s"):
        CompareParams(physics=Physics(viscosity_pa_s=-1.0))
    with pytest.raises(ActintrackError, match="trim_fraction"):
        AgreementParams(trim_fraction=0.7)


def test_tables_in_pixels_or_without_columns_are_refused():
    frames, _ = _sim_tables(51, duration=3.0)
    with pytest.raises(ActintrackError, match="pixels"):
        compare_tables(frames.rename(columns={"length_um": "length_px", "end_to_end_um": "end_to_end_px"}), frames)
    with pytest.raises(ActintrackError, match="missing column"):
        compare_tables(frames.drop(columns=["omega"]), frames)
    no_clock = frames.assign(strain=np.nan, time_s=np.nan)
    with pytest.raises(ActintrackError, match="shear_rate_s"):
        compare_tables(no_clock, frames)


# ---------------------------------------------------------------- command line
def test_cli_compares_two_tables_and_prints_json(tmp_path, capsys):
    # the reference and four members are seeds of the same model (mubar/c = 800, local drag,
    # 14 strain units through one C turn), so the right verdict is "agree": the calibration in
    # pipelines.compare saw 24 of 24 such runs score at most 2.6 against 4 seeds (threshold 3).
    # (With a single member there is no spread and the measurement floor alone is the unit:
    # two seeds then "disagree", which is what that verdict means, not a judgement of the model.)
    seeds = {"a": 61, "b": 62, "c": 63, "d": 64, "e": 65}
    for label, seed in seeds.items():
        frames, lines = _sim_tables(seed, duration=14.0)
        frames.to_csv(tmp_path / f"{label}_frames.csv", index=False)
        lines.to_csv(tmp_path / f"{label}_centerlines.csv", index=False)
    rc = main(["compare", *(str(tmp_path / f"{label}_frames.csv") for label in seeds), "--out",
               str(tmp_path / "out"), "--json", "--no-pdf"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["verdict"] == "agree", summary["verdict_line"]
    assert summary["reference"] == "a" and summary["members"] == ["b", "c", "d", "e"]
    assert set(summary["scores"]) == {"omega", "chi_rad", "energy", "lee"}
    html = (tmp_path / "out" / "report.html").read_text()
    assert "data:image/png;base64," in html and 'id="snapshots"' in html  # centrelines found beside the tables
    assert (tmp_path / "out" / "a_compare_scores.csv").exists()


@pytest.mark.parametrize("args, message", [
    (["x.txt", "y.txt"], "give one movie"),
    (["only_frames.csv"], "needs another table"),
    (["a.tif", "b.tif"], "give one movie"),
    (["missing_frames.csv", "other_frames.csv"], "no such file"),
])
def test_cli_errors_are_one_line(tmp_path, capsys, args, message):
    rc = main(["compare", *[str(tmp_path / a) for a in args]])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and message in err


def test_cli_movie_without_shear_rate_is_a_one_line_error(tmp_path, capsys):
    movie = tmp_path / "m.tif"
    movie.write_bytes(b"x")
    rc = main(["compare", str(movie)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "--shear-rate" in err


# ---------------------------------------------------------------- slow: the paper's resolution
@pytest.mark.slow
def test_full_resolution_nonlocal_comparison_agrees_and_disagrees(movies, tmp_path):
    """N = 64, non-local mobility, 6 seeds, full report: the same two verdicts."""
    kwargs = dict(flow=Flow(shear_rate_s=movies["rate"]), seeds=6, n=64, mobility="nonlocal", sim_strain=20.0, quiet=True)
    agree = compare_movie(movies["matched"], out=tmp_path / "a", **kwargs)
    assert agree.verdict == "agree", agree.comparison.verdict_line
    assert (tmp_path / "a" / "report.html").exists()
    disagree = compare_movie(movies["tenfold"], out=tmp_path / "d", **kwargs)
    assert disagree.verdict == "disagree", disagree.comparison.verdict_line


def test_shear_rate_fills_strain_only_where_a_table_has_none():
    frames, _ = _sim_tables(71, duration=8.0)  # a simulation: strain, no time_s
    experiment = frames.copy()
    rate = 2.0
    experiment["time_s"] = experiment["strain"] / rate
    experiment["strain"] = np.nan  # processed without a shear rate
    cmp = compare_tables(experiment, frames, shear_rate_s=rate, a_label="exp", b_labels=["sim"])
    # the experiment's strain is rebuilt exactly from its time, the simulation's kept: identical series
    for s in cmp.scores.values():
        assert s.score == pytest.approx(0.0, abs=1e-9)
    assert cmp.clock == "strain"


def test_a_series_the_turn_finder_refuses_keeps_the_reason_not_no_turns():
    """The turn finder refuses a table with two ok rows of filament 0 in one frame: the comparison says so
    (alignment's no_event_reason, turns_errors) instead of reporting a series without turns."""
    import pandas as pd

    frames, lines = _sim_tables(61, duration=4.0)
    doubled = pd.concat([frames, frames.iloc[[5]]], ignore_index=True)  # frame 5 twice
    comparison = compare_tables(doubled, frames, a_label="doubled", b_labels=["sim"])
    reason = comparison.alignment.set_index("series").loc["doubled", "no_event_reason"]
    assert "more than one ok row" in reason
    assert "more than one ok row" in comparison.turns_errors["doubled"]
    assert comparison.summary()["turns_errors"] == comparison.turns_errors
    # The table that the finder accepts has no reason recorded.
    assert pd.isna(comparison.alignment.set_index("series").loc["sim", "no_event_reason"])
    assert "sim" not in comparison.turns_errors


def test_deprecated_shear_rate_keyword_still_works_and_warns(tmp_path):
    # compare_movie(shear_rate=...) is the old spelling of flow=Flow(shear_rate_s=...): it still reaches
    # the flow record (a zero rate is refused under its new name, before any image work) and warns.
    movie = tmp_path / "any.tif"
    movie.write_bytes(b"not read: the flow is checked first")
    with pytest.warns(DeprecationWarning, match="shear_rate"):
        with pytest.raises(ActintrackError, match=r"shear_rate_s 0\.0: must be a non-zero number"):
            compare_movie(movie, shear_rate=0.0, quiet=True, report=False)
    with pytest.raises(ActintrackError, match=r"shear_rate_s 0\.0: must be a non-zero number"):
        compare_movie(movie, flow=Flow(shear_rate_s=0.0), quiet=True, report=False)
