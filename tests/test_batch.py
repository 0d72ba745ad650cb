"""``actintrack batch``: a campaign of rendered movies of known kind on a local Dask cluster.

The movies (96 x 96 px, 0.13 um/px, 30-40 frames) are rendered by
:mod:`actintrack.render` from shape sequences of known kind and length:
two tumbling rods (5 and 6.5 um), a C buckle (7 um) and a U turn (8 um),
plus a corrupt file. Their shear rates are given three ways: directly, from
the duct flow at a fixed channel position, and from a stage record. One
Dask cluster (2 workers) serves the whole module; the kill test runs its
victim in-process (``--workers 0``) in a subprocess, so the module starts one
cluster in all.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from actintrack import render, synthetic
from actintrack.errors import ActintrackError
from actintrack.shear import duct_shear_rate
from actintrack.flow import Flow
from pipelines.batch import (MovieSettings, campaign_figures, fit_power_law, load_campaign, read_sweep_thermal,
                             read_sweep_turns,
                             run_batch)

REPO = Path(__file__).resolve().parents[1]

PIXEL_SIZE_UM = 0.13
FRAME_INTERVAL_S = 0.1
VISCOSITY = 5.6e-3
LP_UM = 17.0
# Channel of the paper (W = 150 um, H = 500 um, observed at z = 150 um).
CHANNEL = dict(width_um=150.0, height_um=500.0, z_um=150.0)

#: name -> (builder, length_um, n_frames, extra kwargs, regime it shows)
MOVIES = {
    "tumble_short": ("tumbling_rod_sequence", 5.0, 30, {}, "tumble"),
    "tumble_long": ("tumbling_rod_sequence", 6.5, 30, {}, "tumble"),
    "c_buckle": ("c_buckle_sequence", 7.0, 36, {"max_turning_angle_rad": 2.5}, "C"),
    "u_turn": ("u_turn_sequence", 8.0, 40, {"radius_um": -0.8}, "U"),
}
GIVEN_SHEAR = {"tumble_short": 0.4, "tumble_long": 0.8}  # 1/s, given directly
U_FLOW = {"flow_rate_nl_s": 7.5, "y_um": 10.0}  # duct flow at a fixed position
C_FLOW = {"flow_rate_nl_s": 5.0, "y_um": 30.0}  # the same, reached through a stage record


def _expected_shear(name: str) -> float:
    if name in GIVEN_SHEAR:
        return GIVEN_SHEAR[name]
    flow = U_FLOW if name == "u_turn" else C_FLOW
    return float(duct_shear_rate(flow["y_um"], CHANNEL["z_um"], CHANNEL["width_um"], CHANNEL["height_um"],
                                 flow["flow_rate_nl_s"]))


def _expected_mubar(length_um: float, shear_rate: float) -> float:
    """8 pi mu shear L^4 / (kB T lp), written out here in SI units (not through actintrack.shear)."""
    kb_t = 1.380649e-23 * (20.0 + 273.15)
    return 8 * math.pi * VISCOSITY * shear_rate * (length_um * 1e-6) ** 4 / (kb_t * LP_UM * 1e-6)


def _render_movies(folder: Path) -> dict:
    base = render.RenderParams(pixel_size_um=PIXEL_SIZE_UM, shape=(96, 96))
    params = render.RenderParams(pixel_size_um=PIXEL_SIZE_UM, shape=(96, 96),
                                 photons_per_um=render.photons_per_um_for_snr(10, base))
    centre = tuple(float(v) for v in render.image_center_um(params))
    folder.mkdir(parents=True, exist_ok=True)
    for seed, (name, (builder, length, n_frames, kwargs, _)) in enumerate(MOVIES.items()):
        sequence = getattr(synthetic, builder)(length, n_frames=n_frames, frame_interval_s=FRAME_INTERVAL_S,
                                               center_um=centre, **kwargs)
        render.render_movie(sequence, params, folder / f"{name}.tif", seed=100 + seed)
    # A corrupt movie: a real one cut in half (as an interrupted copy leaves it).
    whole = (folder / "tumble_short.tif").read_bytes()
    (folder / "zz_corrupt.tif").write_bytes(whole[: len(whole) // 2])
    # The stage follows the C-buckling filament: it does not move across the channel, so the channel
    # position is offset + image y of the centre of mass (the image centre: the rendered centre of mass).
    times = np.arange(0, 40) * FRAME_INTERVAL_S
    pd.DataFrame({"time_s": times, "stage_x_um": 50.0 * times, "stage_y_um": 0.0}).to_csv(
        folder / "c_buckle_stage.csv", index=False)
    return {"stage_y_offset_um": C_FLOW["y_um"] - centre[1]}


def _campaign_text(stage_offset: float, c_shear_override: float | None = None) -> str:
    c_entry = (f"shear_rate_s = {c_shear_override}\n" if c_shear_override is not None else
               f'flow_rate_nl_s = {C_FLOW["flow_rate_nl_s"]}\nstage_csv = "movies/{{stem}}_stage.csv"\n'
               f"stage_y_offset_um = {stage_offset!r}\n")
    return f"""
