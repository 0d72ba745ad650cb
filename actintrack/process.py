"""``process``: from a fluorescence movie to centrelines and shape observables.

:func:`process_movie` is the Python face of ``actintrack process``. It

1. opens the movie lazily (:func:`actintrack.io.read_movie`) and reads one
   frame at a time, so memory does not grow with the movie's length;
2. finds every filament in each frame (:func:`actintrack.centerline.detect_filaments`:
   blur, background, threshold, clean-up, skeleton, centreline through the
   skeleton graph, sub-pixel refinement, ends extended), giving it the
   tracker's priors (last good centreline, robust length) for folds and
   crossings;
3. links the filaments between frames (:mod:`actintrack.track`), chooses the
   filament of interest (the longest track, or the one ``select`` points at)
   and numbers the tracks (0 = filament of interest);
4. calibrates: pixel coordinates become lab micrometres through
   :func:`actintrack.coords.px_to_um` here and nowhere else, then a fixed
   rotation/reflection puts the flow along +x and its gradient along +y
   when the movie was recorded another way (``flow_direction``,
   ``gradient_sign``); frames become seconds through the frame interval;
5. measures each ``ok`` centreline with :func:`actintrack.tables.frame_row`
   (that is, :mod:`actintrack.shape`), and writes the rows of every other
   status with NaN observables (:func:`actintrack.tables.empty_frame_row`),
   keeping only what is still trustworthy (the centre of mass of an object
   that lies wholly inside the image);
6. writes ``<stem>_frames.csv``, ``<stem>_centerlines.csv``,
   ``<stem>_meta.json`` (Parquet tables with ``parquet=True``), the overlay
   video ``<stem>_overlay.mp4`` (``.gif`` where no MP4 codec is available;
   ``<stem>_overlay.png`` for a single image) and ``<stem>_observables.png``.

Statuses of the frames table
----------------------------
``ok``: the shape was measured. From the centreline stage:
``touches_border`` (part of the filament may lie outside the image: its
length and shape are not trusted), ``self_contact`` (it folds onto or
crosses itself closer than the blur can separate), ``ambiguous`` (no
confident path through a junction, or a length that does not match the
filament's), ``out_of_focus`` (too faint or too wide). From the tracker:
``length_mismatch`` (a centreline called ``ok`` whose length differs from the
track's robust length by more than ``TrackParams.length_tolerance``),
``merged`` (the filament lies inside another filament's object, e.g. while
they cross: present but not measurable), ``no_filament`` (the filament of
interest was not found in this frame). ``error``: the image stages raised on
this frame (the reason is in meta.json under ``failed_frames``; the run goes
on). Every observable of a row that is not ``ok`` is NaN, except the centre
of mass where the object lies wholly inside the image and is the filament's
own (``self_contact``, ``ambiguous``, ``length_mismatch``, ``out_of_focus``).

Flow, elasto-viscous number and turns
-------------------------------------
When the shear rate is known, the frames table gets the columns of
:func:`actintrack.shear.add_flow_columns` after the standard ones:
``shear_rate_s`` (its magnitude), ``strain`` (the integral of the shear rate
over time, per filament), ``strain_err``, ``mubar``, ``c``, ``mubar_over_c``
and their ``*_err`` (mubar from each filament's median ``ok`` length, the
viscosity, ``lp_um``, the temperature and the diameter of :class:`FlowParams`).
The shear rate is either a constant (``shear_rate_s``) or the duct flow of
the channel (:class:`FlowParams`: width, height, observation plane and flow
rate) at the filament's position across the channel, which comes from one of

- a fixed position ``y_um`` (then ``channel_y_um`` and ``flow_velocity_um_s``
  are added too);
- the stage record (``stage_csv`` with ``time_s, stage_x_um, stage_y_um`` on
  the movie's clock, frame k at k x frame interval) plus ``stage_y_offset_um``:
  ``channel_y = stage_y_offset_um + stage_y(t) + image_y_sign * com_y_um``
  (:func:`actintrack.shear.channel_y_from_stage`), per row;
- ``y_from_velocity`` (``"lower"`` or ``"upper"``, the side of the centre
  line): the profile inverted at each filament's median speed along the flow
  (:func:`actintrack.shear.y_from_com_velocity`; with a stage record, its x
  motion is added to the image motion). The stage's x axis is taken along the
  output x (the flow). By symmetry the shear rate's magnitude does not
  depend on the side.

Rows where the position is unknown (outside the stage record, outside the
channel) keep NaN flow columns. A filament whose speed cannot be inverted
(faster than the flow's maximum) keeps NaN too, with a warning in meta.json.

``<stem>_turns.csv`` (:func:`actintrack.turns.write_turns`, filament 0) is
written in micrometre mode, with the strain as its clock when it is known,
else the time; its parameters are recorded in meta.json under ``turns``.
With lengths in pixels the turns are skipped (meta.json says so) and a
constant shear rate fills only ``strain``.

Safety of outputs
-----------------
Everything is first written into a staging folder beside the output folder
and swapped in whole only when the whole run succeeded
(:mod:`actintrack.outputs`, which also locks the folder against a second
run). A run that fails or is interrupted leaves the outputs of an earlier run
untouched, a rerun leaves no stale file of the same stem, and a movie in
which no filament is found raises :class:`~actintrack.errors.ActintrackError`
before anything is written.

Lengths without a pixel size
----------------------------
With ``pixel_units=True`` (and no pixel size in the file or given) the
lengths are in pixels, and the tables say so in their column names: the
``*_um`` columns become ``length_px``, ``end_to_end_px``, ``com_x_px``,
``com_y_px`` (frames) and ``s_px``, ``x_px``, ``y_px`` (centrelines), still in
the lab frame (x along the columns, y up). ``energy_kT`` is NaN (the
persistence length is in um). A table in pixels can therefore never be
mistaken for one in micrometres; ``meta.json`` records ``length_unit: px``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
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
from .segment import SegmentParams
from .track import Tracker, TrackParams, renumber_tracks, select_filament, table_entries
from .turns import TurnParams

__all__ = ["ProcessParams", "FlowParams", "ProcessResult", "process_movie", "FLOW_DIRECTIONS",
           "COM_TRUSTED_STATUSES", "SHEAR_SOURCES"]

#: Directions the flow may point in the image's lab frame (x right, y up).
FLOW_DIRECTIONS = {"+x": (1.0, 0.0), "-x": (-1.0, 0.0), "+y": (0.0, 1.0), "-y": (0.0, -1.0)}

#: Statuses whose object lies wholly in the image, so that its centre of mass
#: is trustworthy even though its shape is not. (``touches_border``: part of
#: the filament is outside, its centre of mass is biased, so NaN.)
COM_TRUSTED_STATUSES = ("self_contact", "ambiguous", "length_mismatch", "out_of_focus")

#: How the shear rate of a run is known (``FlowParams.source``).
SHEAR_SOURCES = {
    "constant": "given shear rate (shear_rate_s)",
    "channel_y": "duct flow at a fixed position across the channel (y_um)",
    "stage": "duct flow at the position from the stage record (stage_csv, stage_y_offset_um)",
    "velocity": "duct flow at the position where the flow moves at the filament's speed (y_from_velocity)",
}

_PIXEL_UNIT_COLUMNS = {
    "length_um": "length_px", "end_to_end_um": "end_to_end_px",
    "com_x_um": "com_x_px", "com_y_um": "com_y_px",
    "s_um": "s_px", "x_um": "x_px", "y_um": "y_px",
}


def _number(option: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ActintrackError(f"{option} {value!r}: expected a number") from None
    if not math.isfinite(value):
        raise ActintrackError(f"{option} {value}: must be a finite number")
    return value


def _positive_option(option: str, value) -> float:
    value = _number(option, value)
    if value <= 0:
        raise ActintrackError(f"{option} {value:g}: must be a positive number")
    return value


@dataclass(frozen=True)
class FlowParams:
    """The channel flow that gives the local shear rate, and the physics of mubar.

    Used only when a shear rate can be known: with ``flow_rate_nl_s`` (the
    duct flow of :mod:`actintrack.shear`) and one way of placing the
    filament across the channel, or with ``ProcessParams.shear_rate_s`` (a
    constant; then only the physics fields matter). See the module
    docstring for what each way assumes.

    Attributes
    ----------
    width_um, height_um : float
        Channel width ``W`` (along the shear gradient, y) and height ``H``
        (along the optical axis), um. Default: the paper's 150 x 500 um.
    z_um : float
        Height of the focal plane above the bottom wall, um (default 150).
    flow_rate_nl_s : float or None
        Volumetric flow rate, nL/s; None: no channel flow.
    y_um : float or None
        Fixed distance of the filament from the side wall, um (``0..W``).
    stage_csv : str or None
        Stage record (CSV: ``time_s, stage_x_um, stage_y_um``, times on the
        movie's clock). With ``stage_y_offset_um`` it places the filament;
        with ``y_from_velocity`` it gives the stage's motion along the flow.
    stage_y_offset_um : float or None
        Channel y (um from the side wall) of the point imaged at output
        ``y = 0`` when the stage reads ``stage_y = 0``.
    image_y_sign : {1, -1}
        -1 when the stage's y axis points against the output frame's +y.
    y_from_velocity : {"lower", "upper"} or None
        Place each filament where the duct flow moves at its median speed;
        the side of the centre line it lies on.
    viscosity_pa_s : float
        Solvent viscosity, Pa s (5.6 mPa s: the paper's sucrose solution).
    temperature_c : float
        Temperature, degrees Celsius (B = kB T lp).
    diameter_nm : float
        Filament diameter for the slenderness c, nm (8 for actin).
    sigma_length_um, sigma_shear_rate_s : float
        1-sigma uncertainties of L (um) and of the shear rate (1/s) for the
        ``*_err`` columns.
    """

    width_um: float = 150.0
    height_um: float = 500.0
    z_um: float = 150.0
    flow_rate_nl_s: float | None = None
    y_um: float | None = None
    stage_csv: str | None = None
    stage_y_offset_um: float | None = None
    image_y_sign: int = 1
    y_from_velocity: str | None = None
    viscosity_pa_s: float = 5.6e-3
    temperature_c: float = 20.0
    diameter_nm: float = 8.0
    sigma_length_um: float = 0.5
    sigma_shear_rate_s: float = 0.1

    def source(self, shear_rate_s: float | None) -> str | None:
        """Which of :data:`SHEAR_SOURCES` applies (None: no shear rate); call after ``validate``."""
        if shear_rate_s is not None:
            return "constant"
        if self.flow_rate_nl_s is None:
            return None
        if self.y_um is not None:
            return "channel_y"
        if self.y_from_velocity is not None:
            return "velocity"
        return "stage"

    def geometry(self):
        """The :class:`actintrack.shear.ChannelGeometry` (needs ``flow_rate_nl_s``)."""
        from .shear import ChannelGeometry

        return ChannelGeometry(width_um=self.width_um, height_um=self.height_um, z_um=self.z_um,
                               flow_rate_nl_s=self.flow_rate_nl_s)

    def validate(self, shear_rate_s: float | None) -> None:
        """Raise ActintrackError, naming the command-line options, for a combination no run can use."""
        placing = [(option, value) for option, value in (
            ("--y-um", self.y_um), ("--stage-csv", self.stage_csv),
            ("--stage-y-offset-um", self.stage_y_offset_um), ("--y-from-velocity", self.y_from_velocity))
            if value is not None]
        if shear_rate_s is not None:
            rate = _number("--shear-rate", shear_rate_s)
            if rate < 0:
                raise ActintrackError(f"--shear-rate {rate:g}: must be >= 0 (the sense of the flow is "
                                      "--flow-direction and --gradient-sign)")
            if self.flow_rate_nl_s is not None or placing:
                other = "--flow-rate-nl-s" if self.flow_rate_nl_s is not None else placing[0][0]
                raise ActintrackError(f"--shear-rate and {other}: give either a constant shear rate or the "
                                      "channel flow, not both")
        if self.flow_rate_nl_s is None:
            if placing:
                raise ActintrackError(f"{placing[0][0]}: places the filament in the channel flow; give "
                                      "--flow-rate-nl-s (and the channel's --width-um, --height-um, --z-um)")
        else:
            _positive_option("--flow-rate-nl-s", self.flow_rate_nl_s)
            width = _positive_option("--width-um", self.width_um)
            height = _positive_option("--height-um", self.height_um)
            z = _number("--z-um", self.z_um)
            if not 0.0 <= z <= height:
                raise ActintrackError(f"--z-um {z:g}: the focal plane must lie inside the channel "
                                      f"(0..{height:g} um)")
            if self.stage_y_offset_um is not None:
                _number("--stage-y-offset-um", self.stage_y_offset_um)
                if self.stage_csv is None:
                    raise ActintrackError("--stage-y-offset-um: needs the stage record --stage-csv FILE")
            if self.y_um is not None:
                if len(placing) > 1:
                    raise ActintrackError(f"--y-um and {placing[1][0]}: give one way of placing the "
                                          "filament in the channel")
                y = _number("--y-um", self.y_um)
                if not 0.0 <= y <= width:
                    raise ActintrackError(f"--y-um {y:g}: outside the channel (0..{width:g} um from the wall)")
            elif self.y_from_velocity is not None:
                if self.y_from_velocity not in ("lower", "upper"):
                    raise ActintrackError(f"--y-from-velocity {self.y_from_velocity!r}: expected 'lower' or "
                                          "'upper' (the side of the centre line)")
                if self.stage_y_offset_um is not None:
                    raise ActintrackError("--y-from-velocity and --stage-y-offset-um: give one way of placing "
                                          "the filament (with --y-from-velocity the stage record only adds "
                                          "the stage's motion along the flow)")
            elif self.stage_csv is not None:
                if self.stage_y_offset_um is None:
                    raise ActintrackError("--stage-csv: give --stage-y-offset-um (the channel y of the stage "
                                          "origin) to place the filament, or --y-from-velocity")
            else:
                raise ActintrackError("--flow-rate-nl-s: say where the filament is in the channel: "
                                      "--stage-csv FILE with --stage-y-offset-um, --y-from-velocity, or --y-um")
        if self.image_y_sign not in (1, -1):
            raise ActintrackError(f"--image-y-sign {self.image_y_sign!r}: expected 1 or -1")
        _positive_option("--viscosity", self.viscosity_pa_s)
        _positive_option("--diameter-nm", self.diameter_nm)
        if not _number("--temperature-c", self.temperature_c) > -273.15:
            raise ActintrackError(f"--temperature-c {self.temperature_c}: below absolute zero")
        for option, value in (("--sigma-length-um", self.sigma_length_um),
                              ("--sigma-shear-rate", self.sigma_shear_rate_s)):
            if _number(option, value) < 0:
                raise ActintrackError(f"{option} {value}: must be >= 0")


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
    lp_um : float
        Persistence length (um) for ``energy_kT``; 17 um for phalloidin actin.
    shear_rate_s : float or None
        A constant shear rate (1/s, >= 0): fills ``strain`` and the flow
        columns (module docstring). Exclusive with the channel flow of
        ``flow``.
    flow : FlowParams
        The channel flow (local shear rate) and the physics of mubar.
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
    flow: FlowParams = field(default_factory=FlowParams)
    turns: TurnParams = field(default_factory=TurnParams)
    lp_um: float = 17.0
    shear_rate_s: float | None = None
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
        """Raise ActintrackError for values no run can use."""
        if self.flow_direction not in FLOW_DIRECTIONS:
            raise ActintrackError(f"--flow-direction {self.flow_direction!r}: expected one of "
                                  f"{', '.join(FLOW_DIRECTIONS)}")
        if self.gradient_sign not in (1, -1):
            raise ActintrackError(f"--gradient-sign {self.gradient_sign!r}: expected 1 or -1")
        if not (self.lp_um is None or (math.isfinite(self.lp_um) and self.lp_um > 0)):
            raise ActintrackError(f"--lp-um {self.lp_um}: must be a positive number")
        self.flow.validate(self.shear_rate_s)
        if self.lp_um is None and self.flow.source(self.shear_rate_s) is not None:
            raise ActintrackError("--lp-um: the elasto-viscous number needs the persistence length")
        if not isinstance(self.turns, TurnParams):
            raise TypeError(f"turns must be a TurnParams, not {type(self.turns).__name__}")
        if self.select_xy_um is not None:
            point = np.asarray(self.select_xy_um, dtype=float)
            if point.shape != (2,) or not np.all(np.isfinite(point)):
                raise ActintrackError(f"--select {self.select_xy_um!r}: expected two numbers X,Y")
        if self.overlay_format not in ("mp4", "gif"):
            raise ActintrackError(f"overlay format {self.overlay_format!r}: expected 'mp4' or 'gif'")
        if not (math.isfinite(self.overlay_fps) and self.overlay_fps > 0):
            raise ActintrackError(f"overlay fps {self.overlay_fps}: must be a positive number")
        if isinstance(self.overlay_every, bool) or not isinstance(self.overlay_every, (int, np.integer)) \
                or self.overlay_every < 1:
            raise ActintrackError(f"--overlay-every {self.overlay_every!r}: must be a whole number >= 1")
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
        from .commands._options import parse_frames

        frames = parse_frames(frames)
    if isinstance(frames, slice):
        if frames.step not in (None, 1):
            raise ActintrackError(f"--frames: a step ({frames.step}) is not supported; give A:B")
        return (frames.start, frames.stop)
    start, stop = frames
    return (None if start is None else int(start), None if stop is None else int(stop))


def _resolve_params(params: ProcessParams | None, frames, overrides: dict) -> ProcessParams:
    """Apply keyword overrides to the right (nested) dataclass."""
    params = params or ProcessParams()
    if not isinstance(params, ProcessParams):
        raise TypeError(f"params must be a ProcessParams, not {type(params).__name__}")
    overrides = dict(overrides)
    if "select" in overrides:
        overrides["select_xy_um"] = overrides.pop("select")
    nested = {"segment": SegmentParams, "centerline": CenterlineParams, "track": TrackParams,
              "flow": FlowParams}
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
    if per_part["flow"].get("stage_csv") is not None:
        per_part["flow"]["stage_csv"] = str(per_part["flow"]["stage_csv"])  # a path, recorded as text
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


@dataclass
class _FlowPlan:
    """How this run finds its shear rate (checked before any frame is processed)."""

    source: str | None
    stage: pd.DataFrame | None = None
    stage_info: dict | None = None

    @classmethod
    def prepare(cls, params: ProcessParams, calibration) -> "_FlowPlan":
        source = params.flow.source(params.shear_rate_s)
        if source is None:
            return cls(None)
        if calibration.length_unit != "um" and source != "constant":
            raise ActintrackError("--flow-rate-nl-s: the channel flow needs positions in um; give --pixel-size "
                                  "(not --pixel-units)")
        if source in ("stage", "velocity") and calibration.frame_interval_s is None:
            option = "--y-from-velocity" if source == "velocity" else "--stage-csv"
            raise ActintrackError(f"{option}: needs the frame times, and the movie has no frame interval; "
                                  "give --frame-interval")
        stage = info = None
        if params.flow.stage_csv is not None:
            from .shear import read_stage_csv

            stage_path = Path(params.flow.stage_csv)
            stage = read_stage_csv(stage_path)
            info = {"path": str(stage_path.resolve()), "checksum": tables.file_checksum(stage_path),
                    "n_records": int(len(stage)),
                    "time_range_s": [float(stage["time_s"].iloc[0]), float(stage["time_s"].iloc[-1])]}
        return cls(source, stage, info)


def _nan_track(index) -> pd.DataFrame:
    nan = np.full(len(index), np.nan)
    return pd.DataFrame({"channel_y_um": nan, "flow_velocity_um_s": nan, "shear_rate_s": nan}, index=index)


def _add_flow(frames_df: pd.DataFrame, plan: _FlowPlan, params: ProcessParams, unit: str):
    """The frames table with the flow columns (module docstring), and what meta.json records of them."""
    if plan.source is None:
        return frames_df, {"source": None, "note": "no shear rate given: strain and mubar are NaN"}
    info: dict = {"source": plan.source, "description": SHEAR_SOURCES[plan.source]}
    if plan.stage_info is not None:
        info["stage_record"] = plan.stage_info
    if unit != "um":  # only a constant rate gets here (see _FlowPlan.prepare)
        info["shear_rate_s"] = float(params.shear_rate_s)
        info["note"] = "lengths in px: strain only (strain = shear_rate_s x time_s); no mubar"
        return frames_df, info
    from .shear import add_flow_columns, shear_rate_along_track

    flow = params.flow
    warnings, position = [], None
    if plan.source == "constant":
        rate = float(params.shear_rate_s)
    elif plan.source == "channel_y":
        geometry = flow.geometry()
        rate = float(geometry.shear_rate(flow.y_um))
        n = len(frames_df)
        position = pd.DataFrame({"channel_y_um": np.full(n, float(flow.y_um)),
                                 "flow_velocity_um_s": np.full(n, float(geometry.velocity(flow.y_um)))},
                                index=frames_df.index)
    else:
        geometry = flow.geometry()
        if plan.source == "stage":
            track = shear_rate_along_track(frames_df, geometry, stage=plan.stage,
                                           stage_y_offset_um=flow.stage_y_offset_um,
                                           image_y_sign=flow.image_y_sign)
        else:
            # One filament at a time, so that one whose speed cannot be
            # inverted (debris flowing faster than the flow's maximum, a
            # tracking glitch) leaves NaN for itself only.
            parts = []
            for filament, rows in frames_df.groupby("filament", sort=True):
                try:
                    parts.append(shear_rate_along_track(rows, geometry, stage=plan.stage,
                                                        y_from_velocity_side=flow.y_from_velocity))
                except ActintrackError as exc:
                    warnings.append(f"filament {int(filament)}: no position from its speed ({exc})")
                    parts.append(_nan_track(rows.index))
            track = pd.concat(parts).reindex(frames_df.index) if parts else _nan_track(frames_df.index)
        rate = track["shear_rate_s"].to_numpy(dtype=float)
        position = track[["channel_y_um", "flow_velocity_um_s"]]
    out = add_flow_columns(frames_df, rate, viscosity_pa_s=flow.viscosity_pa_s, lp_um=params.lp_um,
                           temperature_c=flow.temperature_c, diameter_nm=flow.diameter_nm,
                           sigma_length_um=flow.sigma_length_um, sigma_shear_rate_s=flow.sigma_shear_rate_s)
    if position is not None:
        out["channel_y_um"] = position["channel_y_um"].to_numpy(dtype=float)
        out["flow_velocity_um_s"] = position["flow_velocity_um_s"].to_numpy(dtype=float)
    interest = out[out["filament"] == 0]
    known = np.isfinite(interest["shear_rate_s"].to_numpy(dtype=float))
    info["rows_without_shear_rate"] = int(len(out) - np.isfinite(out["shear_rate_s"]).sum())
    info["filament_0"] = {
        name: _nanmedian(interest[name]) for name in
        ("shear_rate_s", "mubar", "mubar_err", "c", "mubar_over_c", "mubar_over_c_err",
         *(("channel_y_um",) if position is not None else ()))}
    info["filament_0"]["frames_with_shear_rate"] = int(known.sum())
    if position is not None:
        # A filament cannot lie closer to a wall than half its length lies
        # (it would be in the wall): the position (speed, stage offset) is wrong,
        # or the filament is stuck.
        y = info["filament_0"]["channel_y_um"]
        half = 0.5 * _nanmedian(interest.loc[interest["status"] == "ok", "length_um"])
        if math.isfinite(y) and math.isfinite(half) and min(y, flow.width_um - y) < half:
            how = {"velocity": "its speed", "stage": "the stage record and offset",
                   "channel_y": "--y-um"}[plan.source]
            warnings.append(f"filament 0: placed {min(y, flow.width_um - y):.3g} um from a side wall (from "
                            f"{how}), closer than half its length ({half:.3g} um): check the position "
                            "(a stuck filament, a stage that was not logged?)")
    info["warnings"] = warnings
    return out, info


def _nanmedian(values) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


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


def _drawing(filament: int, obs, cal: _Calibrate, chi_rad: float | None = None):
    """What the overlay draws for one observation (the same during the pass and after it).

    ``chi_rad``: the row's orientation, when already measured (ok rows).
    """
    from .overlay import Drawing

    if obs.status != "ok":
        return Drawing(filament, obs.status, obs.points_rc, obs.com_rc)
    if chi_rad is None:
        chi_rad = shape.orientation(cal.points(obs.points_rc))
    com_rc = tuple(shape.center_of_mass(obs.points_rc))
    return Drawing(filament, "ok", obs.points_rc, com_rc, cal.axis_rc(chi_rad), obs.length_px)


def _build_tables(run: _Pass, mapping: dict, cal: _Calibrate, params: ProcessParams):
    """Rows of the frames and centrelines tables, and what the overlay draws."""
    lp = params.lp_um if cal.unit == "um" else None
    rows, pieces, drawings = [], [], {}
    for frame, filament, obs in table_entries(run.observations, run.indices, mapping):
        time_s = float(cal.calibration.time_s(frame))
        strain = params.shear_rate_s * time_s if params.shear_rate_s is not None else float("nan")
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
            drawings.setdefault(frame, []).append(_drawing(filament, obs, cal, row["chi_rad"]))
            continue
        known = {}
        if obs.status in COM_TRUSTED_STATUSES:
            com = cal.points(np.asarray(obs.com_rc).reshape(1, 2))[0]
            known = {"com_x_um": float(com[0]), "com_y_um": float(com[1])}
        rows.append(tables.empty_frame_row(frame, filament, obs.status, time_s=time_s, strain=strain, **known))
        drawings.setdefault(frame, []).append(_drawing(filament, obs, cal))
    frames_df = tables.frames_table(rows)
    centerlines_df = _centerlines_table(pieces)
    if cal.unit == "px":
        frames_df = frames_df.rename(columns=_PIXEL_UNIT_COLUMNS)
        centerlines_df = centerlines_df.rename(columns=_PIXEL_UNIT_COLUMNS)
    return frames_df, centerlines_df, drawings


def _overlay_limits(movie, indices) -> tuple[float, float]:
    """The overlay's grey scale: the median limits of about 25 frames spread over the frames processed."""
    from .overlay import contrast_limits

    every = max(1, len(indices) // 25)
    limits = np.array([contrast_limits(movie[index]) for index in indices[::every]])
    lo, hi = float(np.median(limits[:, 0])), float(np.median(limits[:, 1]))
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


def _frame_label(index: int, calibration, status: str) -> str:
    t = float(calibration.time_s(index))
    return f"frame {index}" + (f"  t={t:.2f} s" if math.isfinite(t) else "") + f"  {status}"


class _LiveOverlay:
    """Draws and encodes the overlay during the detection pass, betting on the filament of interest.

    Which track is the filament of interest (drawn as filament 0, the other
    ids following from it) is only decided once every frame is seen, so the
    overlay was a second pass over the movie (reading, drawing and encoding
    every frame again: about as long as a fifth of the detection pass). In
    the usual movie the longest track is the one seen first and stays so.
    This class draws each frame right after it was tracked, with the ids the
    tracks would get if the longest track so far is the one of interest,
    and encodes it in the writer's thread beside the detection pass. The
    bet is checked as it goes and at the end: it holds when that track never
    changes, the final choice is the same track and every id drawn is its
    final one (then the video is exactly what the second pass would draw);
    otherwise the file is dropped and the second pass runs as before.

    The crop is fixed at the first frame that holds the filament: a square
    centred on its centre of mass, as wide as the filament is long plus the
    margin of :func:`actintrack.overlay.crop_box` (so it may turn freely in
    place). A filament that later leaves it, or a crop too large to be
    worth it, also ends the bet.
    """

    def __init__(self, path: Path, params: ProcessParams, calibration, cal: _Calibrate, limits, shape_yx,
                 indices):
        from .overlay import OverlayWriter

        self.params, self.calibration, self.cal, self.limits = params, calibration, cal, limits
        self.shape_yx = tuple(int(v) for v in shape_yx)
        self.shown = set(indices[::params.overlay_every])
        self.writer = OverlayWriter(path.with_suffix("." + params.overlay_format), fps=params.overlay_fps)
        self.active, self.reason = True, ""
        self.interest = None  # tracker id bet on
        self.numbers: dict[int, int] = {}
        self.box = self.scale = None
        self.n_written = 0
        self.pending: list = []

    def abort(self, reason: str) -> None:
        if self.active:
            self.active, self.reason = False, reason

    def _set_box(self, obs) -> bool:
        from .overlay import crop_box, overlay_scale

        if not self.params.overlay_crop:
            self.box = (0, 0, *self.shape_yx)
        else:
            from .track import detection_length_px

            length = max(detection_length_px(obs), 1.0)
            if obs.bbox is not None:
                r0, c0, r1, c1 = obs.bbox
                length = max(length, math.hypot(r1 - r0, c1 - c0))
            com = np.asarray(obs.com_rc, dtype=float)
            if not np.all(np.isfinite(com)):
                return False
            half = 0.5 * length
            self.box = crop_box((com[0] - half, com[1] - half, com[0] + half, com[1] + half), self.shape_yx)
        self.scale = overlay_scale((self.box[2] - self.box[0], self.box[3] - self.box[1]))
        return True

    def _inside(self, obs) -> bool:
        r0, c0, r1, c1 = self.box
        if obs.bbox is not None:
            b0, d0, b1, d1 = obs.bbox
            if b0 < r0 or d0 < c0 or b1 > r1 or d1 > c1:
                return False
        if obs.points_rc is not None and len(obs.points_rc):
            p = np.asarray(obs.points_rc)
            if p[:, 0].min() < r0 or p[:, 1].min() < c0 or p[:, 0].max() > r1 - 1 or p[:, 1].max() > c1 - 1:
                return False
        return True

    #: Frames drawn before the crop is known (the filament has not appeared yet) are held back, up to this many.
    MAX_PENDING = 25

    def __call__(self, index, frame, observations, failed: bool, tracks) -> None:
        if not self.active:
            return
        try:
            self._frame(index, frame, observations, failed, tracks)
        except Exception as exc:  # noqa: BLE001 - the second pass can still write the overlay
            self.abort(f"{type(exc).__name__}: {' '.join(str(exc).split())}")
            self.pending = []

    def _frame(self, index, frame, observations, failed: bool, tracks) -> None:
        from .track import select_filament

        if tracks:
            interest = select_filament(tracks)
            if self.interest is None:
                self.interest = interest
                self.numbers[interest] = 0
            elif interest != self.interest:
                self.abort("the longest track changed during the movie")
                return
            # The other tracks are numbered in the order they started, which is
            # the order of their tracker ids (renumber_tracks).
            for tid in sorted(tracks):
                if tid not in self.numbers:
                    self.numbers[tid] = len(self.numbers)
        status = "error" if failed else "no_filament"
        for obs in observations:
            if obs.track_id != self.interest:
                continue
            status = obs.status
            if self.box is None and not self._set_box(obs):
                self.abort("no position for the crop")
                return
            if not self._inside(obs):
                self.abort("the filament of interest left the crop")
                return
        if index not in self.shown:
            return
        drawings = [_drawing(self.numbers[o.track_id], o, self.cal) for o in observations]
        item = (np.array(frame, copy=True) if self.box is None else frame, drawings,
                _frame_label(index, self.calibration, status))
        if self.box is None:
            # The filament has not appeared yet, so the crop is not known: hold the frame.
            if len(self.pending) >= self.MAX_PENDING:
                self.abort("too many frames before the filament of interest appears")
                self.pending = []
                return
            self.pending.append(item)
            return
        for held in self.pending:
            self._write(*held)
        self.pending = []
        self._write(*item)

    def _write(self, frame, drawings, label) -> None:
        from .overlay import render_frame

        # Drawn in the encoder's thread: the detection pass only hands the frame over.
        self.writer.write(functools.partial(render_frame, frame, self.limits, drawings, self.scale,
                                            label=label, box=self.box))
        self.n_written += 1

    def finish(self, chosen, mapping: dict) -> Path | None:
        """Close the video; return its path when the bet held, else None (and remove the file)."""
        try:
            self.writer.close()
        except Exception as exc:  # noqa: BLE001 - fall back to the second pass
            self.abort(f"{type(exc).__name__}: {exc}")
        if self.active and (chosen != self.interest or mapping != self.numbers):
            self.abort("the filament of interest is another track")
        if self.active and self.pending:
            self.abort("no frame holds the filament of interest")
        if self.active:
            return self.writer.path
        if self.writer.path.exists():
            os.unlink(self.writer.path)
        return None

    def info(self) -> dict:
        box = list(self.box) if self.box is not None else None
        return {"crop_rc": box, "cropped": box is not None and box != [0, 0, *self.shape_yx],
                "scale": self.scale, "grey_limits": list(self.limits),
                "frame_stride": self.params.overlay_every, "n_frames": self.n_written,
                "format": self.writer.path.suffix.lstrip("."), "drawn": "during the detection pass"}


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


def _write_overlay(movie, run: _Pass, drawings, frames_df, path: Path, params: ProcessParams,
                   calibration, quiet: bool, limits, region=None) -> tuple[Path, dict]:
    """Write the overlay (video, or a PNG for a single frame) after the detection pass.

    Returns its path and what meta.json records of it.
    """
    from tqdm.auto import tqdm

    from .overlay import OverlayWriter, crop_box, overlay_scale, render_frame

    shape_yx = tuple(int(v) for v in movie.shape[1:])
    single = len(run.indices) == 1
    # A single image lists every filament: it is shown whole (one frame costs nothing to write).
    box = crop_box(region if params.overlay_crop and not single else None, shape_yx)
    scale = overlay_scale((box[2] - box[0], box[3] - box[1]))
    status_of = dict(zip(frames_df.loc[frames_df["filament"] == 0, "frame"],
                         frames_df.loc[frames_df["filament"] == 0, "status"]))
    info = {"crop_rc": list(box), "cropped": list(box) != [0, 0, *shape_yx], "scale": scale,
            "grey_limits": list(limits), "drawn": "after the detection pass"}
    if single:
        import cv2

        from .overlay import to_bgr

        index = run.indices[0]
        image = render_frame(movie[index], limits, drawings.get(index, []), scale,
                             label=f"frame {index}  {status_of.get(index, '')}", box=box)
        path = path.with_suffix(".png")
        cv2.imwrite(str(path), to_bgr(image))
        return path, dict(info, frame_stride=1, n_frames=1)
    shown = run.indices[::params.overlay_every]
    with OverlayWriter(path.with_suffix("." + params.overlay_format), fps=params.overlay_fps) as writer, \
            tqdm(total=len(shown), desc="overlay", unit="frame", disable=quiet, file=sys.stderr,
                 leave=False, dynamic_ncols=True) as bar:
        for index in shown:
            label = _frame_label(index, calibration, status_of.get(index, ""))
            writer.write(render_frame(movie[index], limits, drawings.get(index, []), scale, label=label,
                                      box=box))
            bar.update(1)
    return writer.path, dict(info, frame_stride=params.overlay_every, n_frames=len(shown),
                             format=writer.path.suffix.lstrip("."))


def process_movie(path, *, out=None, pixel_size: float | None = None, frame_interval: float | None = None,
                  pixel_units: bool = False, channel: int | None = None, z: int | None = None, frames=None,
                  params: ProcessParams | None = None, quiet: bool = False, parquet: bool = False,
                  overlay: bool = True, physics: dict | None = None, corrections=None, progress=None,
                  **param_overrides) -> ProcessResult:
    """Centrelines, tracks and shape observables of a fluorescence movie.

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
        Report lengths in pixels when no pixel size is known (see the module
        docstring for how the tables are then named).
    channel : int, optional
        Channel of a multi-channel file.
    z : int, optional
        Z plane of a file with both Z and T axes.
    frames : slice, (start, stop) or "a:b", optional
        Frames to process; out-of-range values raise ActintrackError.
    params : ProcessParams, optional
        All parameters; keyword overrides below are applied on top.
    quiet : bool
        No progress bar.
    parquet : bool
        Parquet tables instead of CSV.
    overlay : bool
        Write the overlay video and the observables figure.
    physics : dict, optional
        Notes to record in meta.json (under ``physics.given``); not used.
        The physics that the results use are parameters: ``lp_um`` and the
        fields of :class:`FlowParams` (``viscosity_pa_s``, ``temperature_c``,
        ``diameter_nm`` ...).
    **param_overrides
        Any field of ProcessParams (``lp_um``, ``shear_rate_s``, ``select``
        for ``select_xy_um``, ``flow_direction``, ``turns`` ...) or of its
        nested stages (``blur_sigma_px``, ``threshold``, ``max_gap_frames``,
        ``flow_rate_nl_s``, ``y_um``, ``stage_csv``, ``y_from_velocity``,
        ``viscosity_pa_s`` ...).
    corrections : path-like, optional
        A corrections file (:mod:`actintrack.corrections`) applied after the
        run; by default ``<out>/<stem>_corrections.csv`` when it exists.
    progress : callable, optional
        ``progress(n_done, n_total)`` after each frame of the detection pass
        (a GUI's progress bar).

    Returns
    -------
    ProcessResult

    Raises
    ------
    ActintrackError
        Unreadable movie, wrong channel, frames out of range, bad parameter
        values or combinations of them (e.g. ``shear_rate_s`` with a channel
        flow, a channel flow without a way to place the filament, a stage
        record or ``y_from_velocity`` without frame times), an unreadable
        stage record, or no filament found in the frames processed.
    """
    from .io import movie_summary, read_movie

    started = time.perf_counter()
    params = _resolve_params(params, frames, param_overrides)
    path = Path(path)
    with read_movie(path, channel=channel, pixel_size=pixel_size, frame_interval=frame_interval,
                    pixel_units=pixel_units, z=z) as movie, \
            ThreadPoolExecutor(1, thread_name_prefix="actintrack-checksum") as checksum_pool:
        indices = movie.frame_indices(None if params.frames is None else slice(*params.frames))
        calibration = movie.calibration
        cal = _Calibrate(calibration, movie.shape[1], params)
        # Options that cannot work with this movie fail here, before any frame is processed.
        flow_plan = _FlowPlan.prepare(params, calibration)
        # The input's checksum (meta.json) reads the whole file: hashing releases the GIL, so
        # it runs beside the detection pass instead of after it.
        checksum = checksum_pool.submit(tables.file_checksum, path)
        out_dir = (Path(out) if out is not None else path.parent / f"{path.stem}_actintrack").resolve()
        # Everything is written into a staging folder beside out_dir, swapped in whole at the end
        # (actintrack.outputs: also locks out_dir against a second run).
        staging = outputs.begin_output(out_dir, owns=process_outputs(path.stem))
        stage = staging.path
        turns_df = None
        live = None
        try:
            limits = _overlay_limits(movie, indices) if overlay else None
            if overlay and len(indices) > 1 and params.select_xy_um is None:
                live = _LiveOverlay(stage / f"{path.stem}_overlay.mp4", params, calibration, cal, limits,
                                    movie.shape[1:], indices)
            run = _detect_and_track(movie, indices, params, quiet, on_frame=_reporting(live, progress, len(indices)))
            if run.failed and len(run.failed) == len(indices):
                first = next(iter(run.failed.items()))
                raise ActintrackError(f"{path}: every frame failed in the image stages "
                                      f"(frame {first[0]}: {first[1]})")
            if not run.tracker.tracks:
                raise ActintrackError(
                    f"{path}: no filament found in frames {_frames_text(indices)} ({len(indices)} frames); "
                    "check the segmentation options (--threshold, --blur-sigma, --min-object-px) "
                    "or the --channel")
            select_rc = None if params.select_xy_um is None else cal.point_to_rc(params.select_xy_um)
            chosen = select_filament(run.tracker.tracks, select_rc)
            mapping = renumber_tracks(run.tracker.tracks, chosen)
            live_path = live.finish(chosen, mapping) if live is not None else None
            t_tables = time.perf_counter()
            frames_df, centerlines_df, drawings = _build_tables(run, mapping, cal, params)
            frames_df, flow_info = _add_flow(frames_df, flow_plan, params, cal.unit)
            t_tables = time.perf_counter() - t_tables
            with ThreadPoolExecutor(1, thread_name_prefix="actintrack-figure") as figure_pool:
                # The figure (matplotlib: its import and drawing are a fixed cost) is drawn in a
                # thread while the tables, the turns and (if needed) the overlay video are written.
                figure = (figure_pool.submit(_save_observables_figure, frames_df,
                                             stage / f"{path.stem}_observables.png", path.name, cal.unit)
                          if overlay and len(indices) > 1 else None)
                t0 = time.perf_counter()
                staged = {
                    "frames": tables.write_table(frames_df, stage / f"{path.stem}_frames.csv", parquet),
                    "centerlines": tables.write_table(centerlines_df, stage / f"{path.stem}_centerlines.csv",
                                                      parquet),
                }
                if cal.unit == "um":
                    from .turns import write_turns

                    staged["turns"] = write_turns(frames_df, centerlines_df, stage, path.stem,
                                                  params=params.turns, filament=0, parquet=parquet)
                    turns_df = tables.read_table(staged["turns"])
                t1 = time.perf_counter()
                overlay_info = None
                if live_path is not None:
                    staged["overlay"], overlay_info = live_path, live.info()
                elif overlay:
                    staged["overlay"], overlay_info = _write_overlay(
                        movie, run, drawings, frames_df, stage / f"{path.stem}_overlay.mp4", params,
                        calibration, quiet, limits, region=_interest_region(run, mapping))
                    if live is not None:
                        overlay_info["not_drawn_during_the_pass_because"] = live.reason
                if figure is not None:
                    staged["observables"] = figure.result()
            t2 = time.perf_counter()
            final = {name: out_dir / p.name for name, p in staged.items()}
            final["meta"] = out_dir / f"{path.stem}_meta.json"
            seconds = dict(run.seconds, tables=t_tables, write_tables_turns=t1 - t0, overlay=t2 - t1)
            meta = _meta(path, checksum.result(), movie_summary(movie), calibration, indices, params, run,
                         chosen, mapping, frames_df, final, out_dir, physics, seconds, started)
            meta["flow"] = flow_info
            meta.update(_turns_meta(turns_df, params, cal.unit))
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


def _turns_meta(turns_df, params: ProcessParams, unit: str) -> dict:
    """``turns`` (the classification's parameters, as every writer of turns tables records them)
    and ``turns_result`` (what was found, or why nothing was written)."""
    from .turns import turn_params_dict

    if turns_df is None:
        return {"turns": None, "turns_result": {
            "written": False,
            "reason": "lengths in px (no pixel size): the turn measures (fold radius, V_snake) need um"}}
    complete = turns_df[turns_df["complete"].astype(bool)] if "complete" in turns_df else turns_df
    return {"turns": turn_params_dict(params.turns), "turns_result": {
        "written": True, "filament": 0, "n_turns": int(len(turns_df)), "n_complete": int(len(complete)),
        "regime_counts_complete": {str(k): int(v) for k, v in complete["regime"].value_counts().items()}}}


def _meta(path, checksum, summary, calibration, indices, params, run, chosen, mapping, frames_df,
          final, out_dir, physics, seconds, started) -> dict:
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
        # What the run used (energy_kT, mubar); ``given`` echoes the caller's own record, if any.
        "physics": {"viscosity_pa_s": params.flow.viscosity_pa_s, "lp_um": params.lp_um,
                    "diameter_nm": params.flow.diameter_nm, "temperature_c": params.flow.temperature_c,
                    "shear_rate_s": params.shear_rate_s, **({"given": dict(physics)} if physics else {})},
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
