"""Tracking filaments over the frames of a movie (pixels, frames).

The tracker is *online*: before each frame it hands the centreline stage a
:class:`~actintrack.centerline.Prior` for every live track (its last good
centreline and a robust contour length), and after the frame it links the
frame's :class:`~actintrack.centerline.Detection` objects to its tracks::

    tracker = Tracker(TrackParams())
    for index in frame_indices:
        priors = tracker.priors(index)
        detections = detect_filaments(frame, seg, cl, priors=priors)
        observations = tracker.update(index, detections)

Linking is a one-to-one assignment (Hungarian algorithm) between the live
tracks and the frame's detections, with a cost made of

- the distance of the detection's centre of mass from where the track is
  expected (its last centre of mass moved by its recent velocity), in units
  of the largest displacement allowed for the time since the track was
  last seen;
- minus the overlap of the detection's mask with the track's last mask
  (shifted by the expected displacement), so that a filament that overlaps
  itself wins over a neighbour that happens to be as close;
- minus a bonus when the centreline stage matched the detection to this
  track's prior (``Detection.prior_index``);
- plus a small penalty per missed frame, so a continuous track is preferred
  over one that is being resumed after a gap.

Each live track may also stay unmatched (at ``unmatched_cost``), so the
assignment never makes two poor links just to avoid leaving one track
without a detection. A track that is not seen for more than
``max_gap_frames`` frames is closed (its mask is released, so memory does
not grow with the movie); a detection that no track can take starts a new
one.

Two filaments that touch or cross become one object. The object goes to
one track; a live track left unmatched whose last mask overlaps it is
``merged`` (there, but not measurable). Neither track's position, mask or
velocity is then taken from the merged object (its centre of mass is not
either filament's own, and the row reports none), unless the centreline
stage traced an ``ok`` path for the filament through it; so both are found
again where they separate. Objects that are not
filaments (status ``too_small``, or shorter than ``min_length_px``) are
never tracked: they are debris.

Everything here is in pixels and frame indices; calibration happens in
:mod:`actintrack.process`.
"""

from __future__ import annotations

import collections
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from . import shape

__all__ = [
    "TrackParams",
    "Observation",
    "Track",
    "Tracker",
    "select_filament",
    "renumber_tracks",
    "detection_length_px",
    "table_entries",
    "NOT_TRACKED_STATUSES",
]

#: Detection statuses that mark an object as debris rather than a filament.
NOT_TRACKED_STATUSES = ("too_small",)

_INFEASIBLE = 1e9


@dataclass(frozen=True)
class TrackParams:
    """Parameters of the frame-to-frame linking.

    Attributes
    ----------
    max_displacement_px : float
        Largest distance (px) the centre of mass of a filament may move from
        where it is expected between two consecutive frames. For a gap of
        ``k`` frames the allowance is ``k`` times this. A detection further
        away can still be linked when its mask overlaps the track's.
    max_gap_frames : int
        A track missing for up to this many consecutive frames can be
        resumed; after that it is closed and a new detection starts a new
        track.
    overlap_weight : float
        Weight (dimensionless) of the mask overlap (0..1) in the linking cost.
    min_overlap : float
        Overlap fraction (intersection over the smaller area, 0..1) that
        makes a link acceptable whatever the distance of the centres.
    prior_bonus : float
        Cost reduction (dimensionless) when the centreline stage matched a
        detection to the track's prior.
    gap_penalty : float
        Cost added per frame a track was missing (dimensionless).
    unmatched_cost : float
        Cost of leaving a live track without a detection in a frame
        (dimensionless). A feasible link costs at most about 1 plus the gap
        penalty, so the tracker links whenever a feasible link exists, but
        never makes two poor links only to avoid leaving one track unmatched.
    min_length_px : float
        Objects whose traced (or skeleton) length is below this (px) are
        debris and never tracked.
    length_history_frames : int
        Number of most recent frames traced ``ok`` by the centreline stage
        (length-checked or not) whose contour lengths make the track's
        robust length (their median) and its scatter.
    min_length_history : int
        Such frames needed before the length check below is applied.
    length_tolerance : float
        Floor of the length check (fraction). A detection the centreline
        stage calls ``ok`` whose contour length differs from the track's
        robust length by more than ``max(length_tolerance, length_sigmas *
        scatter)`` (capped at ``max_length_tolerance``) is marked
        ``length_mismatch`` instead: actin filaments do not change length
        within a movie, so such a centreline took a wrong path or missed
        part of the filament. ``scatter`` is the track's own relative
        length scatter (1.4826 MAD / median of its good lengths). The
        traced length of one filament scatters by well under 1 % between
        frames (0.2-0.9 % on the rendered movies of
        ``benchmarks/bench_process_accuracy.py`` at SNR 10 and 4, folds
        included), so 4 sigma is 1-4 %; the 4 % floor keeps that rule from
        refusing good frames of a track whose first frames happened to
        agree closely, and sits below the 5 % at which a length counts as
        wrong.
    length_sigmas : float
        How many of the track's own length scatters a length may be off.
    max_length_tolerance : float
        Cap on the tolerance (fraction), for tracks whose lengths scatter
        a lot (their good frames disagree: something is wrong with them).
    """

    max_displacement_px: float = 20.0
    max_gap_frames: int = 3
    overlap_weight: float = 1.0
    min_overlap: float = 0.2
    prior_bonus: float = 1.0
    gap_penalty: float = 0.1
    unmatched_cost: float = 1.5
    min_length_px: float = 8.0
    length_history_frames: int = 50
    min_length_history: int = 2
    length_tolerance: float = 0.04
    length_sigmas: float = 4.0
    max_length_tolerance: float = 0.1


