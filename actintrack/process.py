"""``process``: from a fluorescence movie to centrelines, shape observables, strain, mubar and turns.

:func:`process_movie` is the Python face of ``actintrack process``, in two
public steps:

1. :func:`image_stage`: read the movie one frame at a time, find every
   filament (:mod:`actintrack.centerline`), link them (:mod:`actintrack.track`),
   calibrate into the flow frame (um, s) and measure each ``ok`` centreline
   (:mod:`actintrack.shape`): the frames and centrelines tables and their meta;
2. :func:`actintrack.physics_stage.physics_stage`: the flow columns
   (:mod:`actintrack.flow`), mubar and the turns of filament 0.

Both are written once, staged and swapped in whole (:mod:`actintrack.outputs`),
with the overlay (:mod:`actintrack.live_overlay`) and the observables figure.
Statuses, flow sources, pixel units and output safety: docs/process.md.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from . import outputs, shape, tables
from .centerline import CenterlineParams, detect_filaments
from .coords import px_to_um, um_to_px
from .errors import ActintrackError
from .flow import SHEAR_SOURCES, Flow, FlowPlan, Physics
from .live_overlay import drawing, overlay_limits
from .physics_stage import physics_stage
from .segment import SegmentParams
from .track import Tracker, TrackParams, renumber_tracks, select_filament, table_entries
from .turns import TurnParams

__all__ = ["ProcessParams", "Flow", "Physics", "ProcessResult", "process_movie", "image_stage", "physics_stage",
           "ImageStageResult", "FLOW_DIRECTIONS", "COM_TRUSTED_STATUSES", "SHEAR_SOURCES"]

#: Directions the flow may point in the image's lab frame (x right, y up).
FLOW_DIRECTIONS = {"+x": (1.0, 0.0), "-x": (-1.0, 0.0), "+y": (0.0, 1.0), "-y": (0.0, -1.0)}

#: Statuses whose object lies wholly in the image, so that its centre of mass
#: is trustworthy even though its shape is not. (``touches_border``: part of
#: the filament is outside, its centre of mass is biased, so NaN.)
COM_TRUSTED_STATUSES = tables.COM_TRUSTED_STATUSES  # moved to actintrack.tables

_PIXEL_UNIT_COLUMNS = {
    "length_um": "length_px", "end_to_end_um": "end_to_end_px",
    "com_x_um": "com_x_px", "com_y_um": "com_y_px",
    "s_um": "s_px", "x_um": "x_px", "y_um": "y_px",
}


@dataclass(frozen=True)
class ProcessParams:
    """Every parameter of a ``process`` run (recorded in meta.json).

    Attributes
    ----------
    segment : SegmentParams
        Blur, background, threshold and clean-up (pixels).
    centerline : CenterlineParams
        Skeleton graph, refinement, ends, resampling (pixels).
    track : TrackParams
        Linking between frames (pixels, frames).
    flow : Flow
        Where the shear rate comes from (a constant ``shear_rate_s`` or the
        channel flow): the physics stage's strain and flow columns.
    physics : Physics
        Viscosity, ``lp_um`` (also ``energy_kT`` of the image stage),
        temperature and diameter for mubar.
    turns : TurnParams
        Thresholds of the turn classification (``<stem>_turns.csv``), given
        whole (``turns=TurnParams(...)``): its field names overlap the
        tracker's, so they take no keyword overrides of their own.
    flow_direction : {"+x", "-x", "+y", "-y"}
        Direction of the flow in the image's lab frame (x right, y up). The
        output frame has x along the flow.
    gradient_sign : {1, -1}
        +1 when the flow speed increases towards the direction 90 degrees
        counter-clockwise from the flow (the default frame: flow +x, speed
        increasing with +y); -1 for the opposite. The output frame has y
        along the gradient, so -1 reflects the image (chi changes sign).
    select_xy_um : (x, y) or None
        Choose the filament of interest as the track whose centre of mass
        passes nearest to this point, in the output frame and the output
        length unit (um; px with pixel units). None: the longest track.
    frames : (start, stop) or None
        Frames processed (Python slice semantics); None for all.
    overlay_format : {"mp4", "gif"}
        Overlay video format (MP4 falls back to GIF without a codec).
    overlay_fps : float
        Playback speed of the overlay video (frames per second).
    overlay_crop : bool
        Show only the region the filament of interest visits (plus a
        margin) when it is clearly smaller than the frame
        (:func:`actintrack.overlay.crop_box`): encoding costs in proportion
        to the pixels encoded. False: always the whole frame.
    overlay_every : int
        Draw every k-th processed frame into the overlay video (1: all);
        for long movies. The tables always hold every frame.
    pipeline : bool or None
        Read and segment the next frame in a background thread while the
        current one is traced (same results). None (default): only with four
        or more CPUs. On two CPUs the thread competes with OpenCV's own
        workers, the overlay encoder and the interpreter lock, and the run
        was measured 10-20 % slower with it than without
        (benchmarks/bench_process_speed.py); meta.json records what was used
        under ``execution``.
    """

    segment: SegmentParams = field(default_factory=SegmentParams)
    centerline: CenterlineParams = field(default_factory=CenterlineParams)
    track: TrackParams = field(default_factory=TrackParams)
    flow: Flow = field(default_factory=Flow)
    physics: Physics = field(default_factory=Physics)
    turns: TurnParams = field(default_factory=TurnParams)
    flow_direction: str = "+x"
    gradient_sign: int = 1
    select_xy_um: tuple[float, float] | None = None
    frames: tuple[int | None, int | None] | None = None
    overlay_format: str = "mp4"
    overlay_fps: float = 10.0
    overlay_crop: bool = True
    overlay_every: int = 1
    pipeline: bool | None = None

    def flow_matrix(self) -> np.ndarray:
        """2x2 orthogonal matrix from the image lab frame to the flow frame (rows: e_flow, e_gradient)."""
        fx, fy = FLOW_DIRECTIONS[self.flow_direction]
        gx, gy = self.gradient_sign * -fy, self.gradient_sign * fx
        return np.array([[fx, fy], [gx, gy]]) + 0.0  # + 0.0: no -0.0 in meta.json

    def validate(self) -> None:
        """Raise ActintrackError, naming the parameter, for values no run can use."""
        if self.flow_direction not in FLOW_DIRECTIONS:
            raise ActintrackError(f"flow_direction {self.flow_direction!r}: expected one of "
                                  f"{', '.join(FLOW_DIRECTIONS)}", parameter="flow_direction")
        if self.gradient_sign not in (1, -1):
            raise ActintrackError(f"gradient_sign {self.gradient_sign!r}: expected 1 or -1", parameter="gradient_sign")
        for name, record, cls in (("flow", self.flow, Flow), ("physics", self.physics, Physics)):
            if not isinstance(record, cls):
                raise TypeError(f"{name} must be a {cls.__name__}, not {type(record).__name__}")
        self.physics.validate()
        self.flow.validate()
        if not isinstance(self.turns, TurnParams):
            raise TypeError(f"turns must be a TurnParams, not {type(self.turns).__name__}")
        if self.select_xy_um is not None:
            point = np.asarray(self.select_xy_um, dtype=float)
            if point.shape != (2,) or not np.all(np.isfinite(point)):
                raise ActintrackError(f"select_xy_um {self.select_xy_um!r}: expected two numbers X,Y",
                                      parameter="select_xy_um")
        if self.overlay_format not in ("mp4", "gif"):
            raise ActintrackError(f"overlay format {self.overlay_format!r}: expected 'mp4' or 'gif'")
        if not (math.isfinite(self.overlay_fps) and self.overlay_fps > 0):
            raise ActintrackError(f"overlay fps {self.overlay_fps}: must be a positive number")
        if isinstance(self.overlay_every, bool) or not isinstance(self.overlay_every, (int, np.integer)) \
                or self.overlay_every < 1:
            raise ActintrackError(f"overlay_every {self.overlay_every!r}: must be a whole number >= 1",
                                  parameter="overlay_every")
        t = self.track
        if t.max_displacement_px <= 0 or t.max_gap_frames < 0:
            raise ActintrackError("tracking: max_displacement_px must be > 0 and max_gap_frames >= 0")


@dataclass
class ProcessResult:
    """What :func:`process_movie` returns.

    Attributes
    ----------
    frames : DataFrame
        The frames table (one row per frame and filament).
    centerlines : DataFrame
        The centrelines table (one row per point of each ``ok`` centreline).
    meta : dict
        What meta.json holds.
    paths : dict
        Output name (``frames``, ``centerlines``, ``turns``, ``meta``,
        ``overlay``, ``observables``) to the file written.
    turns : DataFrame or None
        The turns table of filament 0 (None with lengths in pixels).
    """

    frames: pd.DataFrame
    centerlines: pd.DataFrame
    meta: dict
    paths: dict
    turns: pd.DataFrame | None = None

    @property
    def length_unit(self) -> str:
        return self.meta["calibration"]["length_unit"]

    def summary(self) -> dict:
        """A short JSON-ready summary (what the command line prints)."""
        unit = self.length_unit
        interest = self.frames[self.frames["filament"] == 0]
        ok = interest[interest["status"] == "ok"]
        counts = interest["status"].value_counts().to_dict()
        length = float(np.median(ok[f"length_{unit}"])) if len(ok) else float("nan")
        return {
            "input": self.meta["input"]["path"],
            "frames_total": int(len(interest)),
            "frames_ok": int(len(ok)),
            "status_counts": {str(k): int(v) for k, v in counts.items()},
            f"filament_length_{unit}": length,
            "length_unit": unit,
            "n_filaments": int(self.frames["filament"].nunique()),
            "frames_failed": len(self.meta.get("failed_frames", {})),
            "shear_source": (self.meta.get("flow") or {}).get("source"),
            **{k: v for k, v in ((self.meta.get("flow") or {}).get("filament_0") or {}).items()
               if k in ("shear_rate_s", "mubar", "mubar_over_c", "channel_y_um")},
            "flow_warnings": list((self.meta.get("flow") or {}).get("warnings") or []),
            "turns": (self.meta.get("turns_result") or {}).get("regime_counts_complete"),
            "out": self.meta["out"],
            "outputs": {k: str(v) for k, v in self.paths.items()},
        }


# ---------------------------------------------------------------- parameters
def _frames_tuple(frames):
    """Normalise a frames selection (slice, (a, b), "a:b" or None) to (a, b) or None."""
    if frames is None:
        return None
    if isinstance(frames, str):
        from .parsing import parse_frames

        frames = parse_frames(frames)
    if isinstance(frames, slice):
        if frames.step not in (None, 1):
            raise ActintrackError(f"frames: a step ({frames.step}) is not supported; give A:B", parameter="frames")
        return (frames.start, frames.stop)
    start, stop = frames
    return (None if start is None else int(start), None if stop is None else int(stop))


def _resolve_params(params: ProcessParams | None, frames, overrides: dict, *, flow: Flow | None = None,
                    physics: Physics | None = None) -> ProcessParams:
    """``params`` with the records given and the keyword overrides applied to the right (nested) dataclass."""
    params = params or ProcessParams()
    if not isinstance(params, ProcessParams):
        raise TypeError(f"params must be a ProcessParams, not {type(params).__name__}")
    records = {name: record for name, record in (("flow", flow), ("physics", physics)) if record is not None}
    if records:
        params = dataclasses.replace(params, **records)
    overrides = dict(overrides)
    if "select" in overrides:
        overrides["select_xy_um"] = overrides.pop("select")
    nested = {"segment": SegmentParams, "centerline": CenterlineParams, "track": TrackParams,
              "flow": Flow, "physics": Physics}
    # ``turns`` is replaced whole (turns=TurnParams(...)): its fields share names with
    # TrackParams', so they take no keyword overrides of their own.
    top_names = {f.name for f in dataclasses.fields(ProcessParams)} - set(nested)
    top, per_part = {}, {name: {} for name in nested}
    for key, value in overrides.items():
        if key in top_names:
            top[key] = value
            continue
        owners = [part for part, cls in nested.items() if key in {f.name for f in dataclasses.fields(cls)}]
        if not owners:
            raise TypeError(f"process_movie() got an unexpected parameter {key!r}")
        if len(owners) > 1:
            raise TypeError(f"parameter {key!r} belongs to several stages ({', '.join(owners)}); "
                            "set it through params=ProcessParams(...)")
        per_part[owners[0]][key] = value
    for part, values in per_part.items():
        if values:
            top[part] = dataclasses.replace(getattr(params, part), **values)
    if frames is not None:
        top["frames"] = frames
    if "frames" in top:
        top["frames"] = _frames_tuple(top["frames"])
    if top.get("select_xy_um") is not None:
        top["select_xy_um"] = tuple(float(v) for v in top["select_xy_um"])
    params = dataclasses.replace(params, **top)
    params.validate()
    return params


# ------------------------------------------------------------- the main loop
@dataclass
class _Pass:
    """What the detection pass gathers (all small: no frames are kept)."""

    tracker: Tracker
    observations: list
    indices: range
    seconds: dict
    failed: dict  # frame -> one-line reason, where the image stages raised
    pipeline: bool = False  # whether the reader thread ran


def _read_and_segment(movie, index, segment_params):
    """Read one frame and segment it; a segmentation failure is returned, not raised."""
    from .segment import segment_frame

    t0 = time.perf_counter()
    frame = movie[index]
    t1 = time.perf_counter()
    try:
        segmentation = segment_frame(frame, segment_params)
    except (ActintrackError, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - recorded per frame, see _detect_and_track
        segmentation = exc
    return frame, segmentation, t1 - t0, time.perf_counter() - t1


def available_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def resolve_pipeline(pipeline: bool | None) -> bool:
    """``ProcessParams.pipeline`` as used: None means a reader thread only with 4 or more CPUs."""
    return bool(pipeline) if pipeline is not None else available_cpus() >= 4


def _detect_and_track(movie, indices, params: ProcessParams, quiet: bool, on_frame=None) -> _Pass:
    """The detection pass; ``on_frame(index, frame, observations, failed, tracks)`` runs after each frame."""
    from tqdm.auto import tqdm

    tracker = Tracker(params.track)
    observations, failed = [], {}
    seconds = {"read": 0.0, "segment": 0.0, "centerline": 0.0, "track": 0.0}
    bar = tqdm(total=len(indices), desc=f"{movie.path.name}", unit="frame", disable=quiet,
               file=sys.stderr, leave=False, dynamic_ncols=True)
    # Reading and segmenting frame i+1 do not depend on frame i (only the
    # centreline stage uses the tracker's priors), so with ``pipeline`` they
    # run in one background thread while frame i is traced. The results are
    # identical to the serial order; memory holds one frame more.
    pipeline = resolve_pipeline(params.pipeline)
    pool = ThreadPoolExecutor(1, thread_name_prefix="actintrack-read") if pipeline else None
    if on_frame is not None:
        seconds["overlay_live"] = 0.0

    def start(i):
        if pool is None:
            return None
        return pool.submit(_read_and_segment, movie, indices[i], params.segment) if i < len(indices) else None

    try:
        pending = start(0)
        for i, index in enumerate(indices):
            t0 = time.perf_counter()
            if pool is None:
                frame, segmentation, dt_read, dt_segment = _read_and_segment(movie, index, params.segment)
            else:
                frame, segmentation, dt_read, dt_segment = pending.result()
                pending = start(i + 1)
            t1 = time.perf_counter()
            priors = tracker.priors(index)
            try:
                if isinstance(segmentation, Exception):
                    raise segmentation
                detections = detect_filaments(frame, params.segment, params.centerline, priors=priors,
                                              segmentation=segmentation)
            except (ActintrackError, KeyboardInterrupt, MemoryError):
                raise
            except Exception as exc:  # noqa: BLE001 - one bad frame must not lose a long movie
                # The frame is recorded as failed (status "error", reason in
                # meta.json) and the tracks bridge it like a gap.
                failed[index] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:300]
                detections = []
            t2 = time.perf_counter()
            found = tracker.update(index, detections)
            observations.extend(found)
            t3 = time.perf_counter()
            if on_frame is not None:
                on_frame(index, frame, found, index in failed, tracker.tracks)
                seconds["overlay_live"] += time.perf_counter() - t3
            seconds["read"] += dt_read
            seconds["segment"] += dt_segment
            seconds["centerline"] += t2 - t1
            seconds["track"] += t3 - t2
            seconds.setdefault("waiting_for_reader", 0.0)
            if pool is not None:
                seconds["waiting_for_reader"] += t1 - t0
            bar.update(1)
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    return _Pass(tracker, observations, indices, seconds, failed, pipeline)


def _frames_text(indices: range) -> str:
    return f"{indices.start}:{indices.stop}"


class _Calibrate:
    """Pixels -> output frame (um, or px with pixel units); the run's one calibration step."""

    def __init__(self, calibration, n_rows: int, params: ProcessParams):
        self.calibration = calibration
        self.scale = calibration.length_scale
        self.unit = calibration.length_unit
        self.n_rows = n_rows
        self.matrix = params.flow_matrix()

    def points(self, points_rc) -> np.ndarray:
        lab = px_to_um(points_rc, self.scale, self.n_rows)
        return lab @ self.matrix.T

    def point_to_rc(self, xy) -> np.ndarray:
        lab = np.asarray(xy, dtype=float).reshape(1, 2) @ self.matrix  # inverse of an orthogonal matrix
        return um_to_px(lab, self.scale, self.n_rows)[0]

    def axis_rc(self, chi_rad: float) -> tuple[float, float] | None:
        """Unit (row, col) vector of an axis at angle chi in the output frame."""
        if not math.isfinite(chi_rad):
            return None
        lab = np.array([math.cos(chi_rad), math.sin(chi_rad)]) @ self.matrix
        return (-float(lab[1]), float(lab[0]))


