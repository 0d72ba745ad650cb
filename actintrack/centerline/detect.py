"""Detection of the filaments of a frame: each object traced, refined and checked against its light and shape."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from ..segment import Segmentation, SegmentParams, as_float_image, segment_frame, subtract_images
from ..shape import arclength, center_of_mass, contour_length, curvature, mean_nearest_distance
from .graph import prune_graph, skeleton_graph
from .params import CenterlineParams, Detection, Prior
from .paths import junction_bend_bound, junction_span_px, merge_crossing_overlaps, resolve_path
from .refine import (_binomial_smooth, _remap, _running_median, _runs, _smooth_resample, _uniform, refine_centerline,
                     smooth_points)


def _match_priors(labels: np.ndarray, priors: list, radius: float, min_overlap: float) -> dict:
    """Best prior for each label: {label: (prior index, overlap, competitors)}."""
    if not priors:
        return {}
    r = max(1, int(round(radius)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    ny, nx = labels.shape
    by_label: dict = {}
    for i, prior in enumerate(priors):
        pts = np.rint(np.asarray(prior.points_rc, dtype=float)).astype(int)
        inside = (pts[:, 0] >= 0) & (pts[:, 0] < ny) & (pts[:, 1] >= 0) & (pts[:, 1] < nx)
        if not inside.any():
            continue
        # The dilated labels are needed only at the prior's points: dilate the
        # window around them (r pixels more on each side, so every value read
        # is exactly that of the whole dilated image) instead of the frame.
        p = pts[inside]
        r0, c0 = max(0, p[:, 0].min() - r), max(0, p[:, 1].min() - r)
        r1, c1 = min(ny, p[:, 0].max() + r + 1), min(nx, p[:, 1].max() + r + 1)
        grown = cv2.dilate(labels[r0:r1, c0:c1].astype(np.float32), kernel)
        hit = grown[p[:, 0] - r0, p[:, 1] - c0].astype(int)
        counts = np.bincount(hit[hit > 0]) if np.any(hit > 0) else np.zeros(1, int)
        for lab in np.flatnonzero(counts):
            overlap = counts[lab] / len(pts)
            if overlap >= min_overlap:
                by_label.setdefault(int(lab), []).append((overlap, prior.length_px, i))
    result = {}
    for lab, cands in by_label.items():
        # Of the known filaments lying on an object (overlap to 0.1), the
        # longest first: the object's graph is resolved around it, and the
        # others' crossings and contacts (a T's foot ends on it) are judged
        # against its trace.
        cands.sort(key=lambda c: (round(c[0], 1), c[1]), reverse=True)
        result[lab] = (cands[0][2], cands[0][0], [i for _, _, i in cands[1:]])
    return result


def _thick_runs(path: np.ndarray, mask_crop: np.ndarray, smoothed_crop: np.ndarray, offset_rc,
                threshold: float, sigma_eff: float, margin_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Where along a skeleton path the mask is wider than one strand can make it.

    A single blurred line of peak ``S`` (smoothed units) above a threshold
    ``T`` is ``w = sigma_eff sqrt(2 ln(S / T))`` wide on each side. Two strands
    closer than the blur can separate make one band that is wider than that
    (the mask reaches half the separation further out, while the smoothed
    value between them is no higher). The half-width is read from the
    distance transform of the mask at the path's pixels.

    Returns the path's arclength and a flag per path point.
    """
    framed = np.zeros((mask_crop.shape[0] + 2, mask_crop.shape[1] + 2), dtype=np.uint8)
    framed[1:-1, 1:-1] = mask_crop
    dist = cv2.distanceTransform(framed, cv2.DIST_L2, 5)[1:-1, 1:-1]
    rc = np.rint(path - np.asarray(offset_rc, dtype=float)).astype(int)
    rc[:, 0] = np.clip(rc[:, 0], 0, mask_crop.shape[0] - 1)
    rc[:, 1] = np.clip(rc[:, 1], 0, mask_crop.shape[1] - 1)
    half_width = dist[rc[:, 0], rc[:, 1]] - 0.5
    ridge = smoothed_crop[rc[:, 0], rc[:, 1]]
    ratio = np.maximum(ridge / max(threshold, 1e-12), 1.0) if threshold > 0 else np.ones(len(rc))
    expected = sigma_eff * np.sqrt(2.0 * np.log(ratio))
    return arclength(path), half_width > expected + margin_px


def trim_end_hooks(path: np.ndarray, max_hook_px: float = 6.0, min_turn_deg: float = 40.0,
                   body_px: float = 8.0, max_body_turn_deg: float = 15.0) -> tuple[np.ndarray, list]:
    """Cut the short sharp hooks that thinning leaves at the ends of a skeleton path.

    Thinning a blunt or noisy mask end often leaves a fork whose shorter
    branch the spur pruning removes; the path then starts with the other
    branch, a few pixels running off at an angle to the filament, and the
    centreline inherits the hook (the profile fits there run nearly along
    the filament, so they cannot move it back): its bending energy comes out
    many times the true one (a straight rod at SNR 4 read E = 17). A hook is
    an end piece of arclength ``2 <= a <= max_hook_px`` whose chord turns by
    more than ``min_turn_deg`` from the next ``body_px`` of the path, *while
    that body runs straight on* (its own chord turns by less than
    ``max_body_turn_deg`` from the following ``body_px``): a corner, not a
    curl. A real curl of the filament's end is curved throughout, so its body
    keeps turning (a fold of radius 4.4 px, the tightest the benchmarks hold,
    turns by ~100 deg over 8 px) and it is left alone. The cut end is
    recovered by the end fit (:func:`fit_end`), which extends the centreline
    along its end tangent to the half-maximum of the intensity.

    Returns the path (a view of the input, trimmed) and the arclengths cut
    at each end that had a hook.
    """
    path = np.asarray(path, dtype=float)
    cuts = []
    if max_hook_px <= 0 or len(path) < 4:
        return path, cuts
    min_turn = math.radians(min_turn_deg)
    max_body_turn = math.radians(max_body_turn_deg)

    def direction(a, b):
        d = b - a
        n = math.hypot(d[0], d[1])
        return d / n if n > 0 else None

    def angle(u, v):
        return math.acos(float(np.clip(np.dot(u, v), -1.0, 1.0)))

    def hook_end(pts) -> int:
        """Index where the hook at pts[0] ends (0: none)."""
        s = arclength(pts)
        if s[-1] < 3.0 * max_hook_px + 2.0 * body_px:
            return 0  # too short to tell a hook from the filament's own shape
        best, best_turn = 0, min_turn
        for k in np.flatnonzero((s >= 2.0) & (s <= max_hook_px)):
            j = int(np.searchsorted(s, s[k] + body_px))
            m = int(np.searchsorted(s, s[k] + 2.0 * body_px))
            if m >= len(pts):
                break
            hook, body, beyond = direction(pts[0], pts[k]), direction(pts[k], pts[j]), direction(pts[j], pts[m])
            if hook is None or body is None or beyond is None:
                continue
            turn = angle(hook, body)
            if turn > best_turn and angle(body, beyond) < max_body_turn:
                best, best_turn = int(k), turn
        return best

    start = hook_end(path)
    stop = len(path) - hook_end(path[::-1])
    if start:
        cuts.append(round(float(arclength(path[: start + 1])[-1]), 1))
    if stop < len(path):
        cuts.append(round(float(arclength(path[stop - 1:])[-1]), 1))
    return path[start:stop], cuts