[campaign]
title = "rendered test campaign"

[defaults]
pixel_size = {PIXEL_SIZE_UM}
frame_interval = {FRAME_INTERVAL_S}
viscosity_pa_s = {VISCOSITY}
lp_um = {LP_UM}
width_um = {CHANNEL["width_um"]}
height_um = {CHANNEL["height_um"]}
z_um = {CHANNEL["z_um"]}
shear_rate_s = 1.0

[[movies]]
path = "movies/*.tif"

[[movies]]
path = "movies/tumble_short.tif"
shear_rate_s = {GIVEN_SHEAR["tumble_short"]}
label = "short rod"

[[movies]]
path = "movies/tumble_long.tif"
shear_rate_s = {GIVEN_SHEAR["tumble_long"]}

[[movies]]
path = "movies/c_buckle.tif"
{c_entry}
[[movies]]
path = "movies/u_turn.tif"
flow_rate_nl_s = {U_FLOW["flow_rate_nl_s"]}
y_um = {U_FLOW["y_um"]}
"""


@pytest.fixture(scope="module")
def scheduler_address():
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("campaign")
    extra = _render_movies(folder / "movies")
    (folder / "campaign.toml").write_text(_campaign_text(extra["stage_y_offset_um"]))
    return folder, extra


@pytest.fixture(scope="module")
def finished(campaign_dir, scheduler_address):
    folder, _ = campaign_dir
    campaign = load_campaign(folder / "campaign.toml")
    result = run_batch(campaign, folder / "out", scheduler=scheduler_address, progress=False)
    return folder, campaign, result


def test_summary_has_the_right_regimes_and_mubar(finished):
    folder, campaign, result = finished
    assert result.report.n_done == 4 and result.report.n_failed == 1
    assert result.report.executor.startswith("scheduler tcp://")  # ran on the module's Dask cluster
    movies = result.movies.set_index("movie")
    summary = result.summary
    for name, (_, length, n_frames, _, regime) in MOVIES.items():
        movie = movies.loc[name]
        assert movie["run_status"] == "ok", movie["error"]
        assert movie["dominant_regime"] == regime
        turns = summary[(summary["movie"] == name) & (summary["complete"].astype(str) == "True")]
        assert list(turns["regime"]) == [regime]
        shear = _expected_shear(name)
        # The stage-based rate of the C movie varies with the measured centre of mass (noise of a few
        # nm on y = 30 um: a relative change of ~1e-4): 1e-3 covers it.
        assert turns["shear_rate_s"].iloc[0] == pytest.approx(shear, rel=1e-3)
        # mubar ~ L^4: the measured length (median of the ok frames, within 0.5 % of the rendered one on
        # these movies) gives mubar within 2 %.
        assert turns["mubar"].iloc[0] == pytest.approx(_expected_mubar(length, shear), rel=0.02)
        assert movie["mubar"] == pytest.approx(_expected_mubar(length, shear), rel=0.02)
        c = 2 * math.log(length / 8e-3) - 1
        assert turns["mubar_over_c"].iloc[0] == pytest.approx(_expected_mubar(length, shear) / c, rel=0.02)
        assert turns["lp_over_l"].iloc[0] == pytest.approx(LP_UM / length, rel=0.01)
        # one complete turn in n_frames * 0.1 s of movie
        assert movie["tumbling_frequency_hz"] == pytest.approx(1.0 / (n_frames * FRAME_INTERVAL_S), rel=1e-9)
        assert movie["ok_fraction"] >= 0.8 and movie["quality"] == "ok"
    assert movies.loc["tumble_short", "label"] == "short rod"
    assert movies.loc["c_buckle", "shear_source"] == "stage"
    assert movies.loc["u_turn", "shear_source"] == "channel_y"
    # the order parameters separate the regimes as in the paper's Fig. 3
    complete = summary[summary["complete"].astype(str) == "True"].set_index("movie")
    assert complete.loc["tumble_long", "min_omega"] > 0.95 and complete.loc["c_buckle", "min_omega"] < 0.85
    assert complete.loc["c_buckle", "delta_chi_rad"] > 2.5 and complete.loc["u_turn", "delta_chi_rad"] < 1.5
    assert 0.5 < complete.loc["u_turn", "fold_radius_um"] < 1.2  # rendered R = 0.8 um
    # the files on disk are the tables returned
    on_disk = pd.read_csv(folder / "out" / "campaign_summary.csv")
    assert len(on_disk) == len(summary) and set(on_disk["movie"]) == set(MOVIES) | {"zz_corrupt"}


def test_corrupt_movie_is_reported_and_the_rest_finish(finished):
    folder, _, result = finished
    movies = result.movies.set_index("movie")
    assert movies.loc["zz_corrupt", "run_status"] == "failed"
    assert "zz_corrupt.tif" in movies.loc["zz_corrupt", "error"]
    error = json.loads((folder / "out" / "errors" / "zz_corrupt.json").read_text())
    # bad input is not retried: one attempt, and the one-line reason names the file
    assert error["error"].startswith("ActintrackError") and error["attempts"] == 1
    assert (movies.drop(index="zz_corrupt")["run_status"] == "ok").all()
    row = result.summary[result.summary["movie"] == "zz_corrupt"]
    assert len(row) == 1 and row["regime"].isna().all()
    for name in MOVIES:
        assert (folder / "out" / "movies" / name / "result.json").is_file()


def test_report_embeds_figures_and_lists_every_movie(finished):
    folder, _, result = finished
    page = (folder / "out" / "campaign_report.html").read_text(encoding="utf-8")
    # phase chart, order parameters, tumbling frequency, and one thumbnail per processed movie
    assert page.count("data:image/png;base64,") >= 3 + len(MOVIES)
    assert page.count('<figure><img') == 3
    for name in [*MOVIES, "zz_corrupt"]:
        assert f"<td class=\"text\">{name}</td>" in page
    assert "table class=\"sortable\"" in page and "<script>" in page
    assert "http://" not in page and "https://" not in page  # offline: nothing to fetch
    # the movies table starts sorted by mubar
    body = page[page.index('id="movies"'):]
    order = sorted(MOVIES, key=lambda n: body.index(f"<td class=\"text\">{n}</td>"))
    assert order == list(result.movies.dropna(subset=["mubar"]).sort_values("mubar")["movie"])
    for key in ("phase_chart", "order_parameters", "tumbling_frequency"):
        assert (folder / "out" / f"campaign_{key}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_changed_parameter_reprocesses_only_that_movie(finished, scheduler_address, tmp_path):
    folder, _, first = finished
    work = tmp_path / "campaign"
    shutil.copytree(folder, work, ignore=shutil.ignore_patterns("*.mp4", "*.gif"))
    (work / "campaign.toml").write_text(_campaign_text(0.0, c_shear_override=3.0))
    before = {n: json.loads((work / "out" / "movies" / n / "result.json").read_text())["finished_utc"]
              for n in MOVIES}
    result = run_batch(load_campaign(work / "campaign.toml"), work / "out", scheduler=scheduler_address,
                       progress=False)
    status = {o.name: o.status for o in result.report.outcomes}
    assert status == {"tumble_short": "skipped", "tumble_long": "skipped", "c_buckle": "done",
                      "u_turn": "skipped", "zz_corrupt": "failed"}
    for name in ("tumble_short", "tumble_long", "u_turn"):
        record = json.loads((work / "out" / "movies" / name / "result.json").read_text())
        assert record["finished_utc"] == before[name]
    c = result.movies.set_index("movie").loc["c_buckle"]
    old = first.movies.set_index("movie").loc["c_buckle"]
    # only the shear rate changed: the image stages are reused, so the length is the same and
    # mubar scales exactly with the shear rate (round-off only)
    record = json.loads((work / "out" / "movies" / "c_buckle" / "result.json").read_text())
    assert record["result"]["image_stages"] == "reused"
    assert c["length_um"] == pytest.approx(old["length_um"], rel=1e-12)
    assert c["mubar"] == pytest.approx(old["mubar"] * 3.0 / old["shear_rate_s"], rel=1e-9)
    assert c["shear_source"] == "constant"
    # a process parameter of one movie changes its image stages: that movie alone is processed again
    text = _campaign_text(0.0, c_shear_override=3.0).replace(
        'path = "movies/u_turn.tif"\n', 'path = "movies/u_turn.tif"\nprocess = { blur_sigma_px = 1.1 }\n')
    (work / "campaign.toml").write_text(text)
    again = run_batch(load_campaign(work / "campaign.toml"), work / "out", scheduler=scheduler_address,
                      progress=False, report=False)
    assert {o.name: o.status for o in again.report.outcomes if o.status != "skipped"} == {
        "u_turn": "done", "zz_corrupt": "failed"}
    record = json.loads((work / "out" / "movies" / "u_turn" / "result.json").read_text())
    assert record["result"]["image_stages"] == "computed"
    meta = json.loads((work / "out" / "movies" / "u_turn" / "u_turn_meta.json").read_text())
    assert meta["parameters"]["segment"]["blur_sigma_px"] == 1.1
    assert meta["input"]["checksum"] == record["params"]["movie"]["checksum"]


def test_killed_run_resumes_without_redoing_finished_movies(campaign_dir, scheduler_address, tmp_path):
    folder, extra = campaign_dir
    out = tmp_path / "out"
    log = open(tmp_path / "victim.log", "w")
    child = subprocess.Popen([sys.executable, "-m", "actintrack", "batch", str(folder / "campaign.toml"),
                              "--out", str(out), "--workers", "0", "--no-overlay", "--no-report", "--quiet"],
                             cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and child.poll() is None:
            if list(out.glob("movies/*/result.json")):
                break
            time.sleep(0.02)
        assert child.poll() is None, "the run ended before it could be killed"
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
        log.close()
    finished_before = {p.parent.name: json.loads(p.read_text())["finished_utc"]
                       for p in out.glob("movies/*/result.json")}
    assert 1 <= len(finished_before) < len(MOVIES), "the kill should land midway"
    campaign = load_campaign(folder / "campaign.toml", options={"overlay": False})
    result = run_batch(campaign, out, scheduler=scheduler_address, progress=False, report=False)
    status = {o.name: o.status for o in result.report.outcomes}
    for name in MOVIES:
        assert status[name] == ("skipped" if name in finished_before else "done")
    assert status["zz_corrupt"] == "failed"
    for name, stamp in finished_before.items():
        assert json.loads((out / "movies" / name / "result.json").read_text())["finished_utc"] == stamp
    assert not list((out / ".staging").glob("*")), "leftovers of the killed task were not cleaned"
    assert set(result.movies.loc[result.movies["run_status"] == "ok", "dominant_regime"]) == {"tumble", "C", "U"}


def test_missing_stage_record_fails_only_its_movie(campaign_dir, tmp_path):
    folder, _ = campaign_dir
    shutil.copy(folder / "movies" / "tumble_short.tif", tmp_path / "lost.tif")
    campaign = load_campaign([str(tmp_path / "lost.tif")],
                             options={"flow_rate_nl_s": 5.0, "stage_csv": str(tmp_path / "{stem}_stage.csv"),
                                      "stage_y_offset_um": 20.0, "pixel_size": PIXEL_SIZE_UM})
    result = run_batch(campaign, tmp_path / "out", workers=0, progress=False, report=False)
    (outcome,) = result.report.outcomes
    assert outcome.status == "failed" and "lost_stage.csv: no such stage file" in outcome.error
    assert result.movies["run_status"].tolist() == ["failed"]


# --------------------------------------------------------------------------- loading campaigns (no run)

def _touch_movies(folder: Path, names) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        (folder / name).write_bytes(b"")


def test_old_keys_are_aliases_with_a_deprecation_warning(tmp_path):
    """``viscosity``, ``shear_rate``, ``sigma_shear_rate`` (before one vocabulary) still work, with a warning,
    and give exactly the settings of the keys that are the records' field names."""
    import warnings

    _touch_movies(tmp_path / "m", ["a.tif"])
    (tmp_path / "old.toml").write_text('[defaults]\nviscosity = 1e-3\nshear_rate = 2.0\nsigma_shear_rate = 0.2\n'
                                       '[[movies]]\npath = "m/a.tif"\n')
    (tmp_path / "new.toml").write_text('[defaults]\nviscosity_pa_s = 1e-3\nshear_rate_s = 2.0\n'
                                       'sigma_shear_rate_s = 0.2\n[[movies]]\npath = "m/a.tif"\n')
    with pytest.warns(DeprecationWarning) as caught:
        old = load_campaign(tmp_path / "old.toml")
    said = " ".join(str(w.message) for w in caught)
    for key, new in (("viscosity", "viscosity_pa_s"), ("shear_rate", "shear_rate_s"),
                     ("sigma_shear_rate", "sigma_shear_rate_s")):
        assert f"'{key}' is deprecated: write '{new}'" in said
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # the new keys raise no warning
        current = load_campaign(tmp_path / "new.toml")
    assert old.movies == current.movies
    (movie,) = current.movies
    assert movie.physics.viscosity_pa_s == 1e-3 and movie.flow.shear_rate_s == 2.0
    assert movie.flow.sigma_shear_rate_s == 0.2


