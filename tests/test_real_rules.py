"""Rules found on the real KnotResolver movies (issue 13): light beyond bends, debris at a filament's end.

Each test renders (or draws) the situation seen on ``mt_dynein_loops`` and
``mt_wavy_noisy`` and fails without the rule it covers.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from actintrack.centerline import CenterlineParams, Prior
from actintrack.centerline.detect import _is_prior_filament, judge_trace, light_beyond_bends
from actintrack.centerline.graph import prune_graph, skeleton_graph
from actintrack.centerline.paths import resolve_path
from actintrack.render import DebrisBlob, RenderParams, px_to_um, signal_photons
from actintrack.shape import contour_length, resample

SIGMA = 1.3  # PSF sigma (px), as the benchmarks
PARAMS = RenderParams(pixel_size_um=0.103, psf_sigma_px=SIGMA, shape=(80, 80), photons_per_um=400.0)


def _line(p, q, step=0.5):
    p, q = np.asarray(p, float), np.asarray(q, float)
    n = max(2, int(math.hypot(*(q - p)) / step) + 1)
    return np.linspace(p, q, n)


def _join(*parts):
    """The parts as one centreline, resampled 1 px apart (as the stage's centrelines)."""
    out = [parts[0]]
    for part in parts[1:]:
        out.append(part[1:] if np.allclose(part[0], out[-1][-1]) else part)
    pts = np.vstack(out)
    return resample(pts, int(round(contour_length(pts))) + 1)


def _hairpin_with_own_arm_outside(gap_px: float = 4.2):
    """(row, col) centreline of a tight U whose own far part runs straight just outside its apex.

    A U of radius 3.4 px (tighter than 4 PSF sigma: the bends that
    :func:`light_beyond_bends` reads) with its apex at row 30; the filament
    goes on down its second arm, round a wide turn (radius 8 px) and back
    up, and then crosses above the apex, ``gap_px`` beyond it (3.2 sigma:
    where the rule samples), like the arm of a loop passing outside a bend
    of the same microtubule (mt_dynein_loops frames 18, 24-26, 37-39).
    """
    r = 3.4
    apex_row = 30.0
    left_arm = _line((55.0, 30.0), (apex_row + r, 30.0))
    t = np.linspace(0.0, math.pi, 60)  # over the top, left to right
    tip = np.stack([apex_row + r - r * np.sin(t), 30.0 + r - r * np.cos(t)], axis=1)
    right_arm = _line(tip[-1], (55.0, 30.0 + 2 * r))
    t = np.linspace(0.0, math.pi, 60)  # down and round to the right
    turn = np.stack([55.0 + 8.0 * np.sin(t), 30.0 + 2 * r + 8.0 - 8.0 * np.cos(t)], axis=1)
    up = _line(turn[-1], (apex_row - gap_px + 8.0, turn[-1][1]))
    c2 = (apex_row - gap_px + 8.0, turn[-1][1] - 8.0)
    t = np.linspace(0.0, math.pi / 2, 40)  # round to the left, above the apex
    bend = np.stack([c2[0] - 8.0 * np.sin(t), c2[1] + 8.0 * np.cos(t)], axis=1)
    across = _line(bend[-1], (apex_row - gap_px, 12.0))
    return _join(left_arm, tip, right_arm, turn, up, bend, across)


def _signal(points_rc, extra=None):
    return signal_photons([px_to_um(points_rc, PARAMS)], PARAMS, extra_objects=extra).astype(np.float32)


def _amplitude(signal, points_rc, k):
    p = np.rint(points_rc[k]).astype(int)
    return float(signal[p[0], p[1]])


def test_light_beyond_a_bend_from_the_traces_own_arm_is_explained():
    # Without the amplitude (the rule before): the own arm's light outside
    # the apex reads as a "<"'s merged ends (> 0.35 of the line's height).
    # With it, the light that arm puts there is taken off: what is left is
    # the bend's own few per cent.
    pts = _hairpin_with_own_arm_outside()
    sig = _signal(pts)
    amp = _amplitude(sig, pts, 10)
    raw = light_beyond_bends(sig, pts, SIGMA)
    net = light_beyond_bends(sig, pts, SIGMA, amp)
    assert raw > 0.35 * amp
    assert net < 0.15 * amp


def test_light_beyond_a_bend_from_something_else_still_counts():
    # The same place lit by something that is no part of the trace (the
    # same arm's light, but left out of the traced centreline: another
    # filament, a "<"'s stem) is not explained by the trace.
    pts = _hairpin_with_own_arm_outside()
    sig = _signal(pts)
    amp = _amplitude(sig, pts, 10)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    traced = pts[s < s[-1] - 40.0]  # the trace stops before the arm crosses above the apex
    assert light_beyond_bends(sig, traced, SIGMA, amp) > 0.35 * amp


def _u_with_speck_beyond_apex():
    """A single tight U (the trace) and a bright speck of debris just outside its apex."""
    r = 3.4
    t = np.linspace(0, math.pi, 60)
    tip = np.stack([33.4 - r * np.sin(t), 30.0 + r - r * np.cos(t)], axis=1)
    pts = _join(_line((65.0, 30.0), tip[0]), tip, _line(tip[-1], (65.0, 30.0 + 2 * r)))
    speck_rc = np.array([30.0 - 4.5, 30.0 + r])
    speck = DebrisBlob(center_um=tuple(px_to_um(speck_rc, PARAMS)), photons=2500.0, size_um=0.1)
    return pts, speck


def test_a_trace_that_is_the_priors_filament_is_not_refused_for_debris_beyond_a_bend():
    # mt_dynein_loops frames 5-6: a speck touching the microtubule outside
    # a tight bend read as a "<"'s merged ends (0.54-0.80 of the amplitude).
    # A trace as long as the track's filament, on the prior's course, holds
    # no second filament: it is ok; without the prior it stays ambiguous.
    pts, speck = _u_with_speck_beyond_apex()
    sig = _signal(pts, [speck])
    amp = _amplitude(sig, pts, 10)
    rinfo = {"psf_sigma_px": SIGMA, "amplitude": amp, "snr": 50.0}
    params = CenterlineParams(psf_sigma_px=SIGMA)
    L = contour_length(pts)
    args = (sig, pts, rinfo, [], L)
    _, status, _, diag = judge_trace(*args, {}, 1.0, params, (0, 0))
    assert status == "ambiguous" and diag.get("corner")
    prior = Prior(points_rc=pts + np.array([1.5, -1.0]), length_px=L + 2.0)
    points, status, _, diag = judge_trace(*args, {}, 1.0, params, (0, 0), prior=prior)
    assert status == "ok" and points is not None and diag.get("light_beyond_bend_on_prior")


def test_is_prior_filament_needs_the_length_and_the_course():
    params = CenterlineParams()
    prior_pts = _line((10.0, 10.0), (10.0, 110.0))
    prior = Prior(points_rc=prior_pts, length_px=100.0)
    assert _is_prior_filament(prior_pts + [3.0, 0.0], prior, params)
    # a second filament's arm of min_length_px (10 px) beyond the prior's end: too long
    longer = _join(prior_pts, _line((10.0, 110.0), (10.0 + params.min_length_px, 110.0)))
    assert not _is_prior_filament(longer, prior, params)
    # the right length but off the prior's course
    assert not _is_prior_filament(prior_pts + [12.0, 0.0], prior, params)
    assert not _is_prior_filament(prior_pts, None, params)


def _skeleton(*polylines, shape=(90, 200)):
    img = np.zeros(shape, np.uint8)
    for p in polylines:
        q = np.rint(np.asarray(p, float)[:, ::-1]).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [q], False, 1, 1)
    return img.astype(bool)


