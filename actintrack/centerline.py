"""Centrelines of filaments from a segmented frame, to sub-pixel accuracy.

Pipeline for each object of :class:`actintrack.segment.Segmentation`
(pixels throughout; points are ``(row, col)`` floats, pixel centres at
integer indices):

1. **Skeleton graph** (:func:`skeleton_graph`). The 8-connected skeleton is
   turned into a multigraph: nodes are tips (one neighbour) and junction
   clusters (three or more neighbours; adjacent junction pixels form one
   node), edges are the ordered pixel chains between them, closed chains
   without a node become loops. A diagonal link is ignored where a shared
   4-neighbour already connects the two pixels, so the staircases of a
   thinned line are not taken for junctions. (skan does the same; writing the
   graph with numpy costs a fraction of a millisecond and no dependency.)
2. **Clean-up** (:func:`prune_graph`): junction pairs closer than
   ``junction_merge_px`` become one node (a shallow crossing), loops shorter
   than ``min_loop_px`` are dropped (holes in the mask), and spurs (tip
   edges shorter than ``spur_length_px``) are removed shortest first, with
   degree-2 nodes merged after each removal.
3. **Path through junctions** (:func:`resolve_path`). At every junction the
   incident branches are paired by straightness (the pairing of least total
   deflection; branches deflecting by more than ``max_deflection_deg`` stay
   unpaired), which follows a filament straight through a crossing with
   debris, another filament or itself. Following the pairings from the tips
   gives strands; the filament is the longest strand. A junction whose best
   pairing beats the next one by less than ``min_pairing_margin_deg`` is
   ambiguous. Every other strand must be explained as a separate object
   crossing (tip to tip); a strand that stops at a junction on the
   filament's own path means the filament touches itself
   (``self_contact``). With a :class:`Prior`, every trail between tips
   (edges used at most once; the two ways round a loop are two trails) that
   turns no corner at a junction and follows every confident pairing is
   scored instead by how well its length matches the prior's and how close
   it runs to the prior's centreline; the same rules then judge the chosen
   trail (:func:`_judge_trail`), the prior's margin over the next trail
   standing in for an ambiguous junction's pairing margin.
   Two strands lying side by side closer than the blur separates make one
   thick band with one skeleton line: where the mask is wider (distance
   transform) than a single strand of the local brightness can make it,
   for at least ``min_contact_px``, the object is ``self_contact``.
4. **Sub-pixel refinement** on the raw frame minus the background
   (:func:`refine_centerline`). Points ``refine_spacing_px`` (2 px) apart,
   so that their errors are nearly independent. Each point owns the raw
   pixels of a 2 px strip across the line; a least-squares fit of
   ``A exp(-(v - c)^2 / 2 sigma^2) + b`` to them (pixels at their exact
   positions: interpolating would pull the fit towards pixel centres by
   amounts that vary slowly along a tilted line and look like bends) gives
   the ridge offset ``c``, the amplitude ``A`` and, by error propagation, the
   localisation error of each point. The pixel variance is modelled as
   ``a + b * intensity`` (background plus the filament's own shot noise),
   fitted to the pooled residuals of all the profile fits; where the
   offsets scatter more than those errors say (the linearised error of a
   fit is optimistic at low SNR), a difference-based estimate (MAD of the
   second differences of the normalised offsets) widens them, never narrows
   them. Points near crossings and near side branches of the skeleton
   (stubs of debris) get no weight. ``sigma`` is the
   PSF's, measured once from the pooled ridge-aligned profiles (or given).
   The points are then regularised by a penalised least-squares fit
   (:func:`smooth_points`), ``min sum w_i |p_i - z_i|^2 + lambda sum |D^3 z|^2``
   with ``w_i = 1 / sigma_i^2`` and ``D^3`` the third difference, whose
   null space is the quadratics (constant curvature, to leading order,
   passes almost unpenalised, so arcs and C shapes are not straightened at
   their ends, and the filter cuts high-frequency noise more sharply than a
   bending-energy penalty ``|D^2 z|^2`` would). ``lambda`` minimises an unbiased estimate of the
   centreline's mean squared error given the localisation errors (Stein's
   unbiased risk estimate, equivalently Mallows' C_L),
   ``RSS_w - n + gamma tr H(lambda)``, with the degrees-of-freedom term
   inflated to ``gamma = 3`` (instead of 2; the same guard as the factor
   1.4 of the "modified GCV" of Kim and Gu, 2004) against the occasional
   strong under-smoothing of risk criteria, to which the bending energy is
   the most sensitive observable (curvature weights residual noise by the
   fourth power of its wavenumber). ``smoothing="gcv"`` uses generalised
   cross-validation instead. Two passes (normals from the first fit).
   The blurred ridge of a curved line lies inside the true curve by
   ``kappa (sigma_psf^2 + <u^2>) / 2`` (the ``1/sqrt(r)`` factor of a
   blurred ring; ``<u^2>`` from the strip's width), 0.2 px for a 0.45 um
   fold; the fitted curve is moved outwards by that amount.
5. **Ends** (:func:`fit_end`). A skeleton stops about one PSF width short
   of each end. Along the end tangent the profile of a blurred line end is
   ``A Phi((s0 - s) / sigma_psf) + b``; ``s0`` (the half-maximum point) is
   fitted by least squares and the centreline extended (or trimmed) to it.
6. **Resampling** at uniform arclength, ``spacing_px`` apart
   (:func:`actintrack.shape.resample` on a cubic interpolant).

After the refinement the centreline must explain the object's light and
be a filament's shape: every line point of the raw frame's ridges
(:mod:`actintrack.ridge`, Steger's detector at 1 px) inside the object must
lie on it, on a strand left to another object, or on something straight
lying across it (:func:`unexplained_ridge`; else ``self_contact``: a hook
or a fold's other arm the mask merged into one band), no end may point
into the filament's own body (:func:`end_touches_body`; ``self_contact``),
and no bend may be tighter than ``min_bend_radius_px`` (a corner of two
filaments meeting: ``ambiguous``).

Statuses (never an ``ok`` for a shape that is not trusted): ``too_small``
(debris: short or compact objects), ``touches_border`` (the mask, or the
window of an end fit, reaches the image edge: the length is not
trustworthy; points are still given), ``out_of_focus`` (ridge SNR below
``min_snr`` or profile wider than ``max_profile_sigma_px``), ``ambiguous``
(no confident path through the junctions, or a fitted length far from the
prior's), ``self_contact`` (the filament touches itself: a closed loop, a
length well short of the prior's, or a long stretch of doubled intensity
where two arms lie closer than the PSF can separate). ``ambiguous`` and
``self_contact`` carry ``points_rc = None`` (the best guess, if any, is in
``diagnostics["best_guess_rc"]``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache

import cv2
import numpy as np
import scipy.linalg as sla
from scipy.ndimage import median_filter
from scipy.special import ndtr

from .errors import ActintrackError
from .segment import Segmentation, SegmentParams, as_float_image, segment_frame, subtract_images
from .shape import arclength, contour_length, curvature, resample

__all__ = [
    "CenterlineParams",
    "Prior",
    "Detection",
    "SkeletonGraph",
    "skeleton_graph",
    "prune_graph",
    "resolve_path",
    "smooth_points",
    "refine_centerline",
    "fit_end",
    "trim_end_hooks",
    "end_touches_body",
    "unexplained_ridge",
    "trace_object",
    "detect_filaments",
    "STATUSES",
]

_MAD_SIGMA = 1.482602218505602
_SBEV = sla.get_lapack_funcs("sbev", dtype=np.float64)

STATUSES = ("ok", "self_contact", "ambiguous", "touches_border", "too_small", "out_of_focus")


@dataclass(frozen=True)
class CenterlineParams:
    """Parameters of the centreline stage (pixels unless stated).

    Attributes
    ----------
    spur_length_px : float
        Tip branches shorter than this (px, from the junction) are pruned.
    side_branch_px : float
        A pruned branch at least this long (px), away from the filament's
        ends, marks something touching the filament: the refinement gives no
        weight to the points near it.
    spacing_px : float
        Spacing of the output points along the arclength (px).
    refine : bool
        Sub-pixel refinement on the raw frame (off: the smoothed skeleton).
    extend_ends : bool
        Extend (or trim) the ends to the half-maximum of the intensity.
    refine_spacing_px : float
        Spacing of the refinement points (px); 2 px keeps their errors
        nearly independent, as the smoothing criterion assumes.
    refine_passes : int
        Profile-fit and smoothing passes.
    psf_sigma_px : float or None
        PSF sigma of the raw frame (px); None measures it from the profiles.
    smoothing : str
        ``"sure"`` (default), ``"gcv"`` or ``"none"``.
    smoothing_scale : float
        Factor on the selected lambda (1: as the criterion chose).
    curvature_correction : bool
        Move the fitted curve outwards by the ridge's curvature bias.
    junction_merge_px : float
        Junctions joined by an edge shorter than this become one node (px).
    min_loop_px : float
        Closed loops shorter than this are dropped as mask holes (px).
    max_deflection_deg : float
        Largest deflection (deg) at which two branches of a junction can be
        one filament.
    min_pairing_margin_deg : float
        How much better (deg of total deflection) the chosen pairing of a
        junction must be than the next one for the junction to count as
        resolved.
    min_length_px : float
        Objects whose skeleton path is shorter are ``too_small`` (px).
    min_elongation : float
        Objects with ``skeleton_length^2 / area`` below this are compact
        debris (``too_small``).
    min_snr : float
        Median ridge amplitude over the raw frame's noise below this:
        ``out_of_focus``.
    max_profile_sigma_px : float
        Fitted profile sigma above this: ``out_of_focus`` (px).
    border_margin_px : int
        An object within this many pixels of the edge touches the border.
    length_tolerance : float
        With a prior: a fitted length off by more than this fraction of the
        prior's is not ``ok``.
    doubled_ratio : float
        Ridge amplitude above this multiple of the single-strand amplitude
        counts as two strands on top of each other.
    min_contact_px : float
        A run of doubled amplitude, or of a mask wider than one strand makes
        it, at least this long (px of arclength) makes the object
        ``self_contact``; shorter runs (a tight fold's apex, a blob on the
        filament) are accepted.
    thick_margin_px : float
        How much wider (px, each side) than a single strand the mask must be
        to count as two strands side by side.
    prior_min_overlap : float
        Fraction of a prior's points that must fall on an object (dilated by
        ``prior_match_radius_px``) for the prior to apply to it.
    prior_match_radius_px : float
        Dilation (px) of the objects when matching priors.
    max_trails : int
        Cap on the trails enumerated when a prior is matched to a graph.
    min_prior_cost_margin : float
        With a prior, the best candidate trail must score at least this much
        better than the next (score: relative length error plus half the
        mean distance to the prior over its length plus 0.1 x turning / pi;
        0.1 is a 10 % length difference) to settle a junction whose pairing
        alone is ambiguous. On the 30 deg crossings of
        ``benchmarks/bench_topology.py`` wrong trails (5-8 % short, along the
        other filament's arm) won by 0.06-0.08, after the prior had drifted
        with the merged object's centre of mass.
    prior_end_contact_tolerance : float
        With a prior, a trail ending on a junction of its own (the end lies
        against the body) is accepted when its length is within this
        fraction of the prior's and it runs where the prior ran; the end fit
        then finds where the end is along its tangent (0.05: below the 5 %
        at which a length counts as wrong; the track's length check, 4 % for
        a steady track, then applies too).
    min_bend_radius_px : float
        A refined centreline bending anywhere more tightly than this radius
        (px) is not one filament: ``ambiguous`` (two filaments meeting in a
        "<" or a T, traced round the corner). Thermal bending of actin
        (lp = 17 um) or microtubules never comes near it, and the tightest
        flow-driven folds the benchmarks hold (0.225 um radius, 2.2 px at
        0.103 um/px) stay above it; the refined trace of a fold of radius R
        peaks at about 1.2/R (0.33/px for R = 3.9 px), that of a "<" of
        20-40 deg at 0.7/px. 1.6 px is 0.165 um at 0.103 um/px; 0 turns the
        check off.
    max_unexplained_ridge_px : float
        Ridge light the centreline does not explain (px of line points, see
        :func:`unexplained_ridge`) above this makes the object
        ``self_contact`` (beside the centreline) or ``ambiguous``; 0 turns
        the check off. 6 px (0.6 um) is shorter than the shortest hook the
        benchmarks hold (0.8 um) and longer than the stubs noise leaves.
    ridge_explain_px : float
        A line point within this distance (px) of the centreline is its
        own; below half the arm separation of the tightest hairpin resolved
        (0.45 um = 4.4 px), above the line points' scatter (about 0.3 px at
        SNR 4).
    ridge_sigma_px, ridge_high_snr, ridge_low_snr : float
        Scale (px) and hysteresis thresholds (noise sigmas) of the ridge
        detector (:class:`actintrack.ridge.RidgeParams`).
    end_hook_px : float
        A skeleton path that turns sharply within this arclength (px) of one
        of its ends, where the rest of the path runs straight on, is cut
        there (a thinning artefact, see :func:`trim_end_hooks`); the end fit
        then finds the true end. 0 disables it.
    end_hook_deg : float
        The turn (deg) between the end piece and the path beyond it that
        makes such a hook.
    """

    spur_length_px: float = 8.0
    side_branch_px: float = 4.0
    spacing_px: float = 1.0
    refine: bool = True
    extend_ends: bool = True
    refine_spacing_px: float = 2.0
    refine_passes: int = 2
    psf_sigma_px: float | None = None
    smoothing: str = "sure"
    smoothing_scale: float = 1.0
    smoothing_order: int = 3
    dof_penalty: float = 3.0
    noise_rescale: bool = True
    curvature_correction: bool = True
    junction_merge_px: float = 10.0
    min_loop_px: float = 12.0
    max_deflection_deg: float = 50.0
    min_pairing_margin_deg: float = 20.0
    min_length_px: float = 10.0
    min_elongation: float = 2.0
    min_snr: float = 2.0
    max_profile_sigma_px: float = 3.5
    border_margin_px: int = 1
    length_tolerance: float = 0.1
    doubled_ratio: float = 1.6
    min_contact_px: float = 12.0
    thick_margin_px: float = 1.5
    prior_min_overlap: float = 0.3
    prior_match_radius_px: float = 4.0
    max_trails: int = 500
    min_prior_cost_margin: float = 0.1
    max_unexplained_ridge_px: float = 6.0
    prior_end_contact_tolerance: float = 0.05
    min_bend_radius_px: float = 1.6
    ridge_explain_px: float = 1.5
    ridge_sigma_px: float = 1.0
    ridge_high_snr: float = 6.0
    ridge_low_snr: float = 3.0
    end_hook_px: float = 6.0
    end_hook_deg: float = 40.0

    def __post_init__(self):
        if self.smoothing not in ("sure", "gcv", "none"):
            raise ActintrackError(f"smoothing must be 'sure', 'gcv' or 'none', got {self.smoothing!r}")
        for name in ("spacing_px", "refine_spacing_px", "smoothing_scale", "length_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ActintrackError(f"{name} must be a positive number, got {value}")
        if self.psf_sigma_px is not None and not self.psf_sigma_px > 0:
            raise ActintrackError(f"psf_sigma_px must be positive or None, got {self.psf_sigma_px}")
        if self.refine_passes < 1:
            raise ActintrackError(f"refine_passes must be >= 1, got {self.refine_passes}")

    def to_dict(self) -> dict:
        """Plain dictionary for meta.json."""
        return asdict(self)


@dataclass(frozen=True)
class Prior:
    """What the tracker knows of a filament from earlier frames.

    Attributes
    ----------
    points_rc : (N, 2) array
        Its last good centreline (px, ordered).
    length_px : float
        Its contour length (px), a robust estimate over resolved frames.
    """

    points_rc: np.ndarray
    length_px: float


@dataclass
class Detection:
    """One object of a frame and, when it could be traced, its centreline.

    Attributes
    ----------
    label : int
        Label of the object in ``Segmentation.labels``.
    points_rc : (N, 2) array or None
        Ordered, sub-pixel, uniform-arclength centreline (px); None when the
        shape is not resolved.
    status : str
        ``"ok"`` or the reason the shape is missing or doubtful (see the
        module notes).
    com_rc : (float, float)
        Intensity-weighted centre of mass of the object (px), always defined.
    area_px : int
        Pixels of the object's mask.
    bbox : (r0, c0, r1, c1)
        Bounding box, ``r1``/``c1`` exclusive.
    mask : 2D bool array
        The object's mask cropped to ``bbox``.
    skeleton_length_px : float
        Length of the skeleton path used (px; of the whole skeleton when no
        path was chosen).
    touches_border : bool
        Whether the object reaches the image edge.
    prior_index : int or None
        Index of the prior used, if any.
    diagnostics : dict
        Junctions, loops, fitted PSF sigma, SNR, smoothing lambda, residuals,
        end shifts, and (for unresolved shapes) ``best_guess_rc``.
    """

    label: int
    points_rc: np.ndarray | None
    status: str
    com_rc: tuple[float, float]
    area_px: int
    bbox: tuple[int, int, int, int]
    mask: np.ndarray
    skeleton_length_px: float
    touches_border: bool
    prior_index: int | None = None
    diagnostics: dict = field(default_factory=dict)

    @property
    def length_px(self) -> float:
        """Contour length of ``points_rc`` (px), NaN without points."""
        if self.points_rc is None or len(self.points_rc) < 2:
            return float("nan")
        return contour_length(self.points_rc)


# ==========================================================================
# 1. skeleton graph
# ==========================================================================

_OFFSETS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


@dataclass
class _Edge:
    a: int
    b: int
    points: np.ndarray  # (M, 2) rc from node a to node b

    @property
    def length(self) -> float:
        return contour_length(self.points) if len(self.points) > 1 else 0.0


@dataclass
class SkeletonGraph:
    """Multigraph of a skeleton (pixels, ``(row, col)``).

    Attributes
    ----------
    nodes : list of (2,) arrays
        Node positions; ``kinds[i]`` is ``"tip"`` or ``"junction"``.
    kinds : list of str
    edges : list
        Edges with ``a``, ``b`` (node indices) and ``points`` (ordered from
        ``a`` to ``b``, both nodes' positions included). A loop has ``a == b``.
    """

    nodes: list
    kinds: list
    edges: list
    radius: dict = field(default_factory=dict)
    pruned: list = field(default_factory=list)  # (junction position, length) of removed spurs

    def degree(self, node: int) -> int:
        return sum((e.a == node) + (e.b == node) for e in self.edges)

    def degrees(self) -> np.ndarray:
        deg = np.zeros(len(self.nodes), dtype=int)
        for e in self.edges:
            deg[e.a] += 1
            deg[e.b] += 1
        return deg

    @property
    def total_length(self) -> float:
        return float(sum(e.length for e in self.edges))


def _pixel_neighbours(skel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Skeleton pixels (raster order) and their neighbour indices, -1 for none.

    ``skel`` must have an empty one-pixel frame. Diagonal links bridged by a
    shared 4-neighbour are dropped.
    """
    rc = np.argwhere(skel)
    index = np.full(skel.shape, -1, dtype=np.int64)
    index[rc[:, 0], rc[:, 1]] = np.arange(len(rc))
    nbrs = np.full((len(rc), 8), -1, dtype=np.int64)
    r, c = rc[:, 0], rc[:, 1]
    for k, (dr, dc) in enumerate(_OFFSETS):
        j = index[r + dr, c + dc]
        if dr and dc:
            bridged = skel[r + dr, c] | skel[r, c + dc]
            j = np.where(bridged, -1, j)
        nbrs[:, k] = j
    return rc, nbrs


def skeleton_graph(skeleton: np.ndarray, offset_rc=(0, 0)) -> SkeletonGraph:
    """Build the graph of a (cropped) skeleton.

    Parameters
    ----------
    skeleton : 2D bool array
        One object's skeleton (any frame; it is padded internally).
    offset_rc : (int, int)
        Added to every coordinate (the crop's origin in the frame).
    """
    skeleton = np.asarray(skeleton, dtype=bool)
    skel = np.zeros((skeleton.shape[0] + 2, skeleton.shape[1] + 2), dtype=bool)  # an empty frame around it
    skel[1:-1, 1:-1] = skeleton
    rc, nbrs = _pixel_neighbours(skel)
    coords = rc.astype(float) - 1.0 + np.asarray(offset_rc, dtype=float)
    n_pix = len(rc)
    if n_pix == 0:
        return SkeletonGraph([], [], [])
    deg = (nbrs >= 0).sum(axis=1)
    is_junction = deg >= 3
    nb = nbrs.tolist()

    nodes: list = []
    kinds: list = []
    # junction clusters
    cluster = np.full(n_pix, -1, dtype=np.int64)
    for start in np.flatnonzero(is_junction):
        if cluster[start] >= 0:
            continue
        node = len(nodes)
        stack, members = [start], []
        cluster[start] = node
        while stack:
            p = stack.pop()
            members.append(p)
            for q in nb[p]:
                if q >= 0 and is_junction[q] and cluster[q] < 0:
                    cluster[q] = node
                    stack.append(q)
        nodes.append(coords[members].mean(axis=0))
        kinds.append("junction")

    visited = is_junction.copy()
    edges: list = []

    def chain_from(start: int) -> list:
        chain = [start]
        visited[start] = True
        prev, cur = -1, start
        while True:
            nxt = -1
            for q in nb[cur]:
                if q >= 0 and q != prev and not visited[q] and not is_junction[q]:
                    nxt = q
                    break
            if nxt < 0:
                return chain
            visited[nxt] = True
            chain.append(nxt)
            prev, cur = cur, nxt

    def attach(end: int, exclude: int = -1) -> int:
        """Node index a chain end attaches to (a junction, else a new tip)."""
        for q in nb[end]:
            if q >= 0 and is_junction[q] and cluster[q] != exclude:
                return int(cluster[q])
        return -1

    # chains start at pixels with at most one non-junction neighbour
    valid = nbrs >= 0
    non_j_nbrs = (valid & ~is_junction[np.where(valid, nbrs, 0)]).sum(axis=1)
    starts = np.flatnonzero(~is_junction & (non_j_nbrs <= 1)).tolist()
    for start in starts:
        if visited[start]:
            continue
        chain = chain_from(start)
        first, last = chain[0], chain[-1]
        a = attach(first)
        if len(chain) == 1:
            b = attach(first, exclude=a) if a >= 0 else -1
        else:
            b = attach(last)
        pts = coords[chain]
        if a < 0:
            a = len(nodes)
            nodes.append(coords[first].copy())
            kinds.append("tip")
        else:
            pts = np.vstack([nodes[a], pts])
        if b < 0:
            if len(chain) == 1 and kinds[a] == "tip":
                b = a  # an isolated pixel: a zero-length edge on one tip
            elif len(chain) == 1:
                b = len(nodes)
                nodes.append(coords[first].copy())
                kinds.append("tip")
            else:
                b = len(nodes)
                nodes.append(coords[last].copy())
                kinds.append("tip")
        else:
            pts = np.vstack([pts, nodes[b]])
        edges.append(_Edge(a, b, pts))
    # what is left are closed chains without any node: rings
    for p in np.flatnonzero(~visited):
        if visited[p]:
            continue
        chain = chain_from(int(p))
        node = len(nodes)
        nodes.append(coords[chain[0]].copy())
        kinds.append("ring")
        pts = np.vstack([coords[chain], coords[chain[0]]])
        edges.append(_Edge(node, node, pts))
    return SkeletonGraph(nodes, kinds, edges)


# ==========================================================================
# 2. clean-up
# ==========================================================================


def _merge_degree_two(graph: SkeletonGraph) -> bool:
    """Join the two edges of every junction left with degree 2; True if any."""
    changed = False
    while True:
        deg = graph.degrees()
        candidates = [i for i, k in enumerate(graph.kinds) if k == "junction" and deg[i] == 2]
        done = True
        for node in candidates:
            incident = [k for k, e in enumerate(graph.edges) if e.a == node or e.b == node]
            if len(incident) == 1:  # a loop through the node: it becomes a ring
                e = graph.edges[incident[0]]
                graph.kinds[node] = "ring"
                continue
            e1, e2 = (graph.edges[k] for k in incident)
            p1 = e1.points if e1.b == node else e1.points[::-1]
            p2 = e2.points if e2.a == node else e2.points[::-1]
            a = e1.a if e1.b == node else e1.b
            b = e2.b if e2.a == node else e2.a
            merged = _Edge(a, b, np.vstack([p1, p2[1:]]))
            graph.edges = [e for k, e in enumerate(graph.edges) if k not in incident] + [merged]
            graph.kinds[node] = "removed"
            changed = True
            done = False
            break
        if done:
            return changed


def _contract_edge(graph: SkeletonGraph, k: int) -> None:
    """Merge the two junctions of edge ``k`` into one node at its midpoint.

    The other edges keep their old end points and gain the new node in
    front, and the node remembers how far its old junctions lie from it
    (directions are measured beyond that).
    """
    e = graph.edges.pop(k)
    keep, gone = e.a, e.b
    s = arclength(e.points)
    half = 0.5 * s[-1]
    centre = np.array([np.interp(half, s, e.points[:, 0]), np.interp(half, s, e.points[:, 1])])
    radius = max(graph.radius.get(keep, 0.0), graph.radius.get(gone, 0.0)) + half
    graph.nodes[keep] = centre
    graph.radius[keep] = radius
    graph.kinds[gone] = "removed"
    for other in graph.edges:
        if other.a in (keep, gone):
            other.a = keep
            other.points = np.vstack([centre, other.points])
        if other.b in (keep, gone):
            other.b = keep
            other.points = np.vstack([other.points, centre])


def prune_graph(graph: SkeletonGraph, spur_length_px: float = 8.0, junction_merge_px: float = 10.0,
                min_loop_px: float = 12.0) -> SkeletonGraph:
    """Clean a skeleton graph in place (and return it).

    Contract short junction-junction edges, drop short loops, prune spurs
    (shortest first, never the last edge), merge degree-2 junctions.
    """
    for _ in range(1000):
        changed = False
        # short edges between two distinct junctions
        for k, e in enumerate(graph.edges):
            if (e.a != e.b and graph.kinds[e.a] == "junction" and graph.kinds[e.b] == "junction"
                    and e.length < junction_merge_px):
                _contract_edge(graph, k)
                changed = True
                break
        if changed:
            _merge_degree_two(graph)
            continue
        # short loops (holes in the mask)
        for k, e in enumerate(graph.edges):
            if e.a == e.b and graph.kinds[e.a] == "junction" and e.length < min_loop_px:
                graph.edges.pop(k)
                changed = True
                break
        if changed:
            _merge_degree_two(graph)
            continue
        # spurs
        if len(graph.edges) > 1:
            deg = graph.degrees()
            spurs = []
            for k, e in enumerate(graph.edges):
                if e.a == e.b:
                    continue
                tip_a = graph.kinds[e.a] == "tip" and deg[e.a] == 1
                tip_b = graph.kinds[e.b] == "tip" and deg[e.b] == 1
                if tip_a != tip_b and e.length < spur_length_px:
                    junction = e.b if tip_a else e.a
                    if deg[junction] >= 3:
                        spurs.append((e.length, k, e.a if tip_a else e.b))
            if spurs:
                length, k, tip = min(spurs)
                e = graph.edges[k]
                graph.pruned.append((np.asarray(graph.nodes[e.b if e.a == tip else e.a], dtype=float), length))
                graph.edges.pop(k)
                graph.kinds[tip] = "removed"
                _merge_degree_two(graph)
                continue
        break
    return graph


# ==========================================================================
# 3. path through junctions
# ==========================================================================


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


def _outward(graph: SkeletonGraph, k: int, end: int) -> np.ndarray:
    """Direction in which edge ``k`` leaves its node at ``end``.

    Measured from 3 px beyond the node (plus the radius of a merged node) to
    10 px further: the skeleton near a junction is bent by the other branch.
    """
    e = graph.edges[k]
    pts = e.points if end == 0 else e.points[::-1]
    node = e.a if end == 0 else e.b
    near = 3.0 + graph.radius.get(node, 0.0)
    return _end_direction(pts, near=near, far=near + 10.0)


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


def _pair_all(graph: SkeletonGraph, max_deflection: float, min_margin: float):
    """Pair the branches at every junction; returns (partner map, margins)."""
    partner = {}
    margins = {}
    for node, kind in enumerate(graph.kinds):
        if kind != "junction":
            continue
        ends = _edge_ends_at(graph, node)
        if len(ends) < 2:
            continue
        dirs = [_outward(graph, k, end) for k, end in ends]
        options = _best_pairings(dirs, max_deflection)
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

    max_defl = math.radians(params.max_deflection_deg)
    min_margin = math.radians(params.min_pairing_margin_deg)
    partner, margins = _pair_all(graph, max_defl, min_margin)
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
        length = _strand_length(graph, main) + end_allowance_px
        rel = (length - prior.length_px) / prior.length_px
        dist = _mean_distance(pts, np.asarray(prior.points_rc, dtype=float))
        info["trail_vs_prior"] = (round(rel, 4), round(dist, 2))
        explained_end = abs(rel) <= params.prior_end_contact_tolerance and dist <= 3.0
    return _judge_trail(graph, main, margins, params, info, prior_resolved=prior is not None and
                        info.get("prior_cost_margin") is not None
                        and info["prior_cost_margin"] >= params.min_prior_cost_margin,
                        end_explained=explained_end)


def _trail_key(trail: _Strand) -> tuple:
    """The same trail found from either end gets the same key (the two ways
    round a loop, which use the same edges in opposite orders, do not)."""
    forward = tuple(trail.steps)
    backward = tuple((k, not rev) for k, rev in reversed(trail.steps))
    return min(forward, backward)


def _passage_deflections(graph: SkeletonGraph, strand: _Strand) -> list:
    """Deflection (rad) of a strand at each junction it passes through."""
    out = []
    for (k1, r1), (k2, r2) in zip(strand.steps[:-1], strand.steps[1:]):
        d_in = _outward(graph, k1, 1 if not r1 else 0)
        d_out = _outward(graph, k2, 0 if not r2 else 1)
        out.append(math.acos(float(np.clip(-np.dot(d_in, d_out), -1.0, 1.0))))
    return out


def _against_pairing(graph: SkeletonGraph, strand: _Strand, partner: dict, margins: dict,
                     min_margin: float) -> bool:
    """Whether a strand passes a confidently paired junction other than as paired."""
    for (k1, r1), (k2, r2), node in zip(strand.steps[:-1], strand.steps[1:], strand.nodes[1:-1]):
        if margins.get(node, math.inf) < min_margin:
            continue
        arriving = (k1, 0) if r1 else (k1, 1)
        leaving = (k2, 1) if r2 else (k2, 0)
        if partner.get(arriving) != leaving:
            return True
    return False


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
    prior's centreline over its length (weight 0.5) and the turning at the
    junctions over pi (weight 0.1); the margin between the best and the
    second-best score is recorded (``prior_cost_margin``).
    """
    max_defl = math.radians(params.max_deflection_deg)
    candidates, seen, n_cornered = [], set(), 0
    for cand in _trails(graph, params.max_trails) + [s for s in strands if not s.closed]:
        key = _trail_key(cand)
        if key in seen:
            continue
        seen.add(key)
        deflections = _passage_deflections(graph, cand)
        if (deflections and max(deflections) > max_defl) or _against_pairing(
                graph, cand, partner, margins, math.radians(params.min_pairing_margin_deg)):
            n_cornered += 1
            continue
        candidates.append((cand, sum(deflections)))
    info = {"n_candidates": len(candidates), "n_cornered_candidates": n_cornered}
    if not candidates:
        return None, info
    prior_pts = np.asarray(prior.points_rc, dtype=float)
    scored = []
    for cand, turning in candidates:
        pts = cand.points(graph)
        length = _strand_length(graph, cand) + end_allowance_px
        length_err = abs(length - prior.length_px) / prior.length_px
        dist = _mean_distance(pts, prior_pts) / max(prior.length_px, 1.0)
        scored.append((length_err + 0.5 * dist + 0.1 * turning / math.pi, len(scored)))
    scored.sort()
    best_cost, best = scored[0]
    info["prior_cost"] = round(best_cost, 4)
    info["prior_cost_margin"] = round(scored[1][0] - best_cost, 4) if len(scored) > 1 else math.inf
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


# ==========================================================================
# 4. refinement
# ==========================================================================


# --------------------------------------------------------------------------
# compiled kernels of the refinement
# --------------------------------------------------------------------------
#
# The refinement handles a few dozen points per filament and frame, so its
# numpy form spent most of its time in the overhead of many small array
# operations. The loops below do the same arithmetic point by point (same
# formulas, same order of operations within each term), compiled by numba
# on first use and cached on disk (``cache=True``: the compilation, about
# ten seconds for all of them, is paid once per installation; loading the
# cache costs a fraction of a second per process). Sums run sequentially
# instead of numpy's pairwise order and ``exp`` is libm's, so results agree
# with the numpy form to rounding (~1e-15 relative), not bit for bit.
# ``error_model="numpy"``: a division by zero gives inf/NaN as numpy's would
# (the callers test for them), not an exception.


_KERNELS: list = []


def _compiled(fn):
    """Mark ``fn`` as a numba kernel, compiled when the first kernel is called.

    numba is imported only then (importing it costs about 0.1 s). All
    kernels are compiled together, as ``<name>_jit`` in this module, so that
    one kernel can call another by that name.
    """
    _KERNELS.append(fn)
    name = fn.__name__ + "_jit"

    @functools.wraps(fn)
    def call(*args):
        jit = globals().get(name)
        if jit is None:
            _compile_kernels()
            jit = globals()[name]
        return jit(*args)

    call.py_func = fn
    return call


def _compile_kernels() -> None:
    from numba import njit

    for fn in _KERNELS:
        globals()[fn.__name__ + "_jit"] = njit(cache=True, nogil=True, error_model="numpy")(fn)


@_compiled
def _strip_kernel(signal, z, tangents, normals, half, strip_halfwidth, box):
    """Pixels of each point's strip, packed to the front of each row (see :func:`_gather_strips`)."""
    ny, nx = signal.shape
    n = z.shape[0]
    side = 2 * box + 1
    v_all = np.zeros((n, side * side))
    val_all = np.zeros((n, side * side))
    counts = np.zeros(n, np.int64)
    for i in range(n):
        zr, zc = z[i, 0], z[i, 1]
        br, bc = np.int64(np.rint(zr)), np.int64(np.rint(zc))
        t0, t1 = tangents[i, 0], tangents[i, 1]
        n0, n1 = normals[i, 0], normals[i, 1]
        k = 0
        for a in range(-box, box + 1):
            r = br + a
            if r < 0 or r >= ny:
                continue
            rel_r = r - zr
            for b in range(-box, box + 1):
                c = bc + b
                if c < 0 or c >= nx:
                    continue
                rel_c = c - zc
                u = rel_r * t0 + rel_c * t1
                v = rel_r * n0 + rel_c * n1
                if abs(u) <= strip_halfwidth and abs(v) <= half:
                    v_all[i, k] = v
                    val_all[i, k] = signal[r, c]
                    k += 1
        counts[i] = k
    width = max(counts.max() if n else 0, 1)
    used = np.zeros((n, width), np.bool_)
    for i in range(n):
        used[i, :counts[i]] = True
    return v_all[:, :width].copy(), val_all[:, :width].copy(), used, counts


@_compiled
def _mean_shift_kernel(v, values, counts, psf_sigma, limit):
    """Gaussian-weighted centroids iterated to the ridge (see :func:`_mean_shift`)."""
    sw2 = psf_sigma**2
    n = v.shape[0]
    c = np.zeros(n)
    new = np.zeros(n)
    for _ in range(4):
        largest = 0.0
        for i in range(n):
            num = 0.0
            den = 0.0
            for k in range(counts[i]):
                d = v[i, k] - c[i]
                g = np.exp(-(d * d) / (2 * sw2))
                num += v[i, k] * g * values[i, k]
                den += g * values[i, k]
            x = num / den if den > 0 else c[i]
            x = min(max(x, -limit), limit)
            new[i] = x
            largest = max(largest, abs(x - c[i]))
        if largest < 1e-2:
            return new
        c[:] = new
    return c


@_compiled
def _gauss_fit_kernel(v, values, counts, psf_sigma, c0, limit):
    """Gauss-Newton fits of every profile (see :func:`_gaussian_fits`).

    Returns the centres, amplitudes, the information ``sum jperp^2`` of the
    centre, the model Gaussian ``g`` and the projected Jacobian ``jperp`` of
    the last iteration (per pixel), and the pooled squared residuals (with
    their degrees-of-freedom factor) and positive model values of the used
    pixels, point by point, for the noise model.
    """
    s2 = psf_sigma**2
    n, width = v.shape
    c = c0.copy()
    amp = np.zeros(n)
    base = np.zeros(n)
    info = np.zeros(n)
    step = np.zeros(n)
    g = np.zeros((n, width))
    jperp = np.zeros((n, width))
    for _ in range(4):
        largest = 0.0
        for i in range(n):
            m = counts[i]
            n_used = float(m)
            sg = 0.0
            sgg = 0.0
            sy = 0.0
            sgy = 0.0
            for k in range(m):
                x = v[i, k] - c[i]
                gk = np.exp(-(x * x) / (2 * s2))
                g[i, k] = gk
                sg += gk
                sgg += gk * gk
                sy += values[i, k]
                sgy += gk * values[i, k]
            det = n_used * sgg - sg * sg
            ok = det > 1e-12
            if not ok:
                det = 1.0
            a = (n_used * sgy - sg * sy) / det if ok else 0.0
            b = (sgg * sy - sg * sgy) / det if ok else 0.0
            # Gauss-Newton step in c with A and b eliminated (the c-column
            # orthogonalised against g and 1)
            jc_g = 0.0
            jc_1 = 0.0
            for k in range(m):
                jc = a * g[i, k] * (v[i, k] - c[i]) / s2
                jc_g += jc * g[i, k]
                jc_1 += jc
            coef_g = (n_used * jc_g - sg * jc_1) / det if ok else 0.0
            coef_1 = (sgg * jc_1 - sg * jc_g) / det if ok else 0.0
            info_cc = 0.0
            num = 0.0
            for k in range(m):
                jc = a * g[i, k] * (v[i, k] - c[i]) / s2
                jp = jc - coef_g * g[i, k] - coef_1
                jperp[i, k] = jp
                info_cc += jp * jp
                num += jp * (values[i, k] - a * g[i, k] - b)
            st = num / info_cc if info_cc > 0 else 0.0
            st = min(max(st, -0.5), 0.5)
            amp[i] = a
            base[i] = b
            info[i] = info_cc
            step[i] = st
            largest = max(largest, abs(st))
        for i in range(n):
            c[i] = min(max(c[i] + step[i], -limit), limit)
        if largest < 2e-3:
            break
    total = 0
    for i in range(n):
        total += counts[i]
    r2 = np.zeros(total)
    model_pos = np.zeros(total)
    j = 0
    for i in range(n):
        n_used = float(counts[i])
        dof_factor = n_used / max(n_used - 3, 1.0) if n_used > 3 else 1.0
        for k in range(counts[i]):
            r = values[i, k] - (amp[i] * g[i, k] + base[i])
            r2[j] = r**2 * dof_factor
            model_pos[j] = max(amp[i] * g[i, k], 0.0)
            j += 1
    return c, amp, info, g, jperp, r2, model_pos


@_compiled
def _fit_errors_kernel(g, jperp, counts, amp, info, a_var, b_var):
    """``sqrt(sum jperp^2 var) / sum jperp^2`` with ``var = a + b * max(A g, 0)`` per point."""
    n = g.shape[0]
    sig = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for k in range(counts[i]):
            var_pix = a_var + b_var * max(amp[i] * g[i, k], 0.0)
            acc += jperp[i, k] ** 2 * var_pix
        sig[i] = np.sqrt(acc) / info[i]
    return sig


@_compiled
def _banded_criterion_kernel(penalty, w, p, wp, lam, mu, use_mu, sure, dof_penalty):
    """One trial of :func:`smooth_points`: solve ``(W + lam P) z = W p`` and score it.

    ``P`` in LAPACK's upper banded storage (``penalty[kd + i - j, j] = P[i, j]``);
    a banded Cholesky factorisation ``U^T U`` then two triangular solves.
    Returns ``(value, z, trace, rss, status)``; ``status != 0``: the matrix
    was not positive definite (the caller falls back to scipy).
    """
    kd = penalty.shape[0] - 1
    n = w.shape[0]
    u = np.empty((kd + 1, n))
    for j in range(n):
        for r in range(kd + 1):
            u[r, j] = lam * penalty[r, j]
        u[kd, j] += w[j]
    z = np.empty((n, 2))
    for j in range(n):
        lo = max(0, j - kd)
        s = u[kd, j]
        for k in range(lo, j):
            s -= u[kd + k - j, j] ** 2
        if not s > 0.0:
            return np.nan, z, np.nan, np.nan, j + 1
        d = np.sqrt(s)
        u[kd, j] = d
        for i in range(j + 1, min(n, j + kd + 1)):
            s = u[kd + j - i, i]
            for k in range(max(0, i - kd), j):
                s -= u[kd + k - j, j] * u[kd + k - i, i]
            u[kd + j - i, i] = s / d
    for col in range(2):
        # U^T y = W p (forward), then U z = y (backward)
        for j in range(n):
            s = wp[j, col]
            for k in range(max(0, j - kd), j):
                s -= u[kd + k - j, j] * z[k, col]
            z[j, col] = s / u[kd, j]
        for j in range(n - 1, -1, -1):
            s = z[j, col]
            for i in range(j + 1, min(n, j + kd + 1)):
                s -= u[kd + j - i, i] * z[i, col]
            z[j, col] = s / u[kd, j]
    rss = 0.0
    for j in range(n):
        for col in range(2):
            rss += w[j] * (p[j, col] - z[j, col]) ** 2
    if use_mu:
        tr = 0.0
        for k in range(mu.shape[0]):
            tr += 1.0 / (1.0 + lam * mu[k])
    else:
        tr = float(kd)
    if sure:
        value = rss - n + dof_penalty * tr
    else:
        value = n * rss / max(n - 0.5 * dof_penalty * tr, 1e-9) ** 2
    return value, z, tr, rss, 0


@_compiled
def _lambda_search_kernel(penalty, w, p, wp, mu, use_mu, sure, dof_penalty, grid, hint_bracket,
                          n_golden, log_scale):
    """The search for lambda of :func:`smooth_points`, every trial compiled.

    ``grid``: the coarse scan of log10(lambda) (empty when ``hint_bracket``,
    the bracket ``(a, b)`` around a previous lambda, is used instead);
    ``n_golden`` golden-section steps; the result is evaluated at the
    bracket's middle plus ``log_scale``. Returns ``(z, log10 lambda, trace,
    rss, status)``; ``status != 0``: a trial matrix was not positive definite
    (the caller then runs the search with scipy's solver).
    """
    if grid.shape[0] > 0:
        best_k = 0
        best_value = np.inf
        for k in range(grid.shape[0]):
            value, _, _, _, status = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0 ** grid[k], mu,
                                                                  use_mu, sure, dof_penalty)
            if status != 0:
                return p, 0.0, 0.0, 0.0, status
            if np.isnan(value):  # np.argmin: the first NaN
                best_k = k
                break
            if k == 0 or value < best_value:
                best_k = k
                best_value = value
        a = grid[max(best_k - 1, 0)]
        b = grid[min(best_k + 1, grid.shape[0] - 1)]
    else:
        a, b = hint_bracket[0], hint_bracket[1]
    golden = (np.sqrt(5.0) - 1.0) / 2.0
    c = b - golden * (b - a)
    d = a + golden * (b - a)
    fc, _, _, _, s1 = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0**c, mu, use_mu, sure, dof_penalty)
    fd, _, _, _, s2 = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0**d, mu, use_mu, sure, dof_penalty)
    if s1 != 0 or s2 != 0:
        return p, 0.0, 0.0, 0.0, 1
    for _ in range(n_golden):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc, _, _, _, st = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0**c, mu, use_mu, sure,
                                                           dof_penalty)
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd, _, _, _, st = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0**d, mu, use_mu, sure,
                                                           dof_penalty)
        if st != 0:
            return p, 0.0, 0.0, 0.0, st
    best = 0.5 * (a + b) + log_scale
    _, z, tr, rss, status = _banded_criterion_kernel_jit(penalty, w, p, wp, 10.0**best, mu, use_mu, sure,
                                                         dof_penalty)
    return z, best, tr, rss, status