@dataclass
class Observation:
    """One tracked detection in one frame (what the output tables need).

    Attributes
    ----------
    frame : int
        Frame index in the movie.
    track_id : int
        Tracker's id (renumbered later so that the filament of interest is 0).
    status : str
        Final status: the detection's, or ``length_mismatch`` when the
        tracker rejected an ``ok`` centreline.
    points_rc : ndarray or None
        Ordered centreline (px) when traced (also for statuses other than
        ``ok``, e.g. ``touches_border``), else None.
    com_rc : tuple of float
        Intensity-weighted centre of mass of the object (px).
    length_px : float
        Contour length of ``points_rc`` (px), NaN without points.
    touches_border : bool
        Whether the object touches the image border.
    bbox : (r0, c0, r1, c1) or None
        Bounding box of the object (px, ``r1``/``c1`` exclusive); None for
        ``merged`` rows (the object is another track's). The overlay uses it
        to frame the filament of interest.
    """

    frame: int
    track_id: int
    status: str
    points_rc: np.ndarray | None
    com_rc: tuple[float, float]
    length_px: float
    touches_border: bool = False
    bbox: tuple[int, int, int, int] | None = None


@dataclass
class Track:
    """State of one track (kept small: memory must not grow with masks)."""

    track_id: int
    first_frame: int
    last_frame: int
    last_com_rc: np.ndarray
    last_mask: np.ndarray
    last_bbox: tuple[int, int, int, int]
    velocity_rc: np.ndarray = field(default_factory=lambda: np.zeros(2))
    last_merged_frame: int = -1  # last frame it was hidden in another track's object
    n_detected: int = 0
    n_ok: int = 0
    last_good_points_rc: np.ndarray | None = None
    com_at_last_good_rc: np.ndarray | None = None
    good_lengths: collections.deque = field(default_factory=collections.deque)
    accepted_lengths: collections.deque = field(default_factory=collections.deque)
    traced_lengths_sum: float = 0.0
    traced_count: int = 0
    com_path: list = field(default_factory=list)  # (frame, row, col) per detected frame

    def robust_length_px(self) -> float:
        """Median contour length over the recent frames traced ok (NaN if none)."""
        if not self.good_lengths:
            return float("nan")
        return float(np.median(np.fromiter(self.good_lengths, dtype=float)))

    def length_scatter(self, min_accepted: int = 1) -> float:
        """Relative scatter of the recent good lengths (1.4826 MAD / median; NaN if none).

        Taken over the lengths that passed the length check once at least
        ``min_accepted`` did: the refused ones are wrong paths, and letting
        them widen the scatter widened the tolerance that should refuse them
        (an end curl traced 7-9 % long twice in a row passed a 10 % cap).
        """
        source = self.accepted_lengths if len(self.accepted_lengths) >= min_accepted else self.good_lengths
        if not source:
            return float("nan")
        lengths = np.fromiter(source, dtype=float)
        median = float(np.median(lengths))
        return 1.482602218505602 * float(np.median(np.abs(lengths - median))) / median if median > 0 else float("nan")

    def typical_length_px(self) -> float:
        """Robust length, or the mean traced length when no frame was good."""
        robust = self.robust_length_px()
        if np.isfinite(robust):
            return robust
        if self.traced_count:
            return self.traced_lengths_sum / self.traced_count
        return 0.0


