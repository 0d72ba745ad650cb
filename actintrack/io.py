"""Reading movies from TIFF files, one frame at a time, with their calibration.

:func:`read_movie` opens a plain TIFF, an ImageJ hyperstack or an OME-TIFF
through :mod:`tifffile` and returns a lazy :class:`Movie`: a sequence of 2-D
frames (Y, X) in the file's own pixel type, read from disk only when asked
for, so that memory does not grow with the length of the movie. Pixel data
stored contiguously and uncompressed (most stacks, and ImageJ hyperstacks
over 4 GB that have a single IFD) are read by file offset, one page per
frame; other files page by page through tifffile. The whole series is never
loaded.

Layout rules
------------
- The last two image axes are Y and X (rows, columns). A single image is a
  one-frame movie.
- ``T`` is time. A file without ``T`` whose only other axis of length > 1 is
  ``Z``, ``I`` or ``Q`` (a stack of slices, or pages with no stated meaning)
  is read as a time series; ``metadata["notes"]`` says so.
- ``C`` (channels): a file with more than one channel needs ``channel``.
- ``S`` (samples, e.g. RGB): refused unless ``channel`` picks one sample.
- ``Z`` together with ``T``: ``z`` must pick one plane.
- Any other axis of length > 1 is refused.

Calibration rules
-----------------
The pixel size is taken from, in this order: the command line
(``pixel_size``); OME-XML ``PhysicalSizeX``/``PhysicalSizeXUnit``; the ImageJ
``unit`` with the XResolution tag (pixels per unit); the TIFF XResolution with
ResolutionUnit centimetre or inch. A unit meaning "pixel" (``px``, ``pixel``,
empty) is no calibration; so is an XResolution without a unit. An inch
resolution of a whole number of dots per inch up to 1200 (a pixel of 21 um or
more) is a screen or print setting written by image editors, not a
microscope calibration, and is ignored.

The frame interval is taken from the command line (``frame_interval``), the
OME ``TimeIncrement`` (or else the median step of the planes' ``DeltaT``), or
the ImageJ ``finterval`` (with ``tunit`` when given). The ImageJ ``spacing``
is the Z step and ``fps`` the playback speed; neither is a frame interval.
"""

from __future__ import annotations

import contextlib
import logging
import math
import operator
import re
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tifffile

from .errors import ActintrackError

__all__ = ["Calibration", "Movie", "read_movie", "movie_summary"]

SOURCES = ("file", "command line", "none")
"""Where a calibration value came from."""

# Micrometres per unit, keyed by the normalised spelling (see _normalise_unit).
_UM_PER_UNIT = {
    **dict.fromkeys(("um", "µm", "micron", "microns", "micrometer", "micrometers",
                     "micrometre", "micrometres"), 1.0),
    **dict.fromkeys(("nm", "nanometer", "nanometers", "nanometre", "nanometres"), 1e-3),
    **dict.fromkeys(("mm", "millimeter", "millimeters", "millimetre", "millimetres"), 1e3),
    **dict.fromkeys(("cm", "centimeter", "centimeters", "centimetre", "centimetres"), 1e4),
    **dict.fromkeys(("m", "meter", "meters", "metre", "metres"), 1e6),
    **dict.fromkeys(("in", "inch", "inches"), 25400.0),
    **dict.fromkeys(("å", "angstrom", "angstroms"), 1e-4),
    "pm": 1e-6,
}
_PIXEL_UNITS = frozenset(("", "px", "pix", "pixel", "pixels"))

# Seconds per unit, keyed by the lower-case spelling.
_S_PER_UNIT = {
    **dict.fromkeys(("s", "sec", "secs", "second", "seconds"), 1.0),
    **dict.fromkeys(("ms", "msec", "millisecond", "milliseconds"), 1e-3),
    **dict.fromkeys(("us", "µs", "usec", "microsecond", "microseconds"), 1e-6),
    **dict.fromkeys(("ns", "nanosecond", "nanoseconds"), 1e-9),
    **dict.fromkeys(("min", "mins", "minute", "minutes"), 60.0),
    **dict.fromkeys(("h", "hr", "hrs", "hour", "hours"), 3600.0),
}

# TIFF ResolutionUnit -> micrometres per unit (4 and 5 are tifffile extensions).
_UM_PER_RESOLUTION_UNIT = {2: 25400.0, 3: 1e4, 4: 1e3, 5: 1.0}
_PRINT_DPI_MAX = 1200

# Axes that, when they are the only extra axis, are read as time.
_TIME_LIKE_AXES = "ZIQ"

