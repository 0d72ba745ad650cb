"""The napari plugin (actintrack.napari_plugin), headless.

napari's canvas needs OpenGL. pytest-xvfb (in the `napari` extra) starts a
virtual X display (Xvfb, Mesa's software OpenGL) for the session, and Qt runs
on it with its xcb platform: Qt's offscreen platform was tried first, and its
canvas rendered black (no OpenGL textures) on this machine, so the offscreen
platform is used only where there is no display at all, and then the module is
skipped (napari cannot even add a layer without OpenGL). Without napari, the
module is skipped too.

What is checked against known truth: the layers hold the folder's own numbers
(vertices = actintrack.coords of the centrelines table, exactly; the movie
layer's frames = the TIFF's frames); an edit made through the layer API and
saved becomes rows of <stem>_corrections.csv, and applying them gives the
observables that actintrack.shape computes from the edited points.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

if not os.environ.get("DISPLAY"):
    pytest.skip("no X display for napari's OpenGL canvas (install xvfb and pytest-xvfb)", allow_module_level=True)
os.environ.setdefault("QT_QPA_PLATFORM", "xcb")
napari = pytest.importorskip("napari")
pytest.importorskip("pytestqt")

import tifffile  # noqa: E402

from actintrack import corrections as corr  # noqa: E402
from actintrack import shape  # noqa: E402
from actintrack.napari_plugin import CORRECTED_COLOUR, STATUS_COLOURS, napari_get_reader  # noqa: E402
from actintrack.napari_plugin._layers import METADATA_KEY  # noqa: E402
from actintrack.napari_plugin._widgets import ProcessWidget, ReviewWidget  # noqa: E402
from actintrack.process import process_movie  # noqa: E402

# napari's own warning about Qt5 (theme detection needs Qt6): nothing of the plugin's
pytestmark = pytest.mark.filterwarnings("ignore:System theme detection:UserWarning")

REPO = Path(__file__).resolve().parents[1]
MOVIE = REPO / "sample_data" / "c_buckle.tif"
N_FRAMES = 10
PIXEL_UM = 0.103  # the sample movies' calibration (sample_data/README.md)


@pytest.fixture(scope="module")
def processed(processed_sample):
    return processed_sample("c_buckle", frames=(0, N_FRAMES))  # once per session (conftest)


@pytest.fixture
def folder(processed, tmp_path):
    from conftest import private_copy

    return private_copy(processed, tmp_path, "cbuckle")


@pytest.fixture(scope="module", autouse=True)
def plugin_registered():
    """The manifest, registered the way an installed package's entry point registers it."""
    from npe2 import PluginManager, PluginManifest

    manager = PluginManager.instance()
    if "actintrack" not in manager._manifests:
        manager.register(PluginManifest.from_file(REPO / "actintrack" / "napari_plugin" / "napari.yaml"))
    return manager


def _rgba(colour: str) -> np.ndarray:
    from napari.utils.colormaps.standardize_color import transform_color

    return transform_color(colour)[0]


def _by_role(viewer) -> dict:
    return {layer.metadata[METADATA_KEY]["role"]: layer for layer in viewer.layers
            if METADATA_KEY in layer.metadata}


def test_reader_accepts_results_only(folder):
    assert napari_get_reader(str(folder)) is not None
    assert napari_get_reader(str(folder / "c_buckle_meta.json")) is not None
    assert napari_get_reader(str(MOVIE)) is None
    assert napari_get_reader(str(REPO / "sample_data")) is None  # truth files are not process outputs


