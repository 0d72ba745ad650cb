"""ImageJ ROI sets (actintrack.roi, export-rois / import-rois) and a check with ImageJ itself.

The ROI coordinates are checked against the movie's own pixels: the polyline of
each frame must run along the filament's bright ridge in that frame (its mean
intensity far above the frame's background), in pixels that follow
actintrack.coords exactly (x_imagej = col + 0.5, y_imagej = row + 0.5).
ImageJ (Debian's `imagej` package, run headless under xvfb-run) opens the
movie and the set and measures each ROI; that test is skipped where ImageJ or
xvfb-run is absent.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tifffile

roifile = pytest.importorskip("roifile")

from actintrack import corrections as corr  # noqa: E402
from actintrack import shape  # noqa: E402
from actintrack.errors import ActintrackError  # noqa: E402
from actintrack.roi import export_rois, import_rois, roi_name  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MOVIE = REPO / "sample_data" / "u_turn.tif"
N_FRAMES = 8


@pytest.fixture(scope="module")
def processed(processed_sample):
    return processed_sample("u_turn", frames=(0, N_FRAMES))  # once per session (conftest)


@pytest.fixture
def folder(processed, tmp_path):
    from conftest import private_copy

    return private_copy(processed, tmp_path, "uturn")


def _ridge_contrast(frame: np.ndarray, xy_imagej: np.ndarray) -> float:
    """Mean intensity at the ROI's points (bilinear) minus the frame's median."""
    from scipy.ndimage import map_coordinates

    rc = (xy_imagej - 0.5)[:, ::-1].T
    return float(map_coordinates(frame.astype(float), rc, order=1).mean() - np.median(frame))


def test_export_writes_polylines_on_their_frames_in_movie_pixels(folder, tmp_path):
    path = export_rois(folder, tmp_path / "rois")
    assert path.name == "u_turn_rois.zip"
    rois = roifile.roiread(path)
    results = corr.load_results(folder)
    movie = tifffile.imread(MOVIE)
    assert [r.name for r in rois] == [roi_name(f, 0) for f in range(N_FRAMES)]
    for frame, roi in enumerate(rois):
        assert roi.roitype == roifile.ROI_TYPE.POLYLINE
        assert roi.position == frame + 1  # ImageJ counts stack positions from 1
        xy = roi.coordinates()
        expected = results.to_rc(results.centerline(frame, 0))[:, ::-1] + 0.5
        np.testing.assert_allclose(xy, expected, rtol=0, atol=1e-4)  # float32 storage
        # on the filament in its own frame: the sample's ridge is ~125 counts above its background,
        # a polyline that misses it by one pixel or more loses more than half of that
        assert _ridge_contrast(movie[frame], xy) > 60
        assert _ridge_contrast(movie[frame], xy + [0, 3]) < 30  # three pixels off: background
        # the polyline's length in um is the table's length (pixel size 0.103 um)
        assert shape.contour_length(xy) * 0.103 == pytest.approx(
            results.frames.set_index("frame").at[frame, "length_um"], rel=1e-5)


def test_edited_set_round_trips_as_corrections(folder, tmp_path):
    path = export_rois(folder, tmp_path / "rois")
    rois = roifile.roiread(path)
    # in "Fiji": move the last 10 points of frame 2 down by 2 px, delete frame 6, draw a new ROI on frame 7
    # for filament 1 (a filament the run did not find), leave the rest as it was
    edited = []
    for roi in rois:
        frame = roi.position - 1
        if frame == 6:
            continue
        xy = roi.coordinates().astype(float)
        if frame == 2:
            xy[-10:, 1] += 2.0
        new = roifile.ImagejRoi.frompoints(xy, name=roi.name, position=frame)
        new.roitype = roifile.ROI_TYPE.POLYLINE
        edited.append(new)
    drawn = roifile.ImagejRoi.frompoints(np.array([[20.5, 20.5], [30.5, 25.5], [40.5, 20.5]]),
                                         name="0007-0020-0030 fil1", position=7)
    drawn.roitype = roifile.ROI_TYPE.POLYLINE
    edited.append(drawn)
    edited_path = tmp_path / "edited.zip"
    roifile.roiwrite(edited_path, edited)

    found = import_rois(edited_path, folder)
    assert sorted(zip(found["frame"], found["filament"], found["action"])) == [
        (2, 0, "move"), (6, 0, "delete"), (7, 1, "move")]
    results = corr.load_results(folder)
    moved = corr.parse_points(found.set_index("frame").at[2, "points"])
    expected_rc = results.to_rc(results.centerline(2, 0))
    expected_rc[-10:, 0] += 2.0  # ImageJ y is the row
    np.testing.assert_allclose(results.to_rc(moved), expected_rc, rtol=0, atol=1e-4)

    done = subprocess.run([sys.executable, "-m", "actintrack", "import-rois", str(edited_path), str(folder),
                           "--json"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["frames_corrected_by_hand"] == [2, 6, 7]
    fixed = corr.load_results(folder)
    frames = fixed.frames.set_index(["frame", "filament"])
    assert frames.at[(6, 0), "status"] == corr.REJECTED
    assert frames.at[(2, 0), "length_um"] == pytest.approx(shape.contour_length(moved), rel=1e-12)
    drawn_um = results.to_xy(np.array([[20.0, 20.0], [25.0, 30.0], [20.0, 40.0]]))
    assert frames.at[(7, 1), "status"] == "ok"
    assert frames.at[(7, 1), "length_um"] == pytest.approx(shape.contour_length(drawn_um), rel=1e-6)
    # exporting the corrected folder and importing that unedited set finds nothing new
    again = export_rois(folder, tmp_path / "again")
    assert import_rois(again, folder).empty


def test_cli_export_and_bad_inputs(folder, tmp_path):
    done = subprocess.run([sys.executable, "-m", "actintrack", "export-rois", str(folder), "--out",
                           str(tmp_path / "cli"), "--json"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["n_rois"] == N_FRAMES
    assert (tmp_path / "cli" / "u_turn_rois.zip").exists()
    (tmp_path / "bad.zip").write_bytes(b"not a zip")
    bad = subprocess.run([sys.executable, "-m", "actintrack", "import-rois", str(tmp_path / "bad.zip"), str(folder)],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "not an ImageJ ROI set" in bad.stderr and "Traceback" not in bad.stderr
    with pytest.raises(ActintrackError, match="no <stem>_meta.json"):
        export_rois(tmp_path, tmp_path / "x")


_MACRO = r"""
args = split(getArgument(), "|");
open(args[0]);
roiManager("Open", args[1]);
n = roiManager("count");
getPixelSize(unit, pw, ph);
s = "" + n + "," + nSlices + "," + pw + "\n";
for (i = 0; i < n; i++) {
  roiManager("select", i);
  s = s + Roi.getName + "," + selectionType() + "," + getSliceNumber() + "," + getValue("Length") + ","
        + getValue("Mean") + "\n";
}
File.saveString(s, args[2]);
"""


def _imagej_command():
    jar = Path("/usr/share/java/ij.jar")
    java, xvfb = shutil.which("java"), shutil.which("xvfb-run")
    if not (jar.exists() and java and xvfb):
        return None
    return [xvfb, "-a", java, "-Djava.awt.headless=false", "-jar", str(jar), "-batch"]


def test_imagej_opens_the_set_over_the_movie(folder, tmp_path):
    command = _imagej_command()
    if command is None:
        pytest.skip("ImageJ (Debian package imagej: /usr/share/java/ij.jar), java or xvfb-run not found")
    path = export_rois(folder, tmp_path / "rois")
    macro, out = tmp_path / "check.ijm", tmp_path / "measured.txt"
    macro.write_text(_MACRO)
    done = subprocess.run([*command, str(macro), f"{MOVIE}|{path}|{out}"], capture_output=True, text=True,
                          timeout=180, env={**os.environ, "HOME": str(tmp_path)})
    assert out.exists(), f"ImageJ wrote nothing: {done.stdout[-2000:]} {done.stderr[-2000:]}"
    header, *lines = out.read_text().splitlines()
    n, n_slices, pixel = header.split(",")
    assert int(n) == N_FRAMES and int(n_slices) == 45 and float(pixel) == pytest.approx(0.103)
    results = corr.load_results(folder)
    lengths = results.frames.set_index("frame")["length_um"]
    movie = tifffile.imread(MOVIE)
    for frame, line in enumerate(lines):
        name, kind, slice_number, length, mean = line.split(",")
        assert name == roi_name(frame, 0)
        assert int(kind) == 6  # ImageJ's polyline
        assert int(slice_number) == frame + 1  # selecting the ROI shows its frame
        # ImageJ's calibrated length of the sub-pixel polyline is the table's contour length
        # (float32 coordinates: 1e-5 relative)
        assert float(length) == pytest.approx(lengths[frame], rel=1e-4)
        # ImageJ's mean along the line, on the frame it selected: the filament's ridge
        assert float(mean) - np.median(movie[frame]) > 60
