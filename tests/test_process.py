"""End-to-end tests of ``process`` on small rendered movies of known truth.

The movies come from :mod:`actintrack.render` (0.103 um/px, PSF sigma 1.3 px,
peak SNR about 10: the issue's conditions), so every expected value is the
renderer's truth table, not an earlier output of the pipeline.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tifffile

from actintrack import cli, synthetic, tables
from actintrack.errors import ActintrackError
from actintrack.process import ProcessParams, process_movie
from actintrack.render import RenderParams, image_center_um, photons_per_um_for_snr, render_movie
from actintrack.shear import FLOW_COLUMNS

SHAPE = (128, 128)  # 13 um field: a 6 um filament in any pose stays > 2 um from the border
LENGTH_UM = 6.0


def render_params(snr=10.0, seed=1, shape=SHAPE):
    base = RenderParams(shape=shape)
    return RenderParams(shape=shape, seed=seed, photons_per_um=photons_per_um_for_snr(snr, base))


def write_movie(path, lines, params=None, frame_interval_s=0.1, extra_objects=None):
    params = params or render_params()
    _, truth = render_movie(lines, params, path, frame_interval_s=frame_interval_s,
                            extra_objects=extra_objects)
    return Path(path), truth


def mixed_sequence(center):
    """Rods, arcs, a U hairpin (R = 1 um) and a J, with empty frames between (13 frames, 3 empty)."""
    jitter = np.random.default_rng(5).uniform(-0.05, 0.05, (16, 2))
    lines = [
        synthetic.straight_rod(LENGTH_UM, 0.2, center + jitter[0]),
        synthetic.straight_rod(LENGTH_UM, 0.5, center + jitter[1]),
        None,
        synthetic.straight_rod(LENGTH_UM, 0.9, center + jitter[2]),
        synthetic.circular_arc(LENGTH_UM, turning_angle_rad=1.0, orientation_rad=1.0, center_um=center + jitter[3]),
        synthetic.circular_arc(LENGTH_UM, turning_angle_rad=2.0, orientation_rad=1.1, center_um=center + jitter[4]),
        None,
        synthetic.circular_arc(LENGTH_UM, turning_angle_rad=3.0, orientation_rad=1.2, center_um=center + jitter[5]),
        synthetic.j_shape(LENGTH_UM, 1.0, np.pi, orientation_rad=1.3, center_um=center + jitter[6]),
        synthetic.u_hairpin(LENGTH_UM, 1.0, 1.2, orientation_rad=1.3, center_um=center + jitter[7]),
        synthetic.u_hairpin(LENGTH_UM, 1.0, 1.6, orientation_rad=1.4, center_um=center + jitter[8]),
        None,
        synthetic.u_hairpin(LENGTH_UM, 1.0, 2.0, orientation_rad=1.5, center_um=center + jitter[9]),
    ]
    return lines


@pytest.fixture(scope="module")
def mixed_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mixed")
    params = render_params()
    path, truth = write_movie(folder / "mixed.tif", mixed_sequence(image_center_um(params)), params)
    result = process_movie(path, quiet=True)
    return path, truth, result


def test_accuracy_on_known_shapes(mixed_run):
    # The targets (over the ok frames): median |dL|/L < 2 %, p95 < 5 %;
    # median |dLee| < 2 % of L; median |domega| < 0.02; median |dchi| < 1.5 deg
    # where omega > 0.3 (all of these shapes); median |dE| < 15 % E + 0.5;
    # >= 95 % of the filament frames ok (here: all 10), no empty frame ok.
    _, truth, result = mixed_run
    got = result.frames[result.frames["filament"] == 0].set_index("frame")
    true = truth.frames[truth.frames["filament"] == 0].set_index("frame")
    assert list(got.index) == list(true.index)
    empty = true["status"] == "no_filament"
    assert (got.loc[empty, "status"] == "no_filament").all()
    filled = got[~empty]
    ok = filled["status"] == "ok"
    assert ok.mean() >= 0.95, filled["status"].to_dict()
    g, t = filled[ok], true[~empty][ok]
    L = t["length_um"]
    rel_length = (g["length_um"] - L).abs() / L
    assert rel_length.median() < 0.02 and rel_length.quantile(0.95) < 0.05
    assert ((g["end_to_end_um"] - t["end_to_end_um"]).abs() / L).median() < 0.02
    assert (g["omega"] - t["omega"]).abs().median() < 0.02
    dchi = np.degrees(np.abs((g["chi_rad"] - t["chi_rad"] + np.pi / 2) % np.pi - np.pi / 2))
    assert dchi[t["omega"] > 0.3].median() < 1.5
    assert ((g["energy"] - t["energy"]).abs() / (0.15 * t["energy"] + 0.5)).median() < 1.0
    # Centres of mass within a pixel of the truth (the stage follows a fixed centre).
    assert np.hypot(g["com_x_um"] - t["com_x_um"], g["com_y_um"] - t["com_y_um"]).max() < 0.103


def test_empty_frames_rows_have_no_invented_values(mixed_run):
    _, _, result = mixed_run
    rows = result.frames[result.frames["status"] == "no_filament"]
    assert len(rows) == 3
    observables = ["length_um", "end_to_end_um", "omega", "chi_rad", "energy", "energy_kT", "com_x_um", "com_y_um"]
    assert rows[observables].isna().all().all()
    assert (rows["n_points"] == 0).all()
    assert not result.centerlines["frame"].isin(rows["frame"]).any()


def test_outputs_columns_and_meta(mixed_run):
    path, _, result = mixed_run
    out = path.parent / "mixed_actintrack"
    names = {p.name for p in out.iterdir()}
    assert {"mixed_frames.csv", "mixed_centerlines.csv", "mixed_meta.json", "mixed_observables.png"} <= names
    assert "mixed_overlay.mp4" in names or "mixed_overlay.gif" in names
    assert not [n for n in names if n.startswith(".")]  # no staging folder left behind
    frames = pd.read_csv(out / "mixed_frames.csv")
    assert list(frames.columns) == tables.FRAMES_COLUMNS
    lines = pd.read_csv(out / "mixed_centerlines.csv")
    assert list(lines.columns) == tables.CENTERLINES_COLUMNS
    # Centreline rows belong to ok rows only, and reproduce their observables.
    ok = frames[frames["status"] == "ok"]
    assert set(lines["frame"]) == set(ok["frame"])
    first = ok.iloc[0]
    r = lines[(lines["frame"] == first["frame"]) & (lines["filament"] == 0)][["x_um", "y_um"]].to_numpy()
    assert tables.frame_row(0, 0, r)["length_um"] == pytest.approx(first["length_um"], rel=1e-6)
    meta = json.loads((out / "mixed_meta.json").read_text())
    assert meta["actintrack_version"]
    assert meta["input"]["checksum"] == tables.file_checksum(path)
    assert meta["calibration"]["pixel_size_um"] == pytest.approx(0.103)
    assert meta["calibration"]["pixel_size_source"] == "file"
    assert meta["calibration"]["frame_interval_s"] == pytest.approx(0.1)
    assert meta["parameters"]["segment"]["blur_sigma_px"] == ProcessParams().segment.blur_sigma_px
    assert meta["parameters"]["centerline"]["spacing_px"] == ProcessParams().centerline.spacing_px
    assert meta["parameters"]["track"]["max_gap_frames"] == ProcessParams().track.max_gap_frames
    assert meta["parameters"]["physics"]["lp_um"] == 17.0  # the Physics record (actintrack.flow)
    assert meta["outputs"]["frames"] == "mixed_frames.csv"
    # time_s from the file's frame interval; energy_kT = E * lp / L.
    assert np.allclose(frames["time_s"], frames["frame"] * 0.1)
    assert np.allclose(ok["energy_kT"], ok["energy"] * 17.0 / ok["length_um"])


def test_frames_range_parquet_and_shear_rate(mixed_run, tmp_path):
    path, _, _ = mixed_run
    result = process_movie(path, out=tmp_path, frames="3:6", quiet=True, parquet=True, overlay=False,
                           shear_rate_s=2.0)
    assert list(result.frames["frame"]) == [3, 4, 5]
    assert np.allclose(result.frames["strain"], 2.0 * result.frames["time_s"])
    written = pd.read_parquet(tmp_path / "mixed_frames.parquet")
    # The standard columns, then the flow columns of actintrack.shear (a shear rate is known).
    flow_columns = [c for c in FLOW_COLUMNS if c != "strain"]
    assert list(written.columns) == tables.FRAMES_COLUMNS + flow_columns
    assert list(written["frame"]) == [3, 4, 5]
    assert (tmp_path / "mixed_centerlines.parquet").exists()
    assert not (tmp_path / "mixed_frames.csv").exists()
    assert json.loads((tmp_path / "mixed_meta.json").read_text())["frames_processed"] == {
        "start": 3, "stop": 6, "n": 3}


def test_flow_direction_and_gradient_sign_rotate_the_frame(tmp_path):
    # A rod at +60 deg in the image. With the flow along +y of the image the
    # output x axis is image +y, so chi = 60 - 90 = -30 deg; with the gradient
    # reversed as well the frame is reflected: chi = +30 deg.
    params = render_params()
    rod = synthetic.straight_rod(LENGTH_UM, np.radians(60), image_center_um(params))
    path, _ = write_movie(tmp_path / "rod.tif", [rod, rod], params)
    plain = process_movie(path, out=tmp_path / "a", quiet=True, overlay=False)
    turned = process_movie(path, out=tmp_path / "b", quiet=True, overlay=False, flow_direction="+y")
    mirrored = process_movie(path, out=tmp_path / "c", quiet=True, overlay=False, flow_direction="+y",
                             gradient_sign=-1)
    chi = [np.degrees(r.frames["chi_rad"].iloc[0]) for r in (plain, turned, mirrored)]
    # 0.5 deg: the chi accuracy at this SNR is ~0.1 deg (see the accuracy test).
    assert chi == pytest.approx([60.0, -30.0, 30.0], abs=0.5)
    # Lengths and shape do not depend on the frame.
    assert turned.frames["length_um"].iloc[0] == pytest.approx(plain.frames["length_um"].iloc[0], rel=1e-9)


def two_filament_movie(tmp_path, n=4):
    params = render_params()
    c = image_center_um(params)
    lines = [[synthetic.straight_rod(7.0, 0.1, c + [0, 3.0]), synthetic.straight_rod(3.5, 0.0, c - [0, 3.5])]
             for _ in range(n)]
    return write_movie(tmp_path / "two.tif", lines, params)


def test_longest_track_is_filament_zero_and_select_picks_another(tmp_path):
    path, truth = two_filament_movie(tmp_path)
    default = process_movie(path, out=tmp_path / "d", quiet=True, overlay=False)
    assert sorted(default.frames["filament"].unique()) == [0, 1]
    long_len = default.frames.loc[default.frames["filament"] == 0, "length_um"].median()
    assert long_len == pytest.approx(7.0, rel=0.05)  # both live 4 frames: the tie goes to the longer
    short_com = truth.frames[truth.frames["filament"] == 1][["com_x_um", "com_y_um"]].iloc[0].to_numpy()
    chosen = process_movie(path, out=tmp_path / "s", quiet=True, overlay=False, select=tuple(short_com + 0.3))
    zero = chosen.frames[chosen.frames["filament"] == 0]
    assert zero["length_um"].median() == pytest.approx(3.5, rel=0.05)
    assert chosen.meta["tracking"]["filament_of_interest"]["selected_by"].startswith("nearest")


def test_pixel_units_rename_columns(tmp_path):
    params = render_params()
    rod = synthetic.straight_rod(LENGTH_UM, 0.3, image_center_um(params))
    path, _ = write_movie(tmp_path / "rod.tif", [rod, rod], params)
    stack = tifffile.imread(path)
    bare = tmp_path / "bare.tif"
    tifffile.imwrite(bare, stack)  # no calibration at all
    with pytest.raises(ActintrackError, match="pixel size"):
        process_movie(bare, out=tmp_path / "x", quiet=True, overlay=False)
    result = process_movie(bare, out=tmp_path / "px", quiet=True, pixel_units=True, overlay=False)
    assert "length_px" in result.frames and "length_um" not in result.frames
    assert {"s_px", "x_px", "y_px"} <= set(result.centerlines.columns)
    assert result.frames["length_px"].iloc[0] == pytest.approx(LENGTH_UM / 0.103, rel=0.03)
    assert result.frames["energy_kT"].isna().all()  # lp is in um: not convertible without a pixel size
    assert result.meta["calibration"]["length_unit"] == "px"


def test_single_image_lists_all_filaments(tmp_path):
    params = render_params()
    c = image_center_um(params)
    _, _ = write_movie(tmp_path / "two.tif",
                       [[synthetic.straight_rod(7.0, 0.1, c + [0, 3.0]), synthetic.straight_rod(3.5, 0.0, c - [0, 3.5])]],
                       params)
    result = process_movie(tmp_path / "two.tif", quiet=True)
    assert sorted(result.frames["filament"]) == [0, 1]
    assert (result.frames["status"] == "ok").all()
    assert result.paths["overlay"].suffix == ".png"


def test_channel_selection(tmp_path):
    params = render_params()
    rod = synthetic.straight_rod(LENGTH_UM, 0.3, image_center_um(params))
    _, truth = render_movie([rod, rod], params)
    stack, _ = render_movie([rod, rod], params)
    dark = np.full_like(stack, 100)
    data = np.stack([dark, stack], axis=1)  # T C Y X: the filament is in channel 1
    path = tmp_path / "two_channels.tif"
    tifffile.imwrite(path, data, imagej=True, resolution=(1 / 0.103, 1 / 0.103),
                     metadata={"axes": "TCYX", "unit": "um", "finterval": 0.1})
    result = process_movie(path, channel=1, quiet=True, overlay=False)
    assert (result.frames["status"] == "ok").all()
    with pytest.raises(ActintrackError, match="channel"):
        process_movie(path, quiet=True, overlay=False)
    with pytest.raises(ActintrackError, match="no filament"):
        process_movie(path, channel=0, quiet=True, overlay=False)


# ---------------------------------------------------------------- bad input
def run_cli(argv, capsys):
    code = cli.main(["process", *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line(err):
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_cli_bad_inputs_exit_2_with_one_line(tmp_path, capsys, mixed_run):
    path, _, _ = mixed_run
    text = tmp_path / "notes.tif"
    text.write_text("not an image")
    cases = [
        ([tmp_path / "missing.tif"], "no such file"),
        ([text], "not a TIFF"),
        ([path, "--channel", "2"], "--channel"),
        ([path, "--frames", "20:30"], "outside"),
        ([path, "--frames", "5"], "--frames"),
        ([path, "--select", "abc"], "--select"),
        ([path, "--threshold", "bogus"], "--threshold"),
    ]
    for argv, expected in cases:
        code, _, err = run_cli([*argv, "--quiet", "--out", tmp_path / "o"], capsys)
        line = assert_one_line(err)
        assert code == 2 and expected in line, (argv, line)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_no_filament_error_keeps_earlier_outputs(tmp_path, capsys):
    params = render_params()
    rod = synthetic.straight_rod(LENGTH_UM, 0.3, image_center_um(params))
    path, _ = write_movie(tmp_path / "m.tif", [rod, rod], params)
    out = tmp_path / "out"
    code, stdout, err = run_cli([path, "--out", out, "--quiet"], capsys)
    assert code == 0 and "ok in 2/2" in stdout
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    # Same name, now a movie of pure noise: one-line error, earlier outputs untouched.
    write_movie(path, [None, None], params)
    code, _, err = run_cli([path, "--out", out, "--quiet"], capsys)
    assert code == 2 and "no filament found" in assert_one_line(err)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_crash_while_writing_keeps_earlier_outputs(tmp_path, monkeypatch):
    params = render_params()
    rod = synthetic.straight_rod(LENGTH_UM, 0.3, image_center_um(params))
    path, _ = write_movie(tmp_path / "m.tif", [rod, rod, rod], params)
    out = tmp_path / "out"
    process_movie(path, out=out, quiet=True)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr("actintrack.overlay.OverlayWriter.write", boom)
    with pytest.raises(RuntimeError):
        process_movie(path, out=out, quiet=True, frames="0:2")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # and no staging folder


def test_cli_json_summary(tmp_path, capsys):
    params = render_params()
    rod = synthetic.straight_rod(LENGTH_UM, 0.3, image_center_um(params))
    path, _ = write_movie(tmp_path / "m.tif", [rod, None, rod], params)
    code, stdout, _ = run_cli([path, "--json", "--no-overlay", "--blur-sigma", "1.2"], capsys)
    assert code == 0
    summary = json.loads(stdout)
    assert summary["frames_total"] == 3 and summary["frames_ok"] == 2
    assert summary["status_counts"] == {"ok": 2, "no_filament": 1}
    assert summary["filament_length_um"] == pytest.approx(LENGTH_UM, rel=0.03)
    meta = json.loads((tmp_path / "m_actintrack" / "m_meta.json").read_text())
    assert meta["parameters"]["segment"]["blur_sigma_px"] == 1.2


def test_a_frame_that_fails_is_marked_and_the_run_goes_on(tmp_path, monkeypatch):
    import actintrack.process as process

    params = render_params()
    rod = synthetic.straight_rod(LENGTH_UM, 0.3, image_center_um(params))
    path, _ = write_movie(tmp_path / "m.tif", [rod, rod, rod], params)
    real = process.detect_filaments
    calls = []

    def flaky(frame, *args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise ValueError("a bug\nover two lines")
        return real(frame, *args, **kwargs)

    monkeypatch.setattr(process, "detect_filaments", flaky)
    result = process_movie(path, out=tmp_path / "o", quiet=True, overlay=False)
    assert list(result.frames["status"]) == ["ok", "error", "ok"]
    assert result.meta["failed_frames"] == {"1": "ValueError: a bug over two lines"}
    assert result.frames.loc[1, ["length_um", "com_x_um"]].isna().all()


def test_unknown_keyword_is_a_type_error(mixed_run):
    path, _, _ = mixed_run
    with pytest.raises(TypeError, match="bogus"):
        process_movie(path, bogus=1)


def test_overlay_writers_keep_every_frame(tmp_path):
    # The GIF is written with a fixed palette: reading it back must give the
    # drawn colours exactly. The MP4 is lossy: check the frame count and size.
    from PIL import Image

    from actintrack.overlay import PALETTE, Drawing, OverlayWriter, render_frame

    rng = np.random.default_rng(0)
    line = np.column_stack([np.linspace(10, 30, 20), np.linspace(5, 60, 20)])
    drawn = [render_frame(rng.random((41, 67)) * 100, (0, 100),
                          [Drawing(0, "ok", line + k, (20 + k, 32 + k), (0.0, 1.0), 58.0)], 3, f"frame {k}")
             for k in range(4)]
    with OverlayWriter(tmp_path / "o.gif", fps=5) as writer:
        for image in drawn:
            writer.write(image)
    gif = Image.open(tmp_path / "o.gif")
    assert gif.n_frames == 4
    for k, image in enumerate(drawn):
        gif.seek(k)
        assert np.array_equal(np.asarray(gif.convert("RGB")), PALETTE[image])
    import cv2

    with OverlayWriter(tmp_path / "o.mp4", fps=5) as writer:
        for image in drawn:
            writer.write(image)
    if writer.path.suffix == ".mp4":  # where OpenCV has an MPEG-4 encoder
        video = cv2.VideoCapture(str(writer.path))
        assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 4
        ok, first = video.read()
        assert ok and first.shape[:2] == (124, 202)  # 41 x 67 enlarged 3x, padded to even sizes


def test_pipelined_reading_gives_the_serial_results(mixed_run, tmp_path):
    # The default (pipeline=None) decides by the CPU count; both ways explicitly.
    path, _, result = mixed_run
    serial = process_movie(path, out=tmp_path / "s", quiet=True, overlay=False, pipeline=False)
    threaded = process_movie(path, out=tmp_path / "t", quiet=True, overlay=False, pipeline=True)
    assert serial.meta["execution"]["pipeline"] is False and threaded.meta["execution"]["pipeline"] is True
    for other in (threaded, result):
        pd.testing.assert_frame_equal(serial.frames, other.frames)
        pd.testing.assert_frame_equal(serial.centerlines, other.centerlines)


def test_filament_leaving_the_field_is_never_ok_while_cut(tmp_path):
    # A 6 um rod drifts right by 0.8 um per frame out of a 13.1 um field. Where
    # the true rod reaches past the image edge (or within 2 PSF sigmas of it),
    # its measured length would be short: such frames must not be ok; once it
    # is gone the rows say no_filament.
    params = render_params()
    c = image_center_um(params)
    lines = [synthetic.straight_rod(LENGTH_UM, 0.0, c + [0.8 * k, 0.0]) for k in range(14)]
    path, truth = write_movie(tmp_path / "leave.tif", lines, params)
    result = process_movie(path, quiet=True, overlay=False)
    got = result.frames[result.frames["filament"] == 0].set_index("frame")["status"]
    edge_um = (SHAPE[1] - 1) * 0.103
    for k, r in enumerate(lines):
        right = r[:, 0].max()
        if right > edge_um - 2 * 1.3 * 0.103:
            assert got.get(k, "no_filament") != "ok", (k, right)
        if r[:, 0].min() > edge_um + 3 * 1.3 * 0.103:
            assert got.get(k) == "no_filament"
    ok = result.frames[result.frames["status"] == "ok"]
    assert len(ok) >= 3 and ((ok["length_um"] - LENGTH_UM).abs() / LENGTH_UM).max() < 0.05


# ------------------------------------------------ flow, mubar and turns (issue 5)
BOLTZMANN = 1.380649e-23  # J/K, exact (SI 2019)


def rod_movie(tmp_path, name="rod.tif", n=6, drift_um_per_frame=(0.0, 0.0), frame_interval_s=0.1):
    params = render_params()
    c = image_center_um(params)
    lines = [synthetic.straight_rod(LENGTH_UM, 0.2, c + k * np.asarray(drift_um_per_frame)) for k in range(n)]
    return write_movie(tmp_path / name, lines, params, frame_interval_s=frame_interval_s)


def test_known_shear_rate_gives_strain_and_mubar(tmp_path):
    # Non-default physics, so that each one is seen to be used.
    path, truth = rod_movie(tmp_path)
    rate, mu, lp, temp, diameter = 3.0, 1.2e-3, 10.0, 25.0, 7.0
    result = process_movie(path, out=tmp_path / "o", quiet=True, overlay=False, shear_rate_s=rate,
                           viscosity_pa_s=mu, lp_um=lp, temperature_c=temp, diameter_nm=diameter,
                           sigma_length_um=0.2, sigma_shear_rate_s=0.05)
    f = result.frames[result.frames["filament"] == 0]
    assert (f["status"] == "ok").all()
    # strain = shear rate x time (1e-12: round-off of the trapezoid sum of a constant).
    assert np.allclose(f["strain"], rate * f["time_s"], rtol=1e-12, atol=1e-15)
    assert np.allclose(f["strain_err"], 0.05 * f["time_s"], rtol=1e-12)
    # mubar = 8 pi mu gamma L^4 / (kB T lp), L the median ok length (SI units);
    # c = -ln(eps^2 e) with eps = d / L. 1e-9: only round-off differs.
    L = f["length_um"].median() * 1e-6
    mubar = 8 * np.pi * mu * rate * L**4 / (BOLTZMANN * (temp + 273.15) * lp * 1e-6)
    c = -np.log((diameter * 1e-9 / L) ** 2 * np.e)
    assert np.allclose(f["mubar"], mubar, rtol=1e-9)
    assert np.allclose(f["c"], c, rtol=1e-9)
    assert np.allclose(f["mubar_over_c"], mubar / c, rtol=1e-9)
    # Error propagation: sigma_mubar / mubar = sqrt((4 sigma_L / L)^2 + (sigma_g / g)^2).
    rel = np.hypot(4 * 0.2e-6 / L, 0.05 / rate)
    assert np.allclose(f["mubar_err"], mubar * rel, rtol=1e-9)
    # Against the truth: L is measured to well within the 2 % target, so mubar (~ L^4) within 8 %.
    L_true = LENGTH_UM * 1e-6
    assert f["mubar"].iloc[0] == pytest.approx(mubar * (L_true / L) ** 4, rel=0.08)
    meta = result.meta
    assert meta["physics"]["viscosity_pa_s"] == mu and meta["physics"]["temperature_c"] == temp
    assert meta["flow"]["source"] == "constant"
    assert meta["flow"]["filament_0"]["mubar"] == pytest.approx(mubar, rel=1e-9)
    written = pd.read_csv(tmp_path / "o" / "rod_frames.csv")
    assert np.allclose(written["mubar"], f["mubar"], rtol=1e-12)


SAMPLE_DIR = Path(__file__).resolve().parents[1] / "sample_data"


@pytest.mark.parametrize("stem, regime", [("tumbling_rod", "tumble"), ("c_buckle", "C"), ("u_turn", "U")])
def test_sample_movies_write_turns_with_the_right_regime(tmp_path, stem, regime):
    from actintrack.turns import turn_params_dict

    movie = SAMPLE_DIR / f"{stem}.tif"
    if not movie.exists():
        pytest.skip(f"{movie} is absent (sample_data/make_samples.py makes it)")
    truth = json.loads((SAMPLE_DIR / f"{stem}_truth_meta.json").read_text())
    rate = truth["shear_rate_s"]  # None for the kinematic U turn (no flow in its model)
    result = process_movie(movie, out=tmp_path, quiet=True, overlay=False, shear_rate_s=rate)
    turns = pd.read_csv(tmp_path / f"{stem}_turns.csv")
    assert list(turns.columns)[:len(tables.TURNS_COLUMNS)] == tables.TURNS_COLUMNS
    complete = turns[turns["complete"]]
    assert list(complete["regime"]) == [regime], turns[["regime", "reason"]]
    assert result.meta["turns"] == turn_params_dict()
    assert result.meta["turns_result"]["regime_counts_complete"] == {regime: 1}
    assert result.paths["turns"].name == f"{stem}_turns.csv"
    if rate is not None:
        # The strain is the turns' clock when it is known.
        frames = result.frames.set_index("frame")
        first = complete.iloc[0]
        assert first["strain_start"] == pytest.approx(rate * frames.loc[first["frame_start"], "time_s"])
    else:
        assert complete["strain_start"].isna().all()


def test_turns_table_is_written_once_with_each_turns_shear_rate_and_mubar(tmp_path, monkeypatch):
    # The physics stage gives the turns their local shear rate and mubar, so process writes the final
    # turns table once (batch no longer rewrites it to add them).
    from actintrack.shear import elasto_viscous_number

    movie = SAMPLE_DIR / "tumbling_rod.tif"
    if not movie.exists():
        pytest.skip(f"{movie} is absent (sample_data/make_samples.py makes it)")
    rate = json.loads((SAMPLE_DIR / "tumbling_rod_truth_meta.json").read_text())["shear_rate_s"]
    writes = []
    original = tables.write_table
    monkeypatch.setattr(tables, "write_table", lambda df, path, *a, **k: writes.append(Path(path).name)
                        or original(df, path, *a, **k))
    result = process_movie(movie, out=tmp_path, quiet=True, overlay=False, shear_rate_s=rate)
    assert writes.count("tumbling_rod_turns.csv") == 1
    turns = pd.read_csv(tmp_path / "tumbling_rod_turns.csv")
    assert {"length_um", "lp_over_l", "shear_rate_s", "mubar", "mubar_over_c"} <= set(turns.columns)
    assert len(turns) >= 1
    ok = result.frames[(result.frames["filament"] == 0) & (result.frames["status"] == "ok")]
    length = float(np.median(ok["length_um"]))
    # a constant rate: every turn's local rate is that rate, and mubar follows from it and the median length
    # (the table goes through CSV text: 1e-9 relative covers the printed digits)
    assert np.allclose(turns["shear_rate_s"], abs(rate), rtol=1e-12)
    assert np.allclose(turns["length_um"], length, rtol=1e-9)
    expected = elasto_viscous_number(length, abs(rate))
    assert np.allclose(turns["mubar"], expected.mubar, rtol=1e-9)
    assert np.allclose(turns["mubar_over_c"], expected.mubar_over_c, rtol=1e-9)


def test_pixel_units_skip_turns_and_say_so(tmp_path):
    path, _ = rod_movie(tmp_path)
    bare = tmp_path / "bare.tif"
    tifffile.imwrite(bare, tifffile.imread(path))
    result = process_movie(bare, out=tmp_path / "px", quiet=True, pixel_units=True, overlay=False, shear_rate_s=2.0)
    assert not any(p.name.endswith("_turns.csv") for p in (tmp_path / "px").iterdir())
    assert result.turns is None and result.meta["turns"] is None
    assert result.meta["turns_result"]["written"] is False and "px" in result.meta["turns_result"]["reason"]
    # No time either (no frame interval in the file): strain is NaN, and there is no mubar (lengths in px).
    assert "mubar" not in result.frames and result.frames["strain"].isna().all()


CHANNEL = {"width_um": 150.0, "height_um": 500.0, "z_um": 150.0}


def test_stage_record_places_the_filament_in_the_channel(tmp_path):
    from actintrack.shear import duct_shear_rate, duct_velocity

    path, truth = rod_movie(tmp_path)
    stage_csv = tmp_path / "stage.csv"
    # The stage covers frames 0-3 only (0 .. 0.35 s): frames 4 and 5 have no position.
    t = np.array([0.0, 0.15, 0.35])
    pd.DataFrame({"time_s": t, "stage_x_um": 100 + 10 * t, "stage_y_um": 20.0 + 30.0 * t}).to_csv(stage_csv, index=False)
    flow = dict(CHANNEL, flow_rate_nl_s=5.0, stage_csv=stage_csv, stage_y_offset_um=5.0)
    for sign in (1, -1):
        result = process_movie(path, out=tmp_path / f"o{sign}", quiet=True, overlay=False, image_y_sign=sign, **flow)
        f = result.frames[result.frames["filament"] == 0].reset_index(drop=True)
        # channel y = offset + stage y (linear between records) + sign x image y.
        expected_y = 5.0 + np.interp(f["time_s"], t, 20.0 + 30.0 * t) + sign * f["com_y_um"]
        inside = f["time_s"] <= 0.35
        assert np.allclose(f.loc[inside, "channel_y_um"], expected_y[inside], rtol=1e-12)
        assert f.loc[~inside, ["channel_y_um", "shear_rate_s", "strain", "mubar"]].isna().all().all()
        # The centres of mass are those of the truth to a pixel.
        true_y = 5.0 + np.interp(f["time_s"], t, 20.0 + 30.0 * t) + sign * truth.frames["com_y_um"]
        assert np.abs(f.loc[inside, "channel_y_um"] - true_y[inside]).max() < 0.103
        rate = np.abs(duct_shear_rate(expected_y[inside], 150.0, 150.0, 500.0, 5.0))
        assert np.allclose(f.loc[inside, "shear_rate_s"], rate, rtol=1e-12)
        assert np.allclose(f.loc[inside, "flow_velocity_um_s"],
                           duct_velocity(expected_y[inside], 150.0, 150.0, 500.0, 5.0), rtol=1e-12)
        # strain: trapezoid integral of |du/dy| from the first frame (t = 0).
        times = f.loc[inside, "time_s"].to_numpy()
        strain = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(times))])
        assert np.allclose(f.loc[inside, "strain"], strain, rtol=1e-12, atol=1e-15)
        assert result.meta["flow"]["source"] == "stage"
        assert result.meta["flow"]["rows_without_shear_rate"] == 2
        assert result.meta["flow"]["stage_record"]["checksum"] == tables.file_checksum(stage_csv)


def test_fixed_channel_position(tmp_path):
    from actintrack.shear import duct_shear_rate

    path, _ = rod_movie(tmp_path)
    result = process_movie(path, out=tmp_path / "o", quiet=True, overlay=False, flow_rate_nl_s=5.0, y_um=100.0)
    f = result.frames
    # Beyond the centre line du/dy < 0; the table holds its magnitude.
    assert np.allclose(f["shear_rate_s"], -duct_shear_rate(100.0, 150.0, 150.0, 500.0, 5.0), rtol=1e-12)
    assert (f["channel_y_um"] == 100.0).all()
    assert np.allclose(f["strain"], f["shear_rate_s"] * f["time_s"], rtol=1e-12)


def test_y_from_velocity_with_a_fixed_camera(tmp_path):
    # A slow flow: the rod drifts 0.2 um per 0.1 s frame through a fixed field,
    # as the duct flow does 10 um from the wall at Q = 0.3386 nL/s.
    from actintrack.shear import duct_shear_rate, duct_velocity

    q = 2.0 / duct_velocity(10.0, 150.0, 150.0, 500.0, 1.0)
    path, _ = rod_movie(tmp_path, n=8, drift_um_per_frame=(0.2, 0.0))
    result = process_movie(path, out=tmp_path / "o", quiet=True, overlay=False, flow_rate_nl_s=q,
                           y_from_velocity="lower")
    f = result.frames
    # The centre of mass is located to ~0.005 um per frame, so the median speed
    # to ~0.02 um/s; at du/dy = 0.19 1/s that is ~0.1 um in y: 0.5 um allowed,
    # which moves the shear rate (~ W - 2y) by 0.8 %: 1 % allowed.
    assert np.allclose(f["channel_y_um"], 10.0, atol=0.5)
    assert np.allclose(f["shear_rate_s"], duct_shear_rate(10.0, 150.0, 150.0, 500.0, q), rtol=0.01)
    # 10 um from the wall is more than half the 6 um rod's length: no warning.
    assert result.meta["flow"]["source"] == "velocity" and result.meta["flow"]["warnings"] == []


def test_y_from_velocity_with_a_stage_that_follows_the_filament(tmp_path):
    # Q = 5 nL/s, 40 um from the wall: the flow moves at 92 um/s. The stage
    # follows at 0.5 um/s less, so the rod drifts 0.05 um per frame in the image;
    # the lab speed is the stage's plus the image's.
    from actintrack.shear import duct_shear_rate, duct_velocity

    v = duct_velocity(40.0, 150.0, 150.0, 500.0, 5.0)
    path, _ = rod_movie(tmp_path, n=8, drift_um_per_frame=(0.05, 0.0))
    stage_csv = tmp_path / "stage.csv"
    t = np.linspace(0.0, 0.7, 8)
    pd.DataFrame({"time_s": t, "stage_x_um": (v - 0.5) * t, "stage_y_um": 0.0}).to_csv(stage_csv, index=False)
    for side, y in (("lower", 40.0), ("upper", 110.0)):
        result = process_movie(path, out=tmp_path / side, quiet=True, overlay=False, flow_rate_nl_s=5.0,
                               y_from_velocity=side, stage_csv=stage_csv)
        f = result.frames
        # Speed error ~0.02 um/s over du/dy = 1.46 1/s: ~0.02 um; 0.2 um allowed (shear rate: 0.5 %).
        assert np.allclose(f["channel_y_um"], y, atol=0.2)
        assert np.allclose(f["shear_rate_s"], duct_shear_rate(40.0, 150.0, 150.0, 500.0, 5.0), rtol=0.005)
    # Without the stage record the image speed alone (0.5 um/s) would put it at the wall.
    alone = process_movie(path, out=tmp_path / "alone", quiet=True, overlay=False, flow_rate_nl_s=5.0,
                          y_from_velocity="lower")
    assert alone.frames["channel_y_um"].max() < 1.0
    # ... closer than half the filament's length: the run says the position is wrong.
    assert any("closer than half its length" in w for w in alone.meta["flow"]["warnings"])
    assert any("closer than half its length" in w for w in alone.summary()["flow_warnings"])


def test_bad_flow_options_give_one_line_errors(tmp_path, capsys):
    path, _ = rod_movie(tmp_path)
    stage_csv = tmp_path / "stage.csv"
    pd.DataFrame({"time_s": [0.0, 1.0], "stage_x_um": [0.0, 1.0], "stage_y_um": [0.0, 0.0]}).to_csv(stage_csv,
                                                                                                   index=False)
    bare = tmp_path / "bare.tif"
    tifffile.imwrite(bare, tifffile.imread(path))
    untimed = tmp_path / "untimed.tif"  # a pixel size, but no frame interval
    tifffile.imwrite(untimed, tifffile.imread(path), imagej=True, resolution=(1 / 0.103, 1 / 0.103),
                     metadata={"axes": "TYX", "unit": "um"})
    q = ["--flow-rate-nl-s", "5"]
    cases = [
        ([path, "--shear-rate", "1", *q, "--y-um", "10"], "--shear-rate and --flow-rate-nl-s"),
        ([path, "--shear-rate", "-1"], "--shear-rate -1"),
        ([path, *q], "say where the filament is"),
        ([path, "--y-um", "10"], "--y-um: places the filament"),
        ([path, "--y-from-velocity"], "--y-from-velocity: places the filament"),
        ([path, "--width-um", "100"], "--width-um"),
        ([path, *q, "--stage-csv", stage_csv], "give --stage-y-offset-um"),
        ([path, *q, "--y-um", "10", "--stage-y-offset-um", "3"], "--stage-y-offset-um: needs"),
        ([path, *q, "--y-um", "10", "--y-from-velocity"], "--y-um and --y-from-velocity"),
        ([path, *q, "--y-from-velocity", "--stage-csv", stage_csv, "--stage-y-offset-um", "3"],
         "--y-from-velocity and --stage-y-offset-um"),
        ([path, *q, "--y-um", "200"], "--y-um 200: outside the channel"),
        ([path, *q, "--y-um", "10", "--z-um", "600"], "--z-um 600"),
        ([path, *q, "--y-um", "10", "--viscosity", "-1"], "--viscosity"),
        ([path, *q, "--stage-csv", tmp_path / "missing.csv", "--stage-y-offset-um", "3"], "no such stage file"),
        ([untimed, *q, "--y-from-velocity"], "no frame interval"),
        ([untimed, *q, "--stage-csv", stage_csv, "--stage-y-offset-um", "3"], "no frame interval"),
        ([bare, "--pixel-units", *q, "--y-um", "10"], "positions in um"),
        ([path, "--overlay-every", "0"], "--overlay-every"),
    ]
    for argv, expected in cases:
        code, _, err = run_cli([*argv, "--quiet", "--out", tmp_path / "o"], capsys)
        line = assert_one_line(err)
        assert code == 2 and expected in line, (argv, line)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_cli_reports_flow_and_turns(tmp_path, capsys):
    path, _ = rod_movie(tmp_path)
    code, stdout, _ = run_cli([path, "--quiet", "--no-overlay", "--flow-rate-nl-s", "5", "--y-um", "30",
                               "--out", tmp_path / "o"], capsys)
    assert code == 0
    assert "channel_y" in stdout and "mubar/c" in stdout and "turns of filament 0: no complete turn" in stdout
    meta = json.loads((tmp_path / "o" / "rod_meta.json").read_text())
    assert meta["parameters"]["flow"]["y_um"] == 30.0 and meta["flow"]["source"] == "channel_y"
    assert (tmp_path / "o" / "rod_turns.csv").exists()


def test_centerlines_table_is_built_like_the_shared_helper():
    # process builds the table in one go; it must equal tables.centerline_rows per piece, concatenated.
    from actintrack.process import _centerlines_table

    rng = np.random.default_rng(3)
    pieces = [(f, k, rng.random((n, 2)) * 10) for f, k, n in [(0, 0, 5), (0, 1, 7), (3, 0, 4)]]
    expected = tables.centerlines_table([tables.centerline_rows(*p) for p in pieces])
    pd.testing.assert_frame_equal(_centerlines_table(pieces), expected)
    pd.testing.assert_frame_equal(_centerlines_table([]), tables.centerlines_table([]))


def test_overlay_is_cropped_to_the_filament_and_strided(tmp_path):
    # A 4 um rod in a 256 x 256 field (26 um): the overlay shows the region it
    # covers plus a margin, enlarged to >= 256 px; meta.json records it.
    import cv2

    from actintrack.overlay import TARGET_PX

    params = render_params(shape=(256, 256))
    c = image_center_um(params)
    lines = [synthetic.straight_rod(4.0, 0.3 + 0.05 * k, c) for k in range(5)]
    path, _ = write_movie(tmp_path / "big.tif", lines, params)
    result = process_movie(path, out=tmp_path / "o", quiet=True, overlay_every=2)
    info = result.meta["overlay"]
    r0, c0, r1, c1 = info["crop_rc"]
    assert info["cropped"] and (r1 - r0) * (c1 - c0) < 0.6 * 256 * 256
    rod_px = np.vstack([result.centerlines[["x_um", "y_um"]].to_numpy()]) / 0.103
    cols, rows = rod_px[:, 0], 255 - rod_px[:, 1]
    assert c0 < cols.min() and cols.max() < c1 and r0 < rows.min() and rows.max() < r1
    assert info["scale"] * min(r1 - r0, c1 - c0) >= TARGET_PX
    assert info["frame_stride"] == 2 and info["n_frames"] == 3  # frames 0, 2, 4
    if result.paths["overlay"].suffix == ".mp4":
        video = cv2.VideoCapture(str(result.paths["overlay"]))
        assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
        ok, image = video.read()
        h, w = info["scale"] * (r1 - r0), info["scale"] * (c1 - c0)
        assert ok and image.shape[:2] == (h + h % 2, w + w % 2)
    whole = process_movie(path, out=tmp_path / "w", quiet=True, overlay_crop=False)
    assert whole.meta["overlay"]["crop_rc"] == [0, 0, 256, 256] and not whole.meta["overlay"]["cropped"]
    assert whole.meta["overlay"]["scale"] == 1


def _gif_frames(path):
    from PIL import Image

    gif = Image.open(path)
    frames = []
    for k in range(gif.n_frames):
        gif.seek(k)
        frames.append(np.asarray(gif.convert("RGB")))
    return frames


def test_overlay_drawn_during_the_pass_equals_the_second_pass(tmp_path):
    # The overlay is drawn during the detection pass, betting that the longest
    # track so far is the filament of interest; with --select it is drawn after
    # the pass. On the whole frame (no crop) both must give the same pictures,
    # pixel for pixel (GIF: lossless), including another filament's id and an
    # empty frame's label.
    params = render_params()
    c = image_center_um(params)
    lines = [[synthetic.straight_rod(7.0, 0.1 + 0.02 * k, c + [0, 3.0]),
              synthetic.straight_rod(3.5, 0.0, c - [0, 3.5])] if k != 2 else None for k in range(5)]
    path, truth = write_movie(tmp_path / "two.tif", lines, params)
    live = process_movie(path, out=tmp_path / "live", quiet=True, overlay_format="gif", overlay_crop=False)
    assert live.meta["overlay"]["drawn"] == "during the detection pass"
    long_com = truth.frames[truth.frames["filament"] == 0][["com_x_um", "com_y_um"]].iloc[0].to_numpy()
    after = process_movie(path, out=tmp_path / "after", quiet=True, overlay_format="gif", overlay_crop=False,
                          select=tuple(long_com))
    assert after.meta["overlay"]["drawn"] == "after the detection pass"
    pd.testing.assert_frame_equal(live.frames, after.frames)
    a, b = _gif_frames(live.paths["overlay"]), _gif_frames(after.paths["overlay"])
    assert len(a) == len(b) == 5
    for k, (x, y) in enumerate(zip(a, b)):
        assert np.array_equal(x, y), k


def test_overlay_falls_back_to_a_second_pass_when_the_bet_fails(tmp_path):
    # A short filament is alone for 3 frames, then a long one appears and is
    # longer-lived: the longest track changes during the movie, so the overlay
    # drawn during the pass is dropped and drawn again with the final ids.
    params = render_params()
    c = image_center_um(params)
    short = synthetic.straight_rod(3.5, 0.0, c - [0, 3.5])
    long_rod = synthetic.straight_rod(7.0, 0.1, c + [0, 3.0])
    lines = [[short]] * 3 + [[short, long_rod]] * 2 + [[long_rod]] * 6
    path, _ = write_movie(tmp_path / "late.tif", lines, params)
    result = process_movie(path, out=tmp_path / "o", quiet=True)
    zero = result.frames[result.frames["filament"] == 0]
    assert zero["length_um"].median() == pytest.approx(7.0, rel=0.05)
    info = result.meta["overlay"]
    assert info["drawn"] == "after the detection pass"
    assert "longest track changed" in info["not_drawn_during_the_pass_because"]
    assert [p.name for p in (tmp_path / "o").iterdir() if "overlay" in p.name] == [result.paths["overlay"].name]
