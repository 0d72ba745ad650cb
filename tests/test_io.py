"""Tests of actintrack.io: reading TIFF / ImageJ / OME-TIFF movies lazily, with calibration."""

from __future__ import annotations

import json
import logging
import math
import struct
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import tifffile

from actintrack.commands._options import as_flags
from actintrack.errors import ActintrackError
from actintrack.io import Calibration, movie_summary, read_movie



def movie_array(shape, dtype=np.uint16, seed=0):
    """Random pixels of ``dtype``, distinct enough that a wrong frame or channel shows."""
    rng = np.random.default_rng(seed)
    if np.dtype(dtype).kind == "f":
        return rng.normal(100.0, 10.0, shape).astype(dtype)
    info = np.iinfo(dtype)
    return rng.integers(info.min, info.max, shape, dtype=dtype, endpoint=True)


def write_imagej(path, data, axes, unit="micron", pixels_per_unit=10.0, finterval=0.5, **kwargs):
    metadata = {"axes": axes}
    if unit is not None:
        metadata["unit"] = unit
    if finterval is not None:
        metadata["finterval"] = finterval
    tifffile.imwrite(path, data, imagej=True, metadata=metadata,
                     resolution=(pixels_per_unit, pixels_per_unit), **kwargs)
    return path


def set_imagej_unit(path, unit):
    """Rewrite the ImageJ unit in place (tifffile writes only ASCII descriptions itself)."""
    with tifffile.TiffFile(path) as tif:
        description = tif.pages[0].description
    assert "unit=micron" in description
    tifffile.tiffcomment(path, description.replace("unit=micron", f"unit={unit}").encode("utf-8"))


def assert_one_line_error(excinfo, path):
    message = str(excinfo.value)
    assert "\n" not in message
    assert Path(path).name in message
    return message


# -- ImageJ ---------------------------------------------------------------------------
@pytest.mark.parametrize("compression", [None, "zlib"])
def test_imagej_tyx_uint16_micron_finterval(tmp_path, compression):
    # Uncompressed data take the direct (contiguous) path, zlib data the page-by-page path.
    data = movie_array((6, 20, 24))
    path = write_imagej(tmp_path / "tyx.tif", data, "TYX", compression=compression)
    with read_movie(path) as movie:
        assert len(movie) == 6 and movie.shape == (6, 20, 24)
        assert movie.dtype == np.uint16 and movie.axes == "TYX"
        for t in range(6):
            np.testing.assert_array_equal(movie[t], data[t])
        np.testing.assert_array_equal(movie[-1], data[-1])
        assert [t for t, _ in movie.iter_frames()] == list(range(6))
        cal = movie.calibration
        # 10 pixels per micron stored as a TIFF rational: exact to float precision.
        assert cal.pixel_size_um == pytest.approx(0.1, rel=1e-9)
        assert cal.frame_interval_s == pytest.approx(0.5, rel=1e-12)
        assert (cal.pixel_size_source, cal.frame_interval_source) == ("file", "file")
        assert cal.unit_in_file == "micron" and cal.has_um and not cal.pixel_units
        assert movie.metadata["format"] == "imagej" and movie.metadata["time_axis"] == "T"


@pytest.mark.parametrize("compression", [None, "zlib"])
def test_imagej_tzcyx_channel_and_plane_selection(tmp_path, compression):
    data = movie_array((4, 3, 2, 10, 12))
    path = write_imagej(tmp_path / "tzcyx.tif", data, "TZCYX", compression=compression)
    for z in range(3):
        for c in range(2):
            with read_movie(path, channel=c, z=z) as movie:
                assert movie.shape == (4, 10, 12) and movie.axes == "TZCYX"
                for t in range(4):
                    np.testing.assert_array_equal(movie[t], data[t, z, c])
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path, z=0)
    assert "2 channels" in assert_one_line_error(excinfo, path)
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path, channel=2, z=0)
    message = assert_one_line_error(excinfo, path)
    # the library names its parameter; the command line shows the flag
    assert "channel 2" in message and "2 channels" in message and "--channel" not in message
    assert "--channel 2" in as_flags(message, excinfo.value.parameter)
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path, channel=0)
    assert "3 Z planes" in assert_one_line_error(excinfo, path)
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path, channel=0, z=3)
    assert "3 Z planes" in assert_one_line_error(excinfo, path)