def detection_length_px(detection) -> float:
    """Contour length (px) of a detection's centreline, else its skeleton length."""
    points = getattr(detection, "points_rc", None)
    if points is not None and len(points) >= 2:
        return float(shape.contour_length(np.asarray(points, dtype=float)))
    return float(getattr(detection, "skeleton_length_px", 0.0) or 0.0)


def _overlap_fraction(mask_a, bbox_a, mask_b, bbox_b, shift_rc=(0, 0)) -> float:
    """Intersection over the smaller area of two cropped masks.

    ``mask_a`` is moved by the integer ``shift_rc`` first (the expected
    displacement of the track).
    """
    dr, dc = int(round(shift_rc[0])), int(round(shift_rc[1]))
    ar0, ac0, ar1, ac1 = bbox_a[0] + dr, bbox_a[1] + dc, bbox_a[2] + dr, bbox_a[3] + dc
    br0, bc0, br1, bc1 = bbox_b
    r0, r1 = max(ar0, br0), min(ar1, br1)
    c0, c1 = max(ac0, bc0), min(ac1, bc1)
    if r0 >= r1 or c0 >= c1:
        return 0.0
    a = mask_a[r0 - ar0:r1 - ar0, c0 - ac0:c1 - ac0]
    b = mask_b[r0 - br0:r1 - br0, c0 - bc0:c1 - bc0]
    inter = int(np.count_nonzero(a & b))
    smaller = min(int(np.count_nonzero(mask_a)), int(np.count_nonzero(mask_b)))
    return inter / smaller if smaller else 0.0