# TIFF pixel x and y sizes are stored as rationals; anything further apart
# than this relative difference is a real anisotropy, not rounding.
_SQUARE_PIXEL_RTOL = 1e-3

# tifffile reports damaged files as log warnings and goes on with what it
# could read (a truncated stack silently becomes shorter). Warnings with
# these phrases mean that pages or data are missing.
_CORRUPTION_PHRASES = ("invalid page offset", "invalid offset", "invalid value offset", "corrupted",
                       "incompletely written", "missing data", "is missing", "failed to read")


@dataclass(frozen=True)
class Calibration:
    """How pixels and frames translate to micrometres and seconds.

    Parameters
    ----------
    pixel_size_um : float or None
        Pixel size in um per pixel; None when lengths are reported in pixels.
    frame_interval_s : float or None
        Time between frames in s; None when unknown (times are then NaN and
        only the frame index is known).
    pixel_units : bool
        True when lengths are reported in pixels because the user asked for
        it (``--pixel-units``) and no pixel size is known.
    pixel_size_source, frame_interval_source : {"file", "command line", "none"}
        Where each value came from.
    unit_in_file : str or None
        The length unit as spelled in the file (e.g. ``"micron"``), if any.
    """

    pixel_size_um: float | None
    frame_interval_s: float | None
    pixel_units: bool = False
    pixel_size_source: str = "none"
    frame_interval_source: str = "none"
    unit_in_file: str | None = None

    def __post_init__(self):
        for name in ("pixel_size_um", "frame_interval_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"Calibration.{name} must be a positive number or None, got {value!r}")
        for name in ("pixel_size_source", "frame_interval_source"):
            if getattr(self, name) not in SOURCES:
                raise ValueError(f"Calibration.{name} must be one of {SOURCES}, got {getattr(self, name)!r}")
        if (self.pixel_size_um is None) != self.pixel_units:
            raise ValueError("Calibration needs exactly one of pixel_size_um and pixel_units=True")
        if (self.pixel_size_um is None) != (self.pixel_size_source == "none"):
            raise ValueError("Calibration.pixel_size_source must be 'none' exactly when pixel_size_um is None")
        if (self.frame_interval_s is None) != (self.frame_interval_source == "none"):
            raise ValueError("Calibration.frame_interval_source must be 'none' exactly when frame_interval_s is None")

    @property
    def has_um(self) -> bool:
        """True when lengths can be reported in micrometres."""
        return self.pixel_size_um is not None

    @property
    def length_unit(self) -> str:
        """``"um"`` or ``"px"``: the unit in which lengths are reported."""
        return "um" if self.has_um else "px"

    @property
    def length_scale(self) -> float:
        """Reported length units per pixel: the pixel size in um, or 1 in pixel units."""
        return self.pixel_size_um if self.has_um else 1.0

    def time_s(self, frames):
        """Times in s of frame indices (NaN when the frame interval is unknown).

        Parameters
        ----------
        frames : int or array_like of int
            Frame indices, counted from the first frame of the file.

        Returns
        -------
        float or numpy.ndarray
            ``frames * frame_interval_s``, of the same shape as ``frames``.
        """
        interval = self.frame_interval_s if self.frame_interval_s is not None else math.nan
        return np.multiply(frames, interval, dtype=float)

    def to_dict(self) -> dict:
        """The calibration as a JSON-ready dict for meta.json."""
        return {
            "pixel_size_um": self.pixel_size_um,
            "frame_interval_s": self.frame_interval_s,
            "pixel_units": self.pixel_units,
            "length_unit": self.length_unit,
            "pixel_size_source": self.pixel_size_source,
            "frame_interval_source": self.frame_interval_source,
            "unit_in_file": self.unit_in_file,
        }

    @classmethod
    def from_dict(cls, data: dict) -> Calibration:
        """Rebuild a calibration from :meth:`to_dict` output (e.g. read back from meta.json)."""
        return cls(
            pixel_size_um=data["pixel_size_um"],
            frame_interval_s=data["frame_interval_s"],
            pixel_units=data["pixel_units"],
            pixel_size_source=data["pixel_size_source"],
            frame_interval_source=data["frame_interval_source"],
            unit_in_file=data["unit_in_file"],
        )


@dataclass(frozen=True)
class _Layout:
    """Where each frame lies in a tifffile series.

    ``selection[i]`` is the index taken along series axis ``i`` for every
    frame (None for Y and X, and for the time axis at ``time_position``).
    The first ``n_block_axes`` axes number the TIFF pages (blocks of the
    series); the other axes lie inside one page.
    """

    selection: tuple
    time_position: int | None
    n_frames: int
    n_block_axes: int
    notes: tuple = ()


@dataclass(frozen=True)
class _FileCalibration:
    """Calibration values found in a file's metadata (None where absent)."""

    pixel_size_um: float | None = None
    pixel_size_y_um: float | None = None
    frame_interval_s: float | None = None
    unit: str | None = None
    unknown_unit: bool = False
    pixel_size_from: str | None = None
    frame_interval_from: str | None = None
    notes: tuple = ()


class Movie:
    """A movie opened by :func:`read_movie`: lazy, frame by frame.

    ``len(movie)`` is the number of frames, ``movie[i]`` one frame as a 2-D
    array (Y, X) in the file's pixel type, and iterating yields the frames in
    order. Only the page holding the requested frame is read from disk.
    Use it as a context manager, or call :meth:`close`.

    Attributes
    ----------
    path : pathlib.Path
        The file.
    shape : tuple of int
        (T, Y, X): frames, rows, columns.
    dtype : numpy.dtype
        Pixel type of the frames (native byte order).
    axes : str
        Axes of the image data in the file, as tifffile names them (e.g.
        ``"TZCYX"``; axes of length 1 left out).
    calibration : Calibration
        Pixel size and frame interval with their sources.
    metadata : dict
        What was found in the file (JSON-ready): format, axes and sizes, the
        time axis, channel and plane chosen, the calibration values stored in
        the file, and notes.
    """

    def __init__(self, path: Path, tif: tifffile.TiffFile, series, layout: _Layout,
                 calibration: Calibration, metadata: dict, data_offset: int | None):
        self.path = path
        self.axes = series.axes
        self.calibration = calibration
        self.metadata = metadata
        self.dtype = np.dtype(series.dtype)
        y_size, x_size = (n for ax, n in zip(series.axes, series.shape) if ax in "YX")
        self.shape = (layout.n_frames, y_size, x_size)
        self._tif = tif
        self._series = series
        self._layout = layout
        self._series_shape = tuple(series.shape)
        self._block_shape = tuple(series.shape[layout.n_block_axes:])
        self._file_dtype = self.dtype.newbyteorder(tif.byteorder)
        self._data_offset = data_offset
        # Contiguous data are read straight from the file into a fresh array
        # (one page at a time): memory stays at one page, and unlike a memory
        # map no mapped file pages accumulate in the process's resident set.
        self._raw = open(path, "rb") if data_offset is not None else None
        self._lock = threading.Lock()

    # -- sequence protocol -------------------------------------------------
    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index) -> np.ndarray:
        """Frame ``index`` (negative counts from the end) as a 2-D array (Y, X)."""
        t = operator.index(index)
        n = len(self)
        if not -n <= t < n:
            raise IndexError(f"{self.path}: frame {t} out of range for a movie of {n} frames")
        return self._read_frame(t % n)

    def __iter__(self):
        for _, frame in self.iter_frames():
            yield frame

    def __enter__(self) -> Movie:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def __repr__(self) -> str:
        t, y, x = self.shape
        return (f"<Movie {self.path.name}: {t} frames of {y} x {x} {self.dtype}, "
                f"{self.calibration.length_scale:g} {self.calibration.length_unit}/px>")

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has been called."""
        return self._tif is None

    def close(self) -> None:
        """Close the file; frames can no longer be read."""
        if self._raw is not None:
            self._raw.close()
            self._raw = None
        if self._tif is not None:
            self._tif.close()
            self._tif = None

    # -- frames --------------------------------------------------------------
    def frame_indices(self, frames: slice | None = None) -> range:
        """Validate a ``--frames`` slice against the movie and return its frame indices.

        Parameters
        ----------
        frames : slice or None
            ``slice(a, b)`` (Python slice semantics, negative values count
            from the end, a missing side means the start or end of the movie;
            a positive step is allowed); None means every frame.

        Returns
        -------
        range
            The frame indices selected.

        Raises
        ------
        ActintrackError
            When the range reaches outside the movie or selects no frame.
        """
        n = len(self)
        if frames is None:
            return range(n)
        text = f"{'' if frames.start is None else frames.start}:{'' if frames.stop is None else frames.stop}"
        step = 1 if frames.step is None else frames.step
        if step <= 0:
            raise ActintrackError(f"{self.path}: frames {text}: the step must be positive, got {step}",
                                  parameter="frames")
        start = 0 if frames.start is None else frames.start + (n if frames.start < 0 else 0)
        stop = n if frames.stop is None else frames.stop + (n if frames.stop < 0 else 0)
        if not (0 <= start <= n and 0 <= stop <= n):
            raise ActintrackError(f"{self.path}: frames {text} is outside the movie's {n} frames (0:{n})",
                                  parameter="frames")
        if start >= stop:
            raise ActintrackError(f"{self.path}: frames {text} selects no frames of the movie's {n} frames",
                                  parameter="frames")
        return range(start, stop, step)

    def iter_frames(self, frames: slice | None = None):
        """Yield ``(frame_index, frame)`` pairs, reading one frame at a time.

        Parameters
        ----------
        frames : slice or None
            Which frames (see :meth:`frame_indices`); None for all.

        Yields
        ------
        frame_index : int
            Index of the frame in the file.
        frame : numpy.ndarray
            The frame, 2-D (Y, X), in the movie's dtype.
        """
        for t in self.frame_indices(frames):
            yield t, self._read_frame(t)

    def _read_frame(self, t: int) -> np.ndarray:
        if self.closed:
            raise ValueError(f"{self.path}: the movie is closed")
        layout = self._layout
        index = list(layout.selection)
        if layout.time_position is not None:
            index[layout.time_position] = t
        k = layout.n_block_axes
        block = int(np.ravel_multi_index(index[:k], self._series_shape[:k])) if k else 0
        in_block = tuple(slice(None) if i is None else i for i in index[k:])
        try:
            data = self._read_block(block)
        except MemoryError:
            raise
        except Exception as exc:  # tifffile, codecs and the OS raise many kinds
            raise ActintrackError(f"{self.path}: frame {t} cannot be read ({_one_line(exc)})") from exc
        frame = np.ascontiguousarray(data[in_block])
        if frame.ndim != 2:
            raise ActintrackError(f"{self.path}: frame {t} is not a 2-D image (shape {frame.shape})")
        return frame

    def _read_block(self, block: int) -> np.ndarray:
        """Read TIFF page ``block`` of the series (its samples included)."""
        if self._raw is not None:
            out = np.empty(self._block_shape, dtype=self._file_dtype)
            with self._lock:
                self._raw.seek(self._data_offset + block * out.nbytes)
                n_read = self._raw.readinto(memoryview(out).cast("B"))
            if n_read != out.nbytes:
                raise OSError(f"read {n_read} of {out.nbytes} bytes: the file is truncated")
            return out if out.dtype.isnative else out.astype(self.dtype)
        with self._lock, _tifffile_warnings() as warnings:
            page = self._series[block]
            if page is None:
                raise OSError("its page is missing from the file")
            data = page.asarray()
        damage = _damage_reported(warnings)
        if damage is not None:
            raise OSError(damage)
        return data.reshape(self._block_shape)


def read_movie(path, channel: int | None = None, pixel_size: float | None = None,
               frame_interval: float | None = None, pixel_units: bool = False,
               z: int | None = None) -> Movie:
    """Open a TIFF, ImageJ or OME-TIFF movie lazily, with its calibration.

    Parameters
    ----------
    path : str or path-like
        The movie file.
    channel : int, optional
        Channel (C axis) or sample (S axis, e.g. RGB) to read; required when
        the file has more than one. 0 is accepted for a single-channel file.
    pixel_size : float, optional
        Pixel size in um per pixel; overrides the file's metadata.
    frame_interval : float, optional
        Time between frames in s; overrides the file's metadata.
    pixel_units : bool
        Report lengths in pixels when the file holds no pixel size and none
        is given (``--pixel-units``). Has no effect when a pixel size is known.
    z : int, optional
        Z plane to read, for files with a Z axis besides time.

    Returns
    -------
    Movie
        The open movie; close it (or use ``with``) when done.

    Raises
    ------
    ActintrackError
        One line naming the file: missing, not a TIFF, truncated or
        corrupted, an unsupported layout or pixel type, a wrong ``channel``
        or ``z``, or no pixel size (without ``pixel_size`` or
        ``pixel_units``).
    """
    path = Path(path)
    _check_options(path, channel, pixel_size, frame_interval, pixel_units, z)
    tif, series, warnings = _open_tiff(path)
    try:
        data_offset = _check_data_present(path, series)
        if series.dtype.kind not in "biuf":
            raise ActintrackError(f"{path}: pixel type {series.dtype} is not supported "
                                  "(expected integers or floats)")
        layout = _plan_layout(path, series, channel, z, contiguous=data_offset is not None)
        kind = {"ome": "ome", "imagej": "imagej"}.get(series.kind, "tiff")
        found = _file_calibration(tif, series, kind)
        calibration = _resolve_calibration(path, found, pixel_size, frame_interval, pixel_units)
        metadata = _describe(tif, series, kind, layout, found, channel, z, warnings)
        return Movie(path, tif, series, layout, calibration, metadata, data_offset)
    except BaseException:
        tif.close()
        raise


def movie_summary(movie: Movie) -> dict:
    """What meta.json records about the input movie (the checksum is added by the caller).

    Parameters
    ----------
    movie : Movie
        An open movie.

    Returns
    -------
    dict
        ``path``, ``format`` (``"imagej"``, ``"ome"`` or ``"tiff"``),
        ``shape`` [T, Y, X], ``dtype``, ``axes``, ``time_axis``, ``channel``,
        ``z`` and ``calibration`` (:meth:`Calibration.to_dict`).
    """
    return {
        "path": str(movie.path),
        "format": movie.metadata["format"],
        "shape": list(movie.shape),
        "dtype": str(movie.dtype),
        "axes": movie.axes,
        "time_axis": movie.metadata["time_axis"],
        "channel": movie.metadata["channel"],
        "z": movie.metadata["z"],
        "calibration": movie.calibration.to_dict(),
    }


# -- opening -------------------------------------------------------------------
def _check_options(path, channel, pixel_size, frame_interval, pixel_units, z):
    for option, value in (("pixel_size", pixel_size), ("frame_interval", frame_interval)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ActintrackError(f"{option} {value}: must be a positive number", parameter=option)
    if pixel_size is not None and pixel_units:
        raise ActintrackError("pixel_size and pixel_units: give one or the other, not both", parameter="pixel_size")
    for option, value in (("channel", channel), ("z", z)):
        if value is not None and (not isinstance(value, (int, np.integer)) or value < 0):
            raise ActintrackError(f"{option} {value}: must be a whole number, 0 or more", parameter=option)
    if not path.exists():
        raise ActintrackError(f"{path}: no such file")
    if path.is_dir():
        raise ActintrackError(f"{path}: is a folder, not a movie file")


class _ListHandler(logging.Handler):
    def __init__(self, messages: list):
        super().__init__(logging.WARNING)
        self.messages = messages

    def emit(self, record):
        self.messages.append(record.getMessage())


@contextlib.contextmanager
def _tifffile_warnings():
    """Collect tifffile's log warnings instead of letting them reach stderr."""
    logger = logging.getLogger("tifffile")
    messages: list[str] = []
    handler = _ListHandler(messages)
    propagate = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield messages
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def _damage_reported(warnings) -> str | None:
    """The first of tifffile's warnings that reports missing pages or data, if any."""
    for message in warnings:
        if any(phrase in message.lower() for phrase in _CORRUPTION_PHRASES):
            return f"tifffile: {_one_line(message)}"
    return None


