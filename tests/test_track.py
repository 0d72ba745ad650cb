"""Tests of the frame-to-frame tracker with hand-made detections.

The detections are built from known centrelines (straight rods drawn into a
mask), so every expectation below follows from the geometry of the test,
not from the tracker's output.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from actintrack import centerline, shape  # noqa: F401  (centerline: the priors test needs it importable)
from actintrack.track import (
    Tracker,
    TrackParams,
    renumber_tracks,
    select_filament,
    table_entries,
)


@dataclass
class FakeDetection:
    """The fields of ``centerline.Detection`` that the tracker reads."""

    label: int
    points_rc: np.ndarray | None
    status: str
    com_rc: tuple
    area_px: int
    bbox: tuple
    mask: np.ndarray
    skeleton_length_px: float
    touches_border: bool = False
    prior_index: int | None = None
    diagnostics: dict = field(default_factory=dict)


def rod(center_rc, length_px, angle_deg=0.0, status="ok", width=1, prior_index=None,
        keep_points=True):
    """A straight rod as a detection: centreline, a mask two px wide around it."""
    angle = np.radians(angle_deg)
    direction = np.array([-np.sin(angle), np.cos(angle)])  # (row, col); angle from +x, y up
    s = np.linspace(-length_px / 2, length_px / 2, max(int(length_px), 2) + 1)
    points = np.asarray(center_rc, dtype=float) + s[:, None] * direction
    r0 = int(np.floor(points[:, 0].min())) - width
    c0 = int(np.floor(points[:, 1].min())) - width
    r1 = int(np.ceil(points[:, 0].max())) + width + 1
    c1 = int(np.ceil(points[:, 1].max())) + width + 1
    mask = np.zeros((r1 - r0, c1 - c0), bool)
    dense = np.asarray(center_rc) + np.linspace(-length_px / 2, length_px / 2, 4 * len(s))[:, None] * direction
    for dr in range(-width, width + 1):
        for dc in range(-width, width + 1):
            rr = np.round(dense[:, 0]).astype(int) + dr - r0
            cc = np.round(dense[:, 1]).astype(int) + dc - c0
            mask[rr, cc] = True
    return FakeDetection(label=1, points_rc=points if keep_points else None, status=status,
                         com_rc=tuple(np.asarray(center_rc, float)), area_px=int(mask.sum()),
                         bbox=(r0, c0, r1, c1), mask=mask, skeleton_length_px=length_px - 4,
                         prior_index=prior_index)


def run_tracker(frames_of_detections, params=None):
    tracker = Tracker(params or TrackParams())
    observations = []
    for frame, detections in enumerate(frames_of_detections):
        observations += tracker.update(frame, detections)
    return tracker, observations


def ids_by_frame(observations):
    out = {}
    for obs in observations:
        out.setdefault(obs.frame, []).append((obs.com_rc, obs.track_id))
    return out


def test_two_drifting_filaments_keep_their_ids():
    # A drifts right 3 px/frame, B drifts down 2 px/frame, 30 px apart:
    # well inside the 20 px displacement allowance, far from each other.
    frames = [[rod((50, 40 + 3 * k), 40), rod((80 + 2 * k, 100), 30, angle_deg=90)] for k in range(10)]
    tracker, obs = run_tracker(frames)
    assert len(tracker.tracks) == 2
    a_ids = {o.track_id for o in obs if o.com_rc[0] == 50}
    b_ids = {o.track_id for o in obs if o.com_rc[1] == 100}
    assert len(a_ids) == 1 and len(b_ids) == 1 and a_ids != b_ids


def test_gap_within_max_gap_is_bridged_and_longer_gap_starts_new_track():
    params = TrackParams(max_gap_frames=3)
    # Missing in frames 3, 4, 5 (a gap of 3): the same track resumes.
    frames = [[rod((50, 50 + k), 40)] if k not in (3, 4, 5) else [] for k in range(10)]
    tracker, obs = run_tracker(frames, params)
    assert len(tracker.tracks) == 1
    assert [o.frame for o in obs] == [0, 1, 2, 6, 7, 8, 9]
    # Missing in frames 3..6 (a gap of 4 > 3): a new track begins at frame 7.
    frames = [[rod((50, 50 + k), 40)] if k not in (3, 4, 5, 6) else [] for k in range(10)]
    tracker, obs = run_tracker(frames, params)
    assert len(tracker.tracks) == 2
    assert {o.track_id for o in obs if o.frame >= 7} != {o.track_id for o in obs if o.frame <= 2}


def test_jump_beyond_max_displacement_without_overlap_is_a_new_track():
    # 60 px jump with a 20 px allowance and no mask overlap: cannot be the same filament.
    frames = [[rod((50, 50), 30)], [rod((50, 110), 30)]]
    tracker, _ = run_tracker(frames)
    assert len(tracker.tracks) == 2


def test_overlap_beats_a_nearer_neighbour():
    # Track A: a horizontal 60 px rod at (50, 60). Next frame, the candidate
    # that *is* A moved 12 px along its own axis (its mask overlaps the old one
    # by ~80 %), while a short vertical rod sits 8 px away with almost no
    # overlap. Cost A' = 12/20 - 0.8 < cost B = 8/20 - small: A' must win.
    first = [rod((50, 60), 60)]
    second = [rod((58, 60), 14, angle_deg=90), rod((50, 72), 60)]
    tracker, obs = run_tracker([first, second])
    first_id = obs[0].track_id
    follow = [o for o in obs if o.frame == 1 and o.track_id == first_id]
    assert len(follow) == 1 and follow[0].com_rc == (50.0, 72.0)


def test_debris_is_never_tracked():
    # too_small status, or traced length below min_length_px (8 px): debris.
    frames = [[rod((50, 50), 40), rod((20, 20), 20, status="too_small"), rod((90, 90), 5)]
              for _ in range(5)]
    tracker, obs = run_tracker(frames)
    assert len(tracker.tracks) == 1
    assert all(o.com_rc == (50.0, 50.0) for o in obs)


def test_default_selection_is_longest_track_and_ids_are_renumbered():
    # The long-lived filament appears in all 12 frames; another enters at
    # frame 3 and leaves after frame 7; a third is longer but lives 2 frames.
    frames = []
    for k in range(12):
        dets = []
        if 3 <= k <= 7:
            dets.append(rod((20, 20 + k), 30))
        dets.append(rod((60, 60), 40, angle_deg=30))
        if k in (10, 11):
            dets.append(rod((100, 60), 80))
        frames.append(dets)
    tracker, obs = run_tracker(frames)
    assert len(tracker.tracks) == 3
    chosen = select_filament(tracker.tracks)
    assert tracker.tracks[chosen].n_detected == 12
    mapping = renumber_tracks(tracker.tracks, chosen)
    assert mapping[chosen] == 0
    # Others by the frame their track started: the visitor (frame 3) is 1, the late one 2.
    visitor = next(o.track_id for o in obs if o.frame == 3 and o.com_rc[0] == 20)
    late = next(o.track_id for o in obs if o.frame == 10 and o.com_rc[0] == 100)
    assert mapping[visitor] == 1 and mapping[late] == 2


def test_ties_in_frame_count_go_to_the_longer_filament():
    frames = [[rod((30, 30), 20), rod((80, 80), 50)] for _ in range(4)]
    tracker, obs = run_tracker(frames)
    chosen = select_filament(tracker.tracks)
    assert tracker.tracks[chosen].com_path[0][1:] == (80.0, 80.0)


def test_select_point_picks_the_track_passing_nearest():
    frames = [[rod((30, 30 + k), 20), rod((80, 80), 50)] for k in range(6)]
    tracker, _ = run_tracker(frames)
    # The short rod's centre passes through (30, 35) at frame 5.
    chosen = select_filament(tracker.tracks, point_rc=(31, 35))
    assert tracker.tracks[chosen].com_path[0][1:] == (30.0, 30.0)


def test_rows_no_filament_where_the_filament_of_interest_is_missing():
    # Frame 2 empty (no detection at all), frame 4 only another filament.
    frames = [[rod((50, 50), 40)], [rod((50, 51), 40)], [], [rod((50, 53), 40)],
              [rod((10, 100), 30)], [rod((50, 55), 40)]]
    tracker, obs = run_tracker(frames)
    chosen = select_filament(tracker.tracks)
    mapping = renumber_tracks(tracker.tracks, chosen)
    entries = list(table_entries(obs, range(6), mapping))
    interest = {f: o for f, fil, o in entries if fil == 0}
    assert sorted(interest) == [0, 1, 2, 3, 4, 5]  # one row per frame for the filament of interest
    assert interest[2] is None and interest[4] is None  # -> no_filament rows
    assert all(interest[f] is not None and interest[f].status == "ok" for f in (0, 1, 3, 5))
    others = [(f, fil) for f, fil, o in entries if fil != 0]
    assert others == [(4, 1)]  # other filaments only where seen


def test_statuses_of_detections_are_kept():
    statuses = ["ok", "touches_border", "self_contact", "ambiguous", "out_of_focus", "ok"]
    frames = [[rod((50, 50), 40, status=s, keep_points=s in ("ok", "touches_border"))] for s in statuses]
    _, obs = run_tracker(frames)
    assert [o.status for o in obs] == statuses
    assert obs[2].points_rc is None and np.isnan(obs[2].length_px)


def test_ok_without_a_centreline_is_not_trusted():
    frames = [[rod((50, 50), 40, status="ok", keep_points=False)]]
    _, obs = run_tracker(frames)
    assert obs[0].status == "ambiguous"


def test_length_jump_is_marked_and_does_not_spoil_the_robust_length():
    # Five good frames of a 40 px rod, then an "ok" centreline of 25 px (a
    # path that missed 37 % of the filament), then 40 px again, then 43 px:
    # 7.5 % off, beyond the 4 % floor of a track whose lengths do not scatter
    # at all (a fixed 20 % let it through before issue 13).
    lengths = [40, 40, 40, 40, 40, 25, 40, 43, 41]
    frames = [[rod((50, 50), L)] for L in lengths]
    tracker, obs = run_tracker(frames)
    # 41 px is 2.5 % off: within the floor
    assert [o.status for o in obs] == ["ok"] * 5 + ["length_mismatch", "ok", "length_mismatch", "ok"]
    track = next(iter(tracker.tracks.values()))
    expected = shape.contour_length(rod((50, 50), 40).points_rc)
    assert track.robust_length_px() == pytest.approx(expected)


def test_length_tolerance_follows_the_tracks_own_scatter():
    # A track whose good lengths scatter by about 2.2 % (1.4826 MAD / median:
    # lengths 40 +- 0.6 px around 40) gets 4 sigma = 8.9 % of tolerance: a
    # 7 % jump passes, a 9.5 % one does not; without the scatter the same
    # 7 % jump is refused (the 4 % floor).
    scattered = [40.0, 40.6, 39.4, 40.6, 39.4, 40.0, 40.6, 39.4]
    _, obs = run_tracker([[rod((50, 50), L)] for L in scattered + [42.8, 43.8]])
    assert [o.status for o in obs][-2:] == ["ok", "length_mismatch"]
    _, obs = run_tracker([[rod((50, 50), L)] for L in [40.0] * 8 + [42.8]])
    assert obs[-1].status == "length_mismatch"
    # and the cap: a track scattering by 10 % still refuses a 12 % jump
    wild = [40.0, 44.0, 36.0, 44.0, 36.0, 40.0]
    params = TrackParams()
    _, obs = run_tracker([[rod((50, 50), L)] for L in wild + [45.0]])
    assert obs[-1].status == "length_mismatch" and params.max_length_tolerance < 0.12


def union(a, b, status="ambiguous"):
    """One object made of two touching detections (what segmentation gives at a crossing)."""
    r0, c0 = min(a.bbox[0], b.bbox[0]), min(a.bbox[1], b.bbox[1])
    r1, c1 = max(a.bbox[2], b.bbox[2]), max(a.bbox[3], b.bbox[3])
    mask = np.zeros((r1 - r0, c1 - c0), bool)
    for d in (a, b):
        mask[d.bbox[0] - r0:d.bbox[2] - r0, d.bbox[1] - c0:d.bbox[3] - c0] |= d.mask
    com = tuple((np.asarray(a.com_rc) * a.area_px + np.asarray(b.com_rc) * b.area_px) / (a.area_px + b.area_px))
    return FakeDetection(label=1, points_rc=None, status=status, com_rc=com, area_px=int(mask.sum()),
                         bbox=(r0, c0, r1, c1), mask=mask, skeleton_length_px=a.skeleton_length_px)


def test_crossing_filaments_merge_and_keep_their_ids():
    # A long horizontal rod and a short vertical one that crosses it in frames
    # 2-6 (5 frames: longer than max_gap_frames = 3), then they separate.
    a = lambda: rod((50, 50), 60)
    b_far, b_cross = rod((80, 50), 20, angle_deg=90), rod((50, 50), 20, angle_deg=90)
    frames = [[a(), b_far], [a(), rod((70, 50), 20, angle_deg=90)]]
    frames += [[union(a(), b_cross)] for _ in range(5)]
    frames += [[a(), rod((35, 50), 20, angle_deg=90)], [a(), rod((25, 50), 20, angle_deg=90)]]
    tracker, obs = run_tracker(frames, TrackParams(max_gap_frames=3))
    assert len(tracker.tracks) == 2
    by = {(o.frame, o.track_id): o for o in obs}
    long_id = obs[0].track_id
    short_id = obs[1].track_id
    for frame in range(2, 7):
        # The merged object goes to one of the two tracks with the stage's
        # status, the other filament is "merged"; neither row has a centre of
        # mass (the object's is not either filament's own).
        statuses = sorted([by[(frame, long_id)].status, by[(frame, short_id)].status])
        assert statuses == ["ambiguous", "merged"]
        assert np.isnan(by[(frame, long_id)].com_rc).all() and np.isnan(by[(frame, short_id)].com_rc).all()
    # After the crossing each filament is found again under its own id.
    assert by[(7, long_id)].com_rc == (50.0, 50.0) and by[(8, long_id)].status == "ok"
    assert by[(7, short_id)].com_rc == (35.0, 50.0) and by[(8, short_id)].com_rc == (25.0, 50.0)


def test_closed_tracks_release_their_masks():
    params = TrackParams(max_gap_frames=2)
    frames = [[rod((50, 50), 40)], [], [], [], [rod((10, 10), 20)]]
    tracker, _ = run_tracker(frames, params)
    first = tracker.tracks[0]
    assert first.last_mask is None  # closed after 3 missing frames
    assert tracker.tracks[1].last_mask is not None


def test_priors_follow_the_track_and_prior_index_links():
    tracker = Tracker(TrackParams())
    tracker.update(0, [rod((50, 50), 40)])
    tracker.update(1, [rod((50, 53), 40)])
    # Frame 2 unresolved (self_contact, no points), then the prior must have
    # moved with the centre of mass to where frame 3 is expected.
    tracker.update(2, [rod((50, 56), 40, status="self_contact", keep_points=False)])
    priors = tracker.priors(3)
    assert len(priors) == 1
    prior_com = shape.center_of_mass(priors[0].points_rc)
    # Velocity is a smoothed 3 px/frame: expected col between 56 and 59.
    assert 56 <= prior_com[1] <= 59.5 and prior_com[0] == pytest.approx(50)
    assert priors[0].length_px == pytest.approx(shape.contour_length(rod((50, 50), 40).points_rc))
    # A far detection (40 px away, no overlap) is linked when it used the prior.
    obs = tracker.update(3, [rod((50, 100), 40, prior_index=0)])
    assert obs[0].track_id == 0


def test_crossing_partners_of_one_object_keep_their_own_tracks():
    # The centreline stage reports each filament of an X as its own
    # detection of the same object (same label, mask and box), each with its
    # own centreline, centre and prior. Both stay ok under their own ids
    # through the crossing: neither is "merged" into the other.
    a = lambda: rod((50, 50), 60)
    frames = [[a(), rod((80, 50), 20, angle_deg=90)], [a(), rod((70, 50), 20, angle_deg=90)]]
    for k in range(5):
        b = rod((62 - 5 * k, 50), 20, angle_deg=90)
        both = union(a(), b, status="ok")
        pa, pb = a(), b
        for det, prior in ((pa, 0), (pb, 1)):
            det.mask, det.bbox, det.area_px, det.prior_index = both.mask, both.bbox, both.area_px, prior
        frames.append([pa, pb])
    frames += [[a(), rod((30, 50), 20, angle_deg=90)]]
    tracker, obs = run_tracker(frames, TrackParams(max_gap_frames=3))
    assert len(tracker.tracks) == 2
    long_id, short_id = obs[0].track_id, obs[1].track_id
    by = {(o.frame, o.track_id): o for o in obs}
    expected_short = {frame: (62.0 - 5 * (frame - 2), 50.0) for frame in range(2, 7)} | {7: (30.0, 50.0)}
    for frame, com in expected_short.items():
        assert by[(frame, long_id)].status == "ok" and by[(frame, short_id)].status == "ok"
        assert by[(frame, long_id)].com_rc == (50.0, 50.0) and by[(frame, short_id)].com_rc == com


def test_refused_lengths_do_not_widen_the_tolerance():
    # Five good frames of a 40 px rod (scatter about 0.7 %), then five traces
    # 7.5-9.5 % long (a wrong path: all refused), then one 10 % long. The
    # refused lengths enter the history (its median may follow a majority),
    # but not the scatter: counted there, they made 4 sigma exceed the 10 %
    # cap, and the last wrong trace passed (an end curl in
    # bench_topology.py, seed 5, frames 10-11: 7-9 % long and ok).
    lengths = [40.0, 40.4, 39.6, 40.2, 39.8, 43.0, 43.8, 43.0, 43.8, 43.4, 44.0]
    _, obs = run_tracker([[rod((50, 50), L)] for L in lengths])
    assert [o.status for o in obs] == ["ok"] * 5 + ["length_mismatch"] * 6