def _centerlines_table(pieces) -> pd.DataFrame:
    """The centrelines table of ``(frame, filament, points)`` pieces, built in one go.

    The rows are those of :func:`actintrack.tables.centerline_rows` for each
    piece, concatenated; one DataFrame instead of one per frame saves about a
    millisecond per frame.
    """
    if not pieces:
        return tables.centerlines_table([])
    counts = [len(r) for _, _, r in pieces]
    xy = np.vstack([r for _, _, r in pieces])
    table = pd.DataFrame({
        "frame": np.repeat(np.array([f for f, _, _ in pieces], dtype=np.int64), counts),
        "filament": np.repeat(np.array([k for _, k, _ in pieces], dtype=np.int64), counts),
        "point": np.concatenate([np.arange(n) for n in counts]),
        "s_um": np.concatenate([shape.arclength(r) for _, _, r in pieces]),
        "x_um": xy[:, 0],
        "y_um": xy[:, 1],
    })
    return table[tables.CENTERLINES_COLUMNS]


def _build_tables(run: _Pass, mapping: dict, cal: _Calibrate, params: ProcessParams):
    """Rows of the frames and centrelines tables, and what the overlay draws."""
    lp = params.physics.lp_um if cal.unit == "um" else None
    rows, pieces, drawings = [], [], {}
    for frame, filament, obs in table_entries(run.observations, run.indices, mapping):
        time_s = float(cal.calibration.time_s(frame))
        strain = float("nan")  # the physics stage's (it needs the shear rate)
        if obs is None:
            status = "error" if frame in run.failed else "no_filament"
            rows.append(tables.empty_frame_row(frame, filament, status, time_s=time_s, strain=strain))
            drawings.setdefault(frame, [])
            continue
        if obs.status == "ok":
            centreline = cal.points(obs.points_rc)
            row = tables.frame_row(frame, filament, centreline, time_s=time_s, strain=strain, lp_um=lp)
            rows.append(row)
            pieces.append((frame, filament, centreline))
            drawings.setdefault(frame, []).append(drawing(filament, obs, cal, row["chi_rad"]))
            continue
        known = {}
        if obs.status in COM_TRUSTED_STATUSES:
            com = cal.points(np.asarray(obs.com_rc).reshape(1, 2))[0]
            known = {"com_x_um": float(com[0]), "com_y_um": float(com[1])}
        rows.append(tables.empty_frame_row(frame, filament, obs.status, time_s=time_s, strain=strain, **known))
        drawings.setdefault(frame, []).append(drawing(filament, obs, cal))
    frames_df = tables.frames_table(rows)
    centerlines_df = _centerlines_table(pieces)
    if cal.unit == "px":
        frames_df = frames_df.rename(columns=_PIXEL_UNIT_COLUMNS)
        centerlines_df = centerlines_df.rename(columns=_PIXEL_UNIT_COLUMNS)
    return frames_df, centerlines_df, drawings