def trace_object(signal: np.ndarray, skeleton_crop: np.ndarray, offset_rc, area_px: int,
                 noise_sigma: float, params: CenterlineParams, prior: Prior | None = None,
                 mask_crop: np.ndarray | None = None, smoothed_crop: np.ndarray | None = None,
                 threshold: float = float("nan"), blur_sigma_px: float = 1.0):
    """Graph, path and refined centreline of one object.

    Parameters
    ----------
    signal : 2D array
        Raw frame minus background (the whole frame).
    skeleton_crop, mask_crop, smoothed_crop : 2D arrays
        The object's skeleton, mask and smoothed image in its bounding box.
    offset_rc : (int, int)
        The bounding box's origin.
    area_px, noise_sigma, params, prior
        As in :func:`detect_filaments`.
    threshold, blur_sigma_px : float
        Segmentation threshold (smoothed units) and blur sigma, for the
        self-contact test on the mask width (skipped when ``mask_crop`` is
        None).

    Returns
    -------
    (points_rc or None, status, skeleton_length_px, diagnostics)
    """
    diag: dict = {}
    n_skel = int(np.count_nonzero(skeleton_crop))
    if n_skel < max(2, 0.5 * params.min_length_px):
        return None, "too_small", float(n_skel), diag
    graph = skeleton_graph(skeleton_crop, offset_rc)
    prune_graph(graph, params.spur_length_px, params.junction_merge_px, params.min_loop_px)
    overlaps = merge_crossing_overlaps(graph, params)
    if overlaps:
        diag["crossing_overlaps"] = len(overlaps)
    skeleton_length = graph.total_length
    choice = resolve_path(graph, params, prior)
    if choice.info.get("ends_meeting"):
        ratio = _stem_light_ratio(choice.info.pop("stem_rc"), choice.info.pop("arms_rc"), smoothed_crop, offset_rc)
        choice.info["stem_light_ratio"] = round(ratio, 2)
        if not ratio >= params.min_stem_light_ratio:
            # the stem is not both filaments' ends: one filament passes on
            # into it (a shallow crossing whose partner ends in the band)
            choice = resolve_path(graph, dataclasses.replace(params, contact_stem_px=0.0), prior)
            choice.info["stem_light_ratio"] = round(ratio, 2)
    other_strands = choice.info.pop("other_strands_rc", [])
    diag.update(choice.info)
    for partner in diag.get("partners", ()):
        # before any early return: the partners are traced whatever this trail's status
        partner["pruned"] = graph.pruned
    if choice.points is not None:
        skeleton_length = contour_length(choice.points) if len(choice.points) > 1 else 0.0
    longest = skeleton_length
    if longest < params.min_length_px or longest**2 / max(area_px, 1) < params.min_elongation:
        return None, "too_small", float(skeleton_length), diag
    if choice.points is None:
        result = None, choice.status, float(skeleton_length), diag
    else:
        result = trace_path(signal, choice.points, choice.info.get("crossing_nodes", ()), graph.pruned,
                            other_strands, skeleton_length, diag, noise_sigma, params, offset_rc, mask_crop,
                            smoothed_crop, threshold, blur_sigma_px, prior=prior)
        if result[1] == "ok" and diag.get("partners"):
            # what it takes to trace this path again once a foot's light is
            # known (detect_filaments; dropped before the detection is made)
            diag["_retrace"] = (choice.points, choice.info.get("crossing_nodes", ()), graph.pruned, other_strands,
                                skeleton_length)
    if choice.points is not None and len(graph.edges) == 1 and params.contact_stem_px > 0 and (
            (result[1] == "ambiguous" and diag.get("corner"))
            or (result[1] == "self_contact" and _merged_ends_beyond(signal, diag, noise_sigma, params))):
        split = _split_at_corner(choice.points, params)
        if split is not None:
            # two filaments whose ends meet in a "<" (their merged ends
            # pruned as a spur): each arm its own filament, ending at the
            # vertex, judged by the same rules
            first, second, vertex = split
            diag = {"n_junctions": 0, "n_edges": 1, "ends_meeting": True, "corner_split": True,
                    "partners": [{"points": second, "crossing_nodes": [vertex], "other_strands_rc": [first],
                                  "pruned": graph.pruned}]}
            return trace_path(signal, first, [vertex], graph.pruned, [second], contour_length(first), diag,
                              noise_sigma, params, offset_rc, mask_crop, smoothed_crop, threshold, blur_sigma_px)
    if result[1] in ("self_contact", "ambiguous") and params.fold_trace and mask_crop is not None and not other_strands:
        # the mask merged strands of the filament: trace them on the raw
        # frame's ridges instead (issue 13)
        result = _trace_merged_strands(signal, result, mask_crop, offset_rc, noise_sigma, params, prior)
    return result


def _trace_merged_strands(signal, refused: tuple, mask_crop, offset_rc, noise_sigma, params, prior):
    """A ``self_contact`` object traced again by :func:`folds.trace_fold`; the refusal stands unless it is ok."""
    from .folds import finish_fit, trace_fold

    _, _, skeleton_length, diag = refused
    points, info = trace_fold(signal, mask_crop, offset_rc, noise_sigma, params,
                              None if prior is None else prior.points_rc)
    alternatives = info.pop("_fold_alternatives", [])
    fold_diag = dict(diag, **info, fold_traced=True)
    if points is None:
        diag.update(info)
        return refused
    if contour_length(points) < params.fold_min_skeleton_fraction * skeleton_length:
        # The mask merges strands, so the skeleton under-counts the filament;
        # a trace shorter than the skeleton leaves part of the object out
        # (mt_wavy_noisy frame 5: half of an "e" loop, 38 px of a 96 px skeleton).
        diag.update(info, fold_refused="shorter than the object's skeleton")
        return refused
    judged = judge_trace(signal, points, info, [], skeleton_length, fold_diag, noise_sigma, params, offset_rc,
                         mask_crop, ends_from_model=True)
    rank = 0
    while judged[1] != "ok" and judged[3].get("corner") and rank < len(alternatives):
        # The best fit turns a corner one filament cannot turn (too tight,
        # or the light goes on beyond it). A fit on the same pixels whose
        # light it does not beat by the margin is as good an account of the
        # light: it runs them in another order (an end curled onto its body
        # traced body - tip - curl backwards: a corner at the contact, the
        # body's light beyond it). It is judged by every rule in its place;
        # any refusal but another corner ends the search.
        alt_info = dict(info)
        alt_info.pop("fold_refused", None)
        alt = finish_fit(alternatives[rank], noise_sigma, params, alt_info)
        rank += 1
        if alt is None or contour_length(alt) < params.fold_min_skeleton_fraction * skeleton_length:
            break
        alt_diag = dict(diag, **alt_info, fold_traced=True, fold_alternative=rank)
        alt_diag.pop("best_guess_rc", None)
        alt_judged = judge_trace(signal, alt, alt_info, [], skeleton_length, alt_diag, noise_sigma, params,
                                 offset_rc, mask_crop, ends_from_model=True)
        if alt_judged[1] == "ok" or alt_judged[3].get("corner"):
            judged, fold_diag, info = alt_judged, alt_diag, alt_info
        else:
            break
    if judged[1] != "ok":
        diag.update(info, fold_refused=f"{judged[1]} by the rules")
        diag["fold_rules"] = {k: v for k, v in judged[3].items() if k in (
            "max_curvature_per_px", "corner", "unexplained_ridge_px", "dark_stretch_px", "light_beyond_bend")}
        return refused
    fold_diag.pop("best_guess_rc", None)
    return judged


def _merged_ends_beyond(signal: np.ndarray, diag: dict, noise_sigma: float, params: CenterlineParams) -> bool:
    """Whether a refused trace has a "<"'s merged ends beyond its turn.

    A wider "<" (40 deg) rounds its corner gently enough for the trace to
    pass the bend checks, and is refused for the ridge beyond the turn
    that it leaves unexplained (``self_contact``). The same light test as
    :func:`light_beyond_bends` on its best guess tells the merged ends of
    two filaments (about one line's amplitude beyond the turn) from one
    filament's fold or hook (at most 4 %).
    """
    pts = diag.get("best_guess_rc")
    amplitude = diag.get("amplitude", float("nan"))
    if pts is None or not (math.isfinite(amplitude) and amplitude > 0) or params.max_light_beyond_bend <= 0:
        return False
    beyond = light_beyond_bends(signal, pts, diag.get("psf_sigma_px", params.psf_sigma_px or 1.5))
    return bool(math.isfinite(beyond) and beyond > max(params.max_light_beyond_bend * amplitude, 2.5 * noise_sigma))


def _stem_light_ratio(stem: np.ndarray, arms: list, smoothed_crop: np.ndarray | None, offset_rc) -> float:
    """Light on the outer half of a "Y"'s stem over the light on its arms (smoothed image).

    Where two filaments' ends meet in a "<", the stem is both ends within
    the blur, twice one line's light out to the vertex; where one filament
    passes on into the stem and the other ends in the band, the stem's
    outer half is one line. The outer half (from its middle to 3 px before
    the tip, where the end's fall-off begins) is compared with the arms
    beyond 10 px from the junction and their tips. NaN without an image.
    """
    if smoothed_crop is None:
        return float("nan")
    off = np.asarray(offset_rc, dtype=float)

    def values(points, start, stop):
        pts = np.asarray(points, dtype=float)
        s = arclength(pts)
        keep = (s >= start) & (s <= s[-1] - stop)
        rc = np.rint(pts[keep] - off).astype(int)
        rc[:, 0] = np.clip(rc[:, 0], 0, smoothed_crop.shape[0] - 1)
        rc[:, 1] = np.clip(rc[:, 1], 0, smoothed_crop.shape[1] - 1)
        return smoothed_crop[rc[:, 0], rc[:, 1]]

    stem = np.asarray(stem, dtype=float)
    outer = values(stem, 0.5 * contour_length(stem), 3.0)
    arm_light = np.concatenate([values(a, 10.0, 10.0) for a in arms])
    if not len(outer) or not len(arm_light) or not np.median(arm_light) > 0:
        return float("nan")
    return float(np.median(outer) / np.median(arm_light))


