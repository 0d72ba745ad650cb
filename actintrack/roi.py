"""Centrelines as an ImageJ / Fiji ROI set, and an edited ROI set back as corrections.

:func:`export_rois` writes the ``ok`` centrelines of a ``process`` output folder as
one polyline ROI per frame and filament into an ImageJ ROI set (a ``.zip`` of
``.roi`` files, written with the ``roifile`` package), which Fiji's ROI Manager
opens over the movie (``File > Open`` the movie, then ``ROI Manager > More >
Open...`` the zip). Each ROI

- holds the centreline's points in the movie's pixels, with sub-pixel resolution:
  ImageJ puts the corner of the top-left pixel at (0, 0) and that pixel's centre
  at (0.5, 0.5), actintrack's ``(row, col)`` puts the centre at (0, 0), so
  ``x_imagej = col + 0.5`` and ``y_imagej = row + 0.5``;
- sits on its frame k: ImageJ opens a movie whose only axis besides Y and X is
  time as a plain stack, and the ROI gets the stack position k + 1 (ImageJ counts
  from 1: the ROI Manager then shows that frame when the ROI is selected); a file
  with more axes (channels, Z planes) opens as a hyperstack, and the ROI gets the
  hyperstack position (channel, plane and frame of the run, each + 1);
- is named ``f<frame>-fil<filament>`` (for example ``f00012-fil0``), and drawn in
  one colour per filament.

:func:`import_rois` reads such a set back after editing in Fiji and writes the
differences as corrections (:mod:`actintrack.corrections`): a ROI whose points
moved becomes ``move``, a ROI deleted from the set becomes ``delete``, a new ROI
(a frame that had no ``ok`` centreline) becomes ``move`` too, with its frame from
its position and its filament from its name (``fil<k>``; 0 when the name has none,
as for a ROI drawn by hand).
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd

from .corrections import Results, edits_as_corrections, load_results, read_corrections, write_corrections
from .errors import ActintrackError

__all__ = ["export_rois", "import_rois", "rois_of", "roi_name", "IMAGEJ_PIXEL_OFFSET", "MOVE_TOLERANCE_PX"]

#: ImageJ coordinate of the centre of pixel 0 (actintrack's pixel centres are at integers).
IMAGEJ_PIXEL_OFFSET = 0.5
#: A ROI point that moved less than this (pixels) has not been edited: ROI files store
#: float32 coordinates, whose rounding is below 1e-4 px for images up to 1000 px wide.
MOVE_TOLERANCE_PX = 1e-3

#: Stroke colours (ImageJ ARGB hex) of filaments 0, 1, 2, ...: filament 0 yellow, then others.
_COLOURS = ("#ffffff00", "#ff00ffff", "#ffff00ff", "#ff00ff00", "#ffff8000", "#ff8080ff")
_NAME_RE = re.compile(r"fil(?:ament)?[_-]?(\d+)", re.IGNORECASE)


def _roifile():
    try:
        import roifile
    except ImportError:
        raise ActintrackError("ImageJ ROI sets need the roifile package: pip install roifile") from None
    return roifile


def roi_name(frame: int, filament: int) -> str:
    """The name of the ROI of one frame and filament: ``f<frame:05d>-fil<filament>``."""
    return f"f{int(frame):05d}-fil{int(filament)}"


def _hyperstack(results: Results) -> bool:
    """Whether ImageJ opens the movie as a hyperstack: more axes of length > 1 than time, Y and X."""
    axes = str(results.meta["input"].get("axes") or "")
    return len([a for a in axes if a not in "YXS"]) > 1


def _position(results: Results, frame: int, hyper: bool) -> dict:
    """``frompoints``' position arguments (0-based) of a ROI on ``frame``."""
    if not hyper:
        return {"position": int(frame)}
    return {"c": int(results.meta["input"].get("channel") or 0), "z": int(results.meta["input"].get("z") or 0),
            "t": int(frame)}