def _interest_region(run: _Pass, mapping: dict):
    """Bounding box (r0, c0, r1, c1) of everything the filament of interest covers in the movie."""
    interest = [tid for tid, number in mapping.items() if number == 0]
    boxes = []
    for obs in run.observations:
        if not interest or obs.track_id != interest[0]:
            continue
        if obs.bbox is not None:
            boxes.append(obs.bbox)
        if obs.points_rc is not None and len(obs.points_rc):
            lo, hi = np.min(obs.points_rc, axis=0), np.max(obs.points_rc, axis=0)
            boxes.append((lo[0], lo[1], hi[0] + 1, hi[1] + 1))
    if not boxes:
        return None
    b = np.asarray(boxes, dtype=float)
    return (b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max())


@dataclass
class ImageStageResult:
    """What :func:`image_stage` returns: the image stage's tables, before any physics.

    Attributes
    ----------
    frames : DataFrame
        The frames table (shape observables; ``strain`` NaN: the physics
        stage fills it).
    centerlines : DataFrame
        The centrelines table.
    meta : dict
        The input, calibration, frames processed, coordinate frame,
        parameters and tracking, as meta.json records them.
    """

    frames: pd.DataFrame
    centerlines: pd.DataFrame
    meta: dict


@dataclass
class _ImageStage:
    """The image stage of an open movie (the tables, and what the overlay and meta.json need)."""

    run: _Pass
    chosen: int
    mapping: dict
    frames: pd.DataFrame
    centerlines: pd.DataFrame
    drawings: dict
    seconds_tables: float