def _split_at_corner(path: np.ndarray, params: CenterlineParams):
    """The two arms of a skeleton path that turns a corner: (first, second, vertex) or None.

    The corner is the point of largest curvature of the lightly smoothed
    path; the arms run from each tip to it (the first is the longer), each
    at least ``min_length_px`` long. A turn of less than 90 deg is no "<"
    of two filaments (the arms of a "<" meet at 20-60 deg: the path turns
    by 120-160 deg).
    """
    pts = np.asarray(path, dtype=float)
    if len(pts) < 9:
        return None
    smooth = _binomial_smooth(pts, 4)
    s = arclength(smooth)
    _, kappa = curvature(smooth)
    k_vertex = np.zeros(len(smooth))
    k_vertex[1:-1] = 0.5 * (np.abs(kappa[:-1]) + np.abs(kappa[1:]))
    inner = (s >= params.min_length_px) & (s <= s[-1] - params.min_length_px)
    if not inner.any():
        return None
    i = int(np.argmax(np.where(inner, k_vertex, -1.0)))
    a, b = smooth[i] - smooth[max(i - 8, 0)], smooth[min(i + 8, len(smooth) - 1)] - smooth[i]
    turn = math.degrees(math.acos(float(np.clip(np.dot(a, b) / max(np.hypot(*a) * np.hypot(*b), 1e-12), -1, 1))))
    if turn < 90.0:
        return None
    first, second = pts[: i + 1], pts[i:][::-1].copy()
    if contour_length(second) > contour_length(first):
        first, second = second, first
    # Each arm must be a filament on its own, bending no more than its
    # persistence length allows: beyond the corner's rounding (10 px), the
    # arm's chords over successive thirds turn by at most the junction
    # bound for that arclength (an end curling onto its body keeps turning
    # and is one filament, not two). An arm whose body is shorter than a
    # junction's span (16 px) is too short to tell straight from curling
    # (without a persistence length the bound does not shrink with the
    # length: a curl's 17 px end passed it), and is no arm of a "<".
    for arm in (first, second):
        a_s = arclength(arm[::-1])
        body = arm[::-1][a_s >= 10.0]
        if len(body) < 6 or contour_length(body) < junction_span_px(0.0):
            return None
        b_s = arclength(body)
        marks = [body[int(np.searchsorted(b_s, f * b_s[-1]))] for f in (0.0, 1 / 3, 2 / 3)] + [body[-1]]
        chords = [marks[j + 1] - marks[j] for j in range(3)]
        turning = sum(math.acos(float(np.clip(np.dot(u, v) / max(np.hypot(*u) * np.hypot(*v), 1e-12), -1, 1)))
                      for u, v in zip(chords[:-1], chords[1:]))
        if turning > junction_bend_bound(params, b_s[-1]):
            return None
    return first, second, np.asarray(pts[i], dtype=float).tolist()


def trace_path(signal: np.ndarray, path: np.ndarray, crossing_nodes, pruned, other_strands: list,
               skeleton_length: float, diag: dict, noise_sigma: float, params: CenterlineParams, offset_rc,
               mask_crop: np.ndarray | None = None, smoothed_crop: np.ndarray | None = None,
               threshold: float = float("nan"), blur_sigma_px: float = 1.0, prior: Prior | None = None):
    """Refined centreline of one chosen skeleton path, and the rules it must pass.

    Parameters as in :func:`trace_object`, and ``path`` (the skeleton path,
    px), ``crossing_nodes`` (junctions on it, px), ``pruned`` (the graph's
    pruned branches: (position, length)), ``other_strands`` (skeleton
    pieces whose light is another filament's), ``skeleton_length`` (px) and
    ``diag`` (filled in). The same rules judge the filament the object's
    graph chose and each crossing partner (:func:`trace_object`); ``prior``
    (the known filament the path was chosen for, if any) goes to
    :func:`judge_trace`.

    Returns
    -------
    (points_rc or None, status, skeleton_length_px, diagnostics)
    """
    path, hooks = trim_end_hooks(path, params.end_hook_px, params.end_hook_deg)
    if hooks:
        diag["end_hooks_trimmed_px"] = hooks
    exclude = [np.asarray(p, dtype=float) for p in crossing_nodes]
    # A pruned side branch of some length marks something touching the
    # filament there (the stubs of a short piece of debris crossing it);
    # its light would pull the profile fits. End forks (near a tip) are the
    # skeleton's own artefact and are left alone.
    s_path = arclength(path)
    for position, length in pruned:
        if length < params.side_branch_px:
            continue
        k = int(np.argmin(np.hypot(path[:, 0] - position[0], path[:, 1] - position[1])))
        if min(s_path[k], s_path[-1] - s_path[k]) > params.spur_length_px:
            exclude.append(position)
    if len(exclude) > len(crossing_nodes):
        diag["side_branches"] = len(exclude) - len(crossing_nodes)
    if mask_crop is not None and smoothed_crop is not None and math.isfinite(threshold):
        psf_guess = params.psf_sigma_px or 1.5
        sigma_eff = math.sqrt(psf_guess**2 + blur_sigma_px**2)
        s_path, thick = _thick_runs(path, mask_crop, smoothed_crop, offset_rc, threshold, sigma_eff,
                                    params.thick_margin_px)
        if exclude:
            ex = np.asarray(exclude)
            near = np.min(np.hypot(path[:, None, 0] - ex[None, :, 0], path[:, None, 1] - ex[None, :, 1]), axis=1)
            thick &= near > 2.5 * psf_guess + 1.0
        longest_thick, thick_end = 0.0, 0.0
        end_reach = 2.0 * psf_guess + 1.0
        for a, b in _runs(thick):
            # short thick stretches are tight folds (their inside fills in)
            # or blobs on the filament; only long ones are two strands
            run = float(s_path[min(b, len(s_path) - 1)] - s_path[a])
            longest_thick = max(longest_thick, run)
            # A path ending inside a thick band: a filament's end is no
            # wider than its line, so a band there holds a strand the path
            # did not follow (a hook's arm it cut across). Half the
            # min_contact_px is enough: a fold's filled-in apex lies
            # between its arms, not at an end of the path.
            if s_path[a] <= end_reach or s_path[min(b, len(s_path) - 1)] >= s_path[-1] - end_reach:
                thick_end = max(thick_end, run)
        diag["thick_run_px"] = round(longest_thick, 1)
        if thick_end >= 0.5 * params.min_contact_px:
            diag["thick_at_end_px"] = round(thick_end, 1)
            diag["best_guess_rc"] = path
            return None, "self_contact", float(skeleton_length), diag
        if longest_thick >= params.min_contact_px:
            diag["best_guess_rc"] = path
            return None, "self_contact", float(skeleton_length), diag
    if not params.refine:
        z = _uniform(path, params.refine_spacing_px)
        z, _ = smooth_points(z, np.full(len(z), 0.35), method="sure")
        return _smooth_resample(z, params.spacing_px), "ok", float(skeleton_length), diag
    # Where another object's strand runs within the PSF's reach of the path
    # (the whole overlap of a shallow crossing, the foot of a T), the
    # profiles hold its light too: those points get no weight, not only
    # the ones next to the junction.
    near_others = [p for strand in other_strands for p in np.asarray(strand, dtype=float)[::2]]
    near_others += _beyond_junctions(other_strands, crossing_nodes)
    points, rinfo = refine_centerline(signal, path, noise_sigma, params, exclude_rc=exclude + near_others)
    diag.update(rinfo)
    if points is None:
        return None, "out_of_focus", float(skeleton_length), diag
    if rinfo.get("doubled_run_px", 0.0) >= params.min_contact_px:
        diag["best_guess_rc"] = points
        return None, "self_contact", float(skeleton_length), diag
    return judge_trace(signal, points, rinfo, other_strands, skeleton_length, diag, noise_sigma, params,
                       offset_rc, mask_crop, prior=prior)