class Tracker:
    """Online linking of detections into tracks; see the module docstring."""

    def __init__(self, params: TrackParams | None = None):
        self.params = params or TrackParams()
        self.tracks: dict[int, Track] = {}
        self._next_id = 0
        self._prior_owner: list[int] = []
        self._prior_frame: int | None = None

    # -- before a frame ---------------------------------------------------
    def _live(self, frame: int) -> list[Track]:
        limit = self.params.max_gap_frames + 1
        return [t for t in self.tracks.values()
                if 0 < frame - max(t.last_frame, t.last_merged_frame) <= limit and t.last_mask is not None]

    def priors(self, frame: int) -> list:
        """Priors for the centreline stage, one per live track with a good centreline.

        The last good centreline is moved with the track (by the displacement
        of its centre of mass since then, plus the expected motion to this
        frame), so a prior stays on its filament through unresolved frames.
        """
        from .centerline import Prior  # imported here: the tracker itself needs no image code

        out, owners = [], []
        for track in self._live(frame):
            if track.last_good_points_rc is None:
                continue
            elapsed = frame - track.last_frame
            expected = track.last_com_rc + track.velocity_rc * elapsed
            shift = expected - track.com_at_last_good_rc
            length = track.robust_length_px()
            if not np.isfinite(length):
                length = float(shape.contour_length(track.last_good_points_rc))
            out.append(Prior(points_rc=track.last_good_points_rc + shift, length_px=length))
            owners.append(track.track_id)
        self._prior_owner = owners
        self._prior_frame = frame
        return out

    # -- after a frame ----------------------------------------------------
    def _is_filament(self, detection) -> bool:
        if detection.status in NOT_TRACKED_STATUSES:
            return False
        return detection_length_px(detection) >= self.params.min_length_px

    def _cost_matrix(self, frame: int, tracks: list[Track], detections: list) -> np.ndarray:
        p = self.params
        prior_owner = self._prior_owner if self._prior_frame == frame else []
        cost = np.full((len(tracks), len(detections)), _INFEASIBLE)
        for i, track in enumerate(tracks):
            elapsed = frame - track.last_frame
            expected = track.last_com_rc + track.velocity_rc * elapsed
            allowance = p.max_displacement_px * elapsed
            for j, det in enumerate(detections):
                com = np.asarray(det.com_rc, dtype=float)
                # The velocity estimate can be wrong (a fold moves the centre
                # of mass without moving the filament): take the better guess.
                distance = min(np.hypot(*(com - expected)), np.hypot(*(com - track.last_com_rc)))
                overlap = _overlap_fraction(track.last_mask, track.last_bbox, det.mask, det.bbox,
                                            expected - track.last_com_rc)
                prior_match = (det.prior_index is not None and 0 <= det.prior_index < len(prior_owner)
                               and prior_owner[det.prior_index] == track.track_id)
                if distance > allowance and overlap < p.min_overlap and not prior_match:
                    continue
                cost[i, j] = (distance / allowance - p.overlap_weight * overlap
                              - p.prior_bonus * prior_match + p.gap_penalty * (elapsed - 1))
        return cost

    def update(self, frame: int, detections) -> list[Observation]:
        """Link one frame's detections to the tracks.

        Parameters
        ----------
        frame : int
            Frame index (increasing from call to call).
        detections : list of Detection
            What :func:`~actintrack.centerline.detect_filaments` found.

        Returns
        -------
        list of Observation
            One per tracked detection (debris is left out), in the order of
            ``detections``.
        """
        candidates = [d for d in detections if self._is_filament(d)]
        tracks = self._live(frame)
        assigned: dict[int, Track] = {}
        if tracks and candidates:
            from scipy.optimize import linear_sum_assignment  # here: keeps `import actintrack.track` light

            cost = self._cost_matrix(frame, tracks, candidates)
            # One "stay unmatched" column per track: without it the assignment
            # would accept two poor links to avoid one infeasible pair.
            leave = np.full((len(tracks), len(tracks)), _INFEASIBLE)
            np.fill_diagonal(leave, self.params.unmatched_cost)
            rows, cols = linear_sum_assignment(np.hstack([cost, leave]))
            for i, j in zip(rows, cols):
                if j < len(candidates) and cost[i, j] < _INFEASIBLE:
                    assigned[j] = tracks[i]
        # Live tracks left without a detection whose filament lies inside an
        # object that went to another track: two filaments merged into one
        # object (touching, crossing).
        taken = set(map(id, assigned.values()))
        hidden, shared = [], set()
        for track in tracks:
            if id(track) in taken:
                continue
            shift = track.velocity_rc * (frame - track.last_frame)
            overlaps = [_overlap_fraction(track.last_mask, track.last_bbox, d.mask, d.bbox, shift)
                        for d in candidates]
            if overlaps and max(overlaps) >= self.params.min_overlap:
                hidden.append(track)
                shared.add(int(np.argmax(overlaps)))
        observations = []
        for j, det in enumerate(candidates):
            track = assigned.get(j)
            if track is None:
                track = self._new_track(frame, det)
            observations.append(self._extend(track, frame, det, shared=j in shared))
        for track in hidden:
            observations.append(self._hide(track, frame))
        self._forget_closed(frame)
        return observations

    def _hide(self, track: Track, frame: int) -> Observation:
        """The ``merged`` row of a filament inside another track's object.

        It is there but not measurable: no shape and no centre of mass of its
        own. The track stays alive (a crossing may last longer than
        ``max_gap_frames``) and keeps its last position, mask and velocity,
        so it can be found again where the filaments separate.
        """
        track.last_merged_frame = frame
        return Observation(frame=frame, track_id=track.track_id, status="merged", points_rc=None,
                           com_rc=(float("nan"), float("nan")), length_px=float("nan"))

    def _forget_closed(self, frame: int) -> None:
        """Drop the masks of tracks that can no longer be resumed (memory stays flat)."""
        limit = self.params.max_gap_frames + 1
        for track in self.tracks.values():
            if track.last_mask is not None and frame - max(track.last_frame, track.last_merged_frame) >= limit:
                track.last_mask = None

    def _new_track(self, frame: int, det) -> Track:
        track = Track(track_id=self._next_id, first_frame=frame, last_frame=frame,
                      last_com_rc=np.asarray(det.com_rc, dtype=float), last_mask=det.mask,
                      last_bbox=tuple(det.bbox),
                      good_lengths=collections.deque(maxlen=self.params.length_history_frames),
                      accepted_lengths=collections.deque(maxlen=self.params.length_history_frames))
        self.tracks[track.track_id] = track
        self._next_id += 1
        return track

    def _extend(self, track: Track, frame: int, det, shared: bool = False) -> Observation:
        """Add a detection to a track.

        ``shared``: the detection's object also holds another live track's
        filament. Its centre of mass and mask are then not this filament's
        own, so they do not move the track; only an ``ok`` centreline (the
        centreline stage found this filament's own path through the merged
        object) updates it, with the centreline's centre of mass. Otherwise
        the row reports no centre of mass.
        """
        p = self.params
        points = None if det.points_rc is None else np.asarray(det.points_rc, dtype=float)
        length = float(shape.contour_length(points)) if points is not None and len(points) >= 2 else float("nan")
        status = det.status
        if status == "ok":
            if points is None or not np.isfinite(length):
                status = "ambiguous"  # the stage said ok but gave no line: do not trust it
            else:
                robust = track.robust_length_px()
                if len(track.good_lengths) >= p.min_length_history:
                    tolerance = min(max(p.length_tolerance,
                                        p.length_sigmas * track.length_scatter(p.min_length_history)),
                                    p.max_length_tolerance)
                    if abs(length - robust) > tolerance * robust:
                        status = "length_mismatch"
                # Every length the stage traced ok enters the history, the
                # rejected ones too: its median and MAD ignore a minority of
                # wrong lengths, and a track whose first frames were wrong
                # (a fold the skeleton merged) comes right once most are right.
                track.good_lengths.append(length)
                if status == "ok":
                    track.accepted_lengths.append(length)
        own = not shared or status == "ok"
        com = np.asarray(det.com_rc, dtype=float)
        if shared and status == "ok":
            com = shape.center_of_mass(points)
        track.n_detected += 1
        if own:
            if track.n_detected > 1:
                elapsed = max(frame - track.last_frame, 1)
                step = (com - track.last_com_rc) / elapsed
                # Smoothed velocity: one noisy step should not throw the prediction off.
                track.velocity_rc = 0.5 * track.velocity_rc + 0.5 * step
            track.last_frame = frame
            track.last_com_rc = com
            if not shared:
                track.last_mask = det.mask
                track.last_bbox = tuple(det.bbox)
            track.com_path.append((frame, float(com[0]), float(com[1])))
        else:
            track.last_merged_frame = frame
            com = np.array([np.nan, np.nan])
        if np.isfinite(length):
            track.traced_lengths_sum += length
            track.traced_count += 1
        if status == "ok":
            track.n_ok += 1
            track.last_good_points_rc = points
            track.com_at_last_good_rc = com
        bbox = getattr(det, "bbox", None)
        return Observation(frame=frame, track_id=track.track_id, status=status, points_rc=points,
                           com_rc=(float(com[0]), float(com[1])), length_px=length,
                           touches_border=bool(getattr(det, "touches_border", False)),
                           bbox=None if bbox is None else tuple(int(v) for v in bbox))