def test_viewer_shows_movie_traces_tracks_and_statuses(make_napari_viewer, folder):
    viewer = make_napari_viewer()
    viewer.open(str(folder), plugin="actintrack")
    layers = _by_role(viewer)
    assert set(layers) == {"movie", "centrelines", "ends", "tracks", "statuses"}
    results = corr.load_results(folder)

    movie = layers["movie"]
    assert movie.data.shape == (36, 128, 128)  # the whole movie (36 frames), lazily
    assert type(movie.data).__module__.startswith("dask")
    np.testing.assert_allclose(movie.scale, [1, PIXEL_UM, PIXEL_UM])
    np.testing.assert_array_equal(np.asarray(movie.data[7]), tifffile.imread(MOVIE, key=7))

    traces = layers["centrelines"]
    ok = results.frames[results.frames["status"] == "ok"]
    assert len(traces.data) == len(ok) == N_FRAMES  # every frame of this sample is traced
    np.testing.assert_allclose(traces.scale, [1, PIXEL_UM, PIXEL_UM])
    for path, frame in zip(traces.data, traces.features["frame"]):
        assert np.all(path[:, 0] == frame)
        # napari stores vertices as float32: 128 px * 2^-24 = 8e-6 px
        np.testing.assert_allclose(path[:, 1:], results.to_rc(results.centerline(frame, 0)), rtol=0, atol=1e-5)
    np.testing.assert_allclose(traces.edge_color, np.tile(_rgba(STATUS_COLOURS["ok"]), (N_FRAMES, 1)))
    assert list(traces.features["status"]) == ["ok"] * N_FRAMES
    np.testing.assert_allclose(traces.features["omega"], ok["omega"], rtol=1e-12)

    assert len(layers["ends"].data) == 2 * N_FRAMES
    tracks = layers["tracks"].data
    assert set(tracks[:, 0]) == {0} and sorted(tracks[:, 1]) == list(range(N_FRAMES))
    com_rc = results.to_rc(ok[["com_x_um", "com_y_um"]].to_numpy())
    np.testing.assert_allclose(tracks[:, 2:], com_rc, rtol=0, atol=1e-9)
    assert len(layers["statuses"].data) == N_FRAMES

    review = ReviewWidget(viewer)
    viewer.dims.set_current_step(0, 4)
    row = ok.set_index("frame").loc[4]
    assert "frame 4" in review.info.value and "filament 0: ok" in review.info.value
    assert f"omega {row['omega']:.3f}" in review.info.value


def test_edit_save_apply_recomputes_observables(make_napari_viewer, folder):
    viewer = make_napari_viewer()
    viewer.open(str(folder), plugin="actintrack")
    review = ReviewWidget(viewer)
    traces = _by_role(viewer)["centrelines"]
    frames = list(traces.features["frame"])
    i_move, i_delete = frames.index(3), frames.index(6)
    # move the last 15 vertices of frame 3's path two pixels down (the vertex tool does the same)
    data = [np.array(p) for p in traces.data]
    data[i_move][-15:, 1] += 2.0
    edited_rc = data[i_move][:, 1:].astype(np.float32).astype(float)  # what the layer keeps
    traces.data = data
    traces.selected_data = {i_delete}
    review.delete_selected()
    review.set_status("ambiguous", filament=0, frame=8)
    pending = review.pending()
    assert sorted(zip(pending["frame"], pending["action"])) == [(3, "move"), (6, "delete"), (8, "set_status")]

    target = review.save_corrections()
    assert target == folder / "c_buckle_corrections.csv"
    assert review.pending().empty  # saved: nothing new any more
    fixed = review.apply_corrections()

    edited_um = fixed.to_xy(edited_rc)
    truth = shape.shape_observables(edited_um, lp=17.0)
    row = fixed.frames.set_index("frame").loc[3]
    for name in ("length_um", "end_to_end_um", "omega", "chi_rad", "energy", "energy_kT", "com_x_um", "com_y_um"):
        assert row[name] == pytest.approx(truth[name], rel=1e-12, abs=1e-15), name
    statuses = fixed.frames.set_index("frame")["status"]
    assert statuses[6] == corr.REJECTED and statuses[8] == "ambiguous"
    assert fixed.meta["corrections"]["frames_corrected_by_hand"] == [3, 6, 8]
    # the viewer shows the corrected result: frame 3 magenta, frames 6 and 8 without a trace
    traces = _by_role(viewer)["centrelines"]
    shown = list(traces.features["frame"])
    assert 6 not in shown and 8 not in shown and len(shown) == N_FRAMES - 2
    np.testing.assert_allclose(traces.edge_color[shown.index(3)], _rgba(CORRECTED_COLOUR))
    np.testing.assert_allclose(traces.edge_color[shown.index(2)], _rgba(STATUS_COLOURS["ok"]))
    markers = _by_role(viewer)["statuses"]
    ambiguous = list(markers.features["frame"]).index(8)
    assert markers.features["status"][ambiguous] == "ambiguous"
    np.testing.assert_allclose(markers.face_color[ambiguous], _rgba(STATUS_COLOURS["ambiguous"]))
    # a rerun of process applies the saved corrections again
    rerun = process_movie(MOVIE, out=folder, overlay=False, quiet=True, frames=(0, N_FRAMES))
    assert rerun.frames.set_index("frame").loc[3, "energy"] == pytest.approx(truth["energy"], rel=1e-12)