def test_layering_most_specific_setting_wins(tmp_path):
    _touch_movies(tmp_path / "m", ["a.tif", "b.tif", "c.tif"])
    (tmp_path / "chan.toml").write_text("[channel]\nwidth_um = 120\nflow_rate_nl_s = 5.0\ny_um = 30\n")
    (tmp_path / "c.toml").write_text("""
[defaults]
pixel_size = 0.2
shear_rate_s = 2.0
[process]
blur_sigma_px = 1.5
[[movies]]
path = "m/*.tif"
[[movies]]
path = "m/b.tif"
channel_config = "chan.toml"
[[movies]]
path = "m/c.tif"
flow_rate_nl_s = 6.0
y_from_velocity = "upper"
process = {max_gap_frames = 5}
""")
    campaign = load_campaign(tmp_path / "c.toml", options={"viscosity_pa_s": 1e-3, "pixel_size": None})
    by = dict(zip(campaign.names, campaign.movies))
    assert by["a"].shear_source == "constant" and by["a"].flow.shear_rate_s == 2.0 and by["a"].pixel_size == 0.2
    # the channel file sets a flow rate and a position: the default shear rate no longer applies
    assert by["b"].shear_source == "channel_y" and by["b"].flow.width_um == 120.0 and by["b"].flow.y_um == 30.0
    assert by["c"].shear_source == "velocity" and by["c"].flow.flow_rate_nl_s == 6.0 and by["c"].flow.y_um is None
    assert by["c"].process == {"blur_sigma_px": 1.5, "max_gap_frames": 5}
    assert all(m.physics.viscosity_pa_s == 1e-3 for m in campaign.movies)  # command line over [defaults]
    assert campaign.default_out().resolve() == (tmp_path / "c_batch").resolve()