def _image_stage(movie, indices, params: ProcessParams, cal: _Calibrate, quiet: bool, on_frame=None,
                 finish=None) -> _ImageStage:
    """Detection pass, choice of the filament of interest, tables; ``finish(chosen, mapping)`` in between."""
    path = movie.path
    if params.centerline.lp_px is None and cal.unit == "um" and cal.scale > 0:
        # the junction bend bound of the centreline stage is physics: lp in pixels
        params = dataclasses.replace(params, centerline=dataclasses.replace(
            params.centerline, lp_px=params.physics.lp_um / cal.scale))
    run = _detect_and_track(movie, indices, params, quiet, on_frame=on_frame)
    if run.failed and len(run.failed) == len(indices):
        first = next(iter(run.failed.items()))
        raise ActintrackError(f"{path}: every frame failed in the image stages (frame {first[0]}: {first[1]})")
    if not run.tracker.tracks:
        raise ActintrackError(
            f"{path}: no filament found in frames {_frames_text(indices)} ({len(indices)} frames); "
            "check the segmentation options (threshold, blur_sigma_px, min_object_px) or the channel",
            parameter=("threshold", "blur_sigma_px", "min_object_px", "channel"))
    select_rc = None if params.select_xy_um is None else cal.point_to_rc(params.select_xy_um)
    chosen = select_filament(run.tracker.tracks, select_rc)
    mapping = renumber_tracks(run.tracker.tracks, chosen)
    if finish is not None:
        finish(chosen, mapping)
    t0 = time.perf_counter()
    frames_df, centerlines_df, drawings = _build_tables(run, mapping, cal, params)
    return _ImageStage(run, chosen, mapping, frames_df, centerlines_df, drawings, time.perf_counter() - t0)


