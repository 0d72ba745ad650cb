"""Junctions, crossings and contacts (issue 13): the bend bound from lp, T feet, X partners, loops.

Rendered movies of known truth from ``benchmarks/bench_topology.py``
(0.103 um/px, PSF sigma 1.3 px, peak SNR about 10), scored by its
``run_class``: ``right`` is the share of true filament-frames with an ``ok``
row that is not a silent error (``|dL|/L > 5 %`` or energy score > 1),
``one_id`` the worse filament's share of frames ``ok`` under its most
frequent track id. Each test names the (frames, seed) where the rule it
covers was seen to matter, and fails without that rule.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_topology  # noqa: E402
from actintrack.centerline import CenterlineParams  # noqa: E402
from actintrack.centerline.paths import junction_bend_bound, junction_span_px  # noqa: E402
from actintrack.render import image_center_um  # noqa: E402


def _run(name: str, n_frames: int, seed: int, workdir: Path, **overrides) -> dict:
    """One benchmark class at ``--frames n_frames --seed seed`` (overrides go to process_movie)."""
    params = bench_topology.render_params(seed=11 + seed)
    rng = np.random.default_rng(20240613 + seed)
    frames_um = bench_topology.classes(n_frames, image_center_um(params), rng)[name]
    return bench_topology.run_class(name, frames_um, params, workdir, overrides=overrides)


def test_bend_bound_is_the_thermal_range_of_a_worm_like_chain():
    # 2D worm-like chain: var(theta(s) - theta(0)) = s / lp. With the branch
    # directions' own error (0.1 rad for the difference of two 10 px chords
    # whose ends are off by half a pixel) in quadrature, the bound is 2.5
    # of those sigmas. Actin (lp 17 um) at 0.103 um/px over a point
    # junction's span (16 px): 2.5 sqrt(16 / 165 + 0.01) = 0.818 rad (47 deg).
    lp_px = 17.0 / 0.103
    actin = CenterlineParams(lp_px=lp_px)
    span = junction_span_px(0.0)
    assert span == pytest.approx(16.0)
    assert junction_bend_bound(actin, span) == pytest.approx(2.5 * math.sqrt(span / lp_px + 0.01), rel=1e-12)
    assert math.degrees(junction_bend_bound(actin, span)) == pytest.approx(46.9, abs=0.1)
    # a wider merged junction spans more filament, so it may bend more, as sqrt(span)
    assert junction_bend_bound(actin, junction_span_px(4.0)) > junction_bend_bound(actin, span)
    # a microtubule (lp 5 mm) is nearly straight through a junction: about
    # the direction error alone is left, 2.5 sqrt(16 / 48544 + 0.01) = 14.6 deg
    stiff = CenterlineParams(lp_px=5000.0 / 0.103)
    assert math.degrees(junction_bend_bound(stiff, span)) == pytest.approx(14.6, abs=0.1)
    # a bend the previous frame predicts: two independent thermal deflections
    assert junction_bend_bound(actin, span, predicted=True) == pytest.approx(
        2.5 * math.sqrt(2 * span / lp_px + 0.01), rel=1e-12)
    # without a persistence length the geometric limit stays
    assert junction_bend_bound(CenterlineParams(), span) == pytest.approx(math.radians(50.0))


def test_process_hands_the_centreline_stage_lp_in_pixels(tmp_path, monkeypatch):
    # --lp-um and the pixel size make the junction bound physics: lp_px = lp_um / pixel size.
    import actintrack.process as process
    from actintrack.flow import Physics

    seen = []
    original = process.detect_filaments

    def spy(frame, segment_params, centerline_params, **kwargs):
        seen.append(centerline_params.lp_px)
        return original(frame, segment_params, centerline_params, **kwargs)

    monkeypatch.setattr(process, "detect_filaments", spy)
    params = bench_topology.render_params()
    frames_um = bench_topology.classes(2, image_center_um(params), np.random.default_rng(1))["X 90deg"]
    path = tmp_path / "x.tif"
    bench_topology.render_movie(frames_um, params, path, frame_interval_s=0.1)
    process.process_movie(path, out=tmp_path / "out", quiet=True, overlay=False, physics=Physics(lp_um=9.0))
    assert seen and all(v == pytest.approx(9.0 / bench_topology.PIXEL_SIZE_UM) for v in seen)


def test_a_t_foot_is_traced_as_its_own_filament_ending_at_the_contact(tmp_path):
    # A 5 um filament whose end touches the side of an 8 um one: before, the
    # foot (a skeleton branch stopping at the junction) got no trace and the
    # class was 50 % ok. Now both filaments are ok in at least 90 % of the
    # frames (the target), the foot's end cut on the other's
    # centreline (its end fit would read the other's light as its own and
    # run on across it: about 2 px, 4 % long), lengths right to 2 % in median.
    r = _run("T contact", 8, 0, tmp_path)
    assert r["right"] >= 0.9 and r["n_silent"] == 0, r
    assert r["dL_med"] < 0.02, r


def test_the_longest_known_filament_of_an_object_is_traced_first(tmp_path):
    # T contact, 16 frames, seed 2: when the object's best-matching prior
    # was the foot's (both lie wholly on the object; the tie went to either),
    # its trail stopped at the junction (ambiguous) and the foot was lost in
    # every other frame: one id for 44-50 % of its frames. The longer
    # filament first, its foot is traced against it in every frame.
    r = _run("T contact", 16, 2, tmp_path)
    assert r["one_id"] >= 0.9 and r["right"] >= 0.9 and r["n_silent"] == 0, r


def test_a_crossing_whose_overhang_was_pruned_is_not_cut_at_the_other(tmp_path):
    # X 90 deg, 8 frames, seed 0, frame 1: the sliding filament's end
    # reaches 0.5 um beyond the other, a stub the skeleton prunes, so its
    # strand stops at the junction like a T foot. Cut on the other's
    # centreline it came out ok 8 % short; its end fit runs on to its true
    # end well beyond the other's half height, and that end is kept.
    r = _run("X 90deg", 8, 0, tmp_path)
    assert r["n_silent"] == 0 and r["right"] >= 0.9, r


def test_a_shallow_crossing_s_overlap_is_one_node_of_two_filaments(tmp_path):
    # X 30 deg, 8 frames, seed 0: in frames 3-4 the two filaments stay
    # within the blur over 16 px, one skeleton edge between two junctions
    # of three branches each, each paired with margins of 7-17 deg
    # (ambiguous): 44 % of the filament-frames ok. As one node of four
    # branches they pair straight through it with a margin of about 85 deg,
    # and both filaments are traced: 62 %, no silent error.
    r = _run("X 30deg", 8, 0, tmp_path)
    assert r["right"] >= 0.6 and r["n_silent"] == 0, r


def test_trails_are_compared_with_the_prior_by_their_smoothed_length(tmp_path):
    # X 30 deg, 20 frames, seed 3: a pixel chain is up to 8 % longer than
    # the line it digitises, so the right trail through the crossing (a
    # diagonal rod) read 8-12 % long against its prior and lost to a wrong
    # one, or its frame was refused: 55 % of filament-frames right. Compared
    # by the smoothed chain's length: 72 %, no silent error.
    r = _run("X 30deg", 20, 3, tmp_path)
    assert r["right"] >= 0.65 and r["n_silent"] == 0, r


def test_a_sharp_v_is_two_filaments_each_ending_at_the_vertex(tmp_path):
    # Two 6 um filaments whose ends meet at 20-40 deg (8 frames, seed 0):
    # refused in every frame before (neither arm traced). Frames 0-3 are a
    # "Y" skeleton (the merged ends a stem), frames 4-7 one path round a
    # corner (the stem pruned); both are two filaments now, each ending at
    # the vertex: ok and right in at least 90 % of the filament-frames,
    # lengths right to 2 % in median, each under one track id.
    r = _run("< contact", 8, 0, tmp_path)
    assert r["right"] >= 0.9 and r["n_silent"] == 0 and r["dL_med"] < 0.02 and r["one_id"] >= 0.9, r


def test_a_wide_v_refused_for_its_unexplained_stem_is_split_too(tmp_path):
    # "<", 16 frames, seed 0, frames 10-15 (openings 33-40 deg): the trace
    # rounds the corner gently enough to pass the bend checks and was
    # refused as self_contact for the stem's ridge it leaves unexplained
    # (19-23 px): 69 % of filament-frames. The light beyond its turn is the
    # merged ends (as in a sharper "<"), so it is split there as well: 100 %.
    r = _run("< contact", 16, 0, tmp_path)
    assert r["right"] >= 0.9 and r["n_silent"] == 0, r


def test_a_stem_of_one_filament_is_no_v(tmp_path):
    # X 30 deg, 12 frames, seed 1, frames 4 and 6: the partner's end lies in
    # the band along the other filament, whose short end beyond the junction
    # looks like a "<"'s stem; taken for one, the partner came out 6-10 %
    # long. Its outer half carries one line's light (1.16-1.23 of the arms',
    # a "<"'s 1.54-1.80), so it is no "<".
    r = _run("X 30deg", 12, 1, tmp_path)
    assert r["n_silent"] == 0, r


def test_an_end_curling_onto_its_body_is_not_split_into_two(tmp_path):
    # End curl, 8 frames, seed 0, frames 0-1: the curl's sharp turn read as
    # a corner, and split there the filament came out as two, the longer
    # ok 25-31 % short. An arm of a "<" bends no more than its persistence
    # length allows (the lp bound over its length), and is long enough to
    # tell (its body at least a junction's span); a curl keeps turning.
    # Each guard alone is seen to fail in test_split_at_corner_takes_straight_arms_only.
    r = _run("end curl", 8, 0, tmp_path)
    assert r["n_bad_length"] == 0, r


def test_feet_are_left_alone_when_switched_off(tmp_path):
    # the switch restores the old behaviour: the foot is not traced
    r = _run("T contact", 6, 0, tmp_path, trace_contact_feet=False)
    assert r["right"] <= 0.6, r


def test_an_alpha_loop_is_paired_within_actin_s_thermal_bend_range(tmp_path):
    # Alpha loop, 8 frames, seed 0, frame 0 (no prior): two branches of its
    # crossing that deflect by 47-50 deg from each other were paired under
    # the geometric 50 deg limit, and the trail ended at the junction
    # (ambiguous; the track then started a frame late). Actin's thermal
    # range over the junction's span (lp 17 um: 47 deg) leaves them
    # unpaired and the loop is traced through its crossing. A narrow
    # margin (3 deg), stated as such: the test pins the lp bound, not a
    # robust gain.
    r = _run("alpha loop", 8, 0, tmp_path)
    assert r["right"] == 1.0 and r["n_silent"] == 0, r


def _v_path(arm_a: np.ndarray, arm_b: np.ndarray) -> np.ndarray:
    """A pixel-spaced path from the tip of arm_a to its vertex (origin) and out along arm_b."""
    return np.vstack([arm_a[::-1], arm_b[1:]])


def test_split_at_corner_takes_straight_arms_only():
    from actintrack.centerline.detect import _split_at_corner

    params = CenterlineParams(lp_px=17.0 / 0.103)
    t = np.arange(0.0, 50.0, 1.0)[:, None]
    arm = lambda angle: t * np.array([math.cos(angle), math.sin(angle)])  # noqa: E731
    # a "<" of 30 deg: two straight 50 px arms from the vertex -> split there
    split = _split_at_corner(_v_path(arm(0.0), arm(math.radians(30.0))), params)
    assert split is not None and np.allclose(split[2], [0.0, 0.0], atol=1.5)
    # the same corner whose second arm curls (radius 6 px beyond 10 px of
    # straight): a curl keeps turning, far beyond the thermal bound for its
    # length -> no split (without the bound on its turning it would be)
    s = np.arange(0.0, 10.0, 1.0)
    curl_start = np.stack([s * math.cos(math.radians(30.0)), s * math.sin(math.radians(30.0))], axis=1)
    phi = np.arange(1.0, 40.0, 1.0) / 6.0
    centre = curl_start[-1] + 6.0 * np.array([-math.sin(math.radians(30.0)), math.cos(math.radians(30.0))])
    start_angle = math.radians(30.0) - math.pi / 2
    curl = centre + 6.0 * np.stack([np.cos(start_angle + phi), np.sin(start_angle + phi)], axis=1)
    assert _split_at_corner(_v_path(arm(0.0), np.vstack([curl_start, curl])), params) is None
    # an arm too short to tell straight from curling (body under 16 px) -> no split
    assert _split_at_corner(_v_path(arm(0.0), arm(math.radians(30.0))[:22]), params) is None


def test_params_round_trip_with_the_new_fields():
    p = CenterlineParams(lp_px=12.5, junction_bend_sigmas=3.0, trace_contact_feet=False)
    assert dataclasses.replace(p).to_dict()["lp_px"] == 12.5


def _x30_frames(tmp_path: Path, n_frames: int = 16, seed: int = 0, name: str = "X 30deg"):
    """A benchmark class's movie (``--frames n_frames --seed seed``): frames and true centrelines (um)."""
    import tifffile

    params = bench_topology.render_params(seed=11 + seed)
    frames_um = bench_topology.classes(n_frames, image_center_um(params),
                                       np.random.default_rng(20240613 + seed))[name]
    path = tmp_path / "movie.tif"
    bench_topology.render_movie(frames_um, params, path, frame_interval_s=0.1)
    return tifffile.imread(path), frames_um