def test_example_campaign_file_of_the_docs(tmp_path):
    example = REPO / "docs" / "campaign_example.toml"
    shutil.copy(example, tmp_path / "campaign.toml")
    _touch_movies(tmp_path / "movies" / "day1", ["m01.tif", "m02.tif"])
    _touch_movies(tmp_path / "movies" / "day2", ["m07.tif", "m08.tif"])
    _touch_movies(tmp_path / "movies" / "calibration", ["rod.tif"])
    campaign = load_campaign(tmp_path / "campaign.toml")
    by = dict(zip(campaign.names, campaign.movies))
    assert set(by) == {"m01", "m02", "m07", "m08", "rod"}
    assert by["m01"].shear_source == "stage"
    assert by["m01"].flow.stage_csv == str((tmp_path / "stage" / "m01.csv").resolve())
    assert by["m08"].flow.flow_rate_nl_s == 7.5 and by["m08"].label == "day 2"
    assert by["m07"].shear_source == "velocity" and by["m07"].flow.stage_csv is None
    assert by["rod"].shear_source == "constant" and by["rod"].process == {"blur_sigma_px": 1.0, "max_gap_frames": 3,
                                                                      "threshold": "triangle"}
    assert campaign.execution == {"workers": 4, "retries": 1} and campaign.out == str(tmp_path / "campaign_results")