def _open_and_check(path, params: ProcessParams, *, channel, pixel_size, frame_interval, pixel_units, z):
    from .io import read_movie

    movie = read_movie(Path(path), channel=channel, pixel_size=pixel_size, frame_interval=frame_interval,
                       pixel_units=pixel_units, z=z)
    try:
        indices = movie.frame_indices(None if params.frames is None else slice(*params.frames))
        cal = _Calibrate(movie.calibration, movie.shape[1], params)
        # Options that cannot work with this movie fail here, before any frame is processed.
        plan = FlowPlan.prepare(params.flow, movie.calibration.length_unit, movie.calibration.frame_interval_s)
    except BaseException:
        movie.close()
        raise
    return movie, indices, cal, plan


def image_stage(path, *, pixel_size: float | None = None, frame_interval: float | None = None,
                pixel_units: bool = False, channel: int | None = None, z: int | None = None, frames=None,
                params: ProcessParams | None = None, quiet: bool = True, progress=None,
                **param_overrides) -> ImageStageResult:
    """The image stage of ``process``: centrelines, tracks and shape observables; nothing written.

    The parameters are those of :func:`process_movie` (without the outputs);
    the physics stage (:func:`actintrack.physics_stage.physics_stage`) turns
    its tables into strain, mubar and turns.

    Examples
    --------
    A rendered rod, three frames (0.103 um/px from the file's metadata):

    >>> import pathlib, tempfile
    >>> from actintrack.render import example_movie
    >>> tmp = tempfile.TemporaryDirectory()
    >>> _ = example_movie(pathlib.Path(tmp.name) / "rod.tif", n_frames=3)
    >>> stage = image_stage(pathlib.Path(tmp.name) / "rod.tif")
    >>> stage.frames["status"].tolist(), stage.meta["calibration"]["length_unit"]
    (['ok', 'ok', 'ok'], 'um')
    >>> tmp.cleanup()
    """
    from .io import movie_summary

    started = time.perf_counter()
    params = _resolve_params(params, frames, param_overrides)
    path = Path(path)
    movie, indices, cal, _ = _open_and_check(path, params, channel=channel, pixel_size=pixel_size,
                                             frame_interval=frame_interval, pixel_units=pixel_units, z=z)
    with movie:
        stage = _image_stage(movie, indices, params, cal, quiet, on_frame=_reporting(None, progress, len(indices)))
        meta = _meta(path, tables.file_checksum(path), movie_summary(movie), movie.calibration, indices, params,
                     stage.run, stage.chosen, stage.mapping, stage.frames, {}, path.parent,
                     dict(stage.run.seconds, tables=stage.seconds_tables), started)
    for name in ("command", "out", "outputs"):
        meta.pop(name, None)
    return ImageStageResult(frames=stage.frames, centerlines=stage.centerlines, meta=tables.to_jsonable(meta))