def test_branch_directions_are_read_beyond_a_shallow_crossing_s_merged_band(tmp_path):
    # X 30 deg, 16 frames, seed 0, frames 4, 11 and 12: the sliding
    # filament's end lies in the band the mask merges with the other, so the
    # skeleton is a "Y". Read within the band (3-13 px from the junction),
    # both branches are bent towards each other: the straight filament's
    # passage deflected by 13-22 deg and the wrong pairing by 20-28 deg,
    # margins of 2-12 deg (ambiguous, no trace in a frame without a prior).
    # Read where the branches have left the band, the margin is the angle
    # (24-32 deg) and both filaments are traced, right.
    from actintrack.centerline import detect_filaments
    from actintrack.shape import contour_length

    movie, truth = _x30_frames(tmp_path)
    for k in (4, 11, 12):
        dets = detect_filaments(movie[k])
        assert [d.status for d in dets] == ["ok", "ok"], (k, [d.diagnostics for d in dets])
        assert dets[0].diagnostics["junction_margins_deg"][0] >= CenterlineParams().min_pairing_margin_deg
        lengths = sorted(contour_length(d.points_rc) * bench_topology.PIXEL_SIZE_UM for d in dets)
        assert lengths == pytest.approx([6.0, 9.0], rel=0.03), (k, lengths)