def _open_tiff(path: Path):
    """Open ``path`` with tifffile.

    Returns
    -------
    tif : tifffile.TiffFile
    series : tifffile.TiffPageSeries
        The first image series.
    warnings : list of str
        tifffile's warnings that do not point at damage.
    """
    with _tifffile_warnings() as warnings:
        try:
            tif = tifffile.TiffFile(path)
        except tifffile.TiffFileError as exc:
            if "not a tiff" in str(exc).lower():
                raise ActintrackError(f"{path}: not a TIFF file") from exc
            raise ActintrackError(f"{path}: truncated or corrupted TIFF ({_one_line(exc)})") from exc
        except OSError as exc:
            raise ActintrackError(f"{path}: cannot be opened ({exc.strerror or _one_line(exc)})") from exc
        try:
            if not tif.series:
                raise ActintrackError(f"{path}: the TIFF file holds no image")
            series = tif.series[0]
            series[len(series) - 1]  # loads the last page's IFD: fails early on damage
        except ActintrackError:
            tif.close()
            raise
        except Exception as exc:
            tif.close()
            raise ActintrackError(f"{path}: truncated or corrupted TIFF ({_one_line(exc)})") from exc
    damage = _damage_reported(warnings)
    if damage is not None:
        tif.close()
        raise ActintrackError(f"{path}: truncated or corrupted TIFF ({damage})")
    return tif, series, [_one_line(m) for m in warnings]