def test_csv_manifest_and_globs_with_a_channel_file(tmp_path):
    _touch_movies(tmp_path / "day1", ["m1.tif", "m2.tif"])
    _touch_movies(tmp_path / "day2", ["m1.tif"])
    (tmp_path / "manifest.csv").write_text(
        "path,shear_rate_s,flow_rate_nl_s,y_um,lp_um,label,process.threshold\n"
        "day1/m1.tif,1.5,,,16,first,otsu\n"
        "day1/m2.tif,,6.0,25,,,\n"
        "day2/m1.tif,0.7,,,,,\n")
    campaign = load_campaign(tmp_path / "manifest.csv")
    by = dict(zip(campaign.names, campaign.movies))
    # two movies share the stem m1: their folder makes the names unique
    assert set(by) == {"day1__m1", "m2", "day2__m1"}
    assert by["day1__m1"].flow.shear_rate_s == 1.5 and by["day1__m1"].physics.lp_um == 16.0 and by["day1__m1"].label == "first"
    assert by["day1__m1"].process == {"threshold": "otsu"}
    assert by["m2"].shear_source == "channel_y" and by["m2"].physics.lp_um == 17.0
    (tmp_path / "channel.toml").write_text("width_um = 150\nheight_um = 500\nz_um = 150\nflow_rate_nl_s = 5\n"
                                           "y_from_velocity = \"lower\"\n")
    globbed = load_campaign([str(tmp_path / "day1" / "*.tif")], channel_config=tmp_path / "channel.toml")
    assert globbed.names == ("m1", "m2")
    assert all(m.shear_source == "velocity" and m.flow.flow_rate_nl_s == 5.0 for m in globbed.movies)