def test_process_widget_runs_on_an_image_layer(make_napari_viewer, tmp_path):
    viewer = make_napari_viewer()
    data = tifffile.imread(MOVIE)[:6]
    viewer.add_image(data, name="buckle", scale=(1, PIXEL_UM, PIXEL_UM))  # a layer without a file
    widget = ProcessWidget(viewer)
    widget.out.value = str(tmp_path / "out")
    widget.frame_interval.value = 0.1
    widget.threshold.value = "otsu"
    result = widget.run(blocking=True)
    assert widget.progress.value == widget.progress.max == 6
    assert (tmp_path / "out" / "buckle_frames.csv").exists() and (tmp_path / "out" / "buckle_meta.json").exists()
    assert result.meta["calibration"]["pixel_size_um"] == pytest.approx(PIXEL_UM, rel=1e-6)
    assert len(_by_role(viewer)["centrelines"].data) == int((result.frames["status"] == "ok").sum()) > 0


def test_screenshot_shows_the_traces(make_napari_viewer, folder, tmp_path, qtbot):
    if os.environ["QT_QPA_PLATFORM"] != "xcb":
        pytest.skip("the canvas renders only on an X display (QT_QPA_PLATFORM=xcb)")
    viewer = make_napari_viewer(show=True)
    viewer.window._qt_window.resize(1000, 700)
    viewer.open(str(folder), plugin="actintrack")
    viewer.dims.set_current_step(0, 5)
    for layer in viewer.layers:  # only the movie and the traces: the status marker is green too
        layer.visible = METADATA_KEY in layer.metadata and layer.metadata[METADATA_KEY]["role"] in (
            "movie", "centrelines")
    qtbot.wait(50)  # let the window lay out and draw once
    viewer.reset_view()
    qtbot.wait(50)
    image = viewer.screenshot(str(tmp_path / "viewer.png"), canvas_only=True, flash=False)
    assert (tmp_path / "viewer.png").exists()
    rgb = image[..., :3].astype(int)
    green = (rgb[..., 1] > 200) & (rgb[..., 0] < 80) & (rgb[..., 2] < 80)
    # the ok trace of frame 5 (an 8 um filament: ~78 image px, 1.5 px wide) is drawn in green, as
    # a line: its green pixels span at least a third of the movie's width on the screen
    assert green.sum() > 100
    rows, cols = np.nonzero(green)
    movie_width_on_screen = min(rgb.shape[:2])  # reset_view fits the 128 x 128 movie into the canvas
    assert max(np.ptp(rows), np.ptp(cols)) > movie_width_on_screen / 3
    # and the movie is drawn under it: a grey background, not a black canvas
    grey = (np.abs(rgb[..., 0] - rgb[..., 1]) < 5) & (rgb[..., 0] > 20)
    assert grey.mean() > 0.2