def _check_data_present(path: Path, series) -> int | None:
    """Check that the file is long enough for its image data.

    Returns the offset of the series' data when they are stored contiguously
    (and can be read directly), else None.
    """
    if series.is_multifile:
        return None  # pages in other files of a multi-file OME-TIFF: checked when read
    offset = series.dataoffset
    if offset is not None:
        end = offset + series.nbytes
    else:
        last = series[len(series) - 1]
        if last is None:
            raise ActintrackError(f"{path}: truncated or corrupted TIFF (its last page is missing)")
        end = max((o + n for o, n in zip(last.dataoffsets, last.databytecounts)), default=0)
    size = path.stat().st_size
    if end > size:
        raise ActintrackError(f"{path}: truncated TIFF (the image data end at byte {end}, "
                              f"the file has {size} bytes)")
    return offset


# -- layout --------------------------------------------------------------------
def _plan_layout(path: Path, series, channel: int | None, z: int | None, contiguous: bool) -> _Layout:
    """Decide which series index each frame reads (see the module docstring).

    ``contiguous`` data are read by offset, so their page count does not
    matter (an ImageJ hyperstack over 4 GB has a single IFD); otherwise the
    pages must match the axes that number them.
    """
    axes, shape = series.axes, tuple(series.shape)
    described = f"axes {axes}, shape {' x '.join(map(str, shape))}"
    if 0 in shape:
        raise ActintrackError(f"{path}: the image is empty ({described})")
    if axes.replace("S", "")[-2:] != "YX":
        raise ActintrackError(f"{path}: unsupported layout ({described}); expected images with Y and X last")
    y_size, x_size = shape[axes.index("Y")], shape[axes.index("X")]
    if y_size < 2 or x_size < 2:
        raise ActintrackError(f"{path}: the image is {y_size} x {x_size} pixels; a 2-D image is needed")

    extra = [(i, ax, n) for i, (ax, n) in enumerate(zip(axes, shape)) if ax not in "YX"]
    selection: list = [None] * len(axes)
    notes = []
    channels = [(i, ax, n) for i, ax, n in extra if ax in "CS" and n > 1]
    if len(channels) > 1:
        raise ActintrackError(f"{path}: unsupported layout ({described}): both channels and colour samples")
    if channels:
        i, ax, n = channels[0]
        what = "channels" if ax == "C" else "colour samples (RGB)"
        if channel is None:
            raise ActintrackError(f"{path}: {n} {what}; choose one with channel 0 to {n - 1}", parameter="channel")
        if channel >= n:
            raise ActintrackError(f"channel {channel}: {path} has {n} {what} (0 to {n - 1})", parameter="channel")
        selection[i] = int(channel)
    elif channel not in (None, 0):
        raise ActintrackError(f"channel {channel}: {path} has a single channel (only channel 0 applies)",
                              parameter="channel")

    planes = [(i, n) for i, ax, n in extra if ax == "Z"]
    if z is not None:
        if not planes:
            if z != 0:
                raise ActintrackError(f"z={z}: {path} has a single Z plane")
        elif z >= planes[0][1]:
            raise ActintrackError(f"z={z}: {path} has {planes[0][1]} Z planes (0 to {planes[0][1] - 1})")
        else:
            selection[planes[0][0]] = int(z)

    free = [(i, ax, n) for i, ax, n in extra if selection[i] is None and n > 1]
    times = [(i, ax, n) for i, ax, n in free if ax == "T"]
    others = [(i, ax, n) for i, ax, n in free if ax != "T"]
    if times:
        time_position = times[0][0]
        if any(ax == "Z" for _, ax, _ in others):
            n_planes = next(n for _, ax, n in others if ax == "Z")
            raise ActintrackError(f"{path}: {n_planes} Z planes per time point; choose one plane "
                                  f"(z=0 to {n_planes - 1} in read_movie)")
        if others:
            raise ActintrackError(f"{path}: unsupported layout ({described}): "
                                  f"axes {''.join(ax for _, ax, _ in others)} besides time")
    elif not others:
        time_position = None
    elif len(others) == 1 and others[0][1] in _TIME_LIKE_AXES:
        time_position, axis, _ = others[0]
        notes.append(f"no T axis: the {axis} axis is read as time")
    else:
        raise ActintrackError(f"{path}: unsupported layout ({described}): no time axis and "
                              f"several other axes ({''.join(ax for _, ax, _ in others)})")
    for i, _, _ in extra:
        if selection[i] is None and i != time_position:
            selection[i] = 0  # a length-1 axis (in series that tifffile does not squeeze)
    n_block_axes = len(shape) - len(series.keyframe.shape)
    if not contiguous and int(np.prod(shape[:n_block_axes])) != len(series):
        raise ActintrackError(f"{path}: unsupported layout ({described}): {len(series)} pages do not fit the axes")
    n_frames = 1 if time_position is None else shape[time_position]
    return _Layout(selection=tuple(selection), time_position=time_position, n_frames=n_frames,
                   n_block_axes=n_block_axes, notes=tuple(notes))