def test_imagej_zcyx_reads_z_as_time_and_cyx_as_one_frame(tmp_path):
    data = movie_array((5, 2, 8, 9))
    path = write_imagej(tmp_path / "zcyx.tif", data, "ZCYX")
    with read_movie(path, channel=1) as movie:
        assert len(movie) == 5 and movie.metadata["time_axis"] == "Z"
        assert any("read as time" in note for note in movie.metadata["notes"])
        np.testing.assert_array_equal(movie[3], data[3, 1])
    with read_movie(path, channel=1, z=2) as movie:  # a chosen plane leaves one frame
        assert len(movie) == 1
        np.testing.assert_array_equal(movie[0], data[2, 1])
    path = write_imagej(tmp_path / "cyx.tif", data[0], "CYX")
    with read_movie(path, channel=0) as movie:
        assert movie.shape == (1, 8, 9) and movie.metadata["time_axis"] is None
        np.testing.assert_array_equal(movie[0], data[0, 0])


def test_imagej_hyperstack_with_a_single_ifd(tmp_path):
    # ImageJ writes hyperstacks over 4 GB with one IFD followed by all the
    # pixel data; imitate one by cutting the IFD chain after the first page.
    data = movie_array((7, 16, 20))
    path = write_imagej(tmp_path / "one_ifd.tif", data, "TYX")
    with tifffile.TiffFile(path) as tif:
        ifd, byteorder = tif.pages[0].offset, tif.byteorder
    raw = bytearray(path.read_bytes())
    n_tags = struct.unpack(byteorder + "H", raw[ifd: ifd + 2])[0]
    next_ifd = ifd + 2 + 12 * n_tags
    raw[next_ifd: next_ifd + 4] = b"\0\0\0\0"
    path.write_bytes(bytes(raw))
    with tifffile.TiffFile(path) as tif:
        assert len(tif.pages) == 1 and tif.series[0].is_truncated  # the case under test
    with read_movie(path) as movie:
        assert len(movie) == 7
        for t in range(7):
            np.testing.assert_array_equal(movie[t], data[t])


@pytest.mark.parametrize("unit, um_per_unit", [
    ("micron", 1.0), ("microns", 1.0), ("um", 1.0), ("\u00b5m", 1.0), ("\u03bcm", 1.0),
    ("\\u00B5m", 1.0), ("nm", 1e-3), ("mm", 1e3),
])
def test_imagej_unit_spellings(tmp_path, unit, um_per_unit):
    path = write_imagej(tmp_path / "unit.tif", movie_array((2, 8, 8)), "TYX", pixels_per_unit=4.0)
    set_imagej_unit(path, unit)
    with read_movie(path) as movie:
        # 4 pixels per unit -> 0.25 unit per pixel.
        assert movie.calibration.pixel_size_um == pytest.approx(0.25 * um_per_unit, rel=1e-12)
        assert movie.calibration.unit_in_file == unit


@pytest.mark.parametrize("unit", ["px", "pixel", "pixels", ""])
def test_imagej_pixel_unit_means_no_calibration(tmp_path, unit):
    path = write_imagej(tmp_path / "px.tif", movie_array((2, 8, 8)), "TYX", pixels_per_unit=4.0)
    set_imagej_unit(path, unit)
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path)
    assert "no pixel size" in assert_one_line_error(excinfo, path)