def test_prior_end_tells_the_filaments_end_from_a_speck_running_straight_on():
    # mt_dynein_loops frames 3, 8-11: the microtubule turns by 90 deg into
    # its end while a speck of debris touching it there runs straight on.
    # The straighter trail (into the speck) is nearly as long as the prior
    # and as close to it, and won on turning; the prior's end lies at the
    # true end's tip (2-3 px), 22-30 px from the speck's.
    body = _line((40.0, 20.0), (40.0, 150.0), 1.0)
    true_end = _line((40.0, 150.0), (60.0, 150.0), 1.0)
    speck = _line((40.0, 150.0), (40.0, 165.0), 1.0)
    graph = skeleton_graph(_skeleton(body, true_end, speck), (0, 0))
    params = CenterlineParams()
    prune_graph(graph, params.spur_length_px, params.junction_merge_px, params.min_loop_px)
    truth = _join(body, true_end)
    prior = Prior(points_rc=truth + np.array([1.0, 1.0]), length_px=contour_length(truth))
    choice = resolve_path(graph, params, prior)
    assert choice.points is not None, choice.status
    tips = [np.asarray(choice.points[0], float), np.asarray(choice.points[-1], float)]
    assert min(math.hypot(*(t - (60.0, 150.0))) for t in tips) < 3.0