# -- calibration -------------------------------------------------------------------
def _normalise_unit(unit: str) -> str:
    """Lower-case a unit and spell micro as U+00B5 (ImageJ writes ``\\u00B5m`` escaped)."""
    text = unit.strip().lower()
    for micro in ("\\u00b5", "\\u03bc", "\u03bc"):
        text = text.replace(micro, "\u00b5")
    return text


def _float_or_none(value) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) and number > 0 else None


def _resolution(page) -> tuple[float | None, float | None]:
    """(XResolution, YResolution) in pixels per unit, None where absent or invalid."""
    values = []
    for name in ("XResolution", "YResolution"):
        tag = page.tags.get(name)
        value = None if tag is None else tag.value
        if isinstance(value, tuple) and len(value) == 2:
            value = value[0] / value[1] if value[1] else None
        values.append(_float_or_none(value))
    return values[0], values[1]


def _file_calibration(tif, series, kind: str) -> _FileCalibration:
    """Calibration values in the file's metadata, by the precedence of the module docstring."""
    page = series.keyframe
    spatial = temporal = None
    if kind == "ome":
        spatial, temporal = _ome_calibration(tif.ome_metadata)
    if tif.is_imagej:
        imagej = tif.imagej_metadata or {}
        if spatial is None and "unit" in imagej:
            spatial = _imagej_spatial(imagej, page)
        if temporal is None:
            temporal = _imagej_temporal(imagej)
    if spatial is None:
        spatial = _tiff_spatial(page)
    temporal = temporal or {}
    notes = (*spatial.pop("notes", ()), *temporal.pop("notes", ()))
    return _FileCalibration(**spatial, **temporal, notes=notes)