def test_imagej_unknown_unit_is_refused_not_guessed(tmp_path):
    path = write_imagej(tmp_path / "odd.tif", movie_array((2, 8, 8)), "TYX")
    set_imagej_unit(path, "furlong")
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path)
    assert "'furlong'" in assert_one_line_error(excinfo, path)
    with read_movie(path, pixel_size=0.3) as movie:
        assert movie.calibration.pixel_size_um == 0.3


def test_imagej_time_unit_and_spacing(tmp_path):
    # tunit=min scales finterval; the Z 'spacing' is never a frame interval.
    path = tmp_path / "tunit.tif"
    tifffile.imwrite(path, movie_array((3, 8, 8)), photometric="minisblack", metadata=None,
                     resolution=(5.0, 5.0),
                     description="ImageJ=1.54f\nimages=3\nframes=3\nunit=micron\nfinterval=2\ntunit=min\n")
    with read_movie(path) as movie:
        assert movie.calibration.frame_interval_s == pytest.approx(120.0, rel=1e-12)
        assert movie.calibration.pixel_size_um == pytest.approx(0.2, rel=1e-12)
    path = write_imagej(tmp_path / "spacing.tif", movie_array((3, 8, 8)), "ZYX", finterval=None)
    with read_movie(path) as movie:
        assert movie.calibration.frame_interval_s is None
        assert movie.calibration.frame_interval_source == "none"
        assert math.isnan(movie.calibration.time_s(2))


# -- OME-TIFF ---------------------------------------------------------------------------
@pytest.mark.parametrize("size, unit, expected_um", [(0.1061, "µm", 0.1061), (106.1, "nm", 0.1061)])
def test_ome_physical_size_and_time_increment(tmp_path, size, unit, expected_um):
    data = movie_array((4, 2, 10, 12))
    path = tmp_path / "movie.ome.tif"
    tifffile.imwrite(path, data, ome=True, metadata={
        "axes": "TCYX", "PhysicalSizeX": size, "PhysicalSizeXUnit": unit,
        "PhysicalSizeY": size, "PhysicalSizeYUnit": unit, "TimeIncrement": 2.5})
    with read_movie(path, channel=1) as movie:
        assert movie.metadata["format"] == "ome"
        assert movie.calibration.pixel_size_um == pytest.approx(expected_um, rel=1e-12)
        assert movie.calibration.frame_interval_s == pytest.approx(2.5, rel=1e-12)
        assert movie.calibration.unit_in_file == unit
        for t in range(4):
            np.testing.assert_array_equal(movie[t], data[t, 1])


def test_ome_plane_delta_t_gives_interval(tmp_path):
    path = tmp_path / "planes.ome.tif"
    delta_t = [0.0, 0.5, 1.0, 1.5]
    tifffile.imwrite(path, movie_array((4, 8, 8)), ome=True, metadata={
        "axes": "TYX", "PhysicalSizeX": 0.2, "Plane": {"DeltaT": delta_t, "DeltaTUnit": ["s"] * 4}})
    with read_movie(path) as movie:
        assert movie.calibration.frame_interval_s == pytest.approx(0.5, rel=1e-12)
        assert movie.metadata["frame_interval_from"].startswith("OME Plane DeltaT")
        # PhysicalSizeX without a unit is in micrometres (the OME default).
        assert movie.calibration.pixel_size_um == pytest.approx(0.2, rel=1e-12)


# -- plain TIFF ---------------------------------------------------------------------------
def test_plain_single_image_is_one_frame_movie(tmp_path):
    data = movie_array((30, 40))
    path = tmp_path / "single.tif"
    tifffile.imwrite(path, data, metadata=None)
    with read_movie(path, pixel_size=0.1) as movie:
        assert len(movie) == 1 and movie.shape == (1, 30, 40)
        np.testing.assert_array_equal(movie[0], data)
        assert movie.metadata["format"] == "tiff" and movie.metadata["time_axis"] is None
        assert movie.calibration.pixel_size_source == "command line"


