"""The overlay of ``process``: what is drawn for each observation, during the detection pass or after it.

:class:`LiveOverlay` draws and encodes each frame right after it was tracked,
betting that the longest track so far is the filament of interest (checked
as it goes and at the end; when the bet fails the file is dropped);
:func:`write_overlay` is the second pass over the movie that draws it
otherwise (or a PNG for a single image). Both draw :func:`drawing` of each
observation, so the two videos are the same. Moved out of
:mod:`actintrack.process`; the bet and the crop are described in
docs/process.md.
"""

from __future__ import annotations

import functools
import math
import os
import sys
from pathlib import Path

import numpy as np

from . import shape

__all__ = ["LiveOverlay", "write_overlay", "drawing", "overlay_limits", "frame_label"]


def drawing(filament: int, obs, cal, chi_rad: float | None = None):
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


def overlay_limits(movie, indices) -> tuple[float, float]:
    """The overlay's grey scale: the median limits of about 25 frames spread over the frames processed."""
    from .overlay import contrast_limits

    every = max(1, len(indices) // 25)
    limits = np.array([contrast_limits(movie[index]) for index in indices[::every]])
    lo, hi = float(np.median(limits[:, 0])), float(np.median(limits[:, 1]))
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


def frame_label(index: int, calibration, status: str) -> str:
    t = float(calibration.time_s(index))
    return f"frame {index}" + (f"  t={t:.2f} s" if math.isfinite(t) else "") + f"  {status}"


class LiveOverlay:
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

    def __init__(self, path: Path, params, calibration, cal, limits, shape_yx,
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
        drawings = [drawing(self.numbers[o.track_id], o, self.cal) for o in observations]
        item = (np.array(frame, copy=True) if self.box is None else frame, drawings,
                frame_label(index, self.calibration, status))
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


def write_overlay(movie, run, drawings, frames_df, path: Path, params,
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
            label = frame_label(index, calibration, status_of.get(index, ""))
            writer.write(render_frame(movie[index], limits, drawings.get(index, []), scale, label=label,
                                      box=box))
            bar.update(1)
    return writer.path, dict(info, frame_stride=params.overlay_every, n_frames=len(shown),
                             format=writer.path.suffix.lstrip("."))