def process_movie(path, *, out=None, pixel_size: float | None = None, frame_interval: float | None = None,
                  pixel_units: bool = False, channel: int | None = None, z: int | None = None, frames=None,
                  params: ProcessParams | None = None, quiet: bool = False, parquet: bool = False,
                  overlay: bool = True, flow: Flow | None = None, physics: Physics | None = None,
                  corrections=None, progress=None, **param_overrides) -> ProcessResult:
    """Centrelines, tracks and shape observables of a fluorescence movie, then strain, mubar and turns.

    The image stage (:func:`image_stage`) and the physics stage
    (:func:`actintrack.physics_stage.physics_stage`), with the outputs of
    both written once into ``out`` (staged, swapped in whole).

    Parameters
    ----------
    path : path-like
        The movie (TIFF, ImageJ hyperstack, OME-TIFF; a single image is a
        one-frame movie).
    out : path-like, optional
        Output folder; default ``<stem>_actintrack`` next to the movie.
    pixel_size : float, optional
        Pixel size (um/px); overrides the file's metadata.
    frame_interval : float, optional
        Time between frames (s); overrides the file's metadata.
    pixel_units : bool
        Report lengths in pixels when no pixel size is known (see
        docs/process.md for how the tables are then named).
    channel : int, optional
        Channel of a multi-channel file.
    z : int, optional
        Z plane of a file with both Z and T axes.
    frames : slice, (start, stop) or "a:b", optional
        Frames to process; out-of-range values raise ActintrackError.
    params : ProcessParams, optional
        All parameters; ``flow``, ``physics`` and keyword overrides are applied on top.
    quiet : bool
        No progress bar.
    parquet : bool
        Parquet tables instead of CSV.
    overlay : bool
        Write the overlay video and the observables figure.
    flow : Flow, optional
        Where the shear rate comes from (replaces ``params.flow``).
    physics : Physics, optional
        Viscosity, lp, temperature, diameter (replaces ``params.physics``).
    **param_overrides
        Any field of ProcessParams (``select`` for ``select_xy_um``,
        ``flow_direction``, ``turns`` ...) or of its nested records
        (``blur_sigma_px``, ``threshold``, ``max_gap_frames``,
        ``shear_rate_s``, ``flow_rate_nl_s``, ``y_um``, ``viscosity_pa_s``,
        ``lp_um`` ...).
    corrections : path-like, optional
        A corrections file (:mod:`actintrack.corrections`) applied after the
        run; by default ``<out>/<stem>_corrections.csv`` when it exists.
    progress : callable, optional
        ``progress(n_done, n_total)`` after each frame of the detection pass.

    Returns
    -------
    ProcessResult

    Raises
    ------
    ActintrackError
        Unreadable movie, wrong channel, frames out of range, bad parameter
        values or combinations of them (the message names the parameter), an
        unreadable stage record, or no filament found in the frames processed.

    Examples
    --------
    A rendered rod, three frames half a second apart, in a constant shear rate:

    >>> import pathlib, tempfile
    >>> from actintrack.render import example_movie
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     _ = example_movie(pathlib.Path(tmp) / "rod.tif", n_frames=3, frame_interval_s=0.5)
    ...     result = process_movie(pathlib.Path(tmp) / "rod.tif", quiet=True, overlay=False,
    ...                            flow=Flow(shear_rate_s=2.0))
    >>> result.frames["strain"].tolist(), sorted(result.paths)
    ([0.0, 1.0, 2.0], ['centerlines', 'frames', 'meta', 'turns'])
    """
    from .io import movie_summary

    started = time.perf_counter()
    params = _resolve_params(params, frames, param_overrides, flow=flow, physics=physics)
    path = Path(path)
    movie, indices, cal, flow_plan = _open_and_check(path, params, channel=channel, pixel_size=pixel_size,
                                                     frame_interval=frame_interval, pixel_units=pixel_units, z=z)
    calibration = movie.calibration
    with movie, ThreadPoolExecutor(1, thread_name_prefix="actintrack-checksum") as checksum_pool:
        # The input's checksum (meta.json) reads the whole file: hashing releases the GIL, so
        # it runs beside the detection pass instead of after it.
        checksum = checksum_pool.submit(tables.file_checksum, path)
        out_dir = (Path(out) if out is not None else path.parent / f"{path.stem}_actintrack").resolve()
        # Everything is written into a staging folder beside out_dir, swapped in whole at the end
        # (actintrack.outputs: also locks out_dir against a second run).
        staging = outputs.begin_output(out_dir, owns=process_outputs(path.stem))
        stage = staging.path
        live = None
        live_path = []
        try:
            limits = overlay_limits(movie, indices) if overlay else None
            if overlay and len(indices) > 1 and params.select_xy_um is None:
                from .live_overlay import LiveOverlay

                live = LiveOverlay(stage / f"{path.stem}_overlay.mp4", params, calibration, cal, limits,
                                   movie.shape[1:], indices)

            def finish(chosen, mapping):
                live_path.append(live.finish(chosen, mapping) if live is not None else None)

            image = _image_stage(movie, indices, params, cal, quiet,
                                 on_frame=_reporting(live, progress, len(indices)), finish=finish)
            run, chosen, mapping = image.run, image.chosen, image.mapping
            t_physics = time.perf_counter()
            physical = physics_stage(image.frames, image.centerlines, physics=params.physics, turns=params.turns,
                                     length_unit=cal.unit, plan=flow_plan)
            frames_df, centerlines_df, turns_df = physical.frames, image.centerlines, physical.turns
            t_physics = time.perf_counter() - t_physics
            with ThreadPoolExecutor(1, thread_name_prefix="actintrack-figure") as figure_pool:
                # The figure (matplotlib: its import and drawing are a fixed cost) is drawn in a
                # thread while the tables and (if needed) the overlay video are written.
                figure = (figure_pool.submit(_save_observables_figure, frames_df,
                                             stage / f"{path.stem}_observables.png", path.name, cal.unit)
                          if overlay and len(indices) > 1 else None)
                t0 = time.perf_counter()
                staged = {
                    "frames": tables.write_table(frames_df, stage / f"{path.stem}_frames.csv", parquet),
                    "centerlines": tables.write_table(centerlines_df, stage / f"{path.stem}_centerlines.csv",
                                                      parquet),
                }
                if turns_df is not None:
                    staged["turns"] = tables.write_table(turns_df, stage / f"{path.stem}_turns.csv", parquet)
                t1 = time.perf_counter()
                overlay_info = None
                if live_path and live_path[0] is not None:
                    staged["overlay"], overlay_info = live_path[0], live.info()
                elif overlay:
                    from .live_overlay import write_overlay

                    staged["overlay"], overlay_info = write_overlay(
                        movie, run, image.drawings, frames_df, stage / f"{path.stem}_overlay.mp4", params,
                        calibration, quiet, limits, region=_interest_region(run, mapping))
                    if live is not None:
                        overlay_info["not_drawn_during_the_pass_because"] = live.reason
                if figure is not None:
                    staged["observables"] = figure.result()
            t2 = time.perf_counter()
            final = {name: out_dir / p.name for name, p in staged.items()}
            final["meta"] = out_dir / f"{path.stem}_meta.json"
            seconds = dict(run.seconds, tables=image.seconds_tables, physics=t_physics, write_tables_turns=t1 - t0,
                           overlay=t2 - t1)
            meta = _meta(path, checksum.result(), movie_summary(movie), calibration, indices, params, run,
                         chosen, mapping, frames_df, final, out_dir, seconds, started)
            meta.update(physical.meta)
            meta["overlay"] = overlay_info
            meta["execution"] = {"pipeline": run.pipeline, "cpus": available_cpus()}
            tables.write_meta(stage / final["meta"].name, meta)
            staging.commit()  # everything exists: swap the whole folder in
        except BaseException:
            if live is not None:
                live.abort("the run failed")
                with contextlib.suppress(Exception):
                    live.writer.close()
            staging.abort()
            raise
    result = ProcessResult(frames=frames_df, centerlines=centerlines_df, meta=tables.to_jsonable(meta),
                           paths=final, turns=turns_df)
    from .corrections import apply_to_result  # corrections by hand (napari, Fiji), when there are any

    return apply_to_result(result, corrections)