@pytest.mark.parametrize("metadata", [None, {}], ids=["generic pages", "tifffile shaped"])
def test_plain_multipage_stack(tmp_path, metadata):
    data = movie_array((7, 16, 18))
    path = tmp_path / "stack.tif"
    tifffile.imwrite(path, data, photometric="minisblack", metadata=metadata)
    with read_movie(path, pixel_units=True) as movie:
        assert len(movie) == 7
        assert [np.array_equal(frame, data[t]) for t, frame in movie.iter_frames()] == [True] * 7
        assert movie.metadata["time_axis"] in ("I", "Q")


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int16, np.uint32, np.float32])
def test_pixel_types_are_kept(tmp_path, dtype):
    data = movie_array((3, 12, 14), dtype=dtype)
    path = write_imagej(tmp_path / "dtype.tif", data, "TYX") if dtype != np.uint32 else tmp_path / "u32.tif"
    if dtype == np.uint32:  # ImageJ has no 32-bit integer type: a plain TIFF
        tifffile.imwrite(path, data, photometric="minisblack", metadata=None)
    with read_movie(path, pixel_size=0.1) as movie:
        assert movie.dtype == dtype and movie[2].dtype == dtype
        np.testing.assert_array_equal(movie[2], data[2])


def test_big_endian_file_gives_native_frames(tmp_path):
    data = movie_array((3, 10, 10))
    path = tmp_path / "big_endian.tif"
    tifffile.imwrite(path, data, byteorder=">", photometric="minisblack", metadata=None)
    with read_movie(path, pixel_units=True) as movie:
        frame = movie[1]
        assert frame.dtype.isnative
        np.testing.assert_array_equal(frame, data[1])


@pytest.mark.parametrize("planar", [False, True])
def test_rgb_needs_a_channel(tmp_path, planar):
    rgb = movie_array((3, 10, 12, 3), dtype=np.uint8)
    path = tmp_path / "rgb.tif"
    if planar:
        tifffile.imwrite(path, np.moveaxis(rgb, -1, 1), photometric="rgb", planarconfig="separate", metadata=None)
    else:
        tifffile.imwrite(path, rgb, photometric="rgb", metadata=None)
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path, pixel_units=True)
    assert "--channel" in as_flags(assert_one_line_error(excinfo, path), excinfo.value.parameter)
    with read_movie(path, channel=1, pixel_units=True) as movie:
        assert movie.shape == (3, 10, 12)
        np.testing.assert_array_equal(movie[2], rgb[2, :, :, 1])


def test_single_channel_accepts_only_channel_zero(tmp_path):
    path = write_imagej(tmp_path / "one.tif", movie_array((2, 8, 8)), "TYX")
    with read_movie(path, channel=0) as movie:
        assert len(movie) == 2
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path, channel=1)
    assert "single channel" in assert_one_line_error(excinfo, path)


# -- calibration from TIFF tags and the command line ------------------------------------
@pytest.mark.parametrize("resolution, unit, expected_um", [
    (1e5, "CENTIMETER", 0.1),    # 1e5 px/cm = 0.1 um/px
    (254000.0, "INCH", 0.1),     # 254000 px/inch = 25400 um / 254000
])
def test_tiff_resolution_unit_tags(tmp_path, resolution, unit, expected_um):
    path = tmp_path / "res.tif"
    tifffile.imwrite(path, movie_array((8, 8)), resolution=(resolution, resolution),
                     resolutionunit=unit, metadata=None)
    with read_movie(path) as movie:
        assert movie.calibration.pixel_size_um == pytest.approx(expected_um, rel=1e-9)
        assert movie.calibration.pixel_size_source == "file"