@lru_cache(maxsize=64)
def _difference_penalty_banded(n: int, order: int) -> np.ndarray:
    """Upper banded form ``(order + 1, n)`` of ``D^T D``, ``D`` the ``order``-th difference."""
    d = np.diff(np.eye(n), order, axis=0)
    p = d.T @ d
    ab = np.zeros((order + 1, n))
    for k in range(order + 1):
        ab[order - k, k:] = np.diagonal(p, k)
    ab.setflags(write=False)
    return ab


def smooth_points(points: np.ndarray, sigmas: np.ndarray | None = None, method: str = "sure",
                  scale: float = 1.0, order: int = 3, dof_penalty: float = 3.0,
                  refine_lambda: bool = True, lam_hint: float | None = None) -> tuple[np.ndarray, dict]:
    """Penalised least-squares smoothing of an ordered 2D point sequence.

    Minimises ``sum w_i |p_i - z_i|^2 + lambda sum |z_{i-1} - 2 z_i + z_{i+1}|^2``
    (roughly uniformly spaced points; the penalty is the discrete bending
    energy), with ``w_i = 1 / sigma_i^2`` and ``lambda`` chosen by

    - ``"sure"``: minimum of Stein's unbiased risk estimate
      ``RSS_w - n + 2 tr H``, which needs the errors ``sigma_i`` in absolute
      terms (each point is assumed to scatter along one direction, the
      normal, with standard deviation ``sigma_i``);
    - ``"gcv"``: minimum of ``n RSS_w / (n - tr H)^2`` (only the relative
      sizes of ``sigma_i`` matter).

    ``tr H = sum_k 1 / (1 + lambda mu_k)`` with ``mu_k`` the eigenvalues of
    ``W^-1/2 D^T D W^-1/2`` (banded, computed once); each trial lambda costs
    one banded solve.

    Returns
    -------
    smoothed : (n, 2) array
    info : dict
        ``lam``, ``trace`` (effective degrees of freedom), ``rss_w``.
    """
    p = np.ascontiguousarray(points, dtype=float)
    n = len(p)
    if sigmas is None:
        sigmas = np.ones(n)
    sigmas = np.asarray(sigmas, dtype=float)
    if n < order + 2 or method == "none":
        return p.copy(), {"lam": 0.0, "trace": float(n), "rss_w": 0.0}
    w = 1.0 / np.maximum(sigmas, 1e-6) ** 2
    w = np.clip(w, w.max() * 1e-6, None)
    penalty = _difference_penalty_banded(n, order)
    # eigenvalues of W^-1/2 P W^-1/2 in banded storage
    s = 1.0 / np.sqrt(w)
    scaled = penalty.copy()
    for k in range(order + 1):
        scaled[order - k, k:] *= s[k:] * s[: n - k]
    try:
        mu, _, status = _SBEV(scaled, compute_v=0, lower=0)
        mu = np.clip(mu, 0.0, None) if status == 0 else None
    except (np.linalg.LinAlgError, ValueError):
        mu = None
    wp = w[:, None] * p
    mu_values = mu if mu is not None else np.zeros(0)
    sure = method == "sure"

    def criterion(log_lam: float) -> tuple[float, np.ndarray, float, float]:
        lam = 10.0**log_lam
        # banded Cholesky solve and score, compiled (see _banded_criterion_kernel)
        value, z, tr, rss, status = _banded_criterion_kernel(penalty, w, p, wp, lam, mu_values,
                                                             mu is not None, sure, float(dof_penalty))
        if status == 0:
            return value, z, tr, rss
        # not positive definite in floating point: scipy's solver, scored the same way
        z = sla.solveh_banded(lam * penalty + np.pad(w[None, :], ((order, 0), (0, 0))), wp)
        rss = float(np.sum(w[:, None] * (p - z) ** 2))
        tr = float(np.sum(1.0 / (1.0 + lam * mu))) if mu is not None else float(order)
        if sure:
            value = rss - n + dof_penalty * tr
        else:
            value = n * rss / max(n - 0.5 * dof_penalty * tr, 1e-9) ** 2
        return value, z, tr, rss

    # A coarse scan of log10(lambda) over a wide bracket around the scale where
    # penalty and data weights balance (the criterion can be flat at both
    # ends), then a golden-section search around its best point; compiled
    # as a whole (_lambda_search_kernel), or step by step below where a
    # trial matrix is not positive definite in floating point.
    hinted = lam_hint is not None and lam_hint > 0
    n_golden = (9 if lam_hint is None else 7) if refine_lambda else 0
    if hinted:
        grid, bracket = np.zeros(0), np.array([math.log10(lam_hint) - 1.5, math.log10(lam_hint) + 1.5])
    else:
        centre = math.log10(_median_of(w))
        grid, bracket = np.linspace(centre - 4.0, centre + 10.0, 8), np.zeros(2)
    z, best, tr, rss, status = _lambda_search_kernel(penalty, w, p, wp, mu_values, mu is not None, sure,
                                                     float(dof_penalty), grid, bracket, n_golden,
                                                     math.log10(scale))
    if status == 0:
        return z, {"lam": 10.0**best, "trace": tr, "rss_w": rss, "n": n}
    if hinted:
        # a previous pass on nearly the same data: search near its lambda
        a, b = bracket
    else:
        values = [criterion(g)[0] for g in grid]
        k = int(np.argmin(values))
        a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    golden = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - golden * (b - a), a + golden * (b - a)
    fc, fd = criterion(c)[0], criterion(d)[0]
    for _ in range(n_golden):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc = criterion(c)[0]
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd = criterion(d)[0]
    best = 0.5 * (a + b) + math.log10(scale)
    _, z, tr, rss = criterion(best)
    return z, {"lam": 10.0**best, "trace": tr, "rss_w": rss, "n": n}