def select_filament(tracks: dict[int, Track], point_rc=None) -> int | None:
    """Choose the filament of interest.

    Parameters
    ----------
    tracks : dict
        ``Tracker.tracks``.
    point_rc : (row, col), optional
        With a point, the track whose centre of mass passes nearest to it
        (ties: the longer track). Without, the longest track: the most
        frames detected, ties broken by the typical contour length.

    Returns
    -------
    int or None
        Track id, None when there is no track.
    """
    if not tracks:
        return None

    def longest_key(track):
        return (track.n_detected, track.typical_length_px(), -track.track_id)

    if point_rc is None:
        return max(tracks.values(), key=longest_key).track_id
    target = np.asarray(point_rc, dtype=float)

    def nearest_key(track):
        path = np.asarray(track.com_path, dtype=float)[:, 1:]
        distance = float(np.min(np.hypot(*(path - target).T)))
        return (-distance, *longest_key(track))

    return max(tracks.values(), key=nearest_key).track_id


def renumber_tracks(tracks: dict[int, Track], of_interest: int | None) -> dict[int, int]:
    """Map tracker ids to output ids: the filament of interest is 0, the others
    1, 2, ... in the order their tracks started (then by tracker id)."""
    others = sorted((t for t in tracks.values() if t.track_id != of_interest),
                    key=lambda t: (t.first_frame, t.track_id))
    mapping = {} if of_interest is None else {of_interest: 0}
    for number, track in enumerate(others, start=0 if of_interest is None else 1):
        mapping[track.track_id] = number
    return mapping


def table_entries(observations, frame_indices, mapping: dict[int, int]):
    """Rows of the frames table, as ``(frame, filament, observation or None)``.

    Every processed frame gets a row for the filament of interest (id 0):
    its observation, or None where it was not found (status
    ``no_filament``). The other filaments get a row only in the frames where
    they were detected. Rows come sorted by frame, then filament.

    Parameters
    ----------
    observations : iterable of Observation
        Everything :meth:`Tracker.update` returned.
    frame_indices : iterable of int
        The frames processed, in order.
    mapping : dict
        Tracker id to output id, from :func:`renumber_tracks`.
    """
    by_frame = collections.defaultdict(dict)
    for obs in observations:
        by_frame[obs.frame][mapping[obs.track_id]] = obs
    has_interest = 0 in mapping.values()
    for frame in frame_indices:
        present = by_frame.get(frame, {})
        if has_interest and 0 not in present:
            yield frame, 0, None
        for filament in sorted(present):
            yield frame, filament, present[filament]


def params_dict(params: TrackParams) -> dict:
    """Parameters as a plain dict (for meta.json)."""
    return dataclasses.asdict(params)