def test_print_dpi_and_unitless_resolution_are_not_a_calibration(tmp_path):
    for name, unit, resolution in (("dpi.tif", "INCH", 72.0), ("none.tif", "NONE", 9.0)):
        path = tmp_path / name
        tifffile.imwrite(path, movie_array((8, 8)), resolution=(resolution, resolution),
                         resolutionunit=unit, metadata=None)
        with pytest.raises(ActintrackError) as excinfo:
            read_movie(path)
        assert "no pixel size" in assert_one_line_error(excinfo, path)


def test_no_calibration_needs_pixel_size_or_pixel_units(tmp_path):
    path = tmp_path / "bare.tif"
    tifffile.imwrite(path, movie_array((3, 8, 8)), photometric="minisblack", metadata=None)
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path)
    assert str(excinfo.value) == (f"{path}: no pixel size in the file's metadata; give pixel_size UM "
                                  "(or pixel_units to report lengths in pixels)")
    assert as_flags(str(excinfo.value), excinfo.value.parameter) == (
        f"{path}: no pixel size in the file's metadata; give --pixel-size UM "
        "(or --pixel-units to report lengths in pixels)")
    with read_movie(path, pixel_size=0.1) as movie:
        cal = movie.calibration
        assert cal.pixel_size_um == 0.1 and cal.pixel_size_source == "command line"
        assert cal.frame_interval_s is None and cal.frame_interval_source == "none"
    with read_movie(path, pixel_units=True) as movie:
        cal = movie.calibration
        assert cal.pixel_size_um is None and cal.pixel_units and not cal.has_um
        assert cal.length_unit == "px" and cal.length_scale == 1.0
        assert cal.pixel_size_source == "none"


def test_command_line_overrides_file(tmp_path):
    path = write_imagej(tmp_path / "cal.tif", movie_array((2, 8, 8)), "TYX")
    with read_movie(path, pixel_size=0.2, frame_interval=3.0) as movie:
        cal = movie.calibration
        assert (cal.pixel_size_um, cal.frame_interval_s) == (0.2, 3.0)
        assert (cal.pixel_size_source, cal.frame_interval_source) == ("command line", "command line")
        # What the file said stays on record.
        assert movie.metadata["pixel_size_in_file_um"] == pytest.approx(0.1, rel=1e-9)
        assert movie.metadata["frame_interval_in_file_s"] == pytest.approx(0.5, rel=1e-12)
    with read_movie(path, pixel_units=True) as movie:  # --pixel-units only applies without a pixel size
        assert movie.calibration.pixel_size_um == pytest.approx(0.1, rel=1e-9)
        assert not movie.calibration.pixel_units


def test_non_square_pixels_are_refused_unless_overridden(tmp_path):
    path = tmp_path / "aniso.tif"
    tifffile.imwrite(path, movie_array((2, 8, 8)), imagej=True, metadata={"axes": "TYX", "unit": "micron"},
                     resolution=(10.0, 5.0))
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path)
    assert "not square" in assert_one_line_error(excinfo, path)
    with read_movie(path, pixel_size=0.1) as movie:
        assert movie.calibration.pixel_size_um == 0.1


@pytest.mark.parametrize("kwargs, option", [
    ({"pixel_size": -0.1}, "--pixel-size"), ({"pixel_size": float("nan")}, "--pixel-size"),
    ({"frame_interval": 0.0}, "--frame-interval"), ({"channel": -1}, "--channel"),
    ({"pixel_size": 0.1, "pixel_units": True}, "--pixel-units"),
])
def test_bad_option_values(tmp_path, kwargs, option):
    path = write_imagej(tmp_path / "ok.tif", movie_array((2, 8, 8)), "TYX")
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path, **kwargs)
    # the library names the Python parameter, the command line shows the flag
    assert option[2:].replace("-", "_") in str(excinfo.value) and "--" not in str(excinfo.value)
    assert option in as_flags(str(excinfo.value), excinfo.value.parameter) and "\n" not in str(excinfo.value)