def test_own_light_is_explained_for_skeleton_traces_only():
    # A skeleton trace passes its junctions as the pairing or the prior
    # decided, so a loop's crossing beyond a bend is resolved: ok. The fold
    # tracer orders ridge chains by their fit alone and cannot tell strands
    # crossing from strands touching (mt_wavy_noisy frame 0, an "e" traced
    # as an "l" touching itself): the light stays counted, a refusal.
    pts = _hairpin_with_own_arm_outside()
    sig = _signal(pts)
    rinfo = {"psf_sigma_px": SIGMA, "amplitude": _amplitude(sig, pts, 10), "snr": 50.0}
    params = CenterlineParams(psf_sigma_px=SIGMA)
    args = (sig, pts, rinfo, [], contour_length(pts))
    _, status, _, diag = judge_trace(*args, {}, 1.0, params, (0, 0))
    assert status == "ok", diag
    _, status, _, diag = judge_trace(*args, {}, 1.0, params, (0, 0), ends_from_model=True)
    assert status == "ambiguous" and diag.get("corner")


def _band_nears(*polylines):
    """Per branch of the one junction: (branch length, where its direction chord starts), px."""
    from actintrack.centerline.paths import _NEAR_PX, _edge_ends_at, _near_px
    from actintrack.shape import arclength

    graph = skeleton_graph(_skeleton(*polylines), (0, 0))
    params = CenterlineParams()
    prune_graph(graph, params.spur_length_px, params.junction_merge_px, params.min_loop_px)
    (node,) = [n for n, kind in enumerate(graph.kinds) if kind == "junction"]
    near = _NEAR_PX + graph.radius.get(node, 0.0)
    return near, sorted((float(arclength(graph.edges[j].points)[-1]), _near_px(graph, j, end))
                        for j, end in _edge_ends_at(graph, node))


def test_a_speck_at_a_filaments_end_is_no_merged_band():
    # mt_dynein_loops frames 5-6: the microtubule's end turns back by
    # about 60 deg and a speck of debris touches it there. The branch
    # directions were read beyond a "merged band" (the rule for a shallow
    # crossing's foot lying along a filament), the end's chord on its own
    # bend: pairing margin 54 -> 6 deg, both frames refused. Two branches
    # long enough to leave a band are what two filaments in one look like.
    body = _line((40.0, 20.0), (40.0, 150.0), 1.0)
    end = _line((40.0, 150.0), (50.0, 133.0), 1.0)
    speck = _line((40.0, 150.0), (40.0, 161.0), 1.0)
    near, branches = _band_nears(body, end, speck)
    assert len(branches) == 3 and branches[-1][0] > 100, branches
    assert all(start == near for _, start in branches), (near, branches)
    # the same node with the end as long as a filament: a band, read beyond it
    long_end = _line((40.0, 150.0), (68.0, 102.0), 1.0)
    near, branches = _band_nears(body, long_end, speck)
    assert max(start for _, start in branches) > near + 2.0, (near, branches)