def judge_trace(signal: np.ndarray, points: np.ndarray, rinfo: dict, other_strands: list,
                skeleton_length: float, diag: dict, noise_sigma: float, params: CenterlineParams, offset_rc,
                mask_crop: np.ndarray | None = None, ends_from_model: bool = False, prior: Prior | None = None):
    """The rules a refined centreline must pass to be ``ok`` (see :func:`trace_path`).

    ``rinfo`` holds the refinement's ``psf_sigma_px``, ``amplitude`` and
    ``snr``. ``ends_from_model``: the ends were placed by a model of the
    whole object's light (:mod:`actintrack.centerline.folds`), which holds
    the body's light beside an end too, so an end lying on the body does
    not make its length unmeasured. ``prior``: the known filament the trace
    was chosen for; a trace that is that filament (:func:`_is_prior_filament`)
    cannot be two filaments meeting in a "<", so light beyond its bends does
    not refuse it.

    Returns
    -------
    (points_rc or None, status, skeleton_length_px, diagnostics)
    """
    status = "ok"
    if params.min_bend_radius_px > 0 and len(points) >= 5:
        _, kappa = curvature(points)
        tightest = float(np.nanmax(np.abs(kappa[1:-1])))
        if ends_from_model:
            # a trace of the light model bends through a fold with the
            # noise of every point's own curvature (the max over a fold's
            # points read 0.6-0.7/px for a true 0.46/px): the turn over
            # 3 px of arclength is what the fold's radius is (a corner of
            # a "<" turns 2.6 rad within it, 0.9/px)
            from .folds import windowed_curvature

            tightest = windowed_curvature(points, 3.0)
        diag["max_curvature_per_px"] = round(tightest, 3)
        if tightest * params.min_bend_radius_px > 1.0:
            # a corner: two filaments meeting (a "<", a T traced round its
            # corner), not one filament's fold
            diag["corner"] = True
            diag["best_guess_rc"] = points
            return None, "ambiguous", float(skeleton_length), diag
    psf_sigma = rinfo.get("psf_sigma_px", params.psf_sigma_px or 1.5)
    touching = 0 if ends_from_model else end_touches_body(points, psf_sigma)
    if touching:
        diag["end_touches_body"] = touching
        diag["best_guess_rc"] = points
        return None, "self_contact", float(skeleton_length), diag
    if params.max_unexplained_ridge_px > 0 and mask_crop is not None:
        unexplained, beside = unexplained_ridge(signal, points, other_strands, mask_crop, offset_rc,
                                                noise_sigma, params, psf_sigma if ends_from_model else None)
        diag["unexplained_ridge_px"] = round(unexplained, 1)
        if unexplained > params.max_unexplained_ridge_px:
            diag["best_guess_rc"] = points
            diag["refused_for"] = "unexplained_ridge"
            return None, "self_contact" if beside else "ambiguous", float(skeleton_length), diag
    dark = dark_stretch(signal, points, rinfo.get("amplitude", float("nan")), psf_sigma)
    diag["dark_stretch_px"] = round(dark, 1)
    if params.max_dark_stretch_px > 0 and dark > params.max_dark_stretch_px:
        # the trace runs where there is no filament (an end extended past
        # a hook it did not follow into the background)
        diag["best_guess_rc"] = points
        return None, "ambiguous", float(skeleton_length), diag
    amplitude = rinfo.get("amplitude", float("nan"))
    # The light of the trace's own other parts is taken off only for a
    # trace of the skeleton graph, whose passages through its junctions
    # the pairing (or the prior) decided: a loop's crossing there is
    # resolved. The fold tracer orders ridge chains by their fit alone,
    # which cannot tell two strands crossing from two touching (a kiss):
    # light beside its bends stays counted (mt_wavy_noisy frame 0, an "e"
    # traced as an "l" touching itself).
    beyond = light_beyond_bends(signal, points, psf_sigma, float("nan") if ends_from_model else amplitude)
    if math.isfinite(beyond) and math.isfinite(amplitude) and amplitude > 0:
        diag["light_beyond_bend"] = round(beyond / amplitude, 2)
        # and well above the noise: the mean of 4 interpolated samples 0.5
        # sigma apart holds about two independent pixels (sigma noise /
        # sqrt 2), and the largest of a few dozen such means reaches about
        # 2.5 of their sigmas by noise alone; 2.5 noise sigmas are 3.5 of
        # them (at SNR 4 a real microtubule's bends read up to 0.54 of the
        # amplitude by noise; at SNR 10 the fraction above decides)
        level = max(params.max_light_beyond_bend * amplitude, 2.5 * noise_sigma)
        if params.max_light_beyond_bend > 0 and beyond > level and _is_prior_filament(points, prior, params, diag):
            # the light is something else touching the bend (a speck of
            # debris: mt_dynein_loops frames 5-6), not a second filament
            diag["light_beyond_bend_on_prior"] = True
        elif params.max_light_beyond_bend > 0 and beyond > level:
            # a round turn the trace makes between two filaments whose ends
            # meet (the "<"): their merged ends go on beyond the turn
            diag["corner"] = True
            diag["best_guess_rc"] = points
            return None, "ambiguous", float(skeleton_length), diag
    sigma_fit = rinfo.get("psf_sigma_px", float("nan"))
    if (not rinfo.get("snr", 0.0) >= params.min_snr) or (
            math.isfinite(sigma_fit) and sigma_fit > params.max_profile_sigma_px):
        status = "out_of_focus"
    return points, status, float(skeleton_length), diag


def _is_prior_filament(points: np.ndarray, prior: Prior | None, params: CenterlineParams,
                       diag: dict | None = None) -> bool:
    """Whether a trace is the prior's filament alone, so that it cannot be two filaments meeting.

    Two filaments meeting in a "<" and traced as one are as long as both
    arms together; each arm is a filament of at least ``min_length_px``.
    A trace as long as the prior's filament (the track's robust length)
    within half that, running along the prior (the mean distance from each
    to the nearest point of the other at most ``2 prior_match_radius_px``:
    the filament moves between frames, a dynein-driven microtubule by up to
    5 px), holds no second filament's arm: it would have to be at least
    ``min_length_px`` longer, or leave the prior's course for that length.
    """
    if prior is None or len(points) < 2 or not prior.length_px > 0:
        return False
    prior_pts = np.asarray(prior.points_rc, dtype=float)
    excess = contour_length(points) - prior.length_px
    reach = 2.0 * params.prior_match_radius_px
    dist = max(mean_nearest_distance(points, prior_pts), mean_nearest_distance(prior_pts, points))
    if diag is not None:
        diag["vs_prior_px"] = (round(float(excess), 1), round(dist, 2))
    return bool(abs(excess) <= 0.5 * params.min_length_px and dist <= reach)


def _beyond_junctions(strands: list, nodes, reach_px: float = 15.0) -> list:
    """Where strands that stop at a junction would go on beyond it (px points).

    A skeleton branch ends at the junction, but its filament may go on
    beyond it inside the band the mask merged (a shallow crossing: the two
    lines stay within the PSF for ``(2.5 sigma + 1) / sin(angle)`` px, 8 px
    at 30 deg), or it may stop there (a T). Either way its light may lie
    along its end tangent up to ``reach_px`` (15 px, 1.5 um) on: those
    points join the other strands, so that the path's profiles near them
    get no weight (the smoothing bridges them). Strands ending elsewhere
    add nothing.
    """
    nodes = np.asarray(nodes, dtype=float).reshape(-1, 2)
    if not len(nodes):
        return []
    out = []
    steps = np.arange(1.0, reach_px + 0.5, 1.0)[:, None]
    for strand in strands:
        s = np.asarray(strand, dtype=float)
        if len(s) < 4:
            continue
        for end, inner in ((s[0], s[min(5, len(s) - 1)]), (s[-1], s[max(len(s) - 6, 0)])):
            if np.min(np.hypot(nodes[:, 0] - end[0], nodes[:, 1] - end[1])) > 3.0:
                continue
            direction = end - inner
            norm = math.hypot(direction[0], direction[1])
            if norm < 1e-9:
                continue
            out.extend(end + steps * (direction / norm))
    return out


def dark_stretch(signal: np.ndarray, points: np.ndarray, amplitude: float, psf_sigma: float) -> float:
    """Longest stretch of a centreline (px) that runs where the frame holds no line.

    The raw signal is read on the centreline and 1 px either side along the
    normal (weights 1/4, 1/2, 1/4; a line centred there gives 0.87 of its
    amplitude for a 1.3 px PSF) and median-filtered over 5 points; a
    stretch where that falls below 0.3 of the fitted amplitude
    (``amplitude``) has no filament under it. At SNR 2 (the lowest the
    stage accepts) the filtered noise is about 0.15 of the amplitude, so a
    line's own points stay above 0.3 by about 4 sigma. The last
    ``2 sigma + 1`` px at each end (where an end fit's half-maximum lies)
    are not read. 0 when nothing is dark (or without an amplitude).
    """
    pts = np.asarray(points, dtype=float)
    if not (math.isfinite(amplitude) and amplitude > 0) or len(pts) < 7:
        return 0.0
    if not math.isfinite(psf_sigma) or psf_sigma <= 0:
        psf_sigma = 1.5
    s = arclength(pts)
    inner = (s > 2.0 * psf_sigma + 1.0) & (s < s[-1] - 2.0 * psf_sigma - 1.0)
    if not inner.any():
        return 0.0
    t = np.gradient(pts, axis=0)
    t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-12)[:, None]
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
    img = np.asarray(signal, dtype=np.float32)
    value = 0.5 * _remap(img, pts[:, 0], pts[:, 1])
    for side in (-1.0, 1.0):
        q = pts + side * nrm
        value += 0.25 * _remap(img, q[:, 0], q[:, 1])
    dark = (_running_median(value, 5) < 0.3 * amplitude) & inner
    longest = 0.0
    for a, b in _runs(dark):
        longest = max(longest, float(s[b - 1] - s[a]) + float(np.median(np.diff(s))))
    return longest