def _length_in_um(value: float | None, unit: str | None, default_unit: str | None = None) -> dict:
    """Spatial calibration fields for ``value`` in ``unit`` (pixel-like units give none)."""
    name = _normalise_unit(unit if unit is not None else (default_unit or ""))
    if name in _PIXEL_UNITS or value is None:
        return {"unit": unit}
    if name not in _UM_PER_UNIT:
        return {"unit": unit, "unknown_unit": True}
    return {"unit": unit, "pixel_size_um": value * _UM_PER_UNIT[name]}


def _ome_calibration(xml: str | None):
    """Spatial and temporal calibration dicts from OME-XML (each None when absent)."""
    if not xml:
        return None, None
    pixels = ET.fromstring(xml).find("./{*}Image/{*}Pixels")
    if pixels is None:
        return None, None
    spatial = temporal = None
    size_x = _float_or_none(pixels.get("PhysicalSizeX"))
    if size_x is not None:
        unit = pixels.get("PhysicalSizeXUnit")
        spatial = _length_in_um(size_x, unit, default_unit="µm")  # the OME default unit
        spatial["pixel_size_from"] = "OME PhysicalSizeX"
        size_y = _length_in_um(_float_or_none(pixels.get("PhysicalSizeY")),
                               pixels.get("PhysicalSizeYUnit"), default_unit="µm")
        spatial["pixel_size_y_um"] = size_y.get("pixel_size_um")
    increment = _float_or_none(pixels.get("TimeIncrement"))
    if increment is not None:
        temporal = _time_in_s(increment, pixels.get("TimeIncrementUnit", "s"), "OME TimeIncrement")
    else:
        temporal = _ome_plane_interval(pixels)
    return spatial, temporal