def _reporting(on_frame, progress, n_total: int):
    """``on_frame`` of the detection pass, calling ``progress(n_done, n_total)`` too (when given)."""
    if progress is None:
        return on_frame
    done = [0]

    def report(*args):
        if on_frame is not None:
            on_frame(*args)
        done[0] += 1
        progress(done[0], n_total)

    return report


#: Endings after ``<stem>`` of the files ``process_movie`` writes (replaced or removed by a rerun).
PROCESS_OUTPUT_SUFFIXES = tuple(f"_{name}{ext}" for name in ("frames", "centerlines", "turns")
                                for ext in (".csv", ".parquet")) + (
    "_meta.json", "_overlay.mp4", "_overlay.gif", "_observables.png")


def process_outputs(stem: str):
    """``owns(name)``: the names in an output folder that ``process_movie`` of ``<stem>`` writes."""
    # ".<stem>_partial_*": staging folders of the version that staged inside the output folder.
    return outputs.owned_by_stem(stem, suffixes=PROCESS_OUTPUT_SUFFIXES, prefixes=(f".{stem}_partial_",))


def _save_observables_figure(frames_df, path: Path, title: str, length_unit: str) -> Path:
    from .plots import observables_figure

    # zlib level 1: a fifth of the time of the default level for a 20 % larger file.
    observables_figure(frames_df, title=title, length_unit=length_unit).savefig(
        path, dpi=110, pil_kwargs={"compress_level": 1})
    return path


