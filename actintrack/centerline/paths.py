"""Paths through the junctions of a skeleton graph: branch pairing by straightness, strands, trails and their judgement."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..shape import arclength, contour_length
from .graph import SkeletonGraph
from .params import CenterlineParams, Prior


def _end_direction(points: np.ndarray, near: float = 2.0, far: float = 8.0) -> np.ndarray:
    """Unit direction leaving the first point of a chain (from ``near`` to ``far`` px in)."""
    s = arclength(points)
    total = s[-1]
    if total <= 0:
        return np.array([0.0, 0.0])
    far = min(far, total)
    near = min(near, 0.4 * far)
    p_near = np.array([np.interp(near, s, points[:, 0]), np.interp(near, s, points[:, 1])])
    p_far = np.array([np.interp(far, s, points[:, 0]), np.interp(far, s, points[:, 1])])
    d = p_far - p_near
    if not np.any(d):
        d = points[-1] - points[0]
    n = np.hypot(*d)
    return d / n if n > 0 else d


def _edge_ends_at(graph: SkeletonGraph, node: int) -> list:
    """``(edge index, end)`` pairs incident to a node; end 0 = the edge's start."""
    ends = []
    for k, e in enumerate(graph.edges):
        if e.a == node:
            ends.append((k, 0))
        if e.b == node:
            ends.append((k, 1))
    return ends


#: The branch directions at a junction are chords from ``_NEAR_PX`` beyond
#: the node (plus a merged node's radius; the skeleton next to a junction is
#: bent by the other branch) over ``_CHORD_PX`` (px).
_NEAR_PX, _CHORD_PX = 3.0, 10.0


#: Two branches leaving one junction lie in one merged band of the mask
#: until their centres are about the band's full width apart (8 px: twice
#: the half width of a line of PSF sigma 1.3 px blurred by 1 px at a few
#: times the threshold); inside it their skeletons are pulled towards each
#: other (px).
_SEPARATE_PX = 8.0
#: How far beyond the near point (px) a merged band is followed.
_BAND_PX = 20.0