def light_beyond_bends(signal: np.ndarray, points: np.ndarray, psf_sigma: float,
                       amplitude: float = float("nan"), min_turn_deg: float = 45.0) -> float:
    """Brightest light just outside the centreline's tight bends that the centreline does not explain (signal units).

    At every point of a bend tighter than ``4 sigma`` in radius (0.54 um
    for a 1.3 px PSF; every fold of the benchmarks' hairpins, and the round
    turn a trace makes between two filaments meeting in a "<"), at least
    ``3 sigma + 3`` px from either end, the raw signal is averaged over
    ``2.5-4 sigma`` outwards along the normal, away from the centre of
    curvature. Outside a fold of one filament nothing of it lies nearer
    than the fold itself (the outside of a bend is convex), so a blurred
    line leaves there at most ``exp(-2.5^2 / 2) = 4 %`` of its amplitude;
    the merged ends of two filaments meeting in a "<" go on beyond the
    turn with about twice the amplitude. Returns the largest of those
    means; NaN without a tight bend.

    Another part of the same centreline may lie there: a loop's arm
    crossing just beyond the bend, the other arm of a wavy filament
    passing outside it (mt_dynein_loops frames 18, 24-26, 37-39, where the
    light read 0.4-1.8 of the amplitude). With the line's ``amplitude``,
    the light such parts put at each sample (a blurred line of that
    amplitude at their distance, ``A exp(-d^2 / 2 sigma^2)``) is taken off
    before the largest is taken: what is left is light the trace does not
    explain. The parts within ``4 pi sigma`` of arclength of the bend (its
    own arc, whose light the 4 % bound allows for) are not counted. A "<"
    traced round its corner leaves its merged ends' stem, which is on no
    part of the trace, as it was.

    A bend is a stretch of tight curvature of one sign that turns the trace
    by at least ``min_turn_deg`` (deg): a "<" corner turns it by more than
    90 deg, a fold by about 180. A stretch turning it less is a wiggle on a
    straight run, whose outside may face the filament's own other arm.
    """
    pts = np.asarray(points, dtype=float)
    if not math.isfinite(psf_sigma) or psf_sigma <= 0:
        psf_sigma = 1.5
    if len(pts) < 9:
        return float("nan")
    s = arclength(pts)
    _, kappa = curvature(pts)
    k_vertex = np.zeros(len(pts))
    k_vertex[1:-1] = 0.5 * (np.abs(kappa[:-1]) + np.abs(kappa[1:]))
    signed = np.zeros(len(pts))
    signed[1:-1] = 0.5 * (kappa[:-1] + kappa[1:])
    end_zone = 3.0 * psf_sigma + 3.0
    h = 3
    idx = np.arange(h, len(pts) - h)
    tight = k_vertex[idx] * 4.0 * psf_sigma > 1.0
    # (bends: see the docstring; a 0.45 um hairpin's arm wiggled beside its
    # apex, one point turning it by 13 deg, and read the other arm at 0.91)
    # the segments' own angles: shape.tangent_angles drops repeated points,
    # which would shift its indices against the vertices'
    step = pts[1:] - pts[:-1]
    theta = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))  # of segment i, from point i to i + 1
    sign = np.sign(signed[idx])
    turning = np.zeros(len(idx))
    for a, b in _runs(tight):
        cuts = [a] + [k for k in range(a + 1, b) if sign[k] != sign[k - 1]] + [b]
        for lo, hi in zip(cuts[:-1], cuts[1:]):
            # vertices idx[lo] .. idx[hi - 1]: from the segment before the first to the one after the last
            turning[lo:hi] = abs(theta[idx[hi - 1]] - theta[idx[lo] - 1])
    idx = idx[tight & (turning >= math.radians(min_turn_deg)) & (s[idx] > end_zone) & (s[idx] < s[-1] - end_zone)]
    if not len(idx):
        return float("nan")
    inward = 0.5 * (pts[idx - h] + pts[idx + h]) - pts[idx]
    outward = -inward / np.maximum(np.hypot(inward[:, 0], inward[:, 1]), 1e-9)[:, None]
    d = np.linspace(2.5, 4.0, 4) * psf_sigma
    rows = pts[idx, 0][:, None] + d[None, :] * outward[:, 0][:, None]
    cols = pts[idx, 1][:, None] + d[None, :] * outward[:, 1][:, None]
    light = _remap(np.asarray(signal, dtype=np.float32), rows, cols)
    if math.isfinite(amplitude) and amplitude > 0:
        # the trace's own light at each sample, from its parts away from the bend
        own_arc = 4.0 * math.pi * psf_sigma
        dense = _uniform(pts, 0.5, min_points=2)
        s_dense = arclength(dense)
        for i, k in enumerate(idx):
            far = np.abs(s_dense - s[k]) > own_arc
            if not far.any():
                continue
            dr = rows[i][:, None] - dense[far, 0][None, :]
            dc = cols[i][:, None] - dense[far, 1][None, :]
            d2 = np.min(dr * dr + dc * dc, axis=1)
            light[i] -= amplitude * np.exp(-0.5 * d2 / psf_sigma**2)
    return float(np.max(light.mean(axis=1)))


def end_touches_body(points: np.ndarray, psf_sigma: float) -> int:
    """How many ends of a centreline point into (or lie on) the filament's own body.

    An end curling round onto its own body ('6', 'P', the end of a loop) has
    its end fit read the body's light as its own continuation, so its length
    cannot be measured. An end touches when its end point, or the ray
    continuing it along its end tangent over ``3 sigma + 3`` px (the part of
    the end fit's window, see :func:`fit_end`, where the fitted edge's own
    light still is), comes within ``sigma + 1`` px of a part of the
    centreline more than ``4 (sigma + 1)`` px plus the ray's length of
    arclength away (so not its own neighbourhood); so does an end whose
    last ``3 sigma + 3`` px cross the body (the end fit ran on across it).
    The arms of a hairpin
    lie beside each other, parallel: the ray runs along the other arm, at
    the arm separation, and the end does not touch unless the arms are
    closer than ``sigma + 1`` (0.24 um for a 1.3 px PSF at 0.103 um/px,
    under the 0.45 um the benchmarks hold). An end 1.5 um from the body,
    pointing at it (a J of a beating microtubule), is left alone.
    """
    pts = np.asarray(points, dtype=float)
    if not math.isfinite(psf_sigma) or psf_sigma <= 0:
        psf_sigma = 1.5
    s = arclength(pts)
    reach = psf_sigma + 1.0
    ray_len = 3.0 * psf_sigma + 3.0
    exclude = 4.0 * reach + ray_len
    count = 0
    for which in ("first", "last"):
        seq, sq = (pts, s) if which == "last" else (pts[::-1], s[-1] - s[::-1])
        far = seq[sq < sq[-1] - exclude]
        if not len(far):
            continue
        back = min(3.0, 0.5 * sq[-1])
        p_back = np.array([np.interp(sq[-1] - back, sq, seq[:, 0]), np.interp(sq[-1] - back, sq, seq[:, 1])])
        t = seq[-1] - p_back
        t /= max(math.hypot(t[0], t[1]), 1e-9)
        ray = seq[-1] + np.arange(0.0, ray_len + 1e-9, 0.5)[:, None] * t
        # and the end's own last ray_len px: an end fit that ran on across
        # the body ends beyond it, its ray pointing away (end curl, 12/3
        # frames 4, 6, 7, 9: ok or refused by length, 7-10 % long)
        ray = np.vstack([seq[sq >= sq[-1] - ray_len], ray])
        d = np.hypot(ray[:, None, 0] - far[None, :, 0], ray[:, None, 1] - far[None, :, 1])
        if d.min() <= reach:
            count += 1
    return count