def _tangents_normals(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents (central differences) and left normals ``(-t_c, t_r)``."""
    t = np.empty_like(z)
    if len(z) >= 3:
        t[1:-1] = z[2:] - z[:-2]
    t[0] = z[1] - z[0]
    t[-1] = z[-1] - z[-2]
    norm = np.sqrt(t[:, 0] ** 2 + t[:, 1] ** 2)
    norm[norm == 0] = 1.0
    t /= norm[:, None]
    return t, np.column_stack([-t[:, 1], t[:, 0]])


def _vertex_curvature(z: np.ndarray) -> np.ndarray:
    """Signed curvature at the vertices (turning angle over mean segment length)."""
    d = np.diff(z, axis=0)
    h = np.hypot(d[:, 0], d[:, 1])
    theta = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    kappa = np.zeros(len(z))
    if len(z) >= 3:
        kappa[1:-1] = np.diff(theta) / np.maximum(0.5 * (h[1:] + h[:-1]), 1e-9)
        kappa[0], kappa[-1] = kappa[1], kappa[-2]
    return kappa


def _remap(image: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` at float positions (edges replicated)."""
    shape = rows.shape
    map_x = np.ascontiguousarray(cols.reshape(1, -1), dtype=np.float32)
    map_y = np.ascontiguousarray(rows.reshape(1, -1), dtype=np.float32)
    out = cv2.remap(image, map_x, map_y, interpolation=cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(shape).astype(float)


@dataclass
class _Profiles:
    offsets: np.ndarray      # (n,) normal offsets of the ridge (px)
    sigmas: np.ndarray       # (n,) their standard errors from the image noise (px)
    amplitudes: np.ndarray   # (n,) ridge amplitude (counts above background)
    v: np.ndarray            # (n, M) normal coordinate of each pixel used
    values: np.ndarray       # (n, M) pixel values (signal)
    used: np.ndarray         # (n, M) bool, pixel inside the point's strip


def _gather_strips(signal: np.ndarray, z: np.ndarray, tangents: np.ndarray, normals: np.ndarray,
                   half: float, strip_halfwidth: float):
    """Pixels of each point's strip: normal coordinate ``v``, values and a use mask.

    The strip of point ``i`` holds the pixels with ``|u| <= strip_halfwidth``
    along its tangent and ``|v| <= half`` along its normal, at their exact
    positions (no interpolation: a bilinear profile is piecewise linear
    between pixel centres, which pulls estimates towards them by amounts that
    vary slowly along a tilted line and look like real bends). Each row
    holds the point's pixels in raster order of the square around
    ``rint(z_i)``, packed to the front; the rest of the row is zeros with
    ``used`` False.
    """
    box = int(math.ceil(math.hypot(half, strip_halfwidth)))
    v, values, used, _ = _strip_kernel(signal, np.ascontiguousarray(z, dtype=float),
                                       np.ascontiguousarray(tangents, dtype=float),
                                       np.ascontiguousarray(normals, dtype=float),
                                       float(half), float(strip_halfwidth), box)
    return v, values, used


def _mean_shift(v: np.ndarray, values: np.ndarray, used: np.ndarray, psf_sigma: float,
                limit: float) -> np.ndarray:
    """Gaussian-weighted centroid of each profile, iterated to the ridge.

    Up to four rounds over all points; it stops early when no centroid moved
    by 0.01 px or more.
    """
    counts = used.sum(axis=1).astype(np.int64)
    return _mean_shift_kernel(v, values, counts, float(psf_sigma), float(limit))


def _gaussian_fits(v: np.ndarray, values: np.ndarray, used: np.ndarray, psf_sigma: float,
                   c0: np.ndarray, noise_sigma: float, limit: float):
    """Least-squares fit of ``A exp(-(v - c)^2 / 2 s^2) + b`` to every profile (s fixed).

    Gauss-Newton, up to four rounds over all profiles (they stop when no
    step reaches 0.002 px), with ``A`` and ``b`` eliminated in closed form for
    each centre (variable projection to first order: the c-column of the
    Jacobian orthogonalised against ``g`` and 1). Least squares is unbiased on
    the irregular pixel positions of a strip (a centroid is not). Returns the
    centres, their standard errors and the amplitudes; failed fits get an
    infinite error.

    Localisation errors: the pixel variance is modelled as
    ``var = a + b * model`` (background noise plus shot noise of the
    filament's own light), fitted to the pooled squared residuals of all the
    fits (:func:`_noise_model`), and propagated through the fit (sandwich
    formula for the eliminated-parameter direction ``jperp``):
    ``var(c) = sum jperp^2 var / (sum jperp^2)^2``.
    """
    counts = used.sum(axis=1).astype(np.int64)
    c, amp, info_cc, g, jperp, r2, m = _gauss_fit_kernel(v, values, counts, float(psf_sigma),
                                                          np.asarray(c0, dtype=float), float(limit))
    a_var, b_var = _noise_model(r2, m, noise_sigma)
    sig = _fit_errors_kernel(g, jperp, counts, amp, info_cc, float(a_var), float(b_var))
    bad = ~np.isfinite(sig) | (amp <= 0) | (np.abs(c) >= limit) | (info_cc <= 0)
    return c, np.where(bad, np.inf, sig), amp


def _noise_model(r2: np.ndarray, model: np.ndarray, noise_sigma: float) -> tuple[float, float]:
    """Fit ``E[r^2] = a + b * model`` to squared residuals (a, b >= 0).

    Residuals more than ~5 sigma from the fit (debris, a neighbour's light)
    are dropped once and the fit repeated. Falls back to the background noise
    alone when the data cannot support the fit.
    """
    floor = 0.25 * noise_sigma**2
    if r2.size < 20:
        return max(noise_sigma**2, floor), 0.0
    a, b = float(np.mean(r2)), 0.0
    keep = np.ones(r2.size, dtype=bool)
    for _ in range(2):
        x, y = model[keep], r2[keep]
        k = x.size
        sx, sy, sxx, sxy = x.sum(), y.sum(), float(x @ x), float(x @ y)
        det = k * sxx - sx * sx
        if k < 10 or det <= 1e-12 * max(k * sxx, 1e-300):
            b, a = 0.0, float(np.mean(y)) if k else a
        else:
            b = (k * sxy - sx * sy) / det
            a = (sy - b * sx) / k
            if b < 0:
                b, a = 0.0, sy / k
        a = max(a, floor)
        keep = r2 < 25.0 * (a + b * model)
    return float(a), float(b)


def _measure_profiles(signal: np.ndarray, z: np.ndarray, tangents: np.ndarray, normals: np.ndarray,
                      psf_sigma: float, noise_sigma: float, strip_halfwidth: float,
                      fit_sigma: bool = False, rough_start: bool = True) -> tuple[_Profiles, float]:
    """Ridge offsets across the line at each point, with errors and amplitudes.

    A mean shift (Gaussian-weighted centroid) finds each ridge roughly; if
    ``fit_sigma``, the pooled ridge-aligned profiles give the PSF sigma;
    then a least-squares Gaussian fit per point gives the offset, its error
    and the amplitude. Returns the profiles and the fitted sigma (NaN if not
    fitted).
    """
    half = max(3.0, 2.5 * psf_sigma + 1.0)
    v, values, used = _gather_strips(signal, z, tangents, normals, half, strip_halfwidth)
    limit = 0.6 * half
    c0 = _mean_shift(v, values, used, psf_sigma, limit) if rough_start else np.zeros(len(z))
    fitted = float("nan")
    if fit_sigma:
        rough = _Profiles(c0, np.zeros_like(c0), np.zeros_like(c0), v, values, used)
        # a couple of hundred pixels pin sigma down to a few per cent
        every = np.zeros(len(c0), dtype=bool)
        every[:: max(1, len(c0) // 16)] = True
        fitted = _fit_profile_sigma(rough, every)[0]
        if math.isfinite(fitted):
            psf_sigma = float(np.clip(fitted, 0.7, 4.0))
    c, sig, amp = _gaussian_fits(v, values, used, psf_sigma, c0, noise_sigma, limit)
    return _Profiles(c, sig, amp, v, values, used), fitted


def _fit_profile_sigma(profiles: _Profiles, reliable: np.ndarray) -> tuple[float, float, float]:
    """Sigma, amplitude and offset of the pooled, ridge-aligned profiles."""
    x = (profiles.v - profiles.offsets[:, None])[reliable]
    y = profiles.values[reliable]
    keep = profiles.used[reliable]
    x, y = x[keep], y[keep]
    if x.size < 10:
        return float("nan"), float("nan"), float("nan")
    n = x.size
    sy, syy = y.sum(), float(y @ y)
    best = None
    lo, hi, step = 0.6, 5.0, 0.2
    for _ in range(2):
        sigmas = np.arange(lo, hi + 1e-9, step)
        g = np.exp(-(x[None, :] ** 2) / (2 * sigmas[:, None] ** 2))  # (S, P)
        sg, sgg, sgy = g.sum(1), (g * g).sum(1), g @ y
        det = n * sgg - sg**2
        det = np.where(det > 1e-12, det, np.inf)
        amp = (n * sgy - sg * sy) / det
        base = (sgg * sy - sg * sgy) / det
        # residual sum of squares of the linear fit, in closed form
        rss = syy - amp * sgy - base * sy
        k = int(np.argmin(np.where(amp > 0, rss, np.inf)))
        best = (float(sigmas[k]), float(amp[k]), float(base[k]))
        lo, hi, step = max(0.6, best[0] - step), best[0] + step, 0.02
    return best


def _sample_along(signal: np.ndarray, curve: np.ndarray, at_end: str, psf_sigma: float,
                  inside: float, outside: float, step: float = 0.5):
    """Intensity along the curve near one end, continued along its end tangent.

    Returns arclength offsets ``s`` (0 at the end, positive outwards), the
    samples, the end point, the outward tangent and whether the outward
    window left the image.
    """
    pts = curve if at_end == "last" else curve[::-1]
    sc = arclength(pts)
    total = sc[-1]
    end = pts[-1]
    # tangent from the last ~3 px of the curve
    back = min(3.0, 0.5 * total)
    p_back = np.array([np.interp(total - back, sc, pts[:, 0]), np.interp(total - back, sc, pts[:, 1])])
    t = end - p_back
    t = t / max(np.hypot(*t), 1e-9)
    normal = np.array([-t[1], t[0]])
    s = np.arange(-min(inside, total), outside + 1e-9, step)
    on_curve = s <= 0
    centre = np.empty((len(s), 2))
    centre[on_curve, 0] = np.interp(total + s[on_curve], sc, pts[:, 0])
    centre[on_curve, 1] = np.interp(total + s[on_curve], sc, pts[:, 1])
    centre[~on_curve] = end + s[~on_curve, None] * t
    # average across the line with Gaussian weights of the PSF's width
    w_off = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    w = np.exp(-(w_off**2) / (2 * psf_sigma**2))
    w /= w.sum()
    rows = centre[:, 0, None] + w_off[None, :] * normal[0]
    cols = centre[:, 1, None] + w_off[None, :] * normal[1]
    ny, nx = signal.shape
    outside_pts = centre[~on_curve]
    left_image = bool(np.any((outside_pts[:, 0] < 0) | (outside_pts[:, 0] > ny - 1)
                             | (outside_pts[:, 1] < 0) | (outside_pts[:, 1] > nx - 1)))
    values = _remap(signal, rows, cols) @ w
    return s, values, end, t, left_image


def fit_end(signal: np.ndarray, curve: np.ndarray, at_end: str, psf_sigma: float) -> tuple[float, dict]:
    """Where the intensity along the filament falls to half: offset from the curve's end (px).

    Fits ``A Phi((s0 - s) / sigma) + b`` to the profile along the curve and its
    tangent continuation, ``sigma`` the PSF's; ``A`` and ``b`` by linear least
    squares for each ``s0`` of a 0.05 px grid.

    Returns
    -------
    s0 : float
        Positive: extend the end outwards by ``s0``; negative: trim it.
    info : dict
        ``amplitude``, ``baseline``, ``left_image``.
    """
    inside = 3.0 * psf_sigma + 3.0
    outside = 4.0 * psf_sigma + 5.0
    s, y, _, _, left_image = _sample_along(signal, curve, at_end, psf_sigma, inside, outside)
    lo, hi = max(s[0] + psf_sigma, -2.5 * psf_sigma), outside - 1.5 * psf_sigma
    limit = hi
    inner = float(np.mean(y[s <= 0])) if np.any(s <= 0) else 0.0
    outer = float(np.mean(y[s >= limit])) if np.any(s >= limit) else 0.0
    best = None
    for step in (0.25, 0.02):
        grid = np.arange(lo, hi + 1e-9, step)
        fit = _end_fit_grid(grid, s, y, psf_sigma)
        if fit is None:
            break
        best = fit
        lo, hi = best[0] - 1.5 * step, best[0] + 1.5 * step
    # The filament goes on past the window (the skeleton stopped far short
    # of the end): the profile never falls to the background. Report the
    # window's limit so that the caller extends and fits again.
    still_bright = inner > 0 and outer > 0.5 * inner
    if best is None or still_bright or best[2] > 0.5 * max(best[1], 1e-12):
        if still_bright:
            return float(limit), {"amplitude": inner, "baseline": float("nan"), "left_image": left_image,
                                  "at_limit": True}
        if best is None:
            return 0.0, {"amplitude": float("nan"), "baseline": float("nan"), "left_image": left_image,
                         "at_limit": False}
    s0, amp, base = best
    return float(s0), {"amplitude": float(amp), "baseline": float(base), "left_image": left_image,
                       "at_limit": bool(s0 > limit - 1.0)}


def _end_fit_grid(grid: np.ndarray, s: np.ndarray, y: np.ndarray, psf_sigma: float):
    """Best ``(s0, A, b)`` of ``A Phi((s0 - s) / sigma) + b`` over a grid of ``s0``."""
    model = ndtr((grid[:, None] - s[None, :]) / psf_sigma)  # (G, S)
    n = s.size
    sum_m = model.sum(axis=1)
    sum_mm = (model * model).sum(axis=1)
    sum_y = y.sum()
    sum_my = model @ y
    det = n * sum_mm - sum_m**2
    det = np.where(det > 1e-12, det, np.inf)
    amp = (n * sum_my - sum_m * sum_y) / det
    base = (sum_mm * sum_y - sum_m * sum_my) / det
    # residual sum of squares in closed form
    resid = float(y @ y) - amp * sum_my - base * sum_y
    resid = np.where(amp > 0, resid, np.inf)
    if not np.any(np.isfinite(resid)):
        return None
    k = int(np.argmin(resid))
    return grid[k], amp[k], base[k]


def _extend_or_trim(curve: np.ndarray, at_end: str, s0: float, step: float) -> np.ndarray:
    """Move one end of a polyline by ``s0`` px along it (extend along the tangent if positive)."""
    pts = curve if at_end == "last" else curve[::-1]
    if s0 > 0:
        sc = arclength(pts)
        back = min(3.0, 0.5 * sc[-1])
        p_back = np.array([np.interp(sc[-1] - back, sc, pts[:, 0]), np.interp(sc[-1] - back, sc, pts[:, 1])])
        t = pts[-1] - p_back
        t = t / max(np.hypot(*t), 1e-9)
        n_new = max(1, int(math.ceil(s0 / step)))
        extra = pts[-1] + np.outer(np.linspace(s0 / n_new, s0, n_new), t)
        pts = np.vstack([pts, extra])
    elif s0 < 0:
        sc = arclength(pts)
        keep_len = max(sc[-1] + s0, 0.25 * sc[-1])
        k = int(np.searchsorted(sc, keep_len))
        last = np.array([np.interp(keep_len, sc, pts[:, 0]), np.interp(keep_len, sc, pts[:, 1])])
        pts = np.vstack([pts[:k], last])
    return pts if at_end == "last" else pts[::-1]


def _uniform(points: np.ndarray, spacing: float, min_points: int = 4) -> np.ndarray:
    """Resample a polyline at (about) ``spacing`` px."""
    length = contour_length(points)
    n = max(min_points, int(round(length / spacing)) + 1)
    return resample(points, n)


def _smooth_resample(points: np.ndarray, spacing: float, oversample: int = 4) -> np.ndarray:
    """Resample at uniform arclength through a cubic (Catmull-Rom) interpolant of the points.

    The points are nearly evenly spaced, so a uniform Catmull-Rom spline
    (tangents from central differences) is smooth enough; it is evaluated
    ``oversample`` times per segment and that dense polyline is resampled.
    """
    p = np.asarray(points, dtype=float)
    seg = np.hypot(*np.diff(p, axis=0).T)
    p = p[np.concatenate([[True], seg > 1e-9])]
    if len(p) < 4:
        return _uniform(p, spacing, 2)
    m = np.empty_like(p)
    m[1:-1] = 0.5 * (p[2:] - p[:-2])
    m[0] = p[1] - p[0]
    m[-1] = p[-1] - p[-2]
    t = (np.arange(oversample) / oversample)[None, :, None]
    h00 = 2 * t**3 - 3 * t**2 + 1
    h10 = t**3 - 2 * t**2 + t
    h01 = -2 * t**3 + 3 * t**2
    h11 = t**3 - t**2
    a, b = p[:-1, None, :], p[1:, None, :]
    ma, mb = m[:-1, None, :], m[1:, None, :]
    dense = (h00 * a + h10 * ma + h01 * b + h11 * mb).reshape(-1, 2)
    dense = np.vstack([dense, p[-1]])
    length = contour_length(dense)
    n = max(2, int(round(length / spacing)) + 1)
    return resample(dense, n)


def _binomial_smooth(points: np.ndarray, passes: int = 2) -> np.ndarray:
    """[1, 2, 1] / 4 smoothing of a polyline's interior points, ends fixed."""
    z = np.asarray(points, dtype=float).copy()
    for _ in range(passes):
        if len(z) < 3:
            break
        z[1:-1] = 0.25 * z[:-2] + 0.5 * z[1:-1] + 0.25 * z[2:]
    return z


def _runs(flags: np.ndarray) -> list:
    """(start, stop) index ranges of consecutive True values."""
    if not flags.any():
        return []
    padded = np.concatenate([[False], flags, [False]])
    d = np.diff(padded.astype(int))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def refine_centerline(signal: np.ndarray, path_rc: np.ndarray, noise_sigma: float,
                      params: CenterlineParams, exclude_rc=()) -> tuple[np.ndarray | None, dict]:
    """Sub-pixel centreline from a skeleton path (see the module notes).

    Parameters
    ----------
    signal : 2D float32 array
        Raw frame minus its background (counts).
    path_rc : (M, 2) array
        Ordered skeleton path (px).
    noise_sigma : float
        Background noise sigma of the raw frame (counts).
    params : CenterlineParams
    exclude_rc : sequence of (2,) points
        Crossings: refinement points within ``2.5 sigma_psf`` are given no
        weight (the other strand's light would pull them).

    Returns
    -------
    points : (N, 2) array or None
        Refined centreline at ``spacing_px``; None if the profiles held no
        signal at all.
    info : dict
        ``psf_sigma_px``, ``amplitude``, ``snr``, ``lam``, ``dof``,
        ``end_shift_px`` (first, last), ``doubled_run_px``, ``left_image``.
    """
    spacing = params.refine_spacing_px
    z = _uniform(np.asarray(path_rc, dtype=float), spacing)
    # The skeleton's pixel staircase scatters by about 0.3 px; a light
    # binomial smoothing is enough for the first normals (the profile fits
    # then measure the true positions).
    z = _uniform(_binomial_smooth(z), spacing)
    psf = params.psf_sigma_px or 1.5
    info: dict = {"left_image": False, "end_shift_px": [0.0, 0.0]}
    exclude = np.asarray(exclude_rc, dtype=float).reshape(-1, 2)
    profile_sigma = float("nan")
    amplitude_ref = float("nan")
    for it in range(params.refine_passes):
        t, nrm = _tangents_normals(z)
        estimate = params.psf_sigma_px is None and it == 0
        prof, fitted = _measure_profiles(signal, z, t, nrm, psf, noise_sigma, 0.5 * spacing,
                                         fit_sigma=estimate, rough_start=(it == 0))
        if estimate and math.isfinite(fitted):
            profile_sigma = fitted
            psf = float(np.clip(fitted, 0.7, 4.0))
        elif it == 0:
            good = np.isfinite(prof.sigmas)
            if good.sum() >= 3:
                profile_sigma = _fit_profile_sigma(prof, good)[0]
        # Where the skeleton cuts a tight fold (its medial axis runs inside a
        # thick apex) the ridge can lie beyond the profile window: walk those
        # points along their normals and measure again.
        shift = np.zeros(len(z))
        limit = 0.6 * max(3.0, 2.5 * psf + 1.0)
        for _ in range(3):
            step = np.where(np.isfinite(prof.offsets), prof.offsets, 0.0)
            move = (np.abs(step) > 0.5 * limit) | (~np.isfinite(prof.sigmas) & (np.abs(step) > 0.25 * limit))
            if not move.any():
                break
            shift[move] += step[move]
            again, _ = _measure_profiles(signal, z + shift[:, None] * nrm, t, nrm, psf, noise_sigma,
                                         0.5 * spacing, rough_start=True)
            prof.offsets = np.where(move, again.offsets, prof.offsets)
            prof.sigmas = np.where(move, again.sigmas, prof.sigmas)
            prof.amplitudes = np.where(move, again.amplitudes, prof.amplitudes)
        prof.offsets = prof.offsets + shift
        finite = np.isfinite(prof.sigmas)
        if finite.sum() < 3:
            return None, info
        # single-strand amplitude: the lower-middle of the distribution, so
        # that a doubled stretch (or a bright blob) does not set it
        amp = prof.amplitudes
        amplitude_ref = float(np.percentile(amp[finite], 35))
        smooth_amp = _running_median(amp, 5)
        doubled = smooth_amp > params.doubled_ratio * max(amplitude_ref, 1e-12)
        sig = np.where(finite, prof.sigmas, 1e3)
        # A point whose profile happens to be steep claims a tiny error; one
        # such point would pin the curve. No point is trusted more than
        # twice as much (in sigma) as the typical one.
        if finite.any():
            sig = np.maximum(sig, 0.5 * _median_of(sig[finite]))
        if exclude.size:
            d = np.min(np.hypot(z[:, None, 0] - exclude[None, :, 0], z[:, None, 1] - exclude[None, :, 1]), axis=1)
            sig = np.where(d < 2.5 * psf + 1.0, 1e3, sig)
        # Long bright stretches mean two strands on top of each other (the
        # caller turns that into self_contact). Short ones are left alone: a
        # tight fold is brighter at its apex, and down-weighting it would
        # let the smoothing cut the fold.
        longest = 0.0
        for a, b in _runs(doubled):
            longest = max(longest, (b - a) * spacing)
        info["doubled_run_px"] = longest
        if params.noise_rescale:
            sig = sig * _difference_scale(prof.offsets, sig)
        moved = z + prof.offsets[:, None] * nrm
        z, sinfo = smooth_points(moved, sig, method=params.smoothing, scale=params.smoothing_scale,
                                 order=params.smoothing_order, dof_penalty=params.dof_penalty,
                                 lam_hint=info.get("lam") if it > 0 else None)
        if params.curvature_correction:
            kappa = _vertex_curvature(z)
            _, nrm2 = _tangents_normals(z)
            # ridge bias of a blurred curve, plus the sagitta of the strip
            # (pixels spread evenly over |u| <= spacing / 2: <u^2> = (spacing/2)^2 / 3)
            u2 = (0.5 * spacing) ** 2 / 3.0
            z = z - (0.5 * kappa * (psf**2 + u2))[:, None] * nrm2
        info.update(lam=sinfo["lam"], dof=sinfo["trace"])
        if params.extend_ends and it == 0:
            # the ends move once, after the first pass; the second pass then
            # refines the extended curve (a second end fit moves them by
            # hundredths of a pixel)
            for k, which in enumerate(("first", "last")):
                # A thinned diagonal band can stop 10 px or more short of the
                # mask's end: while the fitted end sits at the far edge of the
                # window, extend and fit again.
                for _ in range(5):
                    s0, einfo = fit_end(signal, z, which, psf)
                    info["left_image"] |= einfo["left_image"]
                    z = _extend_or_trim(z, which, s0, spacing)
                    info["end_shift_px"][k] += s0
                    if not einfo.get("at_limit") or einfo["left_image"]:
                        break
        z = _uniform(z, spacing)
    info["psf_sigma_px"] = profile_sigma
    info["amplitude"] = amplitude_ref
    info["snr"] = amplitude_ref / noise_sigma if noise_sigma > 0 else float("inf")
    return _smooth_resample(z, params.spacing_px), info


def _difference_scale(offsets: np.ndarray, sigmas: np.ndarray) -> float:
    """How much the normal offsets scatter beyond their stated errors (>= 1).

    Offsets are measured from the previous smooth curve, so their second
    differences are dominated by noise; for independent errors
    ``var(e_{i-1} - 2 e_i + e_{i+1}) = 6`` with ``e = offset / sigma``. The MAD
    of the second differences gives the actual scale; it is only ever used
    to widen the errors (a profile fit's linearised error is optimistic at
    low SNR), never to narrow them.
    """
    reliable = sigmas < 1e2
    if reliable.sum() < 12:
        return 1.0
    e = (offsets / sigmas)[reliable]
    d2 = e[2:] - 2.0 * e[1:-1] + e[:-2]
    mad = _median_of(np.abs(d2 - _median_of(d2)))
    return max(1.0, _MAD_SIGMA * mad / math.sqrt(6.0))


def _running_median(x: np.ndarray, width: int) -> np.ndarray:
    """Running median with edge values repeated (what scipy's ``median_filter(mode="nearest")`` gives).

    For an odd width and finite values the median of each window is one of
    its values (an order statistic), taken here from the sorted windows: the
    same numbers as scipy's filter without its per-call overhead on the few
    dozen points of a centreline. Anything else goes to scipy.
    """
    x = np.asarray(x, dtype=float)
    if len(x) < width:
        return x.copy()
    if x.ndim != 1 or width % 2 == 0 or not np.all(np.isfinite(x)):
        return median_filter(x, size=width, mode="nearest")
    half = width // 2
    padded = np.concatenate([np.full(half, x[0]), x, np.full(half, x[-1])])
    windows = np.lib.stride_tricks.sliding_window_view(padded, width)
    return np.sort(windows, axis=1)[:, half]


def _median_of(values) -> float:
    """``float(np.median(values))``, the same number, at a fraction of its overhead.

    numpy's median is the middle value of the sorted data, or the mean
    ``(a + b) / 2`` of the two middle ones for an even count, and NaN when
    any value is NaN; on the few dozen values of a centreline its generic
    machinery costs several times the sort.
    """
    x = np.asarray(values, dtype=float).ravel()
    n = x.size
    if n == 0:
        return float(np.median(x))  # NaN, with numpy's warning
    ordered = np.sort(x)
    if np.isnan(ordered[-1]):
        return float("nan")
    mid = n // 2
    if n % 2:
        return float(ordered[mid])
    return float((ordered[mid - 1] + ordered[mid]) / 2.0)


# ==========================================================================
# 5. objects of a frame
# ==========================================================================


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
                by_label.setdefault(int(lab), []).append((overlap, i))
    result = {}
    for lab, cands in by_label.items():
        cands.sort(reverse=True)
        result[lab] = (cands[0][1], cands[0][0], [i for _, i in cands[1:]])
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
    skeleton_length = graph.total_length
    choice = resolve_path(graph, params, prior)
    other_strands = choice.info.pop("other_strands_rc", [])
    diag.update(choice.info)
    if choice.points is not None:
        skeleton_length = contour_length(choice.points) if len(choice.points) > 1 else 0.0
    longest = skeleton_length
    if longest < params.min_length_px or longest**2 / max(area_px, 1) < params.min_elongation:
        return None, "too_small", float(skeleton_length), diag
    if choice.points is None:
        return None, choice.status, float(skeleton_length), diag
    path = choice.points
    path, hooks = trim_end_hooks(path, params.end_hook_px, params.end_hook_deg)
    if hooks:
        diag["end_hooks_trimmed_px"] = hooks
    exclude = [np.asarray(p, dtype=float) for p in choice.info.get("crossing_nodes", ())]
    # A pruned side branch of some length marks something touching the
    # filament there (the stubs of a short piece of debris crossing it);
    # its light would pull the profile fits. End forks (near a tip) are the
    # skeleton's own artefact and are left alone.
    s_path = arclength(path)
    for position, length in graph.pruned:
        if length < params.side_branch_px:
            continue
        k = int(np.argmin(np.hypot(path[:, 0] - position[0], path[:, 1] - position[1])))
        if min(s_path[k], s_path[-1] - s_path[k]) > params.spur_length_px:
            exclude.append(position)
    if len(exclude) > len(choice.info.get("crossing_nodes", ())):
        diag["side_branches"] = len(exclude) - len(choice.info.get("crossing_nodes", ()))
    if mask_crop is not None and smoothed_crop is not None and math.isfinite(threshold):
        psf_guess = params.psf_sigma_px or 1.5
        sigma_eff = math.sqrt(psf_guess**2 + blur_sigma_px**2)
        s_path, thick = _thick_runs(path, mask_crop, smoothed_crop, offset_rc, threshold, sigma_eff,
                                    params.thick_margin_px)
        if exclude:
            ex = np.asarray(exclude)
            near = np.min(np.hypot(path[:, None, 0] - ex[None, :, 0], path[:, None, 1] - ex[None, :, 1]), axis=1)
            thick &= near > 2.5 * psf_guess + 1.0
        longest_thick = 0.0
        for a, b in _runs(thick):
            # short thick stretches are tight folds (their inside fills in)
            # or blobs on the filament; only long ones are two strands
            run = float(s_path[min(b, len(s_path) - 1)] - s_path[a])
            longest_thick = max(longest_thick, run)
        diag["thick_run_px"] = round(longest_thick, 1)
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
    points, rinfo = refine_centerline(signal, path, noise_sigma, params, exclude_rc=exclude + near_others)
    diag.update(rinfo)
    if points is None:
        return None, "out_of_focus", float(skeleton_length), diag
    status = "ok"
    if rinfo.get("doubled_run_px", 0.0) >= params.min_contact_px:
        diag["best_guess_rc"] = points
        return None, "self_contact", float(skeleton_length), diag
    if params.min_bend_radius_px > 0 and len(points) >= 5:
        _, kappa = curvature(points)
        tightest = float(np.nanmax(np.abs(kappa[1:-1])))
        diag["max_curvature_per_px"] = round(tightest, 3)
        if tightest * params.min_bend_radius_px > 1.0:
            # a corner: two filaments meeting (a "<", a T traced round its
            # corner), not one filament's fold
            diag["corner"] = True
            diag["best_guess_rc"] = points
            return None, "ambiguous", float(skeleton_length), diag
    touching = end_touches_body(points, rinfo.get("psf_sigma_px", params.psf_sigma_px or 1.5))
    if touching:
        diag["end_touches_body"] = touching
        diag["best_guess_rc"] = points
        return None, "self_contact", float(skeleton_length), diag
    if params.max_unexplained_ridge_px > 0 and mask_crop is not None:
        unexplained, beside = unexplained_ridge(signal, points, other_strands, mask_crop, offset_rc,
                                                noise_sigma, params)
        diag["unexplained_ridge_px"] = round(unexplained, 1)
        if unexplained > params.max_unexplained_ridge_px:
            diag["best_guess_rc"] = points
            return None, "self_contact" if beside else "ambiguous", float(skeleton_length), diag
    sigma_fit = rinfo.get("psf_sigma_px", float("nan"))
    if (not rinfo.get("snr", 0.0) >= params.min_snr) or (
            math.isfinite(sigma_fit) and sigma_fit > params.max_profile_sigma_px):
        status = "out_of_focus"
    return points, status, float(skeleton_length), diag


def end_touches_body(points: np.ndarray, psf_sigma: float) -> int:
    """How many ends of a centreline point into (or lie on) the filament's own body.

    An end curling round onto its own body ('6', 'P', the end of a loop) has
    its end fit read the body's light as its own continuation, so its length
    cannot be measured. An end touches when its end point, or the ray
    continuing it along its end tangent over ``3 sigma + 3`` px (the part of
    the end fit's window, see :func:`fit_end`, where the fitted edge's own
    light still is), comes within ``sigma + 1`` px of a part of the
    centreline more than ``4 (sigma + 1)`` px plus the ray's length of
    arclength away (so not its own neighbourhood). The arms of a hairpin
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
        d = np.hypot(ray[:, None, 0] - far[None, :, 0], ray[:, None, 1] - far[None, :, 1])
        if d.min() <= reach:
            count += 1
    return count


def unexplained_ridge(signal: np.ndarray, points: np.ndarray, other_strands: list, mask_crop: np.ndarray,
                      offset_rc, noise_sigma: float, params: CenterlineParams) -> tuple[float, bool]:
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

    Returns the pixel count of the largest 8-connected unexplained piece
    (about its length in px) and whether it lies beside the centreline
    (within 8 px: a strand of the filament itself, rather than something
    else).
    """
    from scipy.spatial import cKDTree

    from .ridge import RidgeParams, ridge_points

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
        if points is not None and prior is not None:
            points = _orient_like(points, np.asarray(prior.points_rc, dtype=float))
            length = contour_length(points)
            rel = (length - prior.length_px) / prior.length_px
            diag["length_vs_prior"] = round(rel, 4)
            if status == "ok" and abs(rel) > params.length_tolerance:
                diag["best_guess_rc"] = points
                status = "self_contact" if rel < 0 else "ambiguous"
                points = None
        if diag.get("left_image"):
            touches = True
        if touches and status not in ("too_small",):
            if status in ("ambiguous", "self_contact"):
                diag["unresolved"] = status
            status = "touches_border"
        detections.append(Detection(
            label=lab, points_rc=points, status=status, com_rc=com, area_px=area,
            bbox=(r0, c0, r1, c1), mask=mask, skeleton_length_px=float(skel_len),
            touches_border=touches, prior_index=match[0] if match else None, diagnostics=diag))
    return detections


def _bounding_boxes(labels: np.ndarray, n_obj: int) -> list:
    """(r0, c0, r1, c1) per label 1..n (index 0 unused)."""
    boxes = [(0, 0, 0, 0)] * (n_obj + 1)
    from scipy import ndimage

    for lab, sl in enumerate(ndimage.find_objects(labels, max_label=n_obj), start=1):
        if sl is not None:
            boxes[lab] = (sl[0].start, sl[1].start, sl[0].stop, sl[1].stop)
    return boxes