def _meta(path, checksum, summary, calibration, indices, params, run, chosen, mapping, frames_df,
          final, out_dir, seconds, started) -> dict:
    interest = frames_df[frames_df["filament"] == 0]
    track = run.tracker.tracks[chosen]
    unit = calibration.length_unit
    input_info = dict(summary)
    input_info.pop("calibration", None)  # recorded once, at the top level
    input_info["path"] = str(path.resolve())
    input_info["checksum"] = checksum
    input_info["size_bytes"] = path.stat().st_size
    return {
        "command": "process",
        "input": input_info,
        "calibration": calibration.to_dict(),
        "frames_processed": {"start": indices.start, "stop": indices.stop, "n": len(indices)},
        "coordinate_frame": {
            "flow_direction_in_image": params.flow_direction,
            "gradient_sign": params.gradient_sign,
            "matrix_image_lab_to_output": params.flow_matrix().tolist(),
            "note": ("output x along the flow, y along its gradient; image lab frame: x along the "
                     "columns, y up, origin at the centre of the bottom-left pixel"),
            "length_unit": unit,
        },
        "parameters": dataclasses.asdict(params),
        # What the run used (energy_kT, mubar): the records themselves, as in "parameters".
        "physics": params.physics.to_dict(),
        "tracking": {
            "n_tracks": len(run.tracker.tracks),
            "filament_of_interest": {
                "selected_by": ("longest track" if params.select_xy_um is None
                                else f"nearest to select_xy_um {list(params.select_xy_um)}"),
                "tracker_id": chosen,
                "first_frame": track.first_frame,
                "last_frame": track.last_frame,
                "n_frames_detected": track.n_detected,
                "n_frames_ok": track.n_ok,
                f"robust_length_{unit}": track.robust_length_px() * calibration.length_scale,
            },
            "tracker_id_to_filament": {str(k): v for k, v in sorted(mapping.items())},
        },
        "failed_frames": {str(k): v for k, v in run.failed.items()},
        "status_counts_filament_0": {str(k): int(v) for k, v in interest["status"].value_counts().items()},
        "out": str(out_dir.resolve()),
        "outputs": {name: p.name for name, p in final.items()},
        "seconds": dict(seconds, total=time.perf_counter() - started),
    }