def _ome_plane_interval(pixels):
    """Frame interval from the median step of the DeltaT of the planes at Z = 0, C = 0."""
    times = {}
    unit = "s"
    for plane in pixels.findall("./{*}Plane"):
        delta = plane.get("DeltaT")
        if delta is None or plane.get("TheZ", "0") != "0" or plane.get("TheC", "0") != "0":
            continue
        try:
            times.setdefault(int(plane.get("TheT", "0")), float(delta))
        except ValueError:
            continue
        unit = plane.get("DeltaTUnit", unit)
    if len(times) < 2:
        return None
    ordered = [times[t] for t in sorted(times)]
    step = _float_or_none(np.median(np.diff(ordered)))
    if step is None:
        return None
    return _time_in_s(step, unit, "OME Plane DeltaT (median step)")


def _time_in_s(value: float, unit: str, origin: str) -> dict:
    factor = _S_PER_UNIT.get(_normalise_unit(unit))
    if factor is None:
        return {"notes": (f"{origin} in unknown unit {unit!r} ignored",)}
    return {"frame_interval_s": value * factor, "frame_interval_from": origin}


def _imagej_spatial(imagej: dict, page) -> dict:
    unit = str(imagej["unit"])
    x_res, y_res = _resolution(page)
    spatial = _length_in_um(None if x_res is None else 1.0 / x_res, unit)
    if "pixel_size_um" in spatial:
        spatial["pixel_size_from"] = "ImageJ unit and XResolution"
        if y_res is not None:
            spatial["pixel_size_y_um"] = _length_in_um(1.0 / y_res, unit)["pixel_size_um"]
    return spatial