def test_a_foot_in_a_shallow_crossing_s_band_ends_where_its_own_light_ends(tmp_path):
    # X 30 deg, 16 frames, seed 0, frames 2 and 13: the 6 um filament ends
    # 0.33 um short of the 9 um one's line, inside the band the mask merges
    # (a foot of the skeleton's "Y"). Its end fit read the other's light as
    # its own and ran on to the other's line: ok 6.63-6.64 um (11 % long)
    # in a frame without a prior. Traced on what the other's light model
    # leaves, it ends at its own end.
    from actintrack.centerline import detect_filaments
    from actintrack.shape import contour_length

    movie, _ = _x30_frames(tmp_path)
    for k in (2, 13):
        dets = detect_filaments(movie[k])
        assert [d.status for d in dets] == ["ok", "ok"], k
        foot = dets[1]
        assert contour_length(foot.points_rc) * bench_topology.PIXEL_SIZE_UM == pytest.approx(6.0, rel=0.03), k
        assert foot.diagnostics.get("explained_away"), foot.diagnostics


def test_a_shallow_crossing_keeps_both_filaments_through_it(tmp_path):
    # X 30 deg, 16 frames, seed 0 (the targets): each filament ok
    # and right in at least 90 % of the frames under one track id, no
    # silent error (before: 66 %, one id 44 %). Frames 5 and 10 need the
    # prior too: the sliding filament overhangs the other by 1.3 um, a stub
    # the skeleton prunes, whose light refused the other filament's trace
    # (an unexplained ridge) until the foot, known from earlier frames and
    # traced on what the other's light model leaves, explains it; in frame 5
    # the "Y"'s margin (17 deg) is short of the 20 deg a foot needs, and the
    # priors of both filaments say the trail passes the junction and the
    # foot is a filament of its own.
    r = _run("X 30deg", 16, 0, tmp_path)
    assert r["right"] >= 0.9 and r["one_id"] >= 0.9 and r["n_silent"] == 0, r
    scored, _ = bench_topology.compare(*_process(r["movie"], tmp_path), r["truth"])
    for k in (5, 10):
        right = scored[(scored["frame"] == k) & ~scored["silent"]]
        assert sorted(right["true_filament"]) == [0, 1], (k, scored[scored["frame"] == k])