def test_calibration_dict_round_trip_and_times():
    cal = Calibration(pixel_size_um=0.1061, frame_interval_s=10.0, pixel_size_source="file",
                      frame_interval_source="command line", unit_in_file="micron")
    data = json.loads(json.dumps(cal.to_dict()))
    assert data["length_unit"] == "um"
    assert Calibration.from_dict(data) == cal
    np.testing.assert_array_equal(cal.time_s(np.arange(3)), [0.0, 10.0, 20.0])
    assert cal.time_s(4) == 40.0
    with pytest.raises(ValueError):
        Calibration(pixel_size_um=None, frame_interval_s=None)  # neither a size nor pixel units
    with pytest.raises(ValueError):
        Calibration(pixel_size_um=0.1, frame_interval_s=None, pixel_size_source="none")
    with pytest.raises(ValueError):
        Calibration(pixel_size_um=0.1, frame_interval_s=None, pixel_size_source="guess")


# -- frame ranges -----------------------------------------------------------------------
def test_frame_indices(tmp_path):
    path = write_imagej(tmp_path / "ten.tif", movie_array((10, 8, 8)), "TYX")
    with read_movie(path) as movie:
        assert movie.frame_indices(None) == range(10)
        assert movie.frame_indices(slice(2, 5)) == range(2, 5)
        assert movie.frame_indices(slice(None, 3)) == range(0, 3)
        assert movie.frame_indices(slice(-3, None)) == range(7, 10)
        assert movie.frame_indices(slice(0, 10, 3)) == range(0, 10, 3)
        assert [t for t, _ in movie.iter_frames(slice(8, None))] == [8, 9]
        for bad, phrase in ((slice(5, 20), "outside"), (slice(12, None), "outside"),
                            (slice(-11, None), "outside"), (slice(4, 4), "no frames"), (slice(6, 2), "no frames")):
            with pytest.raises(ActintrackError) as excinfo:
                movie.frame_indices(bad)
            message = assert_one_line_error(excinfo, path)
            assert phrase in message and "10 frames" in message
            start = "" if bad.start is None else bad.start
            stop = "" if bad.stop is None else bad.stop
            assert f"{start}:{stop}" in message
        with pytest.raises(IndexError):
            movie[10]


# -- bad files --------------------------------------------------------------------------
def test_missing_folder_text_and_empty_files(tmp_path):
    text = tmp_path / "notes.tif"
    text.write_text("this is not an image\n")
    empty = tmp_path / "empty.tif"
    empty.write_bytes(b"")
    for path, phrase in ((tmp_path / "absent.tif", "no such file"), (tmp_path, "folder"),
                         (text, "not a TIFF"), (empty, "not a TIFF")):
        with pytest.raises(ActintrackError) as excinfo:
            read_movie(path, pixel_units=True)
        assert phrase in assert_one_line_error(excinfo, path)


@pytest.mark.parametrize("writer", ["imagej", "plain", "zlib", "ome"])
@pytest.mark.parametrize("keep", [0.1, 0.5, 0.9, 0.99])
def test_truncated_tiff_is_refused(tmp_path, writer, keep):
    # tifffile writes the later IFDs after the pixel data, so most cuts
    # remove pages silently: a truncated stack must not pass as a short movie.
    data = movie_array((6, 32, 32))
    path = tmp_path / f"{writer}.tif"
    if writer == "imagej":
        write_imagej(path, data, "TYX")
    elif writer == "ome":
        tifffile.imwrite(path, data, ome=True, metadata={"axes": "TYX", "PhysicalSizeX": 0.1})
    else:
        tifffile.imwrite(path, data, photometric="minisblack", metadata=None,
                         compression="zlib" if writer == "zlib" else None, resolution=(1e5, 1e5),
                         resolutionunit="CENTIMETER")
    whole = path.read_bytes()
    path.write_bytes(whole[: int(len(whole) * keep)])
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path)  # refused when opened, not after most of the movie was processed
    assert "truncated" in assert_one_line_error(excinfo, path)


