"""Turns of the end-to-end vector, their regime and the paper's order parameters.

A filament in shear flow moves in *periods*: long quiet stretches, aligned
with the flow and nearly straight, separated by short events in which the
end-to-end vector turns by half a turn. Liu et al. (PNAS 2018) tell four kinds
of events apart by their signatures (their Fig. 2 and 3):

========  ===========================  =========================================
regime    the axis (chi)               shape
========  ===========================  =========================================
tumble    rotates through the          stays straight: E ~ thermal, omega ~ 1
          gradient direction (dchi=pi)
C         idem (dchi = pi)             bends as a whole (C): E rises, omega drops
U         stays near the flow          one fold travels along the filament
          direction (dchi < pi)        (tank-treading); E plateau, L_ee ~ 0
S         idem                         two opposite folds travel in from both ends
========  ===========================  =========================================

This module finds the events in a frames table (:func:`find_turns`),
classifies them and measures per turn the order parameters max E, min omega
and delta chi, the J shape's tilt phi, the fold's arclength delta_s and radius
R and the snaking speed (:func:`classify_turns`), summarises them per regime
(:func:`turns_summary`) and writes ``<stem>_turns.csv`` (:func:`write_turns`,
the one call that ``process`` and ``simulate`` make).

How turns are found
-------------------
Only rows of one filament with ``status == "ok"`` and finite ``end_to_end_um``
and ``length_um`` are used; the clock is ``strain`` when it is finite on every
such row, else ``time_s``, else the frame number. The wrapped orientation
``chi`` is unwrapped (period pi, minimal step between consecutive samples) to
an axis angle ``theta``; ``theta = k pi`` is the flow direction. A sample is
*quiet* when the axis lies within ``chi_band_rad`` of a flow direction ``k pi``
(the "band" k) and the filament is extended, ``L_ee / L >= lee_recover``.
Every maximal run of non-quiet samples is a candidate event; it is an event if

- the band before and the band after the run differ (the axis went through the
  gradient direction: a *flip*, tumble or C), or
- ``L_ee / L`` fell below ``lee_fold`` inside it (a *fold*: U or S; a strong C
  can do this too, and then the flip decides).

The two thresholds on each quantity give hysteresis: noise around one
threshold never opens or closes an event by itself. Turn boundaries sit at the
sample nearest to the middle (on the clock) of the quiet stretch between
consecutive events, so turns tile the
data; the first and last turn of each stretch of data extend to its ends.
Consecutive ok samples more than ``max_gap_frames`` frames apart split the
data (the unwrapping of chi cannot be trusted across a long gap). A run of
non-quiet samples cut by the edge of a stretch (the start or end of the data,
or a long gap) makes a *partial* turn: reported with ``complete == False``
and the reason (``partial_start``, ``partial_end``, ``partial``), and
classified only when the frames seen decide it (``_classify_partial``: a
flip seen from band to band, two folds running towards each other, one fold
travelling steadily); its measures are those of the frames seen. An event
hidden entirely in a long gap, with quiet samples on both sides, cannot be
seen at all.

How turns are classified (all thresholds are fields of :class:`TurnParams`)
--------------------------------------------------------------------------
1. ``unclassified`` when the data do not decide: partial turn, fewer than
   ``min_ok_frames`` ok frames, too many missing frames (``min_ok_fraction``),
   an event seen on fewer than ``min_event_frames`` samples, a step of the
   axis between samples too large to tell its sense (``max_chi_step_rad``;
   unless the centrelines' end-to-end vector, which keeps its direction when
   a compact shape has no axis, turns in small steps by the half turn the
   bands say), or two flips merged into one event.
2. A flip (delta chi = pi) is ``C`` when the filament bent as a whole, i.e.
   both ``max E - baseline >= c_energy_rise`` and ``min omega <=
   c_omega_max`` during the turn, after a running median over
   ``classify_median_samples`` samples; otherwise ``tumble``. Why both: thermal
   bending energy is spread evenly over the modes (kT/2 each, that is
   ``L / (2 lp)`` in units of B/L per resolved mode, plus the localisation
   noise of the centreline, which also grows with resolution), so E alone
   flags a floppy or noisy straight filament; omega is set by the gyration
   tensor, dominated by the lowest mode, and barely moves for thermal
   wiggles, while a C is a mode-1 bend that moves both. ``baseline`` is the
   straight filament's energy (thermal and noise floor): the median of the
   quiet frames' energies below their mode plus three spreads, the spread
   taken from the side below the mode (the shoulders of events lie above).
   The defaults correspond to a circular arc turning by about
   1.4-1.5 rad (80-85 degrees) end to end: E = Theta^2 / 2 = 1.0,
   omega(Theta = 1.5) = 0.856, L_ee / L = 0.91. At L / lp = 1 the thermal
   mode 1 turns the filament by 0.9 rad rms end to end (median omega of
   equilibrium shapes 0.94, but 5 % of them below 0.65: hence the median over
   consecutive samples, since a C persists over many frames and thermal
   shapes decorrelate between frames).
   Thermal reference: the fixed thresholds are not enough for floppy
   filaments (at lp/L = 1, L = 10 um, thermal shapes reach omega 0.67 and
   E 10 B/L at the optical resolution in 5 % of frames). So the decision uses only the
   samples up to the end of the compressional passage
   (``compressional_extent_rad``), and, when the quiet frames show thermal
   bending, a C must also exceed the levels that exact equilibrium shapes of
   the same filament reach (``thermal_energy_quantile`` of E,
   ``thermal_omega_quantile`` of omega, at the effective lp/L that matches
   the quiet frames' omega; ``thermal_lp_over_l``, ``thermal_energy_level``
   and ``thermal_omega_level`` in the table). A flip that holds two opposite
   complete folds (each turning by ``onset_turning_rad``) on
   ``classify_median_samples`` event frames is buckled in a higher mode, an
   S shape, not a C: it is measured as a fold turn (item 3).
   Near the threshold no rule separates C from tumble cleanly: one passage
   through the compressional quadrant amplifies thermal bending by a finite
   gain (about 8 in rms at mubar/c = 600, c = 13.3;
   :func:`actintrack.theory.flip_mode_gain`), so some flips above the
   threshold stay as straight as a tumble (docs/theory.md, "C buckling in
   shear").
3. A fold without a flip (delta chi < pi) needs centrelines: a fold is a
   stretch of same-sign (smoothed) curvature whose tangent turns by at least
   ``fold_min_turning_rad``. It is ``S`` when at least ``s_min_fraction`` of
   the event's frames that show folds show two or more, else ``U``. Without
   centrelines the turn is ``unclassified`` (reason ``no_centerlines``); if the
   end-to-end vector (from the centrelines' end points) did not turn by at
   least pi/2 the fold retracted and the turn is ``unclassified`` too.

Measures
--------
- ``max_energy``: maximum of E = E / (B/L) over the turn; for U and S turns
  the mean over the plateau, as in the paper: the plateau level is the mode
  of E over the event (half-sample mode), the plateau the frames within
  ``(1 - plateau_fraction)`` of the fold energy of that level.
  ``peak_energy`` always holds the plain maximum. A maximum over noisy
  frames reads high: on movies rendered from simulations (SNR 10) the
  processed per-frame E matches the resolution-filtered one (median -2 %,
  robust sd 16 %; a circular arc of exact E = 2.000 reads 1.959 processed
  and 1.958 filtered), yet a C turn's max E reads a median 6-11 % above
  the run's own, and resampling those per-frame errors onto the run's own
  series gives +8 %: the excess is the maximum's selection of upward errors,
  not a biased reading (``benchmarks/bench_energy_reading.py``). Compare
  maxima only between series of like noise.
- ``min_omega``; ``delta_chi_rad = max(chi) - min(chi)`` of the wrapped chi
  over the turn (the paper's definition; about pi for tumbles and C buckles,
  less with coarse sampling); ``axis_rotation_rad``: the net rotation of the
  unwrapped axis over the turn (-pi for a clockwise tumble, ~0 for U, S).
- ``n_folds``: 1 for U, 2 for S, counted over the event and the run of fold
  frames leading into it.
- ``fold_length_um`` (delta_s) and ``fold_radius_um`` = delta_s / pi, the
  paper's geometric measure (SI, "Measurement of the bend radius"): the
  arclength of the bent part. The SI reads it off the curvature profile
  ("until the curvature reaches nearly zero"), which depends on the level
  called nearly zero and fails once thermal or localisation noise keeps the
  curvature of the arms above it. Here delta_s is read off the cumulative
  turning of the fold instead: the arclength over which the tangent turns
  from ``fold_turning_quantile`` (10 %) to 90 % of the fold's turning,
  divided by 0.8. That is pi R exactly for a semicircular fold; for a
  smooth fold it is close to the width of the semicircle of the same
  turning and energy (so it agrees with the energy measure below, as the
  paper found for its two measures), and an integral of the curvature
  shrugs off its noise. (The full width at half maximum of the curvature
  would read 0.5-0.6 of it on the smooth folds of simulations.) Median over
  the fold frames (as for ``n_folds``) whose folds are complete (turning >=
  ``onset_turning_rad``), per fold.
- ``fold_radius_energy_um``: the paper's second measure
  R = B pi / (2 <E>) from the energy plateau, i.e. ``n_folds * pi L /
  (2 <E>)`` with E in B/L (an S turn holds two folds). With
  ``energy_radius_subtract_baseline`` the straight filament's baseline is
  taken off <E> first (the paper neglects it; it is the thermal and
  localisation energy of the arms).
- ``phi_rad``: tilt of the J shape's straight arm at the onset of a U turn
  (the first frame with one complete fold, in the run of fold frames that
  leads into the event), the arm's axis angle from the flow direction in
  (-pi/2, pi/2]: positive in the extensional quadrant (flow along +x,
  gradient along +y), where the paper's J shape has it: the flow puts its
  straight arm under tension, sigma ~ c_par shear (l s0 - s0^2/2) sin(phi)
  cos(phi) > 0 (SI, force balance on the arm), and a compressed arm would
  buckle rather than stay straight. NaN for S turns.
- ``v_snake_um_s``: the paper's V_snake ~ (dL_ee/dt)/2. For a hairpin whose
  two arms stay at distance h, L_ee^2 = (2 V (t - t0))^2 + h^2 exactly, so a
  quadratic fit of L_ee^2 against time over the samples with ``L_ee / L <=
  v_fit_max_lee`` around the minimum whose folds are formed (turning >=
  ``v_fit_min_turning_rad``) and away from the ends gives 2 V as the
  asymptotic slope of L_ee, free of the bias that the fold's width adds
  near the minimum. In an
  S turn the two outer strands grow at V each while the middle one shrinks at
  2 V, so L_ee changes at 4 V and V = slope / 4. NaN without ``time_s``;
  ``v_snake_um_per_strain`` is the same against strain (V / shear rate).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d

from . import shape
from .errors import ActintrackError
from .tables import TURNS_COLUMNS, write_table

__all__ = [
    "REGIMES",
    "TURN_EXTRA_COLUMNS",
    "TurnParams",
    "Fold",
    "find_folds",
    "find_turns",
    "classify_turns",
    "turns_summary",
    "write_turns",
    "turn_params_dict",
]

#: The regimes, in the order of increasing flow strength (then undecided).
REGIMES = ("tumble", "C", "U", "S", "unclassified")

#: Columns that follow :data:`actintrack.tables.TURNS_COLUMNS` in the turns table.
TURN_EXTRA_COLUMNS = [
    "filament",
    "complete",
    "reason",
    "n_ok_frames",
    "n_missing_frames",
    "event_frame_start",
    "event_frame_end",
    "time_start_s",
    "time_end_s",
    "half_turns",
    "axis_rotation_rad",
    "ee_rotation_rad",
    "min_end_to_end_ratio",
    "peak_energy",
    "baseline_energy",
    "n_folds",
    "fold_radius_energy_um",
    "v_snake_um_per_strain",
    "thermal_lp_over_l",
    "thermal_energy_level",
    "thermal_omega_level",
]

_REQUIRED = ("frame", "end_to_end_um", "length_um", "chi_rad", "energy", "omega")


@dataclass(frozen=True)
class TurnParams:
    """Thresholds for finding and classifying turns.

    Energies are E / (B / L) (the frames table's ``energy``), lengths are in
    um, angles in radians; ``L_ee / L`` is the end-to-end distance over the
    contour length of the same frame.

    Attributes
    ----------
    chi_band_rad : float
        Half-width of the band around the flow direction in which the axis
        counts as aligned (pi/4: halfway to the gradient direction). A flip
        must carry the axis from one band to the next, across a gap of
        ``pi - 2 chi_band_rad`` = pi/2, so neither chi noise nor the tilt of a
        J shape can fake one.
    chi_min_omega : float
        Below this sphericity chi is not used to unwrap the axis (the
        gyration tensor is nearly isotropic and its axis is noise).
    max_chi_step_rad : float
        The axis is unwrapped by the smaller of the two rotations between
        consecutive usable samples; when that step exceeds this (the other
        way round is then less than twice as far), an event containing it is
        unclassified (``ambiguous_rotation``): the sampling, or a compact
        shape with no axis, leaves the number of half turns open.
    lee_fold : float
        ``L_ee / L`` below which a dip counts as a fold event (a U turn goes
        down to 2R/L, an S turn to 4R/L; 0.5 is reached by a C only beyond a
        3.8 rad arc).
    lee_recover : float
        ``L_ee / L`` above which the filament counts as extended again (the
        hysteresis partner of ``lee_fold``; below the thermal mean
        sqrt(<R^2>)/L = 0.86 at L/lp = 2, the floppiest actin of the paper).
    max_gap_frames : int
        Longest run of missing frames bridged inside a stretch of data; a
        longer gap splits the data, and the turns at its edges are partial.
    min_ok_frames : int
        A turn with fewer ok frames is unclassified.
    min_ok_fraction : float
        A turn, or its event, with a smaller fraction of ok frames among its
        frames is unclassified (the maximum of E or the minimum of omega may
        have fallen into the gaps).
    min_event_frames : int
        An event seen on fewer samples is unclassified (undersampled).
    c_energy_rise : float
        Rise of max E above the quiet baseline above which a flip may be a C.
    c_omega_max : float
        min omega at or below which a flip may be a C (both must hold).
    classify_median_samples : int
        The tumble / C decision uses E and omega after a running median over
        this many consecutive samples of the turn (1: raw values), so that a
        single frame (a thermal tail, a bad segmentation) cannot make a C.
    curvature_smooth_um : float
        Gaussian smoothing (standard deviation, um) of the curvature profile
        before folds are sought (about 3 px at 0.103 um/px; folds of radius
        0.7-1.5 um are 2-5 um long). 0 turns it off.
    fold_min_turning_rad : float
        Least turning of the tangent across a same-sign curvature stretch for
        it to count as a fold (pi/2; a complete fold turns by pi).
    onset_turning_rad : float
        Turning from which a fold counts as complete (a J shape): its width
        is measured and the U turn's onset (for phi) is the first such frame.
    fold_turning_quantile : float
        delta_s is the arclength over which the fold's tangent turns from this
        fraction to ``1 -`` this fraction of its total turning, divided by
        ``1 - 2 *`` this fraction (exactly pi R for a semicircle).
    s_min_fraction : float
        Fraction of the frames showing folds that must show two or more for
        an S turn.
    plateau_fraction : float
        The energy plateau of a U or S turn is its frames whose E lies within
        ``(1 - plateau_fraction) * (level - baseline)`` of the plateau level
        (the mode of E over the event): +-15 % of the fold energy by default,
        three standard deviations of a 5 % noise.
    energy_radius_subtract_baseline : bool
        Subtract the quiet baseline from <E> before R = n pi L / (2 <E>).
    v_fit_max_lee : float
        Samples with ``L_ee / L`` at most this, around the minimum, enter the
        fit of the snaking speed (above it the J is still forming) ...
    v_fit_min_turning_rad : float
        ... if their folds (as many as the regime has) each turn by at least
        this and lie at least ``2 curvature_smooth_um`` from both ends: the
        hairpin law holds while a formed fold travels, not while the J forms
        or the fold unwinds at the far end.
    thermal_reference : bool
        A flip is C only if its bending in the compressional quadrant also
        lies beyond what thermal shapes of the same filament produce (module
        docstring, "Thermal reference"); False: the fixed thresholds alone.
    thermal_energy_quantile : float
        Quantile of the thermal per-frame E that the running median of E must
        exceed (0.95: a running median of 3 independent thermal frames does
        so with probability 0.7 % per sample, and E and omega must both be
        beyond their levels at once). Chosen on the sweep the README reports
        (0.99 / 0.01 kept 100 % of the tumbles at mubar/c = 100 but called
        only 44-69 % of the flips at 600 C for lp/L = 1-2; 0.95 / 0.05 gives
        90-100 % and 81-100 %).
    thermal_omega_quantile : float
        Quantile of the thermal per-frame omega that the running median of
        omega must fall below.
    compressional_extent_rad : float
        The samples of a flip used for the C decision: those whose axis has
        rotated by at most this from the flow band it left (pi/2 is the
        gradient direction; 3 pi / 4 keeps the passage through it, where a C
        buckle is at its strongest, and leaves out the extensional quadrant,
        where the filament is stretched straight).
    partial_fold_travel : float
        A partial turn with one fold is U when the fold, complete, travels
        along the filament by at least this fraction of its length over the
        frames seen (a J forming and tank-treading; a thermal wiggle does not
        travel).
    """

    chi_band_rad: float = math.pi / 4
    chi_min_omega: float = 0.05
    max_chi_step_rad: float = math.pi / 3
    lee_fold: float = 0.5
    lee_recover: float = 0.75
    max_gap_frames: int = 3
    min_ok_frames: int = 6
    min_ok_fraction: float = 0.6
    min_event_frames: int = 3
    c_energy_rise: float = 1.0
    c_omega_max: float = 0.85
    classify_median_samples: int = 3
    curvature_smooth_um: float = 0.3
    fold_min_turning_rad: float = math.pi / 2
    onset_turning_rad: float = 0.75 * math.pi
    fold_turning_quantile: float = 0.1
    s_min_fraction: float = 0.4
    plateau_fraction: float = 0.85
    energy_radius_subtract_baseline: bool = True
    v_fit_max_lee: float = 0.8
    v_fit_min_turning_rad: float = 0.9 * math.pi
    thermal_reference: bool = True
    thermal_energy_quantile: float = 0.95
    thermal_omega_quantile: float = 0.05
    compressional_extent_rad: float = 0.75 * math.pi
    partial_fold_travel: float = 0.2

    def __post_init__(self):
        checks = {
            "chi_band_rad": 0 < self.chi_band_rad < math.pi / 2,
            "lee_fold": 0 < self.lee_fold < self.lee_recover,
            "lee_recover": self.lee_recover <= 1.0,
            "max_gap_frames": self.max_gap_frames >= 0,
            "min_ok_frames": self.min_ok_frames >= 2,
            "min_ok_fraction": 0 <= self.min_ok_fraction <= 1,
            "min_event_frames": self.min_event_frames >= 1,
            "classify_median_samples": self.classify_median_samples >= 1,
            "curvature_smooth_um": self.curvature_smooth_um >= 0,
            "fold_min_turning_rad": self.fold_min_turning_rad > 0,
            "fold_turning_quantile": 0 < self.fold_turning_quantile < 0.5,
            "s_min_fraction": 0 < self.s_min_fraction <= 1,
            "plateau_fraction": 0 < self.plateau_fraction < 1,
            "v_fit_max_lee": 0 < self.v_fit_max_lee <= 1,
            "thermal_energy_quantile": 0.5 < self.thermal_energy_quantile < 1,
            "thermal_omega_quantile": 0 < self.thermal_omega_quantile < 0.5,
            "compressional_extent_rad": math.pi / 2 <= self.compressional_extent_rad < math.pi,
            "partial_fold_travel": 0 < self.partial_fold_travel < 1,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ActintrackError(f"TurnParams: invalid value for {', '.join(bad)}")


# --------------------------------------------------------------------------
# folds on one centreline
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class Fold:
    """One fold of a centreline.

    Attributes
    ----------
    turning_rad : float
        Signed turning of the tangent across the fold's same-sign stretch.
    peak_curvature : float
        Peak of the smoothed |curvature| (1/um).
    s_peak_um : float
        Arclength of the peak.
    s_start_um, s_end_um : float
        Edges of the fold, from its cumulative turning (see
        ``TurnParams.fold_turning_quantile``), clipped to the filament;
        ``length_um = s_end_um - s_start_um`` is delta_s.
    """

    turning_rad: float
    peak_curvature: float
    s_peak_um: float
    s_start_um: float
    s_end_um: float

    @property
    def length_um(self) -> float:
        return self.s_end_um - self.s_start_um


def _curvature_profile(r: np.ndarray, smooth_um: float):
    """Curvature on a uniform arclength grid (cell centres): raw and smoothed."""
    s_mid, kappa = shape.curvature(r)
    length = shape.contour_length(r)
    spacing = float(np.median(np.diff(s_mid))) if s_mid.size > 1 else length
    step = min(spacing, smooth_um / 2) if smooth_um > 0 else spacing
    n = int(np.clip(math.ceil(length / max(step, 1e-12)), 8, 20000))
    h = length / n
    grid = (np.arange(n) + 0.5) * h
    raw = np.interp(grid, s_mid, kappa)
    smooth = raw
    if smooth_um > 0:
        # 'nearest' keeps a fold that reaches a free end at full height up
        # to the end instead of fading it into zeros beyond the tip.
        smooth = gaussian_filter1d(raw, smooth_um / h, mode="nearest")
    return grid, raw, smooth, h, length


def find_folds(centerline, params: TurnParams | None = None) -> list[Fold]:
    """Folds of one ordered centreline (in um), in order of arclength.

    A fold is a maximal stretch of same-sign smoothed curvature whose tangent
    turns by at least ``params.fold_min_turning_rad``; its length delta_s
    comes from its cumulative turning (``params.fold_turning_quantile``).
    """
    params = params or TurnParams()
    r = shape.as_centerline(centerline)
    grid, raw, k, h, length = _curvature_profile(r, params.curvature_smooth_um)
    sign = np.sign(k)
    folds = []
    start = 0
    n = k.size
    for stop in range(1, n + 1):
        if stop < n and sign[stop] == sign[start]:
            continue
        run = slice(start, stop)
        if sign[start] != 0:
            turning = float(k[run].sum() * h)
            if abs(turning) >= params.fold_min_turning_rad:
                folds.append(_fold_edges(grid, np.abs(k), sign[start] * raw, h, length, start,
                                         stop, turning, params.fold_turning_quantile))
        start = stop
    return folds


def _fold_edges(grid, ak, signed_raw, h, length, start, stop, turning, quantile) -> Fold:
    """Extent of the fold in one same-sign run from its cumulative turning.

    The run and the peak come from the smoothed |curvature| ``ak``; the
    turning is accumulated from the unsmoothed curvature ``signed_raw``
    (taken positive for the run's sign), i.e. from the tangent angle itself,
    so that smoothing does not widen the fold.

    The tangent turns by ``|turning|`` across the run; the arclengths where
    the fraction ``quantile`` and ``1 - quantile`` of it is reached span
    ``1 - 2 quantile`` of the fold, so delta_s = that span / (1 - 2
    quantile), centred on the span. A semicircle of radius R gives pi R
    exactly; a smooth fold gives about the width of the semicircle of equal
    turning and energy (3.2 sigma for a Gaussian curvature profile, against
    3.5 sigma), and the integral is insensitive to curvature noise.
    """
    peak_i = start + int(np.argmax(ak[start:stop]))
    run = signed_raw[start:stop]
    if run.sum() * h < 0.5 * abs(turning):
        # The raw curvature disagrees with its smoothed version (noise
        # dominating a weak fold): fall back to the smoothed profile.
        run = ak[start:stop]
    # Noise can make the raw turning step back locally; the running maximum
    # keeps the cumulative turning monotone for the quantiles.
    cum = np.maximum.accumulate(np.concatenate([[0.0], np.cumsum(run) * h]))
    edges = grid[start] - 0.5 * h + h * np.arange(run.size + 1)
    total = cum[-1]
    s_lo = float(np.interp(quantile * total, cum, edges))
    s_hi = float(np.interp((1 - quantile) * total, cum, edges))
    delta_s = (s_hi - s_lo) / (1 - 2 * quantile)
    margin = quantile * delta_s
    return Fold(turning, float(ak[peak_i]), float(grid[peak_i]),
                max(s_lo - margin, 0.0), min(s_hi + margin, length))


def _arm_tilt(r: np.ndarray, fold: Fold, margin_um: float) -> float:
    """Axis angle (rad, wrapped) of the longer straight part beside a fold."""
    s = shape.arclength(r)
    length = s[-1]
    before = fold.s_start_um - margin_um
    after = fold.s_end_um + margin_um
    if before >= length - after:
        pts = r[s <= before]
    else:
        pts = r[s >= after]
    if len(pts) < 2 or shape.contour_length(pts) < max(2 * margin_um, 0.1 * length):
        return float("nan")
    return shape.orientation(pts)


# --------------------------------------------------------------------------
# the series of one filament
# --------------------------------------------------------------------------

def _wrap(x, period):
    """Wrap to [-period/2, period/2)."""
    return (np.asarray(x, dtype=float) + period / 2) % period - period / 2


def _unwrap(values, period, valid=None, return_steps=False):
    """Unwrap by minimal steps between consecutive valid values (NaN elsewhere).

    With ``return_steps``, also return at each valid sample the size of the
    step that reached it from the previous valid one (0 at the first).
    """
    values = np.asarray(values, dtype=float)
    out = np.full(values.shape, np.nan)
    step_sizes = np.zeros(values.shape)
    ok = np.isfinite(values) if valid is None else (valid & np.isfinite(values))
    idx = np.flatnonzero(ok)
    if idx.size:
        v = values[idx]
        steps = _wrap(np.diff(v), period)
        out[idx] = v[0] + np.concatenate([[0.0], np.cumsum(steps)])
        step_sizes[idx[1:]] = np.abs(steps)
    return (out, step_sizes) if return_steps else out


@dataclass
class _Series:
    frame: np.ndarray
    step: int
    clock: np.ndarray
    clock_name: str
    time: np.ndarray
    strain: np.ndarray
    chi: np.ndarray
    omega: np.ndarray
    energy: np.ndarray
    lee: np.ndarray
    length: np.ndarray
    end_to_end: np.ndarray
    segment: np.ndarray  # stretch id of each sample
    n_points: np.ndarray = None
    theta: np.ndarray = None  # unwrapped axis angle, per stretch
    chi_step: np.ndarray = None  # |step| of theta into each sample
    quiet: np.ndarray = None
    band: np.ndarray = None


def _column(df, name):
    if name in df:
        return pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)
    return np.full(len(df), np.nan)


def _series(frames: pd.DataFrame, filament: int, params: TurnParams) -> _Series | None:
    if not isinstance(frames, pd.DataFrame):
        raise ActintrackError("frames table: expected a pandas DataFrame")
    missing = [c for c in _REQUIRED if c not in frames]
    if missing:
        raise ActintrackError(f"frames table: missing column(s) {', '.join(missing)}")
    df = frames
    if "filament" in df:
        df = df[pd.to_numeric(df["filament"], errors="coerce") == filament]
    all_frames = np.sort(pd.to_numeric(df["frame"], errors="coerce").dropna().to_numpy())
    diffs = np.diff(np.unique(all_frames))
    step = int(pd.Series(diffs).mode().iloc[0]) if diffs.size else 1
    step = max(step, 1)
    if "status" in df:
        df = df[df["status"].astype(str) == "ok"]
    lee_raw = _column(df, "end_to_end_um")
    length = _column(df, "length_um")
    usable = np.isfinite(lee_raw) & np.isfinite(length) & (length > 0)
    usable &= np.isfinite(_column(df, "frame"))
    df = df[usable]
    if df.empty:
        return None
    df = df.sort_values("frame", kind="stable")
    frame = df["frame"].to_numpy().astype(np.int64)
    if np.any(np.diff(frame) == 0):
        raise ActintrackError(f"frames table: filament {filament} has more than one ok row for a frame")
    strain = _column(df, "strain")
    time = _column(df, "time_s")
    if np.all(np.isfinite(strain)):
        clock, clock_name = strain, "strain"
    elif np.all(np.isfinite(time)):
        clock, clock_name = time, "time_s"
    else:
        clock, clock_name = frame.astype(float), "frame"
    gaps = np.diff(frame) // step - 1
    segment = np.concatenate([[0], np.cumsum(gaps > params.max_gap_frames)])
    lee_um = _column(df, "end_to_end_um")
    length = _column(df, "length_um")
    return _Series(frame=frame, step=step, clock=clock, clock_name=clock_name, time=time,
                   strain=strain, chi=_column(df, "chi_rad"), omega=_column(df, "omega"),
                   energy=_column(df, "energy"), lee=lee_um / length, length=length,
                   end_to_end=lee_um, segment=segment, n_points=_column(df, "n_points"))


def _annotate(series: _Series, params: TurnParams) -> None:
    """Unwrap chi per stretch, and mark bands and quiet samples."""
    n = series.frame.size
    theta = np.full(n, np.nan)
    steps = np.zeros(n)
    valid_chi = np.isfinite(series.chi) & ~(series.omega < params.chi_min_omega)
    for seg in np.unique(series.segment):
        idx = np.flatnonzero(series.segment == seg)
        theta[idx], steps[idx] = _unwrap(series.chi[idx], math.pi, valid_chi[idx], return_steps=True)
    series.chi_step = steps
    band = np.round(theta / math.pi)
    in_band = np.abs(theta - band * math.pi) < params.chi_band_rad
    series.theta = theta
    series.band = np.where(in_band, band, np.nan)
    series.quiet = in_band & (series.lee >= params.lee_recover)


@dataclass
class _Turn:
    start: int  # sample index of the window (inclusive)
    stop: int
    ev_start: int  # sample index of the event
    ev_stop: int
    open_start: bool
    open_end: bool
    half_turns: float
    fold: bool


def _events(series: _Series, idx: np.ndarray, params: TurnParams) -> list[tuple]:
    """Events of one stretch: (i0, i1, open_start, open_end, half_turns, fold)."""
    quiet = series.quiet[idx]
    band = series.band[idx]
    lee = series.lee[idx]
    n = idx.size
    events = []
    i = 0
    while i < n:
        if quiet[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and not quiet[j + 1]:
            j += 1
        open_start, open_end = i == 0, j == n - 1
        fold = bool(np.nanmin(lee[i:j + 1]) < params.lee_fold)
        if open_start or open_end:
            # Cut by the edge of the data or a long gap: whatever happened
            # there was not seen whole, so it is a partial turn (reported,
            # never classified) even without a flip or fold in sight.
            events.append((i, j, open_start, open_end, float("nan"), fold))
        else:
            half = band[j + 1] - band[i - 1] + 0.0  # + 0.0: no "-0.0"
            if half != 0 or fold:
                events.append((i, j, False, False, half, fold))
        i = j + 1
    return events


def _turn_windows(series: _Series, params: TurnParams) -> list[_Turn]:
    turns = []
    for seg in np.unique(series.segment):
        idx = np.flatnonzero(series.segment == seg)
        events = _events(series, idx, params)
        clock = series.clock[idx]
        bounds = [0]
        for (_, prev_end, *_), (next_start, *_) in zip(events[:-1], events[1:]):
            # The quiet samples prev_end+1 .. next_start-1 (at least one):
            # the one nearest to their middle on the clock.
            q0, q1 = prev_end + 1, next_start - 1
            middle = 0.5 * (clock[q0] + clock[q1])
            bounds.append(q0 + int(np.argmin(np.abs(clock[q0:q1 + 1] - middle))))
        bounds.append(idx.size - 1)
        for e, (i0, i1, o0, o1, half, fold) in enumerate(events):
            turns.append(_Turn(idx[bounds[e]], idx[bounds[e + 1]], idx[i0], idx[i1], o0, o1,
                               half, fold))
    return turns


def _missing(series: _Series, a: int, b: int) -> int:
    """Frames missing between samples a and b (inclusive window)."""
    span = (series.frame[b] - series.frame[a]) // series.step + 1
    return int(span - (b - a + 1))


def _half_sample_mode(values: np.ndarray) -> float:
    """Mode of a sample by repeated halving (Bickel's half-sample mode)."""
    x = np.sort(values)
    while x.size > 3:
        half = (x.size + 1) // 2
        widths = x[half - 1:] - x[:x.size - half + 1]
        i = int(np.argmin(widths))
        x = x[i:i + half]
    return float(np.median(x))


def _baseline_energy(series: _Series) -> float:
    """Energy of the straight filament (its thermal and noise floor).

    Quiet samples also hold the shoulders of events that have not yet left
    the flow band or shortened much (a J forming, a C growing); in a short
    movie they can be most of them, but their energy only lies above the
    floor. So: the mode of the quiet energies (half-sample mode), a spread
    from the samples below it only, the samples up to mode + 3 spreads, and
    their median.
    """
    e = series.energy[series.quiet & np.isfinite(series.energy)]
    if not e.size:
        return float("nan")
    mode = _half_sample_mode(e)
    below = e[e <= mode]
    spread = 1.4826 * float(np.median(mode - below)) if below.size else 0.0
    kept = e[e <= mode + 3 * spread + 1e-12 * max(abs(mode), 1.0)]
    return float(np.median(kept))


@dataclass(frozen=True)
class _Thermal:
    """Bending that thermal shapes of this filament produce (per frame, at the optical resolution)."""

    lp_over_l: float  # effective lp/L of the quiet frames (thermal and measurement noise together)
    energy: float  # thermal_energy_quantile of E
    omega: float  # thermal_omega_quantile of omega


@lru_cache(maxsize=256)
def _thermal_stats(lp_key: float, length_key: float, n_points: int, q_energy: float,
                   q_omega: float) -> tuple[float, float, float, float]:
    """(median E, quantile q_energy of E, median 1 - omega, quantile q_omega of omega) of thermal shapes."""
    from .resolution import thermal_samples

    energy, omega = thermal_samples(lp_key, length_key, n_points=n_points, n_samples=_THERMAL_SAMPLES)
    return (float(np.median(energy)), float(np.quantile(energy, q_energy)), float(np.median(1.0 - omega)),
            float(np.quantile(omega, q_omega)))


def _round_sig(x: float, digits: int = 2) -> float:
    return float(f"{x:.{digits}g}")


def _thermal_reference(series: _Series, baseline: float, params: TurnParams) -> _Thermal | None:
    """The thermal level of this filament's bending (None when it cannot be told).

    The quiet frames' sphericity fixes an effective lp/L: 1 - omega is set
    by the lowest bending modes, which the microscope resolves and which
    localisation noise barely moves, and for thermal shapes it is close to
    proportional to L / lp. So ``lp_eff`` is the lp/L at which exact
    equilibrium shapes (the filament's length and point count, seen at the
    optical resolution: :func:`actintrack.resolution.thermal_samples`) have
    the quiet frames' median 1 - omega (one rescaling from lp/L = 1, then
    one refinement). Those shapes give the thermal levels: omega's
    ``thermal_omega_quantile`` and E's ``thermal_energy_quantile``: the
    quiet frames' E (the baseline) split into a thermal part (at most the
    thermal median, scaled by the quantile-to-median ratio of thermal E:
    a few modes, a broad distribution) and the rest, measurement noise
    (the sum over many modes, narrow, added as it is). A filament
    with (almost) no quiet bending has no thermal reference: the fixed
    thresholds decide alone.
    """
    if not params.thermal_reference:
        return None
    quiet_omega = series.omega[series.quiet & np.isfinite(series.omega)]
    length = _nan_stat(np.median, series.length)
    if quiet_omega.size < 3 or not np.isfinite(length) or length <= 0:
        return None
    deficit = float(np.median(1.0 - quiet_omega))
    n_points = _nan_stat(np.median, series.n_points) if series.n_points is not None else float("nan")
    n_points = int(np.clip(n_points, 16, 128)) if np.isfinite(n_points) else 64
    length = _round_sig(length, 3)
    qe, qo = params.thermal_energy_quantile, params.thermal_omega_quantile
    at_one = _thermal_stats(1.0, length, n_points, qe, qo)[2]
    if not deficit > at_one / _THERMAL_MAX_LP:
        return None  # thermal bending below anything a C could be confused with
    lp_eff = _round_sig(min(max(at_one / deficit, 0.05), _THERMAL_MAX_LP))
    lp_eff = _round_sig(min(max(lp_eff * _thermal_stats(lp_eff, length, n_points, qe, qo)[2] / deficit,
                                0.05), _THERMAL_MAX_LP))
    e_median, e_level, _, o_level = _thermal_stats(lp_eff, length, n_points, qe, qo)
    # The quiet energy is thermal (broad: a few modes, its quantile a multiple of its median) plus
    # noise (narrow: the sum over many modes, added as it is).
    quiet = baseline if np.isfinite(baseline) else e_median
    thermal_part = min(quiet, e_median)
    return _Thermal(lp_eff, thermal_part * e_level / e_median + (quiet - thermal_part), o_level)


#: Equilibrium shapes drawn per thermal reference (quantiles 0.01 / 0.99 to about 10 % in E).
_THERMAL_SAMPLES = 1000
#: Above this effective lp/L the thermal reference is not used (thermal omega then stays above 0.999).
_THERMAL_MAX_LP = 1e3


# --------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------

def find_turns(frames: pd.DataFrame, params: TurnParams | None = None, *,
               filament: int = 0) -> pd.DataFrame:
    """Split one filament's frames table into turns (periods of motion).

    Parameters
    ----------
    frames : DataFrame
        A frames table (``actintrack.tables.FRAMES_COLUMNS``). Rows of other
        filaments and rows whose status is not ``ok`` are ignored.
    params : TurnParams, optional
        Thresholds (see the module docstring for the algorithm).
    filament : int
        Track id of the filament (0: the filament of interest).

    Returns
    -------
    DataFrame
        One row per turn, in time order: ``turn, frame_start, frame_end,
        strain_start, strain_end, time_start_s, time_end_s,
        event_frame_start, event_frame_end, complete, partial`` (``""``,
        ``"start"``, ``"end"`` or ``"both"``), ``half_turns`` (band change
        of the axis, negative for clockwise rotation; NaN for partial
        turns), ``fold`` (L_ee / L dipped below ``lee_fold``), ``n_ok_frames``
        and ``n_missing_frames``. Empty (with these columns) when no turn or
        no ok row exists. ``attrs["clock"]`` names the clock used
        (``strain``, ``time_s`` or ``frame``).
    """
    params = params or TurnParams()
    series = _series(frames, filament, params)
    if series is None:
        return _windows_table(None, [])
    _annotate(series, params)
    table = _windows_table(series, _turn_windows(series, params))
    table.attrs["clock"] = series.clock_name
    return table


def _windows_table(series, turns) -> pd.DataFrame:
    columns = ["turn", "frame_start", "frame_end", "strain_start", "strain_end", "time_start_s",
               "time_end_s", "event_frame_start", "event_frame_end", "complete", "partial",
               "half_turns", "fold", "n_ok_frames", "n_missing_frames"]
    rows = []
    for number, t in enumerate(turns):
        partial = {(False, False): "", (True, False): "start", (False, True): "end",
                   (True, True): "both"}[(t.open_start, t.open_end)]
        rows.append({
            "turn": number,
            "frame_start": int(series.frame[t.start]),
            "frame_end": int(series.frame[t.stop]),
            "strain_start": series.strain[t.start],
            "strain_end": series.strain[t.stop],
            "time_start_s": series.time[t.start],
            "time_end_s": series.time[t.stop],
            "event_frame_start": int(series.frame[t.ev_start]),
            "event_frame_end": int(series.frame[t.ev_stop]),
            "complete": not (t.open_start or t.open_end),
            "partial": partial,
            "half_turns": t.half_turns,
            "fold": t.fold,
            "n_ok_frames": t.stop - t.start + 1,
            "n_missing_frames": _missing(series, t.start, t.stop),
        })
    if not rows:
        return _typed_empty(columns, {"complete": bool, "fold": bool, "partial": object})
    return pd.DataFrame(rows, columns=columns)


def _typed_empty(columns, special=None) -> pd.DataFrame:
    special = special or {}
    ints = {"turn", "frame_start", "frame_end", "event_frame_start", "event_frame_end",
            "n_ok_frames", "n_missing_frames", "filament", "n_folds"}
    data = {}
    for c in columns:
        if c in special:
            data[c] = pd.Series(dtype=special[c])
        elif c in ints:
            data[c] = pd.Series(dtype="int64")
        else:
            data[c] = pd.Series(dtype=float)
    return pd.DataFrame(data)


def _centerline_lookup(centerlines: pd.DataFrame | None, filament: int):
    """frame -> (N, 2) centreline array, for one filament."""
    if centerlines is None:
        return {}
    if not isinstance(centerlines, pd.DataFrame):
        raise ActintrackError("centerlines table: expected a pandas DataFrame")
    missing = [c for c in ("frame", "x_um", "y_um") if c not in centerlines]
    if missing:
        raise ActintrackError(f"centerlines table: missing column(s) {', '.join(missing)}")
    df = centerlines
    if "filament" in df:
        df = df[pd.to_numeric(df["filament"], errors="coerce") == filament]
    if df.empty:
        return {}
    order = ["frame", "point"] if "point" in df else ["frame"]
    df = df.sort_values(order, kind="stable")
    frames = df["frame"].to_numpy().astype(np.int64)
    xy = df[["x_um", "y_um"]].to_numpy(dtype=float)
    uniq, first = np.unique(frames, return_index=True)
    bounds = np.append(first, len(frames))
    lookup = {}
    for f, a, b in zip(uniq, bounds[:-1], bounds[1:]):
        r = xy[a:b]
        if b - a >= 3 and np.all(np.isfinite(r)) and shape.contour_length(r) > 0:
            lookup[int(f)] = r
    return lookup


def classify_turns(frames: pd.DataFrame, centerlines: pd.DataFrame | None = None,
                   params: TurnParams | None = None, *, filament: int = 0) -> pd.DataFrame:
    """Find the turns of one filament, classify them and measure them.

    Parameters
    ----------
    frames : DataFrame
        Frames table (``FRAMES_COLUMNS``); see :func:`find_turns`.
    centerlines : DataFrame, optional
        Centrelines table (``CENTERLINES_COLUMNS``, um). Needed to tell U
        from S and for phi, delta_s and the geometric R.
    params : TurnParams, optional
        Thresholds (module docstring).
    filament : int
        Track id of the filament.

    Returns
    -------
    DataFrame
        ``TURNS_COLUMNS`` followed by :data:`TURN_EXTRA_COLUMNS`, one row per
        turn in time order; empty with those columns when there is no turn
        (no ok row, or nothing happened). Besides the measures of the module
        docstring: ``complete`` (False for partial turns), ``reason`` (why a
        turn is ``unclassified``: ``partial_start``, ``partial_end``,
        ``partial``, ``too_few_frames``, ``gaps``, ``undersampled``,
        ``ambiguous_rotation``, ``merged_turns``, ``no_centerlines``,
        ``no_fold_found``, ``fold_retracted``; empty otherwise),
        ``n_ok_frames`` and ``n_missing_frames`` in the turn,
        ``event_frame_start/end`` (the non-quiet samples), ``time_start_s``
        and ``time_end_s``, ``half_turns`` (band change of the axis),
        ``ee_rotation_rad`` (rotation of r(L) - r(0) over the turn, from the
        centrelines), ``min_end_to_end_ratio`` (min L_ee / L),
        ``peak_energy``, ``baseline_energy`` and the extra measures
        ``fold_radius_energy_um`` and ``v_snake_um_per_strain``.
        ``attrs["clock"]`` names the clock used.

    Raises
    ------
    ActintrackError
        A table without the columns needed, or with two ok rows of the
        filament for one frame.
    """
    params = params or TurnParams()
    columns = TURNS_COLUMNS + TURN_EXTRA_COLUMNS
    series = _series(frames, filament, params)
    if series is None:
        return _empty_turns()
    _annotate(series, params)
    windows = _turn_windows(series, params)
    if not windows:
        return _empty_turns()
    lines = _centerline_lookup(centerlines, filament)
    baseline = _baseline_energy(series)
    thermal = _thermal_reference(series, baseline, params)
    psi = _end_to_end_angles(series, lines)
    rows = [_measure_turn(number, t, series, lines, psi, baseline, params, filament, thermal)
            for number, t in enumerate(windows)]
    out = pd.DataFrame(rows, columns=columns)
    out.attrs["clock"] = series.clock_name
    return out


def _empty_turns() -> pd.DataFrame:
    return _typed_empty(TURNS_COLUMNS + TURN_EXTRA_COLUMNS,
                        {"regime": object, "reason": object, "complete": bool})


def _end_to_end_angles(series: _Series, lines: dict) -> np.ndarray:
    """Unwrapped angle of r(L) - r(0) per sample (NaN without a centreline)."""
    psi = np.full(series.frame.size, np.nan)
    for i, f in enumerate(series.frame):
        r = lines.get(int(f))
        if r is not None:
            d = r[-1] - r[0]
            if np.hypot(*d) > 0:
                psi[i] = math.atan2(d[1], d[0])
    out = np.full_like(psi, np.nan)
    for seg in np.unique(series.segment):
        idx = np.flatnonzero(series.segment == seg)
        out[idx] = _unwrap(psi[idx], 2 * math.pi)
    return out


def _running_median(values, k: int) -> np.ndarray:
    """Centred running median over k consecutive samples (fewer at the ends)."""
    if k <= 1:
        return np.asarray(values, dtype=float)
    return pd.Series(values, dtype=float).rolling(k, center=True, min_periods=1).median().to_numpy()


def _nan_stat(fn, values):
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(fn(values)) if values.size else float("nan")


def _measure_turn(number, t: _Turn, series: _Series, lines, psi, baseline, params, filament, thermal=None):
    w = slice(t.start, t.stop + 1)
    energy = series.energy[w]
    chi = series.chi[w]
    theta = series.theta[w]
    fin_theta = np.flatnonzero(np.isfinite(theta))
    fin_psi = np.flatnonzero(np.isfinite(psi[w]))
    row = {
        "turn": number,
        "frame_start": int(series.frame[t.start]),
        "frame_end": int(series.frame[t.stop]),
        "strain_start": series.strain[t.start],
        "strain_end": series.strain[t.stop],
        "regime": "unclassified",
        "max_energy": _nan_stat(np.max, energy),
        "min_omega": _nan_stat(np.min, series.omega[w]),
        "delta_chi_rad": _nan_stat(np.max, chi) - _nan_stat(np.min, chi),
        "phi_rad": float("nan"),
        "fold_length_um": float("nan"),
        "fold_radius_um": float("nan"),
        "v_snake_um_s": float("nan"),
        "filament": int(filament),
        "complete": not (t.open_start or t.open_end),
        "reason": "",
        "n_ok_frames": t.stop - t.start + 1,
        "n_missing_frames": _missing(series, t.start, t.stop),
        "event_frame_start": int(series.frame[t.ev_start]),
        "event_frame_end": int(series.frame[t.ev_stop]),
        "time_start_s": series.time[t.start],
        "time_end_s": series.time[t.stop],
        "half_turns": t.half_turns,
        "axis_rotation_rad": (float(theta[fin_theta[-1]] - theta[fin_theta[0]])
                              if fin_theta.size else float("nan")),
        "ee_rotation_rad": (float(psi[w][fin_psi[-1]] - psi[w][fin_psi[0]])
                            if fin_psi.size >= 2 else float("nan")),
        "min_end_to_end_ratio": _nan_stat(np.min, series.lee[w]),
        "peak_energy": _nan_stat(np.max, energy),
        "baseline_energy": baseline,
        "n_folds": 0,
        "fold_radius_energy_um": float("nan"),
        "v_snake_um_per_strain": float("nan"),
        "thermal_lp_over_l": thermal.lp_over_l if thermal is not None else float("nan"),
        "thermal_energy_level": thermal.energy if thermal is not None else float("nan"),
        "thermal_omega_level": thermal.omega if thermal is not None else float("nan"),
    }
    reason = _undecided(t, series, row, params)
    if reason == "ambiguous_rotation" and _end_to_end_decides(t, series, psi):
        reason = ""
    if reason:
        row["reason"] = reason
        if reason.startswith("partial"):
            _classify_partial(row, t, series, lines, baseline, params, thermal)
        return row
    flip = np.isfinite(t.half_turns) and t.half_turns != 0
    if flip:
        if lines and _s_buckled(series, t, lines, params):
            # bent into two opposite folds while it flipped: an S shape, not a C (a bend as a
            # whole); the fold analysis measures it
            _measure_fold_turn(row, t, series, lines, baseline, params)
            if row["regime"] != "unclassified":
                return row
            row["reason"] = ""
        direction = 1.0 if t.half_turns > 0 else -1.0
        start_band = series.band[t.ev_start - 1] if t.ev_start > t.start else float("nan")
        if not np.isfinite(start_band):
            start_band = float(np.round(series.theta[t.start] / math.pi))
        row["regime"] = "C" if _bent(series, t, start_band, direction, baseline, params, thermal) else "tumble"
        return row
    _measure_fold_turn(row, t, series, lines, baseline, params)
    return row


def _s_buckled(series: _Series, t: _Turn, lines, params) -> bool:
    """Whether a flip held two opposite complete folds on ``classify_median_samples`` event frames.

    A C is a bend of the filament as a whole: one sign of curvature. At
    strong flow a flipping filament buckles in a higher mode instead, two
    opposite folds (each turning by at least ``onset_turning_rad``) with a
    straight middle: the S shape (at mubar/c = 1e4, lp/L = 5: folds of
    about 3 rad and 0.25-0.3 L each, E ~ 37 B/L, where a C of the same
    omega holds ~5). Persistence over a few frames, as for the C decision,
    keeps a thermal wiggle of a floppy filament from counting.
    """
    seen = 0
    for i in range(t.ev_start, t.ev_stop + 1):
        r = lines.get(int(series.frame[i]))
        if r is None:
            continue
        complete = [f.turning_rad for f in find_folds(r, params) if abs(f.turning_rad) >= params.onset_turning_rad]
        if len(complete) >= 2 and min(complete) < 0 < max(complete):
            seen += 1
    return seen >= max(params.classify_median_samples, 1)


def _end_to_end_decides(t: _Turn, series: _Series, psi: np.ndarray) -> bool:
    """Whether the end-to-end vector settles the sense of a flip whose axis steps were too large.

    The gyration axis has period pi and no direction at all when the shape
    is compact (omega near 0: a floppy filament bent through the gradient
    direction); the end-to-end vector keeps its direction (period 2 pi).
    When it is seen on every sample of the event and the one either side,
    each step smaller than pi/3 (so the sense of every step is plain), and
    its net turn over the window agrees with the half turn counted from the
    bands (within pi/2), the flip is the one the bands say.
    """
    if not (np.isfinite(t.half_turns) and abs(t.half_turns) == 1):
        return False
    a, b = max(t.ev_start - 1, t.start), min(t.ev_stop + 1, t.stop)
    seen = psi[a:b + 1]
    if seen.size < 2 or not np.all(np.isfinite(seen)) or np.max(np.abs(np.diff(seen))) >= math.pi / 3:
        return False
    window = psi[t.start:t.stop + 1]
    window = window[np.isfinite(window)]
    return bool(abs(window[-1] - window[0] - t.half_turns * math.pi) < math.pi / 2)


def _compressional(series: _Series, t: _Turn, start_band: float, direction: float, params) -> np.ndarray:
    """Mask over the turn's window: the samples up to the end of the compressional passage.

    The axis' rotation from the band it left, ``d = (theta - band pi) *
    direction``, runs from 0 to pi over a flip; the samples before the first
    one with ``d > compressional_extent_rad`` (the compressional quadrant and
    the passage through the gradient direction) are kept, the extensional
    quadrant, where the flow stretches the filament straight, is not.
    """
    theta = series.theta[t.start:t.stop + 1]
    d = (theta - start_band * math.pi) * direction
    beyond = np.flatnonzero(d > params.compressional_extent_rad)
    mask = np.ones(theta.size, dtype=bool)
    if beyond.size:
        mask[beyond[0]:] = False
    return mask


def _bent(series: _Series, t: _Turn, start_band: float, direction: float, baseline: float, params,
          thermal: _Thermal | None) -> bool:
    """Whether a flip bent as a whole (C) during its compressional passage.

    E and omega after a running median over ``classify_median_samples``
    samples: a C buckle lasts a good part of the flip (of order 1 / shear
    rate, many frames), whereas thermal shapes decorrelate between frames
    (mode 1 of an 8 um actin filament relaxes in ~10 ms, frames are 65 ms
    apart) and a mis-segmented frame is a single outlier; neither survives a
    median over a few consecutive samples. Bent means: max E at least
    ``c_energy_rise`` above the quiet baseline and min omega at most
    ``c_omega_max`` (a mode-1 bend of about 1.4 rad), and, with a thermal
    reference, both beyond the thermal levels of this filament (E above,
    omega below), so that thermal bending of a floppy filament is not read
    as buckling.
    """
    w = slice(t.start, t.stop + 1)
    k = params.classify_median_samples
    e_med = _running_median(series.energy[w], k)
    o_med = _running_median(series.omega[w], k)
    mask = _compressional(series, t, start_band, direction, params)
    if not np.any(mask & np.isfinite(e_med)):
        mask = np.ones(e_med.size, dtype=bool)
    peak, low = _nan_stat(np.max, e_med[mask]), _nan_stat(np.min, o_med[mask])
    rise = peak - (baseline if np.isfinite(baseline) else 0.0)
    bent = rise >= params.c_energy_rise and low <= params.c_omega_max
    if bent and thermal is not None:
        bent = peak > thermal.energy and low < thermal.omega
    return bool(bent)


def _classify_partial(row: dict, t: _Turn, series: _Series, lines, baseline, params, thermal) -> None:
    """Classify a turn cut by the edge of the data when the frames seen decide it (updates ``row``).

    ``complete`` stays False and ``reason`` says where it was cut; the
    extremes of a partial turn (max E, min omega, delta chi) are those of the
    frames seen. The regime is decided as follows, and left
    ``unclassified`` otherwise:

    - the axis seen crossing the gradient direction (once, with no
      ambiguous step), clockwise as the flow turns it, from one flow band
      into the next, with a quiet side (not cut at both ends): a flip. ``C`` when it bent (:func:`_bent`, on the
      compressional samples seen); ``tumble`` when it did not and its
      compressional passage was seen on at least ``min_event_frames``
      samples before the crossing, since a buckle could otherwise have been
      missed;
    - no crossing, and two or more complete folds (turning at least
      ``onset_turning_rad``) on at least ``min_event_frames`` of the event's
      frames and on at least ``s_min_fraction`` of those showing complete
      folds: ``S``;
    - no crossing, one complete fold on at least ``min_event_frames`` of
      the event's frames, travelling along the filament by at least
      ``partial_fold_travel`` of its length over them, steadily (position
      against time correlated by at least 0.9): ``U``; the S's two folds must
      likewise run towards each other (their gap shrinking steadily).
    """
    n_ok = row["n_ok_frames"]
    if n_ok < params.min_ok_frames or n_ok / (n_ok + row["n_missing_frames"]) < params.min_ok_fraction:
        return
    ev = slice(t.ev_start, t.ev_stop + 1)
    if np.max(series.chi_step[ev], initial=0.0) > params.max_chi_step_rad:
        return  # the sense of rotation is not known
    theta = series.theta[t.start:t.stop + 1]
    fin = np.flatnonzero(np.isfinite(theta))
    if fin.size < 2:
        return
    nearest = np.round(theta[fin] / math.pi)
    crossings = np.flatnonzero(np.diff(nearest) != 0)
    if crossings.size > 1:
        return  # more than one flip, or back and forth: not one turn seen
    if crossings.size == 1:
        i = crossings[0]
        direction = float(np.sign(nearest[i + 1] - nearest[i]))
        start_band = float(nearest[i])
        # A flip seen means seen from band to band, in the sense the flow turns it (clockwise for
        # the conventions' flow along +x and gradient along +y): the cut may only hide the quiet
        # part before or after. A rotation the other way is no flip in this flow.
        # It also needs a quiet (aligned, extended) side: a flow flip starts from, or ends in, one.
        d = (theta[fin] - start_band * math.pi) * direction
        # Band to band: seen from within half a band's width of the first band's edge to as far past
        # the gradient direction (d = pi/2 +- chi_band / 2).
        reach = 0.5 * params.chi_band_rad
        if ((t.open_start and t.open_end) or direction != _FLOW_SENSE or d[0] > math.pi / 2 - reach
                or d[-1] < math.pi / 2 + reach):
            return
        if _bent(series, t, start_band, direction, baseline, params, thermal):
            row["regime"] = "C"
        elif i + 1 >= params.min_event_frames:  # the compressional passage seen on enough samples
            row["regime"] = "tumble"
        return
    if not lines:
        return
    one, two = [], []  # (sample, fold position / L): one fold; (sample, gap between the outer folds / L)
    for i in range(t.ev_start, t.ev_stop + 1):
        r = lines.get(int(series.frame[i]))
        if r is None:
            continue
        length = shape.contour_length(r)
        formed = [f for f in find_folds(r, params) if abs(f.turning_rad) >= params.onset_turning_rad]
        if len(formed) >= 2:
            two.append((i, (formed[-1].s_peak_um - formed[0].s_peak_um) / length))
        elif len(formed) == 1:
            one.append((i, formed[0].s_peak_um / length))
    # Folds of a turn travel steadily (tank-treading; an S's two folds run towards each other),
    # whereas thermal or beating wiggles come and go in place or back and forth.
    if (len(two) >= params.min_event_frames and len(two) >= params.s_min_fraction * (len(one) + len(two))
            and _steady_travel(two, params.partial_fold_travel, sign=-1.0)):
        row["regime"], row["n_folds"] = "S", 2
    elif len(one) >= params.min_event_frames and _steady_travel(one, params.partial_fold_travel):
        row["regime"], row["n_folds"] = "U", 1


#: Sense of rotation of a flip in the conventions' shear flow (U = shear_rate y e_x): clockwise.
_FLOW_SENSE = -1.0

#: Least |correlation| of a fold's position (or an S's fold gap) with time for steady travel.
_STEADY_CORRELATION = 0.9


def _steady_travel(samples, least: float, sign: float = 0.0) -> bool:
    """Positions that change by at least ``least`` and steadily in time (|r| >= 0.9; of ``sign`` if given)."""
    i, x = (np.array(v, dtype=float) for v in zip(*samples))
    if np.ptp(x) < least or np.ptp(i) == 0:
        return False
    r = float(np.corrcoef(i, x)[0, 1])
    if not np.isfinite(r):
        return False
    return r * sign >= _STEADY_CORRELATION if sign else abs(r) >= _STEADY_CORRELATION


def _undecided(t: _Turn, series: _Series, row: dict, params: TurnParams) -> str:
    """Why the data do not decide this turn ('' when they do)."""
    if t.open_start and t.open_end:
        return "partial"
    if t.open_start:
        return "partial_start"
    if t.open_end:
        return "partial_end"
    n_ok = row["n_ok_frames"]
    if n_ok < params.min_ok_frames:
        return "too_few_frames"
    if n_ok / (n_ok + row["n_missing_frames"]) < params.min_ok_fraction:
        return "gaps"
    # The event with one quiet sample either side: the frames where the
    # extremes of E and omega are.
    a, b = max(t.ev_start - 1, t.start), min(t.ev_stop + 1, t.stop)
    n_ev = b - a + 1
    if n_ev / (n_ev + _missing(series, a, b)) < params.min_ok_fraction:
        return "gaps"
    if t.ev_stop - t.ev_start + 1 < params.min_event_frames:
        return "undersampled"
    # A large step of the axis between consecutive usable samples (coarse
    # sampling, or chi undefined while the shape was compact) could have
    # gone either way round: the number of half turns is then unknown.
    if np.max(series.chi_step[t.ev_start:min(t.ev_stop + 1, t.stop) + 1]) > params.max_chi_step_rad:
        return "ambiguous_rotation"
    if np.isfinite(t.half_turns) and abs(t.half_turns) > 1:
        return "merged_turns"
    return ""


def _measure_fold_turn(row, t: _Turn, series: _Series, lines, baseline, params):
    """Regime U or S and the fold measures; updates ``row``."""
    folds_per_sample = {}
    for i in range(t.start, t.stop + 1):
        r = lines.get(int(series.frame[i]))
        if r is not None:
            folds_per_sample[i] = find_folds(r, params)
    # The fold of this turn: the event's frames and the unbroken run of
    # frames with a fold that leads into it (the J forming while the
    # filament is still extended). Thermal wiggles elsewhere in the quiet
    # phases can pass for a fold on a floppy filament; they are not counted.
    first = t.ev_start
    while first - 1 >= t.start and folds_per_sample.get(first - 1):
        first -= 1
    span = [i for i in range(first, t.ev_stop + 1) if i in folds_per_sample]
    if not span:
        row["reason"] = "no_centerlines"
        return
    counts = np.array([len(folds_per_sample[i]) for i in span if i >= t.ev_start])
    showing = counts[counts >= 1]
    if showing.size == 0:
        row["reason"] = "no_fold_found"
        return
    if np.isfinite(row["ee_rotation_rad"]) and abs(row["ee_rotation_rad"]) < math.pi / 2:
        row["reason"] = "fold_retracted"
        return
    n_folds = 2 if np.count_nonzero(showing >= 2) >= params.s_min_fraction * showing.size else 1
    row["regime"] = "U" if n_folds == 1 else "S"
    row["n_folds"] = n_folds

    # Energy plateau: its level is the most frequent energy of the event
    # (half-sample mode; the shoulders where the J forms and the fold
    # unwinds are brief), the plateau the frames of the turn within
    # (1 - plateau_fraction) of the fold energy of it; then R from its mean.
    base = baseline if np.isfinite(baseline) else 0.0
    event_energy = series.energy[t.ev_start:t.ev_stop + 1]
    event_energy = event_energy[np.isfinite(event_energy)]
    energy = series.energy[t.start:t.stop + 1]
    finite = energy[np.isfinite(energy)]
    if event_energy.size:
        level = _half_sample_mode(event_energy)
        half_width = (1 - params.plateau_fraction) * max(level - base, 0.0)
        plateau = finite[np.abs(finite - level) <= half_width]
        mean_e = float(plateau.mean()) if plateau.size else level
        row["max_energy"] = mean_e
        e_fold = mean_e - base if params.energy_radius_subtract_baseline else mean_e
        length = float(np.median(series.length[t.ev_start:t.ev_stop + 1]))
        if e_fold > 0:
            row["fold_radius_energy_um"] = n_folds * math.pi * length / (2 * e_fold)

    # Geometric delta_s (complete folds only) and phi at the onset (U only).
    widths = []
    onset_phi = float("nan")
    for i in span:
        folds = folds_per_sample[i]
        if len(folds) != n_folds:
            continue
        if not all(abs(f.turning_rad) >= params.onset_turning_rad for f in folds):
            continue
        widths.extend(f.length_um for f in folds)
        if n_folds == 1 and not np.isfinite(onset_phi):
            r = lines[int(series.frame[i])]
            onset_phi = _arm_tilt(r, folds[0], margin_um=2 * params.curvature_smooth_um)
    if widths:
        delta_s = float(np.median(widths))
        row["fold_length_um"] = delta_s
        row["fold_radius_um"] = delta_s / math.pi
    row["phi_rad"] = onset_phi

    # Snaking speed from the hairpin law L_ee^2 = (2 n V (t - t0))^2 + h^2,
    # which holds while the folds are fully formed and travel.
    # A fold still forming or unwinding touches an end of the filament; one
    # that travels has filament on both sides.
    travelling = np.zeros(t.stop - t.start + 1, dtype=bool)
    margin = 2 * params.curvature_smooth_um
    for i, folds in folds_per_sample.items():
        length = shape.contour_length(lines[int(series.frame[i])])
        travelling[i - t.start] = (len(folds) == n_folds and all(
            abs(f.turning_rad) >= params.v_fit_min_turning_rad
            and f.s_start_um >= margin and f.s_end_um <= length - margin for f in folds))
    row["v_snake_um_s"] = _snake_speed(series, t, series.time, travelling, n_folds, params)
    row["v_snake_um_per_strain"] = _snake_speed(series, t, series.strain, travelling, n_folds,
                                                params)


def _snake_speed(series: _Series, t: _Turn, clock: np.ndarray, travelling: np.ndarray,
                 n_folds: int, params) -> float:
    lee = series.lee[t.start:t.stop + 1]
    i_min = int(np.argmin(lee))
    lo = i_min
    while lo > 0 and lee[lo - 1] <= params.v_fit_max_lee:
        lo -= 1
    hi = i_min
    while hi < lee.size - 1 and lee[hi + 1] <= params.v_fit_max_lee:
        hi += 1
    sel = slice(t.start + lo, t.start + hi + 1)
    x = clock[sel]
    y = series.end_to_end[sel] ** 2
    good = np.isfinite(x) & np.isfinite(y) & travelling[lo:hi + 1]
    if np.count_nonzero(good) < 5:
        return float("nan")
    x, y = x[good], y[good]
    x0 = x.mean()  # centring keeps the quadratic fit well conditioned
    a = np.polyfit(x - x0, y, 2)[0]
    if not a > 0:
        return float("nan")
    return float(math.sqrt(a) / (2 * n_folds))


def turns_summary(turns: pd.DataFrame, include_partial: bool = False) -> pd.DataFrame:
    """Order parameters per regime.

    Parameters
    ----------
    turns : DataFrame
        A turns table from :func:`classify_turns` (or read from
        ``<stem>_turns.csv``).
    include_partial : bool
        Count partial turns (``complete == False``) too; by default they are
        left out, since their extremes were not observed.

    Returns
    -------
    DataFrame
        One row per regime of :data:`REGIMES` (all five, in that order):
        ``regime, n_turns, fraction`` (of the classified turns for the four
        regimes; of all counted turns for ``unclassified``), and
        ``<measure>_mean`` and ``<measure>_std`` (sample standard deviation,
        NaN below two turns) for max_energy, min_omega, delta_chi_rad,
        phi_rad, fold_length_um, fold_radius_um, fold_radius_energy_um,
        v_snake_um_s and v_snake_um_per_strain.
    """
    measures = ["max_energy", "min_omega", "delta_chi_rad", "phi_rad", "fold_length_um",
                "fold_radius_um", "fold_radius_energy_um", "v_snake_um_s",
                "v_snake_um_per_strain"]
    if "regime" not in turns:
        raise ActintrackError("turns table: missing column regime")
    df = turns
    if not include_partial and "complete" in df:
        df = df[df["complete"].astype(bool)]
    n_all = len(df)
    n_classified = int(df["regime"].isin(REGIMES[:4]).sum())
    rows = []
    for regime in REGIMES:
        sub = df[df["regime"] == regime]
        total = n_all if regime == "unclassified" else n_classified
        row = {"regime": regime, "n_turns": len(sub),
               "fraction": len(sub) / total if total else float("nan")}
        for m in measures:
            values = (pd.to_numeric(sub[m], errors="coerce").dropna()
                      if m in sub else pd.Series(dtype=float))
            row[f"{m}_mean"] = float(values.mean()) if len(values) else float("nan")
            row[f"{m}_std"] = float(values.std(ddof=1)) if len(values) >= 2 else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)


def write_turns(frames: pd.DataFrame, centerlines: pd.DataFrame | None, out_dir, stem: str, *,
                params: TurnParams | None = None, filament: int = 0,
                parquet: bool = False) -> Path:
    """Classify the turns of one filament and write ``<stem>_turns.csv``.

    The one call that ``process`` and ``simulate`` make after writing their
    frames and centrelines tables. Record ``dataclasses.asdict(params)`` (or
    :func:`turn_params_dict`) in the run's meta.json under ``"turns"``.

    Parameters
    ----------
    frames, centerlines : DataFrame
        The run's tables (centerlines may be None: U and S are then
        unclassified).
    out_dir : path
        Output folder (created if needed).
    stem : str
        File stem; the table is ``<out_dir>/<stem>_turns.csv``
        (``.parquet`` with ``parquet=True``).
    params : TurnParams, optional
    filament : int
        Track id (0: the filament of interest).
    parquet : bool
        Write Parquet instead of CSV.

    Returns
    -------
    Path
        The file written.
    """
    turns = classify_turns(frames, centerlines, params, filament=filament)
    return write_table(turns, Path(out_dir) / f"{stem}_turns.csv", parquet=parquet)


def turn_params_dict(params: TurnParams | None = None) -> dict:
    """The parameters as a plain dict, for meta.json."""
    return dataclasses.asdict(params or TurnParams())