@pytest.mark.parametrize("text, message", [
    ('[[movies]]\npath = "m/*.tif"\nshear_rat = 1\n', "movies[1]: shear_rat: unknown setting"),
    ('[[movies]]\npath = "nothing/*.tif"\n', "matches no file"),
    ('[[movies]]\npath = "m/a.tif"\npixel_size = -1\n', "pixel_size: must be a positive"),
    ('[[movies]]\npath = "m/a.tif"\ny_um = 3\ny_from_velocity = "lower"\n', "one way to place"),
    ('[[movies]]\npath = "m/a.tif"\nprocess = {thresh = 2}\n', "unknown process parameter 'thresh'"),
    ('[defaults]\nshear_rate_s = 1\n', "no movies"),
])
def test_bad_campaign_files_give_one_line_errors(tmp_path, text, message):
    _touch_movies(tmp_path / "m", ["a.tif"])
    (tmp_path / "c.toml").write_text(text)
    with pytest.raises(ActintrackError, match=re.escape(message)) as info:
        load_campaign(tmp_path / "c.toml")
    assert "\n" not in str(info.value) and "c.toml" in str(info.value)


def test_command_line_error_is_one_line_with_exit_code_2(tmp_path, capsys):
    from actintrack.cli import main

    _touch_movies(tmp_path / "m", ["a.tif"])
    (tmp_path / "c.toml").write_text('[[movies]]\npath = "m/a.tif"\nviscosity = "thick"\n')
    assert main(["batch", str(tmp_path / "c.toml"), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "viscosity" in err[0] and err[0].startswith("actintrack batch: error:")


# --------------------------------------------------------------------------- fits and figures

def test_power_law_fit_recovers_the_exponent_with_its_uncertainty():
    rng = np.random.default_rng(3)
    shear = np.geomspace(0.5, 10.0, 14)  # the paper's range of shear rates, 1/s
    # exact data: the slope is exact
    exact = fit_power_law(shear, 0.31 * shear ** 0.75)
    assert exact.exponent == pytest.approx(0.75, abs=1e-12) and exact.prefactor == pytest.approx(0.31, rel=1e-12)
    assert exact.exponent_err == pytest.approx(0.0, abs=1e-12)
    # 10 % log-normal scatter around f = 0.2 shear^(2/3): the standard error is
    # sigma / sqrt(Sxx) = 0.1 / sqrt(sum (ln x - mean)^2), about 0.033 here
    expected_se = 0.1 / math.sqrt(((np.log(shear) - np.log(shear).mean()) ** 2).sum())
    betas, inside = [], 0
    for _ in range(200):
        f = 0.2 * shear ** (2 / 3) * np.exp(0.1 * rng.standard_normal(shear.size))
        fit = fit_power_law(shear, f)
        betas.append(fit.exponent)
        inside += fit.exponent_ci95[0] <= 2 / 3 <= fit.exponent_ci95[1]
    # unbiased to within 3 standard errors of the mean of 200 fits; the spread matches the formula
    # within 15 % (the sampling error of a standard deviation from 200 values is 5 %)
    assert abs(np.mean(betas) - 2 / 3) < 3 * expected_se / math.sqrt(200)
    assert np.std(betas, ddof=1) == pytest.approx(expected_se, rel=0.15)
    assert 0.90 <= inside / 200 <= 0.99  # the 95 % interval covers the truth about 95 % of the time
    # zero frequencies (no complete turn) and too few points
    assert fit_power_law([1.0, 2.0, 3.0], [0.0, 0.1, 0.2]).n == 2
    assert math.isnan(fit_power_law([1.0], [1.0]).exponent)


def test_sweep_simulations_are_drawn_as_open_symbols(finished, tmp_path):
    _, _, result = finished
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    pd.DataFrame([
        {"task": "a", "run_status": "ok", "mubar_over_c": 100.0, "lp_over_l": 2.0, "regime": "tumble",
         "complete": True, "max_energy": 0.1, "min_omega": 0.99, "delta_chi_rad": 3.0},
        {"task": "b", "run_status": "ok", "mubar_over_c": 3000.0, "lp_over_l": 2.0, "regime": "U",
         "complete": True, "max_energy": 12.0, "min_omega": 0.3, "delta_chi_rad": 0.4},
        {"task": "b", "run_status": "ok", "mubar_over_c": 3000.0, "lp_over_l": 2.0, "regime": "unclassified",
         "complete": False, "max_energy": 12.0, "min_omega": 0.3, "delta_chi_rad": 0.4},
        {"task": "c", "run_status": "failed", "mubar_over_c": 1e4, "lp_over_l": 2.0},
    ]).to_csv(sweep / "sweep_runs.csv", index=False)
    turns = read_sweep_turns(sweep)
    assert list(turns["task"]) == ["a", "b"] and set(turns["source"]) == {"simulation"}
    figures, _ = campaign_figures(result.movies, result.summary, result.fits, turns)
    ax = figures["phase_chart"].axes[0]
    filled = open_ = 0
    for collection in ax.collections:
        faces = collection.get_facecolors()
        n = len(collection.get_offsets())
        if len(faces) and faces[0][3] > 0:
            filled += n
        else:
            open_ += n
    assert filled == len(MOVIES) and open_ == 2
    with pytest.raises(ActintrackError, match="no sweep_runs.csv"):
        read_sweep_turns(tmp_path)
    # the sweep's thermal levels at the optical resolution, drawn in the order-parameter figure
    assert read_sweep_thermal(sweep) is None and read_sweep_thermal(None) is None
    pd.DataFrame([{"lp_over_l": 2.0, "max_energy_per_turn": 6.1, "min_omega_per_turn": 0.7}]).to_csv(
        sweep / "sweep_thermal.csv", index=False)
    figures, _ = campaign_figures(result.movies, result.summary, result.fits, turns,
                                  thermal=read_sweep_thermal(sweep))
    thermal_lines = {line.get_gid(): line.get_ydata()[0] for ax in figures["order_parameters"].axes
                     for line in ax.get_lines() if (line.get_gid() or "").startswith("thermal_")}
    assert thermal_lines == {"thermal_energy": pytest.approx(6.1), "thermal_omega": pytest.approx(0.7)}


def test_settings_record_units_and_shear_source():
    s = MovieSettings(path="/x.tif", flow=Flow(flow_rate_nl_s=5.0, stage_csv="/s.csv", stage_y_offset_um=3.0))
    assert s.shear_source == "stage"
    assert MovieSettings(path="/x.tif").shear_source == "none"
    assert json.loads(json.dumps(s.to_dict()))["flow"]["flow_rate_nl_s"] == 5.0  # the Flow record, held whole
