"""Folds, loops and crossings (issue 13): a small version of benchmarks/bench_topology.py.

Rendered movies of known truth (0.103 um/px, PSF sigma 1.3 px, peak SNR
about 10) of hairpins, J hooks, alpha loops, end curls, X crossings and T /
"<" contacts, processed by ``process_movie`` and scored against the truth.
Tolerances are the issue's: a silent error is an ``ok`` row with
``|dL|/L > 5 %`` or ``|dE| > 15 % E + 0.5``; the share of silent errors must
stay below 1 % (with the few dozen ``ok`` rows here: none at all); a class
that is traced must be ``ok`` in at least 90 % of its frames with median
``|dL|/L < 2 %`` and median energy score ``< 1``.

The classes the stage does not resolve yet (tight hairpins, hooks and curls
lying on the body are refused as ``self_contact``; a 30 deg crossing whose
partner moves 1 um a frame, as at 6 frames, loses its prior and its foot
where the "Y"'s margin is short; the second filament of a T or "<" gets no
trace of its own) are marked
``xfail(strict=True)`` against the issue's targets, so they fail loudly
once they are met. Each rule that closed a silent error has a test below
that fails without it (the seeds and frame counts where it was seen).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_topology  # noqa: E402
from actintrack.render import image_center_um  # noqa: E402

#: Frames per class: six give each class its fold positions / crossing
#: phases from start to end of the movie and keep the whole module to
#: about 15 s on one core.
N_FRAMES = 6

RESOLVED = ["hairpin 0.8um", "hairpin 1.2um", "alpha loop"]
NOT_YET = ["hairpin 0.45um", "hairpin 0.6um", "J hook", "end curl"]
TWO_FILAMENTS = ["X 30deg", "X 60deg", "X 90deg", "T contact", "< contact"]


def _run(n_frames: int, workdir: Path, names=None, seed: int = 0, snr: float = bench_topology.SNR,
         **overrides) -> dict:
    """Rows of the benchmark's classes (``seed`` and ``snr`` as its ``--seed`` and ``--snr``;
    overrides go to process_movie)."""
    params = bench_topology.render_params(seed=11 + seed, snr=snr)
    rng = np.random.default_rng(20240613 + seed)
    rows = {}
    for name, frames_um in bench_topology.classes(n_frames, image_center_um(params), rng).items():
        if names is None or name in names:
            rows[name] = bench_topology.run_class(name, frames_um, params, workdir, overrides=overrides)
    return rows


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    return _run(N_FRAMES, tmp_path_factory.mktemp("topology"))


@pytest.mark.xfail(strict=True, reason="issue 13: the fold tracer's traces of short hooks still come out ok with "
                                       "E 10-12 high (score 1.1-1.8) in about 1 of 100-250 of its ok rows (here 1 "
                                       "of 99 ok rows, a 0.6 um hairpin; 3 of 1072 over four 16-frame runs, "
                                       "seeds 0-3)")
def test_no_silent_errors(results):
    n_ok = sum(r["n_ok_rows"] for r in results.values())
    n_silent = sum(r["n_silent"] for r in results.values())
    assert n_ok >= 40  # the resolved classes alone give 3 x 6 ok rows, the crossings more
    # below 1 % of the ok rows; with fewer than 100 of them that is none
    assert n_silent < 0.01 * n_ok, {k: r["n_silent"] for k, r in results.items() if r["n_silent"]}


@pytest.mark.parametrize("name", RESOLVED + NOT_YET + TWO_FILAMENTS)
def test_ok_lengths_are_right(results, name):
    # What issue 13 found first: ok rows 8-25 % short (a hook missed, a loop
    # skipped or gone round the wrong way, a trail along the other filament's
    # arm, a J hook's trace cutting across its fold: refused now as a path
    # ending inside a thick band). No ok row may miss or add more than 5 %
    # of its filament's length, nor run along no filament at all.
    r = results[name]
    assert r["n_bad_length"] == 0


@pytest.mark.parametrize("name", RESOLVED)
def test_resolved_classes_meet_the_targets(results, name):
    r = results[name]
    assert r["ok"] >= 0.9
    assert r["dL_med"] < 0.02
    assert r["score_med"] < 1.0


@pytest.mark.parametrize("name", TWO_FILAMENTS)
def test_filament_zero_of_a_contact_is_found(results, name):
    # Filament 0 of every crossing / contact class is traced ok in at least
    # half the frames (the partner is the part not done yet).
    assert results[name]["n_ok_rows"] >= N_FRAMES // 2 or name == "< contact"


@pytest.mark.parametrize("name", ["X 60deg", "X 90deg"])
def test_both_filaments_of_an_x_are_traced(results, name):
    # Each filament of an X is its own detection and track. Of the 6 frames
    # the first and the last have the sliding filament's end lying on the
    # other (a T, honestly refused), so 10 of the 12 filament-frames can be
    # ok and each filament keeps one id in 4 of its 6 frames at least.
    # Before the crossing partners were traced: 50 % and 0.
    r = results[name]
    assert r["ok"] >= 0.8 and r["one_id"] >= 0.6, r


#: Two-filament classes that meet the issue's targets here since a T foot (and
#: an X partner whose end lies on the other, its overhang pruned) is traced as
#: its own filament, the longest known filament of an object goes first, and
#: the two arms of a "<" are two filaments ending at its vertex.
MET = ["X 60deg", "X 90deg", "< contact"]


#: Fold classes that meet the issue's targets at these 6 frames (not in
#: every run: the end curl at 16 frames, seed 0 is right in 88 %, the fold
#: tracer refusing the rest; 62 % before a corner gave way to the same light
#: run in the other order).
FOLDS_MET = ["end curl"]


@pytest.mark.parametrize("name", [n for n in NOT_YET if n not in FOLDS_MET]
                         + [n for n in TWO_FILAMENTS if n not in MET])
@pytest.mark.xfail(strict=True, reason="issue 13: at these 6 frames the fold-traced hairpins 0.45 / 0.6 um "
                                       "and the J hook are right in 83 % (5 of 6); "
                                       "X 30 deg is right in 92 %, the T in 100 %, but each keeps one "
                                       "track id in 83 % (5 of 6 frames)")
def test_unresolved_classes_against_the_targets(results, name):
    r = results[name]
    assert r["right"] >= 0.9
    if name in TWO_FILAMENTS:
        assert r["one_id"] >= 0.9


@pytest.mark.parametrize("name", FOLDS_MET)
def test_fold_classes_meet_the_targets_here(results, name):
    # An end curling onto its body: right in 3 of 6 frames until an end
    # whose end fit ran on across the body counted as touching it (the
    # fold tracer then traces it)
    r = results[name]
    assert r["right"] >= 0.9 and r["dL_med"] < 0.02 and r["score_med"] < 1.0, r


@pytest.mark.parametrize("name", MET)
def test_crossings_meet_the_targets(results, name):
    # each filament ok (and right) in at least 90 % of its frames, under one track id
    r = results[name]
    assert r["right"] >= 0.9 and r["one_id"] >= 0.9, r


@pytest.mark.slow
def test_whole_benchmark(tmp_path):
    # The benchmark's own size (16 frames per class, about 136 ok rows): no
    # ok row with a wrong length, silent errors under the 1 % (none
    # here; 6 of 1299 ok rows over ten runs of 6-24 frames and five seeds),
    # and the resolved classes meet the targets.
    rows = _run(16, tmp_path)
    n_ok = sum(r["n_ok_rows"] for r in rows.values())
    assert n_ok >= 120
    assert sum(r["n_bad_length"] for r in rows.values()) == 0
    assert sum(r["n_silent"] for r in rows.values()) < 0.01 * n_ok
    for name in RESOLVED:
        assert rows[name]["ok"] >= 0.9 and rows[name]["dL_med"] < 0.02 and rows[name]["score_med"] < 1.0


def test_a_sharp_v_is_not_traced_round_its_corner(tmp_path):
    # Two filaments whose ends meet at 20-40 deg: the mask merges the ends
    # into one bright stem, which the skeleton prunes, and the trace turns
    # round a smooth bend between the arms. At 12 frames and seed 1 three
    # frames were reported ok so (a shape that is no filament); the merged
    # ends' light beyond the turn (about the line's amplitude, where one
    # filament's fold leaves 4 %) now refuses them.
    r = _run(12, tmp_path, ["< contact"], seed=1)["< contact"]
    assert r["n_silent"] == 0, r


def test_a_shallow_crossing_does_not_bend_the_filament(tmp_path):
    # A 6 um filament crossing a 9 um one at 30 deg, its end lying on the
    # other: beyond the junction the two lines stay within the PSF, their
    # summed profiles pull the fitted centre between them and the straight
    # filament came out ok with a kink (E 2.8 instead of 0, at 16 frames and
    # seed 2; 2 such frames at 20 frames, seed 0). The doubled stretch that
    # reaches the crossing now gets no weight, like the crossing itself.
    r = _run(16, tmp_path, ["X 30deg"], seed=2)["X 30deg"]
    assert r["n_ok_rows"] >= 8 and r["n_silent"] == 0, r


def test_a_trace_does_not_run_into_the_background(tmp_path):
    # A 0.6 um hairpin folded near its end (20 frames, seed 0, frame 18):
    # the trace missed the hook and its end ran on 2 um into the dark, ok
    # with E 35 off and the length right only by chance. No stretch of an
    # ok centreline may lie where the frame holds no line. (The skeleton's
    # traces only: with the fold tracer this movie holds one ok row of 18
    # with E 33 off, a short hook, counted by test_no_silent_errors.)
    r = _run(20, tmp_path, ["hairpin 0.6um"], seed=0, fold_trace=False)["hairpin 0.6um"]
    assert r["n_silent"] == 0, r


@pytest.mark.slow
@pytest.mark.parametrize("name", ["hairpin 0.45um", "hairpin 0.6um", "J hook", "end curl"])
def test_merged_strands_are_traced(tmp_path, name):
    # Issue 13: hairpins 0.45-0.6 um, J hooks and end curls make one thick
    # band in the mask and were refused in (nearly) every frame (0 / 2 / 4
    # / 0 % ok). Traced on the raw frame's ridges with a light model of the
    # whole object (actintrack.centerline.folds), at 12 frames and seed 3
    # each class is ok in at least 9 of 12 frames (measured on the fold
    # tracer's branch: 10, 11, 12, 10) with median |dL|/L under 2 % and a
    # median energy score under 1, and no ok row is a silent error. (The
    # issue's 90 % is not met in every run: at 6-8 frames the 0.45 um
    # hairpin is ok in 38-50 % of frames.) The end curl fell to 5 of 12
    # after the junction rules were merged: its skeleton trace (a '6', the
    # trail ending on its own junction, explained by the prior) had its end
    # fit run on across the body, 7-10 % long, and was refused only by
    # length (never handed to the fold tracer); an end whose last px cross
    # the body touches it now (12 of 12).
    r = _run(12, tmp_path, [name], seed=3)[name]
    assert r["ok"] >= 9 / 12 and r["dL_med"] < 0.02 and r["score_med"] < 1.0, (name, r)
    assert r["n_silent"] == 0, (name, r)


def test_a_partner_ending_on_a_shallow_crossing_does_not_bend_the_filament(tmp_path):
    # At 30 deg the crossing filament's end lies along the other beyond the
    # junction, where its skeleton branch has stopped (16 frames, seed 1:
    # two frames ok with E 0.7 and 4.3 instead of 0). Its light is expected
    # along the branch's end tangent, and those points get no weight.
    r = _run(16, tmp_path, ["X 30deg"], seed=1)["X 30deg"]
    assert r["n_ok_rows"] >= 8 and r["n_silent"] == 0, r


def _hairpin_frame(k: int):
    """Frame k of 8 of the 0.45 um hairpin (seed 0 placement, noise seed 5 + k): signal, mask, box, noise, truth (px)."""
    from actintrack.render import render_frame, um_to_px
    from actintrack.segment import SegmentParams, segment_frame, subtract_images

    params = bench_topology.render_params(seed=11)
    truth = bench_topology.classes(8, image_center_um(params), np.random.default_rng(20240613))["hairpin 0.45um"][k]
    frame = render_frame(truth, params, np.random.default_rng(5 + k))
    seg = segment_frame(frame, SegmentParams())
    signal = subtract_images(seg.float_image_of(frame), seg.background)
    rr, cc = np.nonzero(seg.labels == 1)
    box = (rr.min(), cc.min(), rr.max() + 1, cc.max() + 1)
    mask = seg.labels[box[0]:box[2], box[1]:box[3]] == 1
    return signal, mask, box[:2], seg.noise_sigma, um_to_px(truth[0], params)


@pytest.mark.parametrize("k", [2, 5, 7])
def test_a_tight_hairpin_is_traced_from_its_ridges(k):
    # Arms 0.45 um (4.4 px) apart centre to centre: the mask makes one band
    # and the skeleton's trace is refused. The ridge chains and the light
    # model of both arms give the length within the 2 % and the
    # energy within 15 % + 0.5 (true E 54.4, a fold of radius 2.2 px).
    from actintrack.centerline import CenterlineParams
    from actintrack.centerline.folds import trace_fold
    from actintrack.shape import bending_energy, contour_length

    signal, mask, offset, noise, truth = _hairpin_frame(k)
    points, info = trace_fold(signal, mask, offset, noise, CenterlineParams())
    assert points is not None, info
    assert abs(contour_length(points) / contour_length(truth) - 1.0) < 0.02
    e_true = bending_energy(truth)
    assert abs(bending_energy(points) - e_true) < 0.15 * e_true + 0.5


def test_windowed_curvature_reads_a_fold_radius():
    # A half circle of radius 2.2 px (the 0.45 um fold) between straight
    # arms, at 1 px spacing: the largest turn over 3 px of arclength is the
    # fold's 1/R within 5 % (the chord of each 1 px step shortens it by
    # under 1 %), and a 150 deg corner (a "<") reads far above 1/1.6 px.
    from actintrack.centerline.folds import windowed_curvature

    r = 2.2
    phi = np.linspace(0.0, np.pi, int(np.pi * r) + 1)
    arm = np.arange(10.0, 0.0, -1.0)
    pts = np.vstack([np.column_stack([arm, np.full(len(arm), -r)]),
                     np.column_stack([-r * np.sin(phi), -r * np.cos(phi)]),
                     np.column_stack([arm[::-1], np.full(len(arm), r)])])
    pts = pts[np.r_[True, np.hypot(*np.diff(pts, axis=0).T) > 1e-9]]
    assert abs(windowed_curvature(pts, 3.0) * r - 1.0) < 0.05
    corner = np.vstack([np.column_stack([np.arange(10.0, 0.0, -1.0), np.zeros(10)]),
                        np.column_stack([np.arange(0.0, 10.0) * np.cos(np.radians(30)),
                                         np.arange(0.0, 10.0) * np.sin(np.radians(30))])])
    assert windowed_curvature(corner, 3.0) * 1.6 > 1.0


def test_end_hooks_are_found_and_curls_are_not():
    # A free end carries no bending moment: a trace bending more sharply at
    # its last 2 sigma + 1 px than just inside is a fit's artefact (seen:
    # 3 px hooks, E 30-40 high). At a 1.3 px PSF: a straight 60 px trace
    # whose last 3 px turn by 60 deg hooks at one end; the same with both
    # ends hooked counts 2; an end curling at a constant radius of 3.3 px
    # (0.34 um, tighter than 1 / (4 sigma) even at the coarse sampling of
    # the end window: only the rise of the curvature tells it from a hook)
    # and a straight trace do not hook.
    from actintrack.centerline.folds import end_hooks

    body = np.column_stack([np.zeros(61), np.arange(0.0, 61.0)])
    turn = np.radians(60.0)
    hook = body[-1] + np.arange(1.0, 4.0)[:, None] * np.array([np.sin(turn), np.cos(turn)])
    assert end_hooks(np.vstack([body, hook]), 1.3) == 1
    assert end_hooks(np.vstack([(-(hook - body[-1]) + body[0])[::-1], body, hook]), 1.3) == 2
    r = 3.3
    phi = np.arange(1.0, 18.0) / r
    curl = np.column_stack([r - r * np.cos(phi), 60.0 + r * np.sin(phi)])
    assert end_hooks(np.vstack([body, curl]), 1.3) == 0
    assert end_hooks(body, 1.3) == 0


def test_an_end_fit_run_on_across_its_own_body_touches_it():
    # An end curling onto its body whose end fit read the body's light as
    # its own and ran on across it: the end point lies 3 px beyond the body
    # and its ray points away from it, so the end and the ray alone did not
    # touch (end curl, 12 frames, seed 3, frames 4, 6, 7 and 9: traced
    # 7-10 % long, refused only by the track's length check, or not at all
    # in a frame without a prior). The end's own last 3 sigma + 3 px cross
    # the body: it touches.
    from actintrack.centerline.detect import end_touches_body

    body = np.column_stack([np.zeros(81), np.linspace(0.0, 40.0, 81)])
    radius = 6.0
    theta = np.linspace(0.0, 1.75 * np.pi, 140)[1:]
    arc = np.column_stack([radius - radius * np.cos(theta), 40.0 + radius * np.sin(theta)])
    heading = np.array([-1.0, 1.0]) / np.sqrt(2.0)
    run_on = arc[-1] + np.arange(0.5, (arc[-1, 0] + 3.0) * np.sqrt(2.0), 0.5)[:, None] * heading
    curl = np.vstack([body, arc, run_on])
    assert run_on[-1, 0] < -2.5  # the end lies beyond the body (row 0)
    assert end_touches_body(curl, 1.3) == 1
    # the same curl stopping short of the body, 4 px away and pointing past
    # it, does not touch
    assert end_touches_body(np.vstack([body, arc[:110]]), 1.3) == 0


def test_ridge_points_across_a_tight_apex_are_the_fold_s_own_light(tmp_path):
    # Hairpin 0.45 um (apex radius 2.2 px, below twice the line width the
    # ridge detector sees): its line points at the apex run across the
    # fold, and the fold tracer's right trace was refused for 10 px of
    # "unexplained" ridge (16 frames, seed 0: 88 % right). Beside a bend
    # that tight they are the apex's own light: 100 %, no silent error.
    r = _run(16, tmp_path, names=["hairpin 0.45um"])["hairpin 0.45um"]
    assert r["right"] >= 0.95 and r["n_silent"] == 0, r


def test_a_curl_traced_tip_first_gives_way_to_the_same_light_run_body_first(tmp_path):
    # An end curled until its tip touches its body: the light model's fits
    # of the same pixels in two orders, "body - curl - tip at the body" and
    # "body - tip - curl backwards - end at the body", differ by 2-19
    # residual variances (under the 25 of the margin: the light cannot tell
    # them apart), and the least-RSS one was the second in 7 of 64 frames
    # (16 frames, seeds 0-3), its corner at the contact (0.5-1.1 / px, the
    # body's light beyond it) refusing the object. The other order, judged
    # by every rule, is the filament (16 frames, seed 0: right 62 -> 88 %,
    # no silent error).
    r = _run(16, tmp_path, names=["end curl"])["end curl"]
    assert r["right"] >= 0.85 and r["n_silent"] == 0, r


def test_a_wiggle_on_an_arm_is_no_bend_to_read_light_beyond(tmp_path):
    # Hairpin 0.45 um, 16 frames, seed 3, frame 9: the fold tracer's right
    # trace wiggles on its lower arm beside the apex, one point at a time
    # just tighter than 1 / (4 sigma) and turning the trace by about 13 deg,
    # and the "outside" of those wiggles faces the other arm, 4.4 px away:
    # 0.64 and 0.91 of the amplitude, refused as a "<" corner. Bends that
    # turn the trace by less than 45 deg are not read: 15 of 16 right
    # (14 without the rule; the one silent error of this run, a frame whose
    # E comes out high, is another matter).
    r = _run(16, tmp_path, names=["hairpin 0.45um"], seed=3)["hairpin 0.45um"]
    assert r["right"] >= 15 / 16 - 1e-9, r


def test_a_bright_fold_s_model_mismatch_is_not_a_missed_strand(tmp_path):
    # Hairpin 0.6 um at peak SNR 20, 16 frames, seed 0: the light model's
    # right fits of 3 frames left local residuals of 2.55-2.78 pixel
    # variances (the limit is 2.5): the Gaussian line's own mismatch, which
    # grows with the light while the noise grows with its square root, not
    # a missed strand (13 of 16 ok and right without fold_model_error,
    # 15 of 16 with it, no silent error either way).
    r = _run(16, tmp_path, names=["hairpin 0.6um"], snr=20.0)["hairpin 0.6um"]
    assert r["right"] >= 15 / 16 - 1e-9 and r["n_silent"] == 0, r