def _near_px(graph: SkeletonGraph, k: int, end: int) -> float:
    """Arclength (px) from the node at which edge ``k``'s direction chord starts.

    ``_NEAR_PX`` plus the node's radius, or, where the branch runs inside
    the same merged band as another branch of the node beyond that (a
    node of three branches: at 30 deg the two lines stay within
    ``_SEPARATE_PX`` of each other for 16 px), the first point (within ``_BAND_PX``) at
    which it is ``_SEPARATE_PX`` from every other branch of the node: the skeleton
    inside the band runs between the two lines, and a chord there reads
    both branches bent towards each other (at 30 deg a straight filament's
    passage read 13-22 deg of deflection and the wrong pairing 22-28 deg,
    margins of 2-12 deg, issue 13). A branch too short to leave the band
    by a whole chord keeps the near chord.
    """
    e = graph.edges[k]
    pts = e.points if end == 0 else e.points[::-1]
    node = e.a if end == 0 else e.b
    near = _NEAR_PX + graph.radius.get(node, 0.0)
    s = arclength(pts)
    if s[-1] < near + _CHORD_PX:
        return near
    # Only at a node of three branches: a filament passing and one whose
    # end lies in the band (a "Y"). Where four meet (a crossing, its
    # overlap contracted into the node by merge_crossing_overlaps; an alpha
    # loop's crossing) both filaments part at the node itself, and a chord
    # further out would read a loop's curvature instead of its direction
    # (alpha loop, bench_topology 8/1 frame 0: the pairing went round the
    # loop the wrong way).
    ends = _edge_ends_at(graph, node)
    if len(ends) != 3:
        return near
    others = [graph.edges[j].points for j, _ in ends if j != k]
    if not others:
        return near
    if sum(arclength(graph.edges[j].points)[-1] >= near + _BAND_PX + _CHORD_PX for j, _ in ends) < 2:
        # two filaments lying in a merged band leave it as two long
        # branches at least (the "<"'s arms, a crossing's foot and the
        # filament it ends on); a filament's short end and a speck of
        # debris touching it there (mt_dynein_loops frames 5-6) are not
        # that, and a chord beyond the "band" read the end's own bend
        # (pairing margin 54 -> 6 deg, the frame refused)
        return near
    other = np.vstack(others)
    # the band is looked for over _BAND_PX beyond the near point (a longer
    # one is strands running side by side, not a crossing: the near chord)
    reach = (s >= near) & (s <= min(near + _BAND_PX, s[-1] - _CHORD_PX))
    if not reach.any():
        return near
    head = pts[reach]
    d = np.sqrt(((head[:, None, :] - other[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
    if d[0] >= _SEPARATE_PX:
        return near
    free = np.flatnonzero(d >= _SEPARATE_PX)
    return float(s[reach][free[0]]) if len(free) else near


def _outward(graph: SkeletonGraph, k: int, end: int) -> np.ndarray:
    """Direction in which edge ``k`` leaves its node at ``end`` (see :func:`_near_px`)."""
    e = graph.edges[k]
    pts = e.points if end == 0 else e.points[::-1]
    near = _near_px(graph, k, end)
    return _end_direction(pts, near=near, far=near + _CHORD_PX)


def _outward_point(graph: SkeletonGraph, k: int, end: int) -> np.ndarray:
    """Where :func:`_outward` measures edge ``k``'s direction: the middle of its chord (px)."""
    e = graph.edges[k]
    pts = e.points if end == 0 else e.points[::-1]
    s = arclength(pts)
    at = min(_near_px(graph, k, end) + 0.5 * _CHORD_PX, s[-1])
    return np.array([np.interp(at, s, pts[:, 0]), np.interp(at, s, pts[:, 1])])


def junction_span_px(radius_px: float) -> float:
    """Arclength (px) between the two tangents a passage through a junction compares.

    Each branch's direction is the chord from ``_NEAR_PX + radius`` to
    ``_NEAR_PX + radius + _CHORD_PX`` beyond the node, i.e. the tangent about
    ``_NEAR_PX + radius + _CHORD_PX / 2`` from it; a passage compares two of
    them, on either side.
    """
    return 2.0 * (_NEAR_PX + radius_px + 0.5 * _CHORD_PX)


def junction_bend_bound(params: CenterlineParams, span_px: float, predicted: bool = False) -> float:
    """Largest deflection (rad) one filament can show between the tangents of a junction passage.

    Without a persistence length (``params.lp_px`` None) this is
    ``max_deflection_deg``. With one, it is physics: a filament of
    persistence length ``lp`` lying near a surface is a worm-like chain
    whose tangent angle diffuses along its arclength,
    ``<(theta(s) - theta(0))^2> = s / lp`` (2D), so over the junction's span
    ``s`` (:func:`junction_span_px`) the thermal deflection has the standard
    deviation ``sqrt(s / lp)``. The branch directions themselves are chords of
    a pixel chain over ``_CHORD_PX`` px whose ends are uncertain by about half
    a pixel, so each tangent is off by about ``0.5 sqrt(2) / _CHORD_PX`` rad
    and their difference by ``sqrt(2)`` times that (0.1 rad). The bound is
    ``junction_bend_sigmas`` of their quadrature sum: for actin (lp 17 um) at
    0.103 um/px and a point junction (span 16 px, 1.65 um) 2.5 x 0.33 rad =
    47 deg, about the 50 deg the geometry alone used to take; a microtubule
    (lp of millimetres) bends at most about 15 deg there.

    Flow- and motor-driven bends (a U turn's fold, a dynein-driven loop) are
    far tighter than thermal ones (radii down to 0.2 um: several radians over
    the span), but not random: they persist from frame to frame. Where the
    previous frame's centreline predicts a passage's bend
    (:class:`_PriorBends`), the passage is compared with that prediction
    instead (``predicted``): the two frames' thermal deflections are
    independent (frames lie much further apart than a 2 um segment's
    relaxation time), so the thermal variance doubles.
    """
    if params.lp_px is None or not params.lp_px > 0:
        return math.radians(params.max_deflection_deg)
    tangent_error = math.sqrt(2.0) * 0.5 * math.sqrt(2.0) / _CHORD_PX
    thermal = (2.0 if predicted else 1.0) * span_px / params.lp_px
    return params.junction_bend_sigmas * math.sqrt(thermal + tangent_error**2)


def _best_pairings(dirs: list, max_deflection: float) -> list:
    """All pairings of a junction's branches, sorted by cost.

    Each entry is ``(cost, pairs)``; ``cost`` is the total deflection of the
    pairs plus ``max_deflection`` for every unpaired branch beyond the
    unavoidable one (odd degree), so pairing is preferred while straight.
    """
    n = len(dirs)
    deflection = np.full((n, n), np.inf)
    for i in range(n):
        for j in range(i + 1, n):
            cosang = float(np.clip(-np.dot(dirs[i], dirs[j]), -1.0, 1.0))
            deflection[i, j] = deflection[j, i] = math.acos(cosang)
    results = []

    def recurse(remaining: tuple, pairs: list, cost: float):
        if not remaining:
            results.append((cost, list(pairs)))
            return
        i = remaining[0]
        rest = remaining[1:]
        # leave i unpaired
        recurse(rest, pairs, cost + max_deflection)
        for j in rest:
            if deflection[i, j] <= max_deflection:
                pairs.append((i, j))
                recurse(tuple(x for x in rest if x != j), pairs, cost + deflection[i, j])
                pairs.pop()

    if n <= 8:
        recurse(tuple(range(n)), [], 0.0)
    else:  # pathological: greedy
        order = sorted((deflection[i, j], i, j) for i in range(n) for j in range(i + 1, n))
        used, pairs, cost = set(), [], 0.0
        for d, i, j in order:
            if d <= max_deflection and i not in used and j not in used:
                used.update((i, j))
                pairs.append((i, j))
                cost += d
        cost += (n - 2 * len(pairs)) * max_deflection
        results.append((cost, pairs))
    baseline = (n % 2) * max_deflection
    results = [(c - baseline, p) for c, p in results]
    results.sort(key=lambda item: item[0])
    return results


@dataclass
class _Strand:
    steps: list  # (edge index, reversed?) in order
    nodes: list  # node sequence, len(steps) + 1
    closed: bool = False

    def points(self, graph: SkeletonGraph) -> np.ndarray:
        parts = []
        for k, rev in self.steps:
            p = graph.edges[k].points
            p = p[::-1] if rev else p
            parts.append(p if not parts else p[1:])
        return np.vstack(parts)


def _pair_all(graph: SkeletonGraph, params: CenterlineParams):
    """Pair the branches at every junction; returns (partner map, margins).

    The largest deflection a pair may have is :func:`junction_bend_bound`
    over the node's span (physics when ``lp_px`` is known).
    """
    partner = {}
    margins = {}
    for node, kind in enumerate(graph.kinds):
        if kind != "junction":
            continue
        ends = _edge_ends_at(graph, node)
        if len(ends) < 2:
            continue
        dirs = [_outward(graph, k, end) for k, end in ends]
        bound = junction_bend_bound(params, junction_span_px(graph.radius.get(node, 0.0)))
        options = _best_pairings(dirs, bound)
        best_cost, best_pairs = options[0]
        margin = options[1][0] - best_cost if len(options) > 1 else math.inf
        margins[node] = margin
        for i, j in best_pairs:
            partner[ends[i]] = ends[j]
            partner[ends[j]] = ends[i]
    return partner, margins


def _follow(graph: SkeletonGraph, partner: dict, k: int, rev: bool, used: set) -> _Strand:
    """Follow pairings from edge ``k`` (traversed reversed or not) onwards."""
    e = graph.edges[k]
    start_node = e.b if rev else e.a
    steps, nodes = [], [start_node]
    while True:
        used.add(k)
        steps.append((k, rev))
        e = graph.edges[k]
        node = e.a if rev else e.b
        nodes.append(node)
        arriving_end = (k, 0) if rev else (k, 1)
        nxt = partner.get(arriving_end)
        if nxt is None:
            return _Strand(steps, nodes)
        k2, end2 = nxt
        if k2 in used:
            return _Strand(steps, nodes, closed=(k2 == steps[0][0]))
        k, rev = k2, end2 == 1


def _strands(graph: SkeletonGraph, partner: dict) -> list:
    """Decompose the graph into strands following the pairings."""
    used: set = set()
    strands = []
    # start from free ends (tips, or unpaired branches at junctions)
    for k, e in enumerate(graph.edges):
        for end in (0, 1):
            if k in used:
                break
            if (k, end) not in partner and not (e.a == e.b and graph.kinds[e.a] == "ring"):
                strands.append(_follow(graph, partner, k, rev=(end == 1), used=used))
    for k, e in enumerate(graph.edges):  # closed circuits
        if k not in used:
            s = _follow(graph, partner, k, rev=False, used=used)
            s.closed = True
            strands.append(s)
    return strands


def _strand_length(graph: SkeletonGraph, strand: _Strand) -> float:
    return float(sum(graph.edges[k].length for k, _ in strand.steps))


def _trail_length(graph: SkeletonGraph, strand: _Strand) -> float:
    """Contour length (px) of a strand's skeleton path, smoothed, to compare with a prior's.

    An 8-connected pixel chain is longer than the line it digitises (by up
    to 8 %, at 22.5 deg: each diagonal step counts sqrt 2), which a filament
    of known length cannot afford when trails are told apart by a few
    percent; four passes of [1, 2, 1] / 4 smoothing take the staircase out
    (a rendered 9 um rod: 91.5 px as a chain, 86.0 smoothed, 87.4 true; the
    ends the skeleton misses are added by the caller).
    """
    from .refine import _binomial_smooth

    return float(contour_length(_binomial_smooth(strand.points(graph), 4)))


def _trails(graph: SkeletonGraph, max_trails: int) -> list:
    """Edge-simple trails between tips (each edge at most once), as _Strands."""
    adjacency: dict = {}
    for k, e in enumerate(graph.edges):
        adjacency.setdefault(e.a, []).append((k, False))
        if e.b != e.a:
            adjacency.setdefault(e.b, []).append((k, True))
        else:
            adjacency[e.a].append((k, True))
    tips = [i for i, kind in enumerate(graph.kinds) if kind == "tip"]
    found = []

    def dfs(node, steps, nodes, used):
        if len(found) >= max_trails:
            return
        extended = False
        for k, rev in adjacency.get(node, []):
            if k in used:
                continue
            e = graph.edges[k]
            nxt = e.a if rev else e.b
            used.add(k)
            steps.append((k, rev))
            nodes.append(nxt)
            dfs(nxt, steps, nodes, used)
            nodes.pop()
            steps.pop()
            used.discard(k)
            extended = True
        if steps and (graph.kinds[node] == "tip" or not extended):
            found.append(_Strand(list(steps), list(nodes)))

    for t in tips:
        dfs(t, [], [t], set())
    return found


def _mean_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric mean nearest-point distance between two point sets (px)."""
    a = a[:: max(1, len(a) // 60)]
    b = b[:: max(1, len(b) // 60)]
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    return 0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean())


def _ends_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Summed distance (px) between the two ends of ``a`` and those of ``b``, paired the nearer way."""
    same = np.hypot(*(a[0] - b[0])) + np.hypot(*(a[-1] - b[-1]))
    swapped = np.hypot(*(a[0] - b[-1])) + np.hypot(*(a[-1] - b[0]))
    return float(min(same, swapped))


def _node_pairing(graph: SkeletonGraph, node: int, params: CenterlineParams):
    """(ends, best cost, best pairs, margin) of one junction's branch pairing."""
    ends = _edge_ends_at(graph, node)
    dirs = [_outward(graph, k, end) for k, end in ends]
    options = _best_pairings(dirs, junction_bend_bound(params, junction_span_px(graph.radius.get(node, 0.0))))
    margin = options[1][0] - options[0][0] if len(options) > 1 else math.inf
    return ends, options[0][0], options[0][1], margin


def merge_crossing_overlaps(graph: SkeletonGraph, params: CenterlineParams) -> list:
    """Make the two junctions of a shallow crossing one node where that explains it better (in place).

    Two filaments crossing at a shallow angle stay within the blur of each
    other over a stretch of ``2 w / tan(theta)`` (``w`` the mask's half
    width), which the skeleton turns into one edge between two junctions of
    three branches each (at 30 deg, 12-20 px). Paired at each junction
    alone, the branches are ambiguous (the shared edge's direction is the
    average of the two filaments'); as one node of four branches (the
    edge contracted, :func:`actintrack.centerline.graph._contract_edge`),
    each filament runs straight through it. The contraction is kept when
    that pairing joins every branch of one junction to one of the other
    (both filaments pass through the overlap) with at least
    ``min_pairing_margin_deg`` to spare and better than either junction
    alone, and the edge is no longer than ``crossing_overlap_px``.

    Returns the positions (px) of the merged nodes.
    """
    import copy

    from .graph import _contract_edge

    merged = []
    if params.crossing_overlap_px <= 0:
        return merged
    min_margin = math.radians(params.min_pairing_margin_deg)
    for _ in range(len(graph.edges)):
        deg = graph.degrees()
        done = True
        for k, e in enumerate(graph.edges):
            if (e.a == e.b or graph.kinds[e.a] != "junction" or graph.kinds[e.b] != "junction"
                    or deg[e.a] != 3 or deg[e.b] != 3 or e.length > params.crossing_overlap_px):
                continue
            alone = min(_node_pairing(graph, e.a, params)[3], _node_pairing(graph, e.b, params)[3])
            side_a = {(j, end) for j, end in _edge_ends_at(graph, e.a) if j != k}
            trial = copy.deepcopy(graph)
            _contract_edge(trial, k)
            # the edges after k moved down by one in the trial graph
            renumber = {j: (j if j < k else j - 1) for j in range(len(graph.edges)) if j != k}
            from_a = {(renumber[j], end) for j, end in side_a}
            ends, _, pairs, margin = _node_pairing(trial, e.a, params)
            through = len(pairs) == 2 and all((ends[i] in from_a) != (ends[j] in from_a) for i, j in pairs)
            if through and margin >= min_margin and margin > alone:
                graph.nodes, graph.kinds, graph.edges, graph.radius = (trial.nodes, trial.kinds, trial.edges,
                                                                       trial.radius)
                merged.append(np.asarray(graph.nodes[e.a], dtype=float))
                done = False
                break
        if done:
            break
    return merged


@dataclass
class PathChoice:
    """Result of :func:`resolve_path`."""

    points: np.ndarray | None
    status: str
    info: dict


def resolve_path(graph: SkeletonGraph, params: CenterlineParams, prior: Prior | None = None,
                 end_allowance_px: float = 4.0) -> PathChoice:
    """Choose the filament's ordered skeleton path through the graph.

    Parameters
    ----------
    graph : SkeletonGraph
        A pruned graph of one object.
    params : CenterlineParams
    prior : Prior, optional
        Previous centreline and length: trails are then scored by length
        match and closeness to it.
    end_allowance_px : float
        What the skeleton misses of the true length at its two ends together
        (px), added to skeleton lengths before comparing them with the prior.

    Returns
    -------
    PathChoice
        ``points`` (skeleton path, px) with status ``"ok"``, or None with
        ``"self_contact"``/``"ambiguous"``; ``info`` holds the junction count,
        margins, crossings and the alternatives considered.
    """
    edges = graph.edges
    junctions = [i for i, k in enumerate(graph.kinds) if k == "junction"]
    info = {"n_junctions": len(junctions), "n_edges": len(edges)}
    if not edges:
        return PathChoice(None, "too_small", info)
    if len(edges) == 1 and edges[0].a == edges[0].b:
        info["loop"] = True
        info["best_guess_rc"] = edges[0].points
        return PathChoice(None, "self_contact", info)
    if len(edges) == 1:
        return PathChoice(edges[0].points, "ok", info)

    partner, margins = _pair_all(graph, params)
    meeting = _ends_meeting(graph, params, margins, prior)
    if meeting is not None:
        return meeting
    strands = _strands(graph, partner)
    lengths = [_strand_length(graph, s) for s in strands]
    info["junction_margins_deg"] = [round(math.degrees(m), 1) if math.isfinite(m) else None
                                    for m in margins.values()]

    if prior is not None:
        main, prior_info = _best_trail_for_prior(graph, strands, params, prior, end_allowance_px,
                                                 partner, margins)
        info.update(prior_info)
        if main is None:
            return PathChoice(None, "ambiguous", info)
    else:
        order = np.argsort(lengths)[::-1]
        main = strands[order[0]]
        info["n_strands"] = len(strands)
        info["strand_lengths_px"] = [round(lengths[i], 1) for i in order[:5]]
        if len(lengths) > 1 and lengths[order[1]] > 0.75 * lengths[order[0]]:
            # Two strands of similar length: which one is "the" filament is a
            # tracking question, but their crossing is resolved; note it.
            info["crossing_object_px"] = round(lengths[order[1]], 1)
    explained_end = False
    if prior is not None:
        # The prior as the model of the shape: a trail that ends on its own
        # junction (a '9', a 'P': the end lies against the body) is the
        # filament when it has the prior's length (within
        # ``prior_end_contact_tolerance``, the end allowance included) and
        # runs where the prior ran (mean distance under 3 px): the prior
        # says where the end is.
        pts = main.points(graph)
        length = _trail_length(graph, main) + end_allowance_px
        rel = (length - prior.length_px) / prior.length_px
        dist = _mean_distance(pts, np.asarray(prior.points_rc, dtype=float))
        info["trail_vs_prior"] = (round(rel, 4), round(dist, 2))
        explained_end = abs(rel) <= params.prior_end_contact_tolerance and dist <= 3.0
    choice = _judge_trail(graph, main, margins, params, info, prior_resolved=prior is not None and
                          info.get("prior_cost_margin") is not None
                          and info["prior_cost_margin"] >= params.min_prior_cost_margin,
                          end_explained=explained_end)
    if choice.points is not None:
        partners = _crossing_partners(graph, main, strands, margins, params,
                                      prior_resolved=prior is not None and info.get("prior_cost_margin") is not None
                                      and info["prior_cost_margin"] >= params.min_prior_cost_margin)
        if partners:
            choice.info["partners"] = partners
    return choice


def _ends_meeting(graph: SkeletonGraph, params: CenterlineParams, margins: dict,
                  prior: Prior | None) -> PathChoice | None:
    """Two filaments whose ends meet in a sharp "<": each its own filament, both ending at the vertex.

    Where two filaments' ends meet at an angle of a few tens of degrees,
    the mask merges them over the last ``w / sin(angle / 2)`` px (``w`` its
    half width) into one stem, and the skeleton is a "Y": a junction with
    the two arms and a short stem to a tip (the vertex). Each arm continues
    straight into the stem (both pairings within the bend bound), the two
    arms cannot be one filament (the deflection between them is beyond the
    bound: a "<" is not a smooth path), and neither arm pairs with the stem
    better than the other by ``min_pairing_margin_deg`` (where one does,
    that one passes on and the other is a T's foot,
    :func:`_crossing_partners`). The object is then two filaments, each an
    arm and the stem, ending at the stem's tip; the stem's light is both
    (its profiles put each between them, where they are within a pixel or
    two of each other). The stem is at most ``contact_stem_px`` long, and
    :func:`actintrack.centerline.detect.trace_object` checks that it carries
    both ends' light.

    The longer arm (with a prior: the one nearer the prior) is the object's
    filament, the other its partner; both are judged by the same rules as
    any filament. Returns None where the object is not such a "Y".
    """
    if params.contact_stem_px <= 0 or len(graph.edges) != 3:
        return None
    junctions = [i for i, k in enumerate(graph.kinds) if k == "junction"]
    if len(junctions) != 1:
        return None
    node = junctions[0]
    ends = _edge_ends_at(graph, node)
    if len(ends) != 3 or any(graph.edges[k].a == graph.edges[k].b for k, _ in ends):
        return None
    far = [graph.edges[k].b if end == 0 else graph.edges[k].a for k, end in ends]
    if any(graph.kinds[n] != "tip" for n in far):
        return None
    stem_i = int(np.argmin([graph.edges[k].length for k, _ in ends]))
    if graph.edges[ends[stem_i][0]].length > params.contact_stem_px:
        return None
    arm_i = [i for i in range(3) if i != stem_i]
    dirs = [_outward(graph, k, end) for k, end in ends]
    bound = junction_bend_bound(params, junction_span_px(graph.radius.get(node, 0.0)))

    def deflection(i, j):
        return math.acos(float(np.clip(-np.dot(dirs[i], dirs[j]), -1.0, 1.0)))

    into_stem = [deflection(i, stem_i) for i in arm_i]
    if max(into_stem) > bound or deflection(*arm_i) <= bound:
        return None
    margin = abs(into_stem[0] - into_stem[1])
    if margin >= math.radians(params.min_pairing_margin_deg):
        return None
    stem_k, stem_end = ends[stem_i]
    stem_pts = graph.edges[stem_k].points if stem_end == 0 else graph.edges[stem_k].points[::-1]
    arms = []
    for i in arm_i:
        k, end = ends[i]
        pts = graph.edges[k].points if end == 1 else graph.edges[k].points[::-1]  # tip -> junction
        arms.append((np.vstack([pts, stem_pts[1:]]), k))
    if prior is not None:
        prior_pts = np.asarray(prior.points_rc, dtype=float)
        arms.sort(key=lambda a: _mean_distance(a[0], prior_pts))
    else:
        arms.sort(key=lambda a: -graph.edges[a[1]].length)
    (main_pts, main_k), (other_pts, other_k) = arms
    merged = [np.asarray(graph.nodes[node], dtype=float).tolist()]
    info = {"n_junctions": 1, "n_edges": 3, "ends_meeting": True, "stem_rc": stem_pts,
            "arms_rc": [graph.edges[main_k].points, graph.edges[other_k].points],
            "junction_margins_deg": [round(math.degrees(margins.get(node, math.inf)), 1)],
            "crossing_nodes": merged, "other_strands_rc": [other_pts],
            "partners": [{"points": other_pts, "crossing_nodes": merged,
                          "other_strands_rc": [graph.edges[main_k].points]}]}
    return PathChoice(main_pts, "ok", info)


def _crossing_partners(graph: SkeletonGraph, main: _Strand, strands: list, margins: dict,
                       params: CenterlineParams, prior_resolved: bool = False) -> list:
    """Strands of other filaments crossing the chosen trail: each its own filament.

    A strand qualifies when it shares no edge with the trail, runs from tip
    to tip, passes through a junction of the trail (it goes on straight
    across, paired by tangent continuity: the pairing of least total
    deflection, see :func:`_best_pairings`), every junction it passes is
    paired with at least ``min_pairing_margin_deg`` to spare, and it is at
    least ``min_length_px`` long.

    A strand that runs from a tip to a junction the trail passes through,
    and stops there unpaired (the pairing found no branch it continues
    straight into, with the junction's margin to spare), is a filament
    whose end touches the trail's side: a T's foot. It is traced as its own
    filament ending at the contact (``contact_rc``: the junction, on the
    trail; :func:`actintrack.centerline.detect.detect_filaments` ends its
    refined centreline on the trail's). The trail passes the junction, so
    the foot cannot be the trail's own end touching its body (that trail
    would end at the junction, and is judged by :func:`_judge_trail`).
    Where the junction's margin is short of that but the trail was chosen
    by its prior (``prior_resolved``: the previous frame's centreline says
    the trail passes the junction, so the strand cannot continue into it),
    the foot is returned with ``needs_prior``: it is a filament of its own
    only where a prior of its own runs along it (a shallow crossing, 30 deg,
    whose partner ends in the merged band: the pairing margin scatters
    about the 20 deg it needs, 17 deg at bench_topology 16/0 frame 5).

    Returns a list of dicts: ``points`` (skeleton path, px), ``crossing_nodes``
    (junctions it passes or ends on), ``other_strands_rc`` (every edge it does
    not use: the trail's light and the rest are not its own) and, for a
    foot, ``contact_rc``.
    """
    used = {k for k, _ in main.steps}
    main_nodes = set(main.nodes)
    passed = set(main.nodes[1:-1])
    min_margin = math.radians(params.min_pairing_margin_deg)
    out = []
    for strand in strands:
        if strand.closed or not strand.steps or any(k in used for k, _ in strand.steps):
            continue
        kinds = (graph.kinds[strand.nodes[0]], graph.kinds[strand.nodes[-1]])
        contact, needs_prior = None, False
        if kinds != ("tip", "tip"):
            if sorted(kinds) != ["junction", "tip"] or not params.trace_contact_feet:
                continue
            end_node = strand.nodes[-1] if kinds[1] == "junction" else strand.nodes[0]
            if end_node not in passed:
                continue
            if margins.get(end_node, math.inf) < min_margin:
                if not prior_resolved:
                    continue
                needs_prior = True
            contact = end_node
        inner = [n for n in strand.nodes[1:-1] if graph.kinds[n] == "junction"]
        if contact is None and (not inner or not any(n in main_nodes for n in inner)):
            continue
        if any(margins.get(n, math.inf) < min_margin for n in inner):
            continue
        if _strand_length(graph, strand) < params.min_length_px:
            continue
        own = {k for k, _ in strand.steps}
        nodes = sorted(set(inner) | ({contact} if contact is not None else set()))
        spec = {"points": strand.points(graph),
                "crossing_nodes": [np.asarray(graph.nodes[n]).tolist() for n in nodes],
                "other_strands_rc": [graph.edges[k].points for k in range(len(graph.edges)) if k not in own]}
        if contact is not None:
            spec["contact_rc"] = np.asarray(graph.nodes[contact], dtype=float)
        if needs_prior:
            spec["needs_prior"] = True
        out.append(spec)
    return out


def _trail_key(trail: _Strand) -> tuple:
    """The same trail found from either end gets the same key (the two ways
    round a loop, which use the same edges in opposite orders, do not)."""
    forward = tuple(trail.steps)
    backward = tuple((k, not rev) for k, rev in reversed(trail.steps))
    return min(forward, backward)


def _passage_deflections(graph: SkeletonGraph, strand: _Strand) -> list:
    """(node, deflection (rad)) of a strand at each junction it passes through."""
    out = []
    for (k1, r1), (k2, r2), node in zip(strand.steps[:-1], strand.steps[1:], strand.nodes[1:-1]):
        d_in = _outward(graph, k1, 1 if not r1 else 0)
        d_out = _outward(graph, k2, 0 if not r2 else 1)
        out.append((node, math.acos(float(np.clip(-np.dot(d_in, d_out), -1.0, 1.0)))))
    return out


def _signed_angle(u: np.ndarray, v: np.ndarray) -> float:
    """Signed angle (rad) turning direction ``u`` into ``v``."""
    return math.atan2(float(u[0] * v[1] - u[1] * v[0]), float(u[0] * v[0] + u[1] * v[1]))


class _PriorBends:
    """The previous frame's centreline as the prediction of a filament's bends at junctions.

    For a passage through a junction, the prior's points nearest to the two
    places where the passage's directions are measured (within
    ``reach_px``, each running along the trail's heading there, and no
    further apart along the prior than ``max_span_px``: the same pass, not
    the other strand of a loop) give the prior's own deflection over that
    stretch, signed along the trail's direction of travel.
    """

    def __init__(self, prior: Prior, reach_px: float):
        self.points = np.asarray(prior.points_rc, dtype=float)
        self.s = arclength(self.points)
        t = np.gradient(self.points, axis=0)
        self.tangents = t / np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-12)[:, None]
        self.reach = reach_px

    def _nearest(self, point: np.ndarray, heading: np.ndarray):
        d = np.hypot(self.points[:, 0] - point[0], self.points[:, 1] - point[1])
        d = np.where(np.abs(self.tangents @ heading) >= math.cos(math.radians(45.0)), d, np.inf)
        i = int(np.argmin(d))
        return i if d[i] <= self.reach else None

    def deflection(self, p_in, p_out, heading_in, heading_out, max_span_px: float) -> float | None:
        """The prior's signed deflection over a passage, or None where it does not run there."""
        i = self._nearest(p_in, heading_in)
        j = self._nearest(p_out, heading_out)
        if i is None or j is None or i == j or abs(self.s[j] - self.s[i]) > max_span_px:
            return None
        sign = 1.0 if j > i else -1.0  # travel along the prior from i to j
        if sign * float(self.tangents[i] @ heading_in) < 0 or sign * float(self.tangents[j] @ heading_out) < 0:
            return None  # the prior runs the other way here: not this passage
        return _signed_angle(sign * self.tangents[i], sign * self.tangents[j])


def _candidate_passes(graph: SkeletonGraph, cand: _Strand, params: CenterlineParams, partner: dict,
                      margins: dict, bends: "_PriorBends | None") -> bool:
    """Whether a candidate trail passes every junction as one filament can.

    A passage is fine when it deflects within :func:`junction_bend_bound` and
    does not break a confident pairing there (arrive on, or leave by, a
    branch the junction's pairing gave to another with the pairing margin),
    or when the prior predicts it: the prior had the same bend at that place
    (:class:`_PriorBends`), within the two-frame bound. The prior then
    overrides the pairing, which knows only tangent continuity (a loop's
    crossing merged by the junction with a tight bend of the filament:
    mt_wavy_noisy frames 9-10 and 31, mt_dynein_loops frames 22-23).
    """
    min_margin = math.radians(params.min_pairing_margin_deg)
    for (k1, r1), (k2, r2), node in zip(cand.steps[:-1], cand.steps[1:], cand.nodes[1:-1]):
        end_in, end_out = (0 if r1 else 1), (1 if r2 else 0)
        heading_in, heading_out = -_outward(graph, k1, end_in), _outward(graph, k2, end_out)
        theta = _signed_angle(heading_in, heading_out)
        span = junction_span_px(graph.radius.get(node, 0.0))
        confident = margins.get(node, math.inf) >= min_margin
        if abs(theta) <= junction_bend_bound(params, span) and not (
                confident and partner.get((k1, end_in)) != (k2, end_out)):
            continue
        if bends is None:
            return False
        predicted = bends.deflection(_outward_point(graph, k1, end_in), _outward_point(graph, k2, end_out),
                                     heading_in, heading_out, 2.0 * span + 10.0)
        if predicted is None or abs(math.remainder(theta - predicted, 2.0 * math.pi)) > junction_bend_bound(
                params, span, predicted=True):
            return False
    return True


def _best_trail_for_prior(graph: SkeletonGraph, strands: list, params: CenterlineParams, prior: Prior,
                          end_allowance_px: float, partner: dict, margins: dict):
    """The trail that best explains the prior, and the margin to the next.

    Every trail between tips (edges used at most once) and every open strand
    of the pairing is a candidate, each found once (found from its two ends,
    it is one candidate; the two ways round a loop are two). A candidate
    that deflects by more than ``max_deflection_deg`` at a junction it passes
    is not a filament (a filament does not turn a corner; that limit is what
    pairs branches without a prior too) and is dropped, and so is one that
    passes a junction against its pairing where the pairing is confident
    (margin at least ``min_pairing_margin_deg``): the prior decides only
    where the geometry does not. The rest are scored
    by the relative length error against the prior, the mean distance to the
    prior's centreline over its length (weight 0.5), the distances of its
    two ends to the prior's two ends (paired the nearer way) over its length
    (weight 1), and the turning at the junctions over pi (weight 0.1); the
    margin of the best trail's score without the end term over the next
    trail's is recorded (``prior_cost_margin``; negative where the end term
    alone chose it).

    The end term tells a filament's end from a speck of debris touching it
    near the end: the two trails differ by a short end branch each, so their
    lengths and mean distances barely differ, and the turning term prefers
    the straighter one, which the speck may be (mt_dynein_loops frames 3,
    8-11: the microtubule turns by 90 deg into a cluster of specks, one of
    which runs straight on; its tip lay 22-30 px from the prior's end, the
    true end's 2-3 px). A filament moves between frames, but a move shifts
    both trails' shared end alike. The end term chooses among the trails but
    does not widen the margin that stands in for an ambiguous junction's
    pairing: where two filaments' ends meet in a "<", the ends settle which
    trail is which filament, but a trace through the merged contact bends
    into the other's end (bench_topology "<" 16 frames seed 0, frame 5:
    E 0.71 for a straight rod), which the junction's refusal kept out.
    """
    bends = _PriorBends(prior, reach_px=2.0 * params.prior_match_radius_px)
    candidates, seen, n_cornered = [], set(), 0
    for cand in _trails(graph, params.max_trails) + [s for s in strands if not s.closed]:
        key = _trail_key(cand)
        if key in seen:
            continue
        seen.add(key)
        if not _candidate_passes(graph, cand, params, partner, margins, bends):
            n_cornered += 1
            continue
        candidates.append((cand, sum(theta for _, theta in _passage_deflections(graph, cand))))
    info = {"n_candidates": len(candidates), "n_cornered_candidates": n_cornered}
    if not candidates:
        return None, info
    prior_pts = np.asarray(prior.points_rc, dtype=float)
    scored = []
    for cand, turning in candidates:
        pts = cand.points(graph)
        length = _trail_length(graph, cand) + end_allowance_px
        length_err = abs(length - prior.length_px) / prior.length_px
        dist = _mean_distance(pts, prior_pts) / max(prior.length_px, 1.0)
        ends = _ends_distance(pts, prior_pts) / max(prior.length_px, 1.0)
        shape_cost = length_err + 0.5 * dist + 0.1 * turning / math.pi
        scored.append((shape_cost + ends, shape_cost, len(scored)))
    scored.sort()
    best_cost, best_shape, best = scored[0]
    info["prior_cost"] = round(best_cost, 4)
    info["prior_cost_margin"] = (round(min(c[1] for c in scored[1:]) - best_shape, 4) if len(scored) > 1
                                 else math.inf)
    return candidates[best][0], info


def _judge_trail(graph: SkeletonGraph, main: _Strand, margins: dict, params: CenterlineParams, info: dict,
                 prior_resolved: bool = False, end_explained: bool = False) -> PathChoice:
    """The rules a chosen trail must pass to be the filament, with or without a prior.

    - a closed trail is a loop (``self_contact``);
    - a junction it passes (or ends on) whose best pairing beats the next by
      less than ``min_pairing_margin_deg`` is ``ambiguous``, unless a prior
      chose the trail by at least ``min_prior_cost_margin`` over the next
      candidate (the prior is the evidence that resolves it);
    - a trail ending on a junction touches itself there if it passes that
      junction elsewhere (``self_contact``, unless the prior explains it:
      ``end_explained``), else something unexplained (``ambiguous``);
    - every piece of skeleton left off the trail must reach a tip (another
      object crossing or touching the filament, a side branch); a piece
      between junctions or closed on itself is part of the filament that the
      trail does not explain (``self_contact`` if it hangs on the trail,
      else ``ambiguous``). Pieces shorter than ``spur_length_px`` are
      ignored.

    ``self_crossings`` counts the trail's passes through a junction it has
    passed before (an alpha loop passes its crossing twice).
    """
    pts = main.points(graph)
    passed = [n for n in main.nodes[1:-1] if graph.kinds[n] == "junction"]
    info["self_crossings"] = len(passed) - len(set(passed))
    if main.closed:
        info["loop"] = True
        info["best_guess_rc"] = pts
        return PathChoice(None, "self_contact", info)
    min_margin = math.radians(params.min_pairing_margin_deg)
    unsure = [n for n in set(passed) | {main.nodes[0], main.nodes[-1]}
              if graph.kinds[n] == "junction" and margins.get(n, math.inf) < min_margin]
    if unsure and not prior_resolved:
        info["ambiguous_junctions"] = len(unsure)
        info["best_guess_rc"] = pts
        return PathChoice(None, "ambiguous", info)
    ends_at_junction = [n for n in (main.nodes[0], main.nodes[-1]) if graph.kinds[n] == "junction"]
    if ends_at_junction:
        # The trail stops at a junction: a filament end touching another
        # part of itself (a 'P' or '6') or a side branch we could not pair.
        info["ends_at_junction"] = len(ends_at_junction)
        info["best_guess_rc"] = pts
        touches_self = any(n in main.nodes[1:-1] for n in ends_at_junction)
        if not (touches_self and end_explained):
            return PathChoice(None, "self_contact" if touches_self else "ambiguous", info)
        info["end_on_body_from_prior"] = True
        info.pop("best_guess_rc")
    used = {k for k, _ in main.steps}
    main_nodes = set(main.nodes)
    for piece_edges, piece_nodes in _leftover_pieces(graph, used):
        length = float(sum(graph.edges[k].length for k in piece_edges))
        if length < params.spur_length_px:
            continue
        if any(graph.kinds[n] == "tip" for n in piece_nodes):
            continue  # reaches a tip: another object crossing or touching, a side branch
        info["unexplained_strand_px"] = round(length, 1)
        info["best_guess_rc"] = pts
        on_main = any(n in main_nodes for n in piece_nodes)
        return PathChoice(None, "self_contact" if on_main else "ambiguous", info)
    info["crossing_nodes"] = [np.asarray(graph.nodes[n]).tolist() for n in sorted(set(main.nodes))
                              if graph.kinds[n] == "junction"]
    # what the trail leaves to other objects (their light is not this filament's)
    info["other_strands_rc"] = [graph.edges[k].points for k in range(len(graph.edges)) if k not in used]
    return PathChoice(pts, "ok", info)


def _leftover_pieces(graph: SkeletonGraph, used: set) -> list:
    """Connected pieces of the edges not in ``used``: [(edge indices, node set)].

    Two left-over edges belong to one piece when they share a node that is
    not a tip.
    """
    rest = [k for k in range(len(graph.edges)) if k not in used]
    parent = {k: k for k in rest}

    def find(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    by_node: dict = {}
    for k in rest:
        e = graph.edges[k]
        for n in {e.a, e.b}:
            by_node.setdefault(n, []).append(k)
    for n, ks in by_node.items():
        for k in ks[1:]:
            parent[find(k)] = find(ks[0])
    groups: dict = {}
    for k in rest:
        groups.setdefault(find(k), []).append(k)
    out = []
    for ks in groups.values():
        nodes = set()
        for k in ks:
            nodes.update((graph.edges[k].a, graph.edges[k].b))
        out.append((ks, nodes))
    return out