def unexplained_ridge(signal: np.ndarray, points: np.ndarray, other_strands: list, mask_crop: np.ndarray,
                      offset_rc, noise_sigma: float, params: CenterlineParams,
                      psf_sigma: float | None = None) -> tuple[float, bool]:
    """Longest piece of ridge in an object that the traced centreline does not explain.

    The object's line points (:func:`actintrack.ridge.ridge_points` on the
    raw frame minus background, at the PSF scale, inside the object's mask
    grown by one pixel) must each lie within ``ridge_explain_px`` of the
    centreline, or within 2.5 px of a strand of the skeleton graph the path
    leaves to something else (``other_strands``: another object crossing or
    touching the filament, a side branch; the pruned spurs are not among
    them),
    or up to 3 px straight on beyond one of the centreline's ends. What is left is
    light of a strand the trace does not claim: where the threshold mask
    merged two strands into one band (a hook lying beside its own body, the
    arms of a tight hairpin), the skeleton runs down the band and the
    centreline follows one arm or the middle; the raw frame's ridges show
    both arms.

    A straight piece that crosses the filament's course at more than 50 deg
    is something else lying across it and does not count.

    With ``psf_sigma`` (px; given for the fold tracer's traces, which a
    model of the whole object's light placed), line points beside a bend
    tighter than the detector resolves are the bend's own light: where the
    centreline's radius of curvature is below twice the width of the line
    the detector sees (``w = sqrt(ridge_sigma_px^2 + psf_sigma^2)``), the
    Hessian there is that of a blob, not of a line, and its line points run
    across the fold's apex. Those within ``2 w`` of the apex (its samples
    and ``w`` of arclength either side) count as explained whatever their
    direction (bench_topology hairpin 0.45 um: apex radius 2.2 px, 10 px of
    such points refused the right trace).

    Returns the pixel count of the largest 8-connected unexplained piece
    (about its length in px) and whether it lies beside the centreline
    (within 8 px: a strand of the filament itself, rather than something
    else).
    """
    from scipy.spatial import cKDTree

    from ..ridge import RidgeParams, ridge_points

    r0, c0 = (int(v) for v in offset_rc)
    h, w = mask_crop.shape
    ridges = ridge_points(signal, (r0, c0, r0 + h, c0 + w), noise_sigma,
                          RidgeParams(sigma_px=params.ridge_sigma_px, high_snr=params.ridge_high_snr,
                                      low_snr=params.ridge_low_snr))
    if not len(ridges.rc):
        return 0.0, False
    grown = cv2.dilate(mask_crop.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    local = ridges.pixel_rc - (r0, c0)
    in_object = grown[local[:, 0], local[:, 1]]
    dense = _uniform(np.asarray(points, dtype=float), 0.25, min_points=2)
    d_line, nearest = cKDTree(dense).query(ridges.rc)
    tangents = np.gradient(dense, axis=0)
    tangents /= np.maximum(np.hypot(tangents[:, 0], tangents[:, 1]), 1e-12)[:, None]
    # near the centreline *and* running along it: a trace that zigzags
    # between two unresolved arms passes near both arms' line points, but
    # across them
    along = np.abs(np.sum(tangents[nearest] * ridges.tangent, axis=1)) >= math.cos(math.radians(35.0))
    explained = (d_line <= params.ridge_explain_px) & along
    if psf_sigma is not None and math.isfinite(psf_sigma) and psf_sigma > 0 and len(dense) >= 5:
        width = math.sqrt(params.ridge_sigma_px**2 + psf_sigma**2)
        pts = np.asarray(points, dtype=float)
        s_mid, kappa = curvature(pts)
        tight = np.abs(np.nan_to_num(kappa)) * 2.0 * width > 1.0
        if tight.any():
            s_dense = arclength(dense)
            # the apex: w of arclength either side of a tight stretch
            near_tight = np.min(np.abs(s_dense[:, None] - s_mid[tight][None, :]), axis=1) <= width
            explained |= near_tight[nearest] & (d_line <= 2.0 * width)
    # just beyond the ends, straight on (the end fit may stop a pixel or
    # two short of where the detector still sees a ridge)
    for end, inner in ((dense[0], dense[min(8, len(dense) - 1)]), (dense[-1], dense[max(len(dense) - 9, 0)])):
        out = end - inner
        out /= max(math.hypot(out[0], out[1]), 1e-12)
        rel = ridges.rc - end
        ahead = rel @ out
        lateral = np.abs(rel[:, 0] * out[1] - rel[:, 1] * out[0])
        explained |= (ahead >= 0) & (ahead <= 3.0) & (lateral <= params.ridge_explain_px)
    if other_strands:
        other = np.vstack([np.asarray(e, dtype=float) for e in other_strands])
        d_other, _ = cKDTree(other).query(ridges.rc)
        explained |= d_other <= 2.5
    left = in_object & ~explained
    if not left.any():
        return 0.0, False
    canvas = np.zeros((h, w), np.uint8)
    canvas[local[left, 0], local[left, 1]] = 1
    # Line points of one ridge can skip a pixel (the sub-pixel maximum falls
    # between two pixel centres): link across one-pixel gaps, then count the
    # points themselves.
    bridged = cv2.dilate(canvas, np.ones((3, 3), np.uint8))
    n_lab, lab = cv2.connectedComponents(bridged, connectivity=8)
    piece_of = lab[local[left, 0], local[left, 1]]
    sizes = np.bincount(piece_of, minlength=n_lab)
    left_rc, left_near, left_d = ridges.rc[left], nearest[left], d_line[left]
    longest, beside = 0.0, False
    for piece in np.argsort(sizes)[::-1]:
        if piece == 0 or sizes[piece] <= longest:
            break
        members = piece_of == piece
        if sizes[piece] >= 3:
            # A straight piece (its points' second principal axis under 0.4
            # of the first; a short bright rod's end adds a kink) crossing the filament's course at more than
            # 50 deg is something else lying across it (debris, another
            # filament whose skeleton was pruned to stubs), not a strand of
            # this one: the filament's own strands (a hook, the other arm of
            # a fold) run along its course. The course is the chord of the
            # centreline over +-10 px around the piece, which a trace
            # zigzagging between two unresolved arms still follows.
            pts = left_rc[members]
            centred = pts - pts.mean(axis=0)
            _, sv, vt = np.linalg.svd(centred, full_matrices=False)
            i = int(np.median(left_near[members]))
            chord = dense[min(i + 40, len(dense) - 1)] - dense[max(i - 40, 0)]
            chord /= max(math.hypot(chord[0], chord[1]), 1e-12)
            straight = sv[1] < 0.4 * sv[0]  # a curved piece (a fold's apex, sv ratio 0.6-0.7) is the filament's own
            if straight and abs(float(vt[0] @ chord)) < math.cos(math.radians(50.0)):
                continue
        longest = float(sizes[piece])
        beside = bool(np.median(left_d[members]) <= 8.0)
    return longest, beside


def _orient_like(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Reverse ``points`` if that brings its ends closer to the reference's ends."""
    same = np.hypot(*(points[0] - reference[0])) + np.hypot(*(points[-1] - reference[-1]))
    swapped = np.hypot(*(points[0] - reference[-1])) + np.hypot(*(points[-1] - reference[0]))
    return points[::-1].copy() if swapped < same else points


def detect_filaments(frame: np.ndarray, segment_params: SegmentParams | None = None,
                     centerline_params: CenterlineParams | None = None,
                     priors: list | None = None,
                     segmentation: Segmentation | None = None) -> list:
    """Every object of a frame, with a centreline where one can be trusted.

    Parameters
    ----------
    frame : (ny, nx) array
        Raw frame (counts).
    segment_params : SegmentParams, optional
    centerline_params : CenterlineParams, optional
    priors : list of Prior, optional
        Known filaments from earlier frames. A prior applies to the object on
        which at least ``prior_min_overlap`` of its points fall; it then picks
        the path through junctions, orients the centreline like itself, and
        a fitted length off by more than ``length_tolerance`` is not ``ok``
        (``self_contact`` if shorter: the filament folded onto itself;
        ``ambiguous`` if longer: it merged with something).
    segmentation : Segmentation, optional
        Reuse a segmentation of this frame.

    Returns
    -------
    list of Detection
        One per labelled object, in label order.
    """
    segment_params = segment_params or SegmentParams()
    params = centerline_params or CenterlineParams()
    if segmentation is None:
        segmentation = segment_frame(frame, segment_params)
    raw = segmentation.float_image_of(frame)
    if raw is None:
        raw = as_float_image(frame)
    background = segmentation.background
    signal = subtract_images(raw, background) if background is not None else raw - np.float32(np.median(raw))
    labels = segmentation.labels
    ny, nx = labels.shape
    n_obj = int(labels.max()) if labels.size else 0
    if n_obj == 0:
        return []
    matches = _match_priors(labels, priors or [], params.prior_match_radius_px, params.prior_min_overlap)
    if segmentation.bboxes is not None and len(segmentation.bboxes) == n_obj + 1:
        boxes = [tuple(int(v) for v in row) for row in segmentation.bboxes]
    else:
        boxes = _bounding_boxes(labels, n_obj)
    detections = []
    margin = params.border_margin_px
    for lab in range(1, n_obj + 1):
        r0, c0, r1, c1 = boxes[lab]
        crop_labels = labels[r0:r1, c0:c1]
        mask = crop_labels == lab
        area = int(mask.sum())
        weights = np.clip(segmentation.smoothed[r0:r1, c0:c1], 0, None) * mask
        total = float(weights.sum())
        rr, cc = np.nonzero(mask)
        if total > 0:
            com = (float((weights[rr, cc] * rr).sum() / total) + r0, float((weights[rr, cc] * cc).sum() / total) + c0)
        else:
            com = (float(rr.mean()) + r0, float(cc.mean()) + c0)
        touches = bool(r0 < margin or c0 < margin or r1 > ny - margin or c1 > nx - margin)
        skel = segmentation.skeleton[r0:r1, c0:c1] & mask
        match = matches.get(lab)
        prior = priors[match[0]] if match else None
        points, status, skel_len, diag = trace_object(
            signal, skel, (r0, c0), area, segmentation.noise_sigma, params, prior,
            mask_crop=mask, smoothed_crop=segmentation.smoothed[r0:r1, c0:c1],
            threshold=segmentation.threshold, blur_sigma_px=segment_params.blur_sigma_px)
        if match:
            diag["prior_overlap"] = round(match[1], 3)
            if match[2]:
                diag["competing_priors"] = match[2]
        points, status = _against_prior(points, status, diag, prior, params)
        partners = diag.pop("partners", [])
        own = [(points, status, skel_len, diag, match[0] if match else None, prior)]
        taken = {match[0]} if match else set()
        # a foot only the trail's prior vouches for is a filament of its own
        # only where it is known as one (a prior of its own runs along it)
        partners = [spec for spec in partners if not spec.get("needs_prior") or _prior_along(
            spec["points"], priors or [], taken, params.prior_match_radius_px) is not None]
        for spec in partners:
            # each crossing partner: its own trace, judged by the same rules,
            # with the prior that runs along it (not the one the object's
            # chosen filament took)
            p_index = _prior_along(spec["points"], priors or [], taken, params.prior_match_radius_px)
            p_prior = priors[p_index] if p_index is not None else None
            if p_index is not None:
                taken.add(p_index)
            p_diag: dict = {"crossing_partner": True}
            # the filaments traced already explain their light by their
            # refined centrelines (the skeleton's edges stop short of the
            # junction)
            traced = [q if q is not None else d.get("best_guess_rc") for q, _, _, d, _, _ in own]
            p_signal = signal
            # the filament the foot ends on: its trace, or its best guess
            # where only light it did not claim refused it (that light may
            # be the foot's own end, beyond the junction)
            main_line = own[0][0] if own[0][0] is not None else (
                own[0][3].get("best_guess_rc") if own[0][3].get("refused_for") == "unexplained_ridge" else None)
            if "contact_rc" in spec and main_line is not None:
                # A foot ending on (or in the band of) a filament traced
                # already: its end fit would read that filament's light as
                # its own continuation (at 30 deg the two lines stay within
                # the PSF for ~1 um, and the end ran on to the other's line
                # wherever it truly ended). It is traced on what that
                # filament's light model leaves, so that its end is where
                # its own light ends: before the line, on it, or beyond it.
                p_signal = explain_away(signal, main_line, own[0][3].get("amplitude", float("nan")),
                                        own[0][3].get("psf_sigma_px", float("nan")), spec["points"])
                if p_signal is not signal:
                    p_diag["explained_away"] = True
            p_points, p_status, p_len, p_diag = trace_path(
                p_signal, spec["points"], spec["crossing_nodes"], spec["pruned"],
                spec["other_strands_rc"] + [q for q in traced if q is not None],
                contour_length(spec["points"]), p_diag, segmentation.noise_sigma, params, (r0, c0),
                mask_crop=mask, smoothed_crop=segmentation.smoothed[r0:r1, c0:c1],
                threshold=segmentation.threshold, blur_sigma_px=segment_params.blur_sigma_px)
            if ("contact_rc" in spec and p_points is not None and own[0][0] is None and p_index is not None
                    and main_line is not None):
                # The foot is a filament known from earlier frames, and
                # traced right on its own light; the light that refused the
                # filament it ends on may be this foot's end beyond the
                # junction (an overhang of a shallow crossing that the
                # skeleton pruned as a spur): that filament is judged again
                # with the foot's centreline as another's strand.
                own[0] = _judge_again(signal, own[0], [spec["points"], p_points], segmentation.noise_sigma,
                                      params, (r0, c0), mask)
            if ("contact_rc" in spec and p_status == "ok" and p_diag.get("explained_away") and own[0][0] is not None
                    and own[0][3].get("_retrace") is not None):
                # The foot's end beyond the junction (an overhang the
                # skeleton pruned, a shallow crossing's end in the band) lay
                # in the light the filament it ends on was traced on, and
                # pulled its profiles into a kink (X 30 deg 12/1 frame 8: ok
                # with E 1.4 for a straight rod). That filament is traced
                # again on what the foot's light model leaves, by the same
                # rules.
                own[0] = _trace_again(signal, own[0], p_points, p_diag, segmentation.noise_sigma, params, (r0, c0),
                                      mask, segmentation, segment_params)
            if "contact_rc" in spec and p_points is not None:
                p_diag["contact_end"] = True
                if own[0][0] is None:
                    # A foot ends on a filament traced as one; where that
                    # trace was refused (its end in a thick band, a loop),
                    # the "foot" may be its own end touching its body (an
                    # "R", mt_wavy_noisy frame 32): not a filament of its own.
                    p_diag["best_guess_rc"], p_points, p_status = p_points, None, "ambiguous"
                elif not p_diag.get("explained_away"):
                    # (a foot traced on what the other's light model leaves
                    # ends where its own light ends: nothing to cut)
                    p_points = end_on_line(p_points, spec["contact_rc"], own[0][0],
                                           p_diag.get("psf_sigma_px", params.psf_sigma_px or 1.5), p_diag)
            own.append((p_points, p_status, p_len, p_diag, p_index, p_prior))
        for c_index in (match[2] if match else ()):
            # another known filament in this object that no trace has taken
            # (the object's chosen one failed, or this one touches it in a
            # T): its own trail through the graph, chosen by its prior
            if c_index in taken:
                continue
            taken.add(c_index)
            c_prior = priors[c_index]
            c_points, c_status, c_len, c_diag = trace_object(
                signal, skel, (r0, c0), area, segmentation.noise_sigma, params, c_prior,
                mask_crop=mask, smoothed_crop=segmentation.smoothed[r0:r1, c0:c1],
                threshold=segmentation.threshold, blur_sigma_px=segment_params.blur_sigma_px)
            c_diag.pop("partners", None)
            if c_points is not None and any(
                    q is not None and mean_nearest_distance(c_points, q) < 2.0 for q, *_ in own):
                continue  # the same filament as one traced already
            own.append((c_points, c_status, c_len, c_diag, c_index, c_prior))
            partners.append({"points": c_diag.get("best_guess_rc", c_points)})
        for k, (points, status, skel_len, diag, prior_index, prior) in enumerate(own):
            if k > 0:
                points, status = _against_prior(points, status, diag, prior, params)
            touches_k = touches or bool(diag.get("left_image"))
            if touches_k and status not in ("too_small",):
                if status in ("ambiguous", "self_contact"):
                    diag["unresolved"] = status
                status = "touches_border"
            com_k = com
            if len(own) > 1:
                # several filaments in one object: each its own centre (its
                # centreline's, or its skeleton path's when not traced), not
                # the object's
                line = points if points is not None else (
                    partners[k - 1]["points"] if k > 0 else diag.get("best_guess_rc"))
                if line is not None and len(line) >= 2:
                    c = center_of_mass(np.asarray(line, dtype=float))
                    com_k = (float(c[0]), float(c[1]))
                diag["filaments_in_object"] = len(own)
            diag.pop("_retrace", None)
            detections.append(Detection(
                label=lab, points_rc=points, status=status, com_rc=com_k, area_px=area,
                bbox=(r0, c0, r1, c1), mask=mask, skeleton_length_px=float(skel_len),
                touches_border=touches_k, prior_index=prior_index, diagnostics=diag))
    return detections


def _against_prior(points, status: str, diag: dict, prior, params: CenterlineParams):
    """A trace oriented like its prior and checked against the prior's length: (points, status).

    A fitted length off the prior's by more than ``length_tolerance`` is
    not ``ok``: ``self_contact`` if shorter (the filament folded onto
    itself), ``ambiguous`` if longer (it merged with something); its trace
    is kept as ``best_guess_rc``.
    """
    if points is None or prior is None:
        return points, status
    points = _orient_like(points, np.asarray(prior.points_rc, dtype=float))
    rel = (contour_length(points) - prior.length_px) / prior.length_px
    diag["length_vs_prior"] = round(rel, 4)
    if status == "ok" and abs(rel) > params.length_tolerance:
        diag["best_guess_rc"] = points
        return None, "self_contact" if rel < 0 else "ambiguous"
    return points, status


def _trace_again(signal, entry: tuple, foot: np.ndarray, foot_diag: dict, noise_sigma: float,
                 params: CenterlineParams, offset_rc, mask_crop, segmentation, segment_params) -> tuple:
    """An object's filament traced again on the frame less a foot's light model (see :func:`explain_away`).

    ``entry`` as in :func:`_judge_again`; its diagnostics hold the path
    and strands of its first trace (``_retrace``). The new trace is judged
    by the same rules and its prior's length; it replaces the first one,
    whatever its status (it explains the light better).
    """
    _, _, _, diag, prior_index, prior = entry
    path, crossing_nodes, pruned, other_strands, skeleton_length = diag["_retrace"]
    residual = explain_away(signal, foot, foot_diag.get("amplitude", float("nan")),
                            foot_diag.get("psf_sigma_px", float("nan")), path)
    if residual is signal:
        return entry
    r0, c0 = offset_rc
    r1, c1 = r0 + mask_crop.shape[0], c0 + mask_crop.shape[1]
    keep = {k: v for k, v in diag.items() if k in (
        "n_junctions", "n_edges", "crossing_overlaps", "junction_margins_deg", "n_candidates",
        "n_cornered_candidates", "prior_cost", "prior_cost_margin", "trail_vs_prior", "self_crossings",
        "crossing_nodes", "stem_light_ratio", "prior_overlap", "competing_priors")}
    keep["traced_again"] = True
    points, status, skel_len, new_diag = trace_path(
        residual, path, crossing_nodes, pruned, other_strands + [foot], skeleton_length, keep, noise_sigma, params,
        offset_rc, mask_crop, segmentation.smoothed[r0:r1, c0:c1], segmentation.threshold,
        segment_params.blur_sigma_px, prior=prior)
    points, status = _against_prior(points, status, new_diag, prior, params)
    return points, status, skel_len, new_diag, prior_index, prior


def _judge_again(signal, entry: tuple, strands: list, noise_sigma: float, params: CenterlineParams, offset_rc,
                 mask_crop) -> tuple:
    """An object's filament refused for an unexplained ridge, judged again with more strands explained.

    ``entry`` is ``(points, status, skeleton_length, diag, prior_index,
    prior)`` as :func:`detect_filaments` collects them; its best guess is
    judged by :func:`judge_trace` with ``strands`` (px point lists) as other
    filaments' light, and checked against its prior's length as any trace.
    Returns the entry, changed only where the trace is ``ok`` now.
    """
    _, status, skel_len, diag, prior_index, prior = entry
    guess = diag.get("best_guess_rc")
    if guess is None:
        return entry
    trial = {k: v for k, v in diag.items() if k not in ("best_guess_rc", "refused_for")}
    points, new_status, _, trial = judge_trace(signal, guess, diag, strands, skel_len, trial, noise_sigma, params,
                                               offset_rc, mask_crop, prior=prior)
    if new_status != "ok" or points is None:
        return entry
    points, new_status = _against_prior(points, new_status, trial, prior, params)
    if new_status != "ok":
        return entry
    trial["judged_with_partner"] = True
    return points, "ok", skel_len, trial, prior_index, prior


def explain_away(signal: np.ndarray, line: np.ndarray, amplitude: float, psf_sigma: float, around: np.ndarray,
                 pad_px: float = 20.0) -> np.ndarray:
    """The signal less a traced filament's light model, near a path.

    The model is the centreline ``line`` (px) blurred by the PSF: a line
    density of points 0.25 px apart, splatted onto the pixel grid and
    convolved with a Gaussian of ``psf_sigma``, scaled so that along the
    line it is the fitted ``amplitude`` across the line's profile
    (``A exp(-d^2 / 2 sigma^2)``, the profile fits' model,
    :func:`actintrack.centerline.refine._gaussian_fits`), and at the line's
    ends it falls to half at the end point as a blurred end does. It is
    taken off a copy of ``signal`` in the box of ``around`` (px points)
    padded by ``pad_px``; the rest of the frame is left as it is. Returns
    ``signal`` itself when the amplitude or the PSF is not known.
    """
    from scipy.ndimage import gaussian_filter

    if not (math.isfinite(amplitude) and amplitude > 0 and math.isfinite(psf_sigma) and psf_sigma > 0):
        return signal
    ny, nx = signal.shape
    pts = np.asarray(around, dtype=float)
    r0, c0 = (np.floor(pts.min(axis=0) - pad_px)).astype(int).clip(0)
    r1 = int(min(ny, math.ceil(pts[:, 0].max() + pad_px) + 1))
    c1 = int(min(nx, math.ceil(pts[:, 1].max() + pad_px) + 1))
    if r1 <= r0 or c1 <= c0:
        return signal
    # the model's light within 4 sigma of the box: the line's points that
    # far outside it add to it too
    m = int(math.ceil(4.0 * psf_sigma)) + 1
    h, w = r1 - r0 + 2 * m, c1 - c0 + 2 * m
    step = 0.25
    dense = _uniform(np.asarray(line, dtype=float), step, min_points=2)
    local = dense - (r0 - m, c0 - m)
    keep = (local[:, 0] >= 0) & (local[:, 0] < h - 1) & (local[:, 1] >= 0) & (local[:, 1] < w - 1)
    local = local[keep]
    if not len(local):
        return signal
    density = np.zeros((h, w))
    i, j = np.floor(local[:, 0]).astype(int), np.floor(local[:, 1]).astype(int)
    fr, fc = local[:, 0] - i, local[:, 1] - j
    for di, dj, wt in ((0, 0, (1 - fr) * (1 - fc)), (1, 0, fr * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 1, fr * fc)):
        np.add.at(density, (i + di, j + dj), step * wt)
    # a line of unit density blurred by a 2D Gaussian peaks at 1 / (sqrt(2 pi) sigma)
    model = gaussian_filter(density, psf_sigma, mode="constant", truncate=4.0) * (
        amplitude * math.sqrt(2.0 * math.pi) * psf_sigma)
    out = np.array(signal, dtype=np.float32, copy=True)
    out[r0:r1, c0:c1] -= model[m:m + r1 - r0, m:m + c1 - c0].astype(np.float32)
    return out


def end_on_line(points: np.ndarray, contact_rc, line: np.ndarray, psf_sigma: float, diag: dict | None = None,
                reach_px: float = 12.0) -> np.ndarray:
    """End a foot's centreline where it meets the filament it touches (a T).

    The foot's end fit (:func:`actintrack.centerline.refine.fit_end`) reads
    the other filament's light as its own continuation and runs on across
    it: a line of PSF ``sigma`` crossed at angle ``theta`` falls to half its
    height ``1.18 sigma / sin(theta)`` beyond its centre, where the fitted
    edge then lies. A foot ends on the other's centreline (the filaments
    touch; their diameters, 7-25 nm, are far below a pixel): the end nearer
    ``contact_rc`` is cut at its closest approach to ``line`` within its last
    ``reach_px`` (px) of arclength. Where the fitted end lies further beyond
    than that half-height distance plus 2 px (the end fit's scatter), the
    foot goes on across the line (a crossing whose short overhang the
    skeleton pruned as a spur) and is left as it is, as is a foot that stops
    short of the line.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=float)
    contact = np.asarray(contact_rc, dtype=float)
    flip = np.hypot(*(pts[0] - contact)) < np.hypot(*(pts[-1] - contact))
    seq = pts[::-1] if flip else pts
    s = arclength(seq)
    tail = np.flatnonzero(s >= s[-1] - reach_px)
    dense = _uniform(np.asarray(line, dtype=float), 0.25, min_points=2)
    d, nearest = cKDTree(dense).query(seq[tail])
    i = int(np.argmin(d))
    k = int(tail[i])
    if k >= len(seq) - 1 or k < 2:
        return pts
    foot_t = seq[min(k + 1, len(seq) - 1)] - seq[k - 1]
    j = int(nearest[i])
    line_t = dense[min(j + 4, len(dense) - 1)] - dense[max(j - 4, 0)]
    sin_theta = abs(float(foot_t[0] * line_t[1] - foot_t[1] * line_t[0])) / max(
        math.hypot(*foot_t) * math.hypot(*line_t), 1e-12)
    overshoot = float(s[-1] - s[k])
    if diag is not None:
        diag["contact_overshoot_px"] = round(overshoot, 1)
    if overshoot > 1.18 * psf_sigma / max(sin_theta, 0.3) + 2.0:
        return pts
    cut = seq[: k + 1]
    return (cut[::-1] if flip else cut).copy()


def _prior_along(path: np.ndarray, priors: list, taken: set, radius: float) -> int | None:
    """Index of the prior that runs along a skeleton path (none of ``taken``), or None.

    The prior's points must lie within ``2 radius`` (px, mean) of the path
    and cover at least half of it (the path's points within ``2 radius`` of
    the prior); of several, the closest.
    """
    from scipy.spatial import cKDTree

    best, best_d = None, math.inf
    pts = np.asarray(path, dtype=float)
    tree = cKDTree(pts)
    for i, prior in enumerate(priors):
        if i in taken:
            continue
        q = np.asarray(prior.points_rc, dtype=float)
        d, _ = tree.query(q)
        back, _ = cKDTree(q).query(pts)
        mean = float(np.mean(d))
        if mean <= 2.0 * radius and np.mean(back <= 2.0 * radius) >= 0.5 and mean < best_d:
            best, best_d = i, mean
    return best


def _bounding_boxes(labels: np.ndarray, n_obj: int) -> list:
    """(r0, c0, r1, c1) per label 1..n (index 0 unused)."""
    boxes = [(0, 0, 0, 0)] * (n_obj + 1)
    from scipy import ndimage

    for lab, sl in enumerate(ndimage.find_objects(labels, max_label=n_obj), start=1):
        if sl is not None:
            boxes[lab] = (sl[0].start, sl[1].start, sl[0].stop, sl[1].stop)
    return boxes