def test_tifffile_warnings_are_kept_off_the_log(tmp_path, caplog):
    # The command line must print one error line, not tifffile's warnings too.
    path = tmp_path / "cut.tif"
    tifffile.imwrite(path, movie_array((6, 32, 32)), photometric="minisblack", metadata=None)
    path.write_bytes(path.read_bytes()[:5000])
    logger = logging.getLogger("tifffile")
    handlers, propagate = list(logger.handlers), logger.propagate
    with caplog.at_level(logging.WARNING), pytest.raises(ActintrackError):
        read_movie(path, pixel_units=True)
    assert not [r for r in caplog.records if r.name.startswith("tifffile")]
    assert logger.handlers == handlers and logger.propagate == propagate


def test_file_cut_while_open_names_the_frame(tmp_path):
    data = movie_array((6, 32, 32))
    path = write_imagej(tmp_path / "shrinking.tif", data, "TYX")
    whole = path.read_bytes()
    with read_movie(path) as movie:
        path.write_bytes(whole[: len(whole) // 2])  # same file, now half as long
        np.testing.assert_array_equal(movie[0], data[0])
        with pytest.raises(ActintrackError) as excinfo:
            movie[5]
        assert "frame 5" in assert_one_line_error(excinfo, path)


def test_unreadable_frame_names_file_and_frame(tmp_path):
    data = movie_array((5, 32, 32))
    path = tmp_path / "damaged.tif"
    tifffile.imwrite(path, data, photometric="minisblack", metadata=None, compression="zlib")
    with tifffile.TiffFile(path) as tif:
        offset, count = tif.pages[2].dataoffsets[0], tif.pages[2].databytecounts[0]
    raw = bytearray(path.read_bytes())
    raw[offset + count // 4: offset + count // 2] = b"\xff" * (count // 2 - count // 4)  # same size, bad stream
    path.write_bytes(bytes(raw))
    with read_movie(path, pixel_units=True) as movie:
        np.testing.assert_array_equal(movie[1], data[1])
        with pytest.raises(ActintrackError) as excinfo:
            movie[2]
        assert "frame 2" in assert_one_line_error(excinfo, path)


def test_unsupported_layouts(tmp_path):
    path = tmp_path / "qq.tif"  # two unnamed axes besides YX: which one is time?
    tifffile.imwrite(path, movie_array((2, 3, 8, 8)), photometric="minisblack")
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path, pixel_units=True)
    assert "unsupported layout" in assert_one_line_error(excinfo, path)
    path = tmp_path / "line.tif"
    tifffile.imwrite(path, movie_array((1, 50)), metadata=None)
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path, pixel_units=True)
    assert "1 x 50" in assert_one_line_error(excinfo, path)
    path = tmp_path / "complex.tif"
    tifffile.imwrite(path, np.zeros((8, 8), np.complex64), metadata=None)
    with pytest.raises(ActintrackError) as excinfo:
        read_movie(path, pixel_units=True)
    assert "pixel type" in assert_one_line_error(excinfo, path)


def test_closed_movie_and_summary(tmp_path):
    path = write_imagej(tmp_path / "sum.tif", movie_array((3, 8, 9)), "TYX")
    with read_movie(path) as movie:
        summary = movie_summary(movie)
    assert movie.closed
    with pytest.raises(ValueError):
        movie[0]
    assert summary["shape"] == [3, 8, 9] and summary["dtype"] == "uint16"
    assert summary["format"] == "imagej" and summary["axes"] == "TYX"
    assert summary["calibration"]["pixel_size_source"] == "file"
    json.dumps(summary)
    json.dumps(movie.metadata)


# -- lazy reading -----------------------------------------------------------------------
def _peak_while_iterating(movie):
    tracemalloc.start()
    try:
        for _, frame in movie.iter_frames():
            frame.sum()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_contiguous_movie_is_read_one_frame_at_a_time(tmp_path):
    data = movie_array((200, 256, 256))
    frame_bytes = data[0].nbytes  # 128 KiB; the whole movie is 25 MiB
    path = write_imagej(tmp_path / "long.tif", data, "TYX")
    del data
    with read_movie(path) as movie:
        movie[0]  # first-use caches out of the measurement
        peak = _peak_while_iterating(movie)
    # Each frame is read into one new array; while it is read the loop still
    # holds the previous one: 2 frames, plus small Python objects (<64 KiB).
    # Reading the whole series would cost 200 frames.
    assert peak < 3 * frame_bytes + 64 * 1024, peak / frame_bytes


def test_compressed_movie_memory_does_not_grow_with_length(tmp_path):
    data = movie_array((100, 256, 256))
    frame_bytes = data[0].nbytes
    path = tmp_path / "long_zlib.tif"
    tifffile.imwrite(path, data, photometric="minisblack", metadata=None, compression="zlib")
    del data
    with read_movie(path, pixel_units=True) as movie:
        movie[0]
        tracemalloc.start()
        try:
            movie[1]
            one_frame_peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        peak = _peak_while_iterating(movie)
    # Decoding one compressed page takes several frame-sized buffers inside
    # tifffile (measured once above). Iterating all 100 frames may add only
    # the previous frame held by the loop and tifffile's page index (about
    # 100 B per page, 10 KiB here), not anything proportional to the frames read.
    assert peak < one_frame_peak + frame_bytes + 64 * 1024, (peak / frame_bytes, one_frame_peak / frame_bytes)
    assert peak < 10 * frame_bytes  # and far from the 100 frames of the movie


# -- real files -------------------------------------------------------------------------
REAL_FILES = [
    # name, frames, (Y, X), dtype, um per pixel or None, s per frame or None, unit in file
    ("mt_beating_knotresolver.tif", 36, (133, 120), np.uint16, 0.1061, 10.0, "micron"),
    ("mt_dynein_loops_knotresolver.tif", 42, (137, 168), np.uint8, 0.1061, 10.0, "micron"),
    ("mt_wavy_noisy_knotresolver.tif", 36, (80, 105), np.uint8, 0.1061, 10.0, "micron"),
    ("actin_tirf_many_filaments.tif", 1, (300, 300), np.uint16, 0.2667, None, "micron"),
    ("mt_network_neubias.tif", 1, (164, 164), np.uint16, None, None, None),
    ("single_filament_napari_filaments.tif", 1, (128, 128), np.uint8, None, None, "px"),
]


@pytest.mark.parametrize("name, frames, size, dtype, pixel_um, interval_s, unit", REAL_FILES,
                         ids=[row[0] for row in REAL_FILES])
def test_real_files(real_data, name, frames, size, dtype, pixel_um, interval_s, unit):
    path = real_data / name
    if not path.exists():
        pytest.skip(f"{name} not found in {real_data}")
    if pixel_um is None:
        with pytest.raises(ActintrackError) as excinfo:
            read_movie(path)
        assert "no pixel size" in assert_one_line_error(excinfo, path)
    with read_movie(path, pixel_units=pixel_um is None) as movie:
        assert movie.shape == (frames, *size) and movie.dtype == dtype
        cal = movie.calibration
        assert cal.unit_in_file == unit
        if pixel_um is None:
            assert cal.pixel_size_um is None and cal.pixel_units
        else:
            # The README quotes 4 significant figures.
            assert cal.pixel_size_um == pytest.approx(pixel_um, abs=5e-5)
        if interval_s is None:
            assert cal.frame_interval_s is None
        else:
            # The files store 10.0037 and 10.0010 s; the README rounds to 10.0.
            assert cal.frame_interval_s == pytest.approx(interval_s, abs=5e-3)
        np.testing.assert_array_equal(movie[frames - 1], tifffile.imread(path)[frames - 1] if frames > 1
                                      else tifffile.imread(path))