def _process(movie: Path, tmp_path: Path):
    from actintrack.process import process_movie

    result = process_movie(movie, out=tmp_path / "again", quiet=True, overlay=False)
    return result.frames, result.centerlines


def test_an_alpha_loop_s_crossing_keeps_its_near_chords(tmp_path):
    # Alpha loop, 8 frames, seed 1, frame 0 (no prior): the crossing is a
    # node of four branches. Read beyond the band as at a "Y", the loop's
    # branches gave its curvature 8-18 px out, not its direction, and the
    # pairing went round the loop the wrong way (refused for a corner);
    # the near chords pair it right: ok, 14.0 um.
    from actintrack.centerline import detect_filaments
    from actintrack.shape import contour_length

    movie, _ = _x30_frames(tmp_path, 8, 1, "alpha loop")
    dets = detect_filaments(movie[0])
    assert [d.status for d in dets] == ["ok"], dets[0].diagnostics
    assert contour_length(dets[0].points_rc) * bench_topology.PIXEL_SIZE_UM == pytest.approx(14.0, rel=0.02)


def test_a_v_s_foot_traced_on_the_other_s_model_reaches_the_vertex(tmp_path):
    # "<" contact, 8 frames, seed 1, frame 2: the second arm is a foot
    # ending at the vertex where the first arm ends too. With a light model
    # of the first arm that stays at full height to its end point (a
    # Gaussian of the distance to the centreline), the foot's end light was
    # taken off with it and the foot came out 10 % short (length_mismatch);
    # blurred as a line's end (half height at the end point) it is right.
    r = _run("< contact", 8, 1, tmp_path)
    assert r["right"] == 1.0 and r["n_silent"] == 0, r


def test_the_filament_a_foot_ends_on_is_traced_again_without_the_foot_s_light(tmp_path):
    # X 30 deg, 8 frames, seed 1, frame 2 (and 12 frames, seed 1, frame 8):
    # the sliding filament overhangs the other by 0.7-0.9 um inside the
    # merged band; that light pulled the straight filament's profiles into
    # a kink, ok with E 1.2-1.4 for a rod (a silent error, there before the
    # foot was traced). Traced again on what the foot's light model leaves,
    # it is straight.
    r = _run("X 30deg", 8, 1, tmp_path)
    assert r["n_silent"] == 0 and r["right"] >= 0.9, r