def _imagej_temporal(imagej: dict) -> dict | None:
    interval = _float_or_none(imagej.get("finterval"))
    if interval is None:
        return None
    return _time_in_s(interval, str(imagej.get("tunit", "s")), "ImageJ finterval")


def _tiff_spatial(page) -> dict:
    """Pixel size from the TIFF XResolution and ResolutionUnit tags."""
    tag = page.tags.get("ResolutionUnit")
    unit_code = int(tag.value) if tag is not None else 2  # the TIFF default is inch
    x_res, y_res = _resolution(page)
    if x_res is None or x_res == 1 or unit_code not in _UM_PER_RESOLUTION_UNIT:
        return {}  # an XResolution of 1 is what writers put when they know no scale
    if unit_code == 2 and x_res.is_integer() and x_res <= _PRINT_DPI_MAX:
        return {"notes": (f"TIFF resolution {x_res:g} dpi is a screen or print setting, not a pixel size",)}
    um_per_unit = _UM_PER_RESOLUTION_UNIT[unit_code]
    return {
        "pixel_size_um": um_per_unit / x_res,
        "pixel_size_y_um": None if y_res is None else um_per_unit / y_res,
        "unit": tifffile.RESUNIT(unit_code).name.lower(),
        "pixel_size_from": "TIFF XResolution and ResolutionUnit",
    }


def _resolve_calibration(path, found: _FileCalibration, pixel_size, frame_interval, pixel_units) -> Calibration:
    """Combine the command line with the file's values (the command line wins)."""
    if pixel_size is not None:
        size, size_source = float(pixel_size), "command line"
    elif found.pixel_size_um is not None:
        y = found.pixel_size_y_um
        if y is not None and abs(y - found.pixel_size_um) > _SQUARE_PIXEL_RTOL * found.pixel_size_um:
            raise ActintrackError(f"{path}: pixels are not square in the file's metadata "
                                  f"(x {found.pixel_size_um:g} um, y {y:g} um); resample the movie, "
                                  "or give pixel_size UM to treat them as square", parameter="pixel_size")
        size, size_source = found.pixel_size_um, "file"
    elif pixel_units:
        size, size_source = None, "none"
    elif found.unknown_unit:
        raise ActintrackError(f"{path}: the length unit {found.unit!r} in the file's metadata is not understood; "
                              "give pixel_size UM (or pixel_units to report lengths in pixels)",
                              parameter="pixel_size")
    else:
        raise ActintrackError(f"{path}: no pixel size in the file's metadata; give pixel_size UM "
                              "(or pixel_units to report lengths in pixels)", parameter="pixel_size")
    if frame_interval is not None:
        interval, interval_source = float(frame_interval), "command line"
    elif found.frame_interval_s is not None:
        interval, interval_source = found.frame_interval_s, "file"
    else:
        interval, interval_source = None, "none"
    return Calibration(pixel_size_um=size, frame_interval_s=interval, pixel_units=size is None,
                       pixel_size_source=size_source, frame_interval_source=interval_source,
                       unit_in_file=found.unit)


def _describe(tif, series, kind: str, layout: _Layout, found: _FileCalibration, channel, z,
              warnings: list) -> dict:
    """The JSON-ready ``Movie.metadata``."""
    time_axis = None if layout.time_position is None else series.axes[layout.time_position]
    return {
        "format": kind,
        "series_kind": series.kind,
        "n_series": len(tif.series),
        "axes": series.axes,
        "sizes": {ax: int(n) for ax, n in zip(series.axes, series.shape)},
        "time_axis": time_axis,
        "channel": None if channel is None else int(channel),
        "z": None if z is None else int(z),
        "unit": found.unit,
        "pixel_size_in_file_um": found.pixel_size_um,
        "pixel_size_from": found.pixel_size_from,
        "frame_interval_in_file_s": found.frame_interval_s,
        "frame_interval_from": found.frame_interval_from,
        "notes": [*layout.notes, *found.notes],
        "tifffile_warnings": warnings,
    }


def _one_line(text) -> str:
    """``text`` on one line, without the ``<tifffile.TiffFile 'name'>`` prefixes of tifffile's messages."""
    return " ".join(re.sub(r"<[^<>]*> ?", "", str(text)).split())