def rois_of(results: Results, filaments=None) -> list:
    """The ``roifile.ImagejRoi`` polylines of a folder's centrelines (see the module docstring)."""
    roifile = _roifile()
    lines = results.centerlines
    if filaments is not None:
        lines = lines[lines["filament"].isin(list(filaments))]
    xy = [results.column("x_um"), results.column("y_um")]
    hyper = _hyperstack(results)
    rois = []
    for (frame, filament), group in lines.groupby(["frame", "filament"], sort=True):
        rc = results.to_rc(group.sort_values("point")[xy].to_numpy(dtype=float))
        points = rc[:, ::-1] + IMAGEJ_PIXEL_OFFSET  # (row, col) -> ImageJ (x, y)
        roi = roifile.ImagejRoi.frompoints(points.astype(np.float64), name=roi_name(frame, filament),
                                           **_position(results, frame, hyper))
        roi.roitype = roifile.ROI_TYPE.POLYLINE
        roi.options = roifile.ROI_OPTIONS.SUB_PIXEL_RESOLUTION
        roi.stroke_color = bytes.fromhex(_COLOURS[int(filament) % len(_COLOURS)][1:])
        roi.stroke_width = 1
        rois.append(roi)
    return rois


def export_rois(where, out, filaments=None) -> Path:
    """Write a folder's centrelines as ``<out>/<stem>_rois.zip`` (an ImageJ ROI set).

    Parameters
    ----------
    where : path-like or Results
        A ``process`` output folder (or its meta.json).
    out : path-like
        Folder for the ROI set (created if needed).
    filaments : iterable of int, optional
        Only these filaments (default: all).

    Returns
    -------
    Path
        The ``.zip`` written.
    """
    results = where if isinstance(where, Results) else load_results(where)
    rois = rois_of(results, filaments)
    if not rois:
        raise ActintrackError(f"{results.folder}: no ok centreline to export")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{results.stem}_rois.zip"
    tmp = path.with_name(f".{path.name}.part")
    tmp.unlink(missing_ok=True)
    try:
        _roifile().roiwrite(tmp, rois)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _read_rois(path: Path) -> list:
    roifile = _roifile()
    if not path.exists():
        raise ActintrackError(f"{path}: no such ROI file")
    try:
        rois = roifile.roiread(path)
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise ActintrackError(f"{path}: not an ImageJ ROI set ({type(exc).__name__}: {exc})") from None
    return rois if isinstance(rois, list) else [rois]


def _frame_of(roi, path: Path, hyper: bool) -> int:
    position = roi.t_position if hyper and roi.t_position > 0 else roi.position
    if position <= 0:
        raise ActintrackError(f"{path}: ROI {roi.name!r} has no frame position (set it in the ROI Manager: "
                              "Properties > Position)")
    return int(position) - 1


def import_rois(rois_path, where, *, corrections=None) -> pd.DataFrame:
    """Read an edited ROI set back and write the differences as corrections.

    Parameters
    ----------
    rois_path : path-like
        The ROI set (``.zip``, or one ``.roi``) edited in Fiji.
    where : path-like or Results
        The ``process`` output folder it was exported from.
    corrections : path-like, optional
        Corrections file to write; default the folder's ``<stem>_corrections.csv``.
        Rows already there are kept and the new ones appended (later rows win).

    Returns
    -------
    DataFrame
        The corrections found in the ROI set (empty when nothing was edited).
    """
    results = where if isinstance(where, Results) else load_results(where)
    rois_path = Path(rois_path)
    hyper = _hyperstack(results)
    n_frames = results.movie_shape[0]
    edited = {}
    for roi in _read_rois(rois_path):
        frame = _frame_of(roi, rois_path, hyper)
        if not 0 <= frame < n_frames:
            raise ActintrackError(f"{rois_path}: ROI {roi.name!r} is on frame {frame + 1} of ImageJ, outside "
                                  f"the movie's {n_frames} frames")
        match = _NAME_RE.search(roi.name or "")
        filament = int(match.group(1)) if match else 0
        xy_imagej = np.asarray(roi.coordinates(), dtype=float)
        if xy_imagej.ndim != 2 or len(xy_imagej) < 2:
            raise ActintrackError(f"{rois_path}: ROI {roi.name!r} has fewer than 2 points")
        edited[(frame, filament)] = (xy_imagej - IMAGEJ_PIXEL_OFFSET)[:, ::-1]  # ImageJ (x, y) -> (row, col)
    xy = [results.column("x_um"), results.column("y_um")]
    before = {key: results.to_rc(g.sort_values("point")[xy].to_numpy(dtype=float))
              for key, g in results.centerlines.groupby(["frame", "filament"], sort=True)}
    found = edits_as_corrections(results, before, edited, MOVE_TOLERANCE_PX)
    target = Path(corrections) if corrections is not None else results.corrections_file
    if len(found):
        earlier = read_corrections(target) if target.exists() else found.iloc[:0]
        write_corrections(pd.concat([earlier, found], ignore_index=True), target)
    return found
