"""Parameters and records of the centreline stage: :class:`CenterlineParams`, :class:`Prior`, :class:`Detection`."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import ActintrackError
from ..shape import contour_length


_MAD_SIGMA = 1.482602218505602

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
    max_light_beyond_bend : float
        Light just outside a tight bend (see :func:`light_beyond_bends`), as
        a fraction of the fitted line amplitude, above which the bend is a
        turn between two filaments whose ends meet there (``ambiguous``).
        One filament's blurred line leaves at most 4 % there; the merged
        ends of a "<" about 100-200 %; 0.35 lies well between, 7 noise
        sigmas of the 4-sample mean above a line's own light at SNR 10;
        0 turns the check off.
    max_dark_stretch_px : float
        A refined centreline running longer than this (px) where the frame
        holds no line (see :func:`dark_stretch`) is not the filament's:
        ``ambiguous``. 3 px: longer than the 5-point median filter lets a
        noise dip through, shorter than any invented stretch that changes
        a length or energy measurably; 0 turns the check off.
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
    lp_px : float or None
        Persistence length of the filaments (px; ``process`` sets it from
        ``--lp-um`` and the pixel size). With it, the largest deflection
        through a junction is the thermal range of a worm-like chain over
        the junction's span (see :func:`actintrack.centerline.paths.junction_bend_bound`)
        instead of ``max_deflection_deg``; None keeps ``max_deflection_deg``.
    junction_bend_sigmas : float
        How many standard deviations of that thermal deflection (plus the
        branch directions' own error) a passage may deflect.
    trace_contact_feet : bool
        Trace a strand that stops, unpaired, at a junction of another
        filament's trail (a T's foot) as its own filament ending at the
        contact (off: such strands get no trace).
    crossing_overlap_px : float
        Longest edge (px) between two junctions that may be the overlap of
        a shallow crossing, both filaments passing along it (see
        :func:`actintrack.centerline.paths.merge_crossing_overlaps`); 0
        turns the merge off.
    contact_stem_px : float
        Longest stem (px) of a "Y" skeleton that may be the merged ends of
        two filaments meeting in a sharp "<" (see
        :func:`actintrack.centerline.paths._ends_meeting`); 0 turns it off.
    min_stem_light_ratio : float
        Light on the outer half of such a stem over the light on the arms
        (smoothed image) below which it is not two filaments' ends but one
        filament passing on (see ``detect._stem_light_ratio``). One line
        gives 1, two lines within the blur 2; measured on the rendered "<"
        of ``bench_topology.py`` 1.54-1.80 (the lines still diverge by up
        to 2 px at the stem's inner end), on its 30 deg crossings whose
        partner ends in the band 1.16-1.23; 1.4 lies between.
    fold_trace : bool
        Trace an object refused as ``self_contact`` (the mask merged two of
        its strands) again on the raw frame's ridges with a model of the
        whole object's light (:mod:`actintrack.centerline.folds`).
    fold_min_chain_px : float
        Chains of linked line points shorter than this (px) are left out of
        the candidate paths (noise; the light checks still see them).
    fold_max_join_px : float
        Largest gap (px) between two chains that a candidate path bridges
        (the apex of a fold, where the ridge detector loses the line: its
        half circumference is 7 px for a 0.45 um fold).
    fold_candidates : int
        Candidate paths through the chains that are fitted (cheapest first).
    fold_min_margin : float
        The fitted candidate of least residual sum of squares must beat the
        next distinct one by at least this many residual variances (twice
        the log-likelihood ratio; 25 is five sigmas) to be ``ok``.
    fold_max_end_sd_px : float
        Largest standard error (px) of an end's position along its tangent
        in the light model: an end lying on the body that the light cannot
        place is not measured. 1 px is about 1 % of an 8 um filament.
    fold_max_local_chi2 : float
        Largest mean squared residual of the light model, in units of the
        pixel variance (background plus the line's shot noise, both fitted,
        plus the model's own error, ``fold_model_error``), over the pixels
        within 1.5 PSF sigma of the line along any three control points
        (6 px). Some 30-60 pixels each: by noise the largest
        of a few dozen such means stays below about 1.8; a strand missed,
        claimed where there is none or traced zigzagging between two arms
        leaves several times the variance.
    fold_model_error : float
        Relative error of the blurred-line model (a fraction of its light):
        ``(fold_model_error * model)^2`` is added to the pixel variance of
        ``fold_max_local_chi2``. Where the line is bright (peak SNR 20 and
        more), the model's own mismatch (a PSF not exactly Gaussian, a bend
        tighter than the control points follow) outweighs the noise and
        would read as a missed strand; a strand missed or added leaves the
        whole line's light, 20 times this. 0.05: on bench_topology's folds
        at SNR 20-40, the right fits refused for residuals passed at 0.05
        and 0.08 alike, 0.03 passed fewer; see docs/topology.md.
    fold_min_skeleton_fraction : float
        A fold trace shorter than this fraction of the object's skeleton
        path is refused: merged strands make the skeleton shorter than the
        filament, never longer, so such a trace leaves part of the object
        out (0.9 allows the skeleton's pruned and rounded ends).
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
    max_light_beyond_bend: float = 0.35
    max_dark_stretch_px: float = 3.0
    ridge_explain_px: float = 1.5
    ridge_sigma_px: float = 1.0
    ridge_high_snr: float = 6.0
    ridge_low_snr: float = 3.0
    end_hook_px: float = 6.0
    end_hook_deg: float = 40.0
    lp_px: float | None = None
    junction_bend_sigmas: float = 2.5
    trace_contact_feet: bool = True
    crossing_overlap_px: float = 30.0
    contact_stem_px: float = 25.0
    min_stem_light_ratio: float = 1.4
    fold_trace: bool = True
    fold_min_chain_px: float = 3.0
    fold_max_join_px: float = 9.0
    fold_candidates: int = 3
    fold_min_margin: float = 25.0
    fold_max_end_sd_px: float = 1.0
    fold_max_local_chi2: float = 2.5
    fold_model_error: float = 0.05
    fold_min_skeleton_fraction: float = 0.9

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
        if not (math.isfinite(self.fold_model_error) and 0.0 <= self.fold_model_error < 1.0):
            raise ActintrackError(f"fold_model_error must be a fraction in [0, 1), got {self.fold_model_error}")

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
