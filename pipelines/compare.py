"""Experiment against matched simulation: parameters, alignment in strain, agreement scores.

:func:`compare_movie` is the Python face of ``actintrack compare movie.tif``:

1. **process** the movie (:func:`actintrack.process.process_movie`);
2. **measure** the filament's contour length ``L`` (median over the ``ok``
   frames of filament 0, robust to the occasional mis-segmented frame) and
   take the local shear rate, given directly or from the channel geometry,
   the flow rate and the filament's position across the channel
   (:class:`actintrack.shear.ChannelGeometry`);
3. **match**: ``mubar``, ``c``, ``mubar/c`` with their uncertainties
   (:func:`actintrack.shear.elasto_viscous_number`) and ``lp/L``;
4. **simulate** ``seeds`` independent Brownian runs at those parameters
   (:func:`simulation.simulate`), each started at the experiment's initial
   orientation with a thermal initial shape, with child seeds of one
   ``numpy.random.SeedSequence``;
5. **align** the runs with the experiment in time, strain being the common
   clock (rule below), and **score** the agreement per observable;
6. **report**: tables (CSV), figures (PNG and PDF) and a self-contained
   ``report.html`` (:mod:`pipelines.report`).

:func:`compare_tables` does steps 5 and 6's tables for any two frames tables
(an experiment with an experiment, a simulation with a simulation, or one
table against an ensemble of them).

Strain as the common clock
--------------------------
The experiment's clock is ``strain = |shear rate| x time_s`` (the movie's
frame times); a simulation's is its own strain ``mubar t``. A filament in
a shear flow whose rate is negative (beyond the channel's centre line)
rotates the other way: its frames table is then mirrored (``y -> -y``, so
``chi -> -chi``) before it is compared with the simulations, which use a
positive shear rate, and the report says so.

Alignment rule
--------------
Every series (the reference and each ensemble member) is split into turns by
:func:`actintrack.turns.find_turns` (same thresholds for all). Each turn's
event gets a *reference strain*:

- a **flip** (the axis went through the gradient direction: tumble or C): the
  strain at which the unwrapped axis angle crosses the gradient direction
  ``theta = pi/2 + k pi`` (linear interpolation between the two samples
  around the crossing, nearest crossing to the middle of the event);
- a **fold** without a flip (U or S): the strain of the minimum of
  ``L_ee/L`` inside the event (after a 3-sample running median), i.e. the
  middle of the fold's passage.

The reference series is aligned on its first *complete* event (its first
event if none is complete). Each member is aligned on the event of the same
kind (flip or fold; any kind if it has none of that kind) whose window best
covers the reference's samples, nearest in strain to the reference's event
on ties. A series without any event is aligned at its start (offset 0), and
the alignment table says so. Aligned strain is ``strain - reference strain``
of the chosen event; the experiment's samples are compared with each member
interpolated at the same aligned strain (never extrapolated, never across a
gap of more than three of the member's sampling intervals).

Agreement scores
----------------
Four observables: ``omega``, ``chi`` (axis angle, differences wrapped to
``(-pi/2, pi/2]``; ensemble mean as the mean axis ``arg(sum exp(2 i chi))/2``),
``E`` and ``L_ee/L``. ``E`` is compared as it is: the simulations' tables
are on the movie's scale (their E and omega are those of the centreline
low-passed to the optical resolution, :mod:`actintrack.resolution`, as
``process`` would report them), so no per-series baseline is taken off. The
quiet baseline of each series (the median E of its aligned, extended frames)
is still reported in the alignment table.

At each reference sample ``i`` covered by at least two members, ``d_i = x_i -
m_i`` with ``m_i`` the members' mean there, and ``z_i = d_i / sqrt(v_i +
floor^2)``: ``v_i`` is the members' variance averaged over the samples within
one strain unit of sample ``i`` (``spread_window`` = 2: about the duration of
a turn's event, so the unit stays large during an event and small between
events, while a handful of seeds still gives a stable estimate), and
``floor`` the resolution of the measurement of that observable
(:class:`AgreementParams`). The score is ``sqrt(trimmed mean(z_i^2))``: the
RMS difference after alignment in units of the seeds' spread, with the 5 %
largest ``z_i^2`` left out (``trim_fraction``) so that a few mis-segmented
frames cannot decide the verdict. For a reference that is statistically one
more run of the same model the score is about ``sqrt(1 + 1/K)`` for K
members; the same score of each member against the others (leave one out)
is reported as the level a true match reaches. With a single compared table
there is no spread, and the floor alone is the unit.

How the threshold was chosen: simulated "experiments" (L = 6 um, lp/L = 2.83,
N = 32, local drag, 12 strain units started at -15 degrees) scored against 4
seeds at mubar/c = 800: 24 runs at the same mubar all scored at most 2.6
(median 1.1); 24 runs at 10 x mubar scored 3.3 to 11.5 except two (2.1),
which had buckled no more than a strong C at the base mubar does. A single
turn of a stochastic filament cannot always tell such runs apart; the
threshold of 3 keeps true matches agreeing.

A flip of the reference that turns the other way round (counter-clockwise
where the members turn clockwise) is a disagreement whatever the scores:
the experiment's shear rate has the wrong sign for the stated flow (or
``--flow-direction`` / ``--gradient-sign`` of ``process`` are needed).

Verdict: **agree** when every observable's score is at most
``agree_score`` (3.0, three spreads), **disagree** when one exceeds it, **inconclusive** when
fewer than ``min_samples`` samples are covered by two members or less than
``min_coverage`` of the reference's samples are.

For a movie, :func:`compare_movie` also scores the experiment's turns against
the distribution of the runs' turns over the same strain window
(:mod:`pipelines.compare_verdict`: regime shares, max E, min omega, delta chi,
fold radius, V_snake and the strain between turns, one permutation test) and
combines the two: **disagree** when either disagrees, **agree** when one
agrees and the other agrees or cannot decide, **inconclusive** when neither
decides (:func:`pipelines.compare_verdict.combine_verdicts`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from actintrack import outputs, tables
from actintrack.errors import ActintrackError
from actintrack.resolution import DEFAULT_RESOLUTION
from actintrack.turns import TurnParams, classify_turns, find_turns

__all__ = [
    "OBSERVABLES",
    "OBSERVABLE_LABELS",
    "AgreementParams",
    "CompareParams",
    "MatchedParameters",
    "AlignmentEvent",
    "ObservableScore",
    "TableComparison",
    "MovieComparison",
    "series_from_frames",
    "alignment_events",
    "compare_series",
    "compare_tables",
    "match_parameters",
    "measure_length",
    "shear_rate_from_channel",
    "child_seeds",
    "compare_movie",
]

#: Observables scored, in the order of the report.
OBSERVABLES = ("omega", "chi_rad", "energy", "lee")

#: How each observable is labelled in tables and figures.
OBSERVABLE_LABELS = {
    "omega": "omega",
    "chi_rad": "chi (rad)",
    "energy": "E (B/L)",
    "lee": "L_ee / L",
}


# ---------------------------------------------------------------- parameters
@dataclass(frozen=True)
class AgreementParams:
    """How series are aligned and scored (recorded in the comparison's meta.json).

    Attributes
    ----------
    omega_floor : float
        Resolution of omega from images (dimensionless). 0.02: on a movie
        rendered from a buckling simulation (6 um, 0.103 um/px, peak SNR 10,
        121 frames) ``process`` read omega within 0.013 of the truth
        (95th percentile 0.007).
    chi_floor_rad : float
        Resolution of chi (rad); 0.05 rad, about 3 degrees.
    energy_floor : float
        Resolution of E (B/L), absolute part; 0.5 (a circular arc turning by
        1 rad end to end has E = 0.5).
    energy_rel_floor : float
        Resolution of E, relative part (fraction of the members' mean excess
        energy); the two parts add in quadrature. 0.1: the bending energy of a
        measured fold is known to about 10 % (its curvature peak is smoothed
        by the PSF).
    lee_floor : float
        Resolution of L_ee / L (dimensionless); 0.02 (on the same movie L_ee and
        L were within 0.07 um of the truth in 95 % of the frames: 0.012 L).
    trim_fraction : float
        Fraction of the samples with the largest differences left out of the
        score's mean (a trimmed RMS), so that a few mis-segmented frames cannot
        decide the verdict; 0.05.
    agree_score : float
        A comparison agrees when every observable's score is at most this.
    min_samples : int
        Fewer reference samples covered by two members make the verdict inconclusive.
    min_coverage : float
        Fraction of the reference's samples that must be covered by two members.
    spread_window : float
        Width of the window (in the clock's units: strain, or s when the
        clock is time) over which the members' variance is averaged at each
        sample; 2 strain units, about the duration of a turn's event.
    max_gap_intervals : float
        A member is not interpolated across a gap longer than this many of its
        median sampling intervals.
    quiet_lee : float
        L_ee / L above which a frame may count as quiet (energy baseline).
    quiet_chi_rad : float
        |chi| below which a frame may count as quiet (aligned with the flow).
    turns : TurnParams
        Thresholds of :func:`actintrack.turns.find_turns` for the events.
    """

    omega_floor: float = 0.02
    chi_floor_rad: float = 0.05
    energy_floor: float = 0.5
    energy_rel_floor: float = 0.1
    lee_floor: float = 0.02
    trim_fraction: float = 0.05
    agree_score: float = 3.0
    min_samples: int = 5
    min_coverage: float = 0.5
    spread_window: float = 2.0
    max_gap_intervals: float = 3.0
    quiet_lee: float = 0.75
    quiet_chi_rad: float = math.pi / 4
    turns: TurnParams = field(default_factory=TurnParams)

    def __post_init__(self):
        positive = ("omega_floor", "chi_floor_rad", "energy_floor", "lee_floor",
                    "agree_score", "max_gap_intervals")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ActintrackError(f"AgreementParams.{name}: must be a positive number, got {value!r}")
        if not (0 <= self.energy_rel_floor < 10):
            raise ActintrackError(f"AgreementParams.energy_rel_floor: must be in [0, 10), got {self.energy_rel_floor!r}")
        if not (0 <= self.trim_fraction < 0.5):
            raise ActintrackError(f"AgreementParams.trim_fraction: must be in [0, 0.5), got {self.trim_fraction!r}")
        if not (0 < self.min_coverage <= 1):
            raise ActintrackError(f"AgreementParams.min_coverage: must be in (0, 1], got {self.min_coverage!r}")
        if int(self.min_samples) != self.min_samples or self.min_samples < 2:
            raise ActintrackError(f"AgreementParams.min_samples: must be an integer >= 2, got {self.min_samples!r}")
        if not (math.isfinite(self.spread_window) and self.spread_window >= 0):
            raise ActintrackError(f"AgreementParams.spread_window: must be >= 0, got {self.spread_window!r}")

    def floor(self, name: str, mean_value: float = 0.0) -> float:
        """Measurement floor of an observable (for E it grows with the mean excess)."""
        if name == "omega":
            return self.omega_floor
        if name == "chi_rad":
            return self.chi_floor_rad
        if name == "lee":
            return self.lee_floor
        if name == "energy":
            rel = self.energy_rel_floor * abs(mean_value) if math.isfinite(mean_value) else 0.0
            return math.hypot(self.energy_floor, rel)
        raise KeyError(name)


@dataclass(frozen=True)
class CompareParams:
    """Every parameter of ``actintrack compare`` apart from its inputs (recorded in meta.json).

    Attributes
    ----------
    viscosity_pa_s : float
        Solvent viscosity (Pa s); 5.6e-3 for the paper's 45.5 % sucrose at 20 C.
    lp_um : float
        Persistence length (um); 17 for phalloidin-stabilised actin.
    diameter_nm : float
        Filament diameter (nm) for the slenderness c; 8 for actin.
    temperature_c : float
        Temperature (Celsius) for B = kB T lp.
    sigma_length_um : float
        1-sigma uncertainty of L (um) beyond the statistical one (0.5, the paper's).
    sigma_shear_rate_s : float
        1-sigma uncertainty of the shear rate (1/s); 0.1.
    sigma_y_um : float
        1-sigma uncertainty of the filament's position across the channel (um),
        propagated through du/dy when the shear rate comes from the channel; 0 by default.
    sigma_lp_um : float
        1-sigma uncertainty of lp (um), for the error of lp/L; 1 (17 +- 1 um).
    seeds : int
        Number of simulations (independent noise); 8: the turns verdict needs
        at least 10 turns of the runs within the movie's strain window, and
        each run shows about as many as the movie (3-5 in 60 strain units,
        fewer in the U-turn regime, where 4 runs gave fewer than 10 turns for
        every movie of ``benchmarks/bench_compare_verdict.py``).
    base_seed : int
        Root of the ``SeedSequence`` whose children seed the runs.
    sim_strain : float or None
        Duration of each simulation in strain units; None: 1.5 times the
        experiment's strain span plus 4.
    n_points : int
        Points on the simulated filament.
    mobility : {"nonlocal", "local"}
        Slender-body mobility of the simulations.
    output_interval_strain : float or None
        Strain between saved simulation frames; None: the experiment's strain
        per frame (capped at sim_strain / 50).
    initial_equilibrium : bool
        Start each run from a thermal shape (at lp/L) at the experiment's initial orientation.
    agreement : AgreementParams
        Alignment and scoring.
    """

    viscosity_pa_s: float = 5.6e-3
    lp_um: float = 17.0
    diameter_nm: float = 8.0
    temperature_c: float = 20.0
    sigma_length_um: float = 0.5
    sigma_shear_rate_s: float = 0.1
    sigma_y_um: float = 0.0
    sigma_lp_um: float = 1.0
    seeds: int = 8
    base_seed: int = 0
    sim_strain: float | None = None
    n_points: int = 64
    mobility: str = "nonlocal"
    output_interval_strain: float | None = None
    initial_equilibrium: bool = True
    agreement: AgreementParams = field(default_factory=AgreementParams)

    def __post_init__(self):
        for name in ("viscosity_pa_s", "lp_um", "diameter_nm"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                option = {"viscosity_pa_s": "--viscosity", "lp_um": "--lp-um", "diameter_nm": "--diameter-nm"}[name]
                raise ActintrackError(f"{option} {value!r}: must be a positive number")
        if not (math.isfinite(self.temperature_c) and self.temperature_c > -273.15):
            raise ActintrackError(f"--temperature-c {self.temperature_c!r}: must be above absolute zero")
        for name in ("sigma_length_um", "sigma_shear_rate_s", "sigma_y_um", "sigma_lp_um"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ActintrackError(f"{name} {value!r}: must be a non-negative number")
        if isinstance(self.seeds, bool) or int(self.seeds) != self.seeds or not 1 <= self.seeds <= 1000:
            raise ActintrackError(f"--seeds {self.seeds!r}: must be a whole number from 1 to 1000")
        if isinstance(self.base_seed, bool) or int(self.base_seed) != self.base_seed or self.base_seed < 0:
            raise ActintrackError(f"--seed {self.base_seed!r}: must be a non-negative whole number")
        if self.sim_strain is not None and not (math.isfinite(self.sim_strain) and self.sim_strain > 0):
            raise ActintrackError(f"--sim-strain {self.sim_strain!r}: must be a positive number")
        if isinstance(self.n_points, bool) or int(self.n_points) != self.n_points or not 8 <= self.n_points <= 1024:
            raise ActintrackError(f"--n {self.n_points!r}: must be a whole number from 8 to 1024")
        if self.mobility not in ("nonlocal", "local"):
            raise ActintrackError(f"--mobility {self.mobility!r}: expected 'nonlocal' or 'local'")
        if self.output_interval_strain is not None and not (
                math.isfinite(self.output_interval_strain) and self.output_interval_strain > 0):
            raise ActintrackError(f"output interval {self.output_interval_strain!r}: must be a positive strain")


@dataclass(frozen=True)
class MatchedParameters:
    """The experiment's dimensionless numbers, with 1-sigma uncertainties.

    Lengths in um, shear rate in 1/s, B in pN um^2; ``mubar``, ``c``, ``lp_over_L``
    dimensionless. ``shear_source`` says where the shear rate came from
    (``{"kind": "given"}`` or the channel, flow rate and position).
    """

    length_um: float
    length_err_um: float
    length_n_frames: int
    shear_rate_s: float
    shear_rate_err_s: float
    shear_source: dict
    viscosity_pa_s: float
    lp_um: float
    diameter_nm: float
    temperature_c: float
    bending_rigidity_pn_um2: float
    mubar: float
    mubar_err: float
    c: float
    c_err: float
    mubar_over_c: float
    mubar_over_c_err: float
    lp_over_L: float
    lp_over_L_err: float
    c_mode_threshold_mubar_over_c: float
    uturn_threshold_mubar_over_c: float
    expected_regime: str

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class AlignmentEvent:
    """A turn's event and its reference strain (see the module docstring).

    Attributes
    ----------
    kind : {"flip", "fold"}
    strain : float
        Reference strain (clock units of the series).
    start, end : float
        Clock at the event's first and last sample.
    complete : bool
        Whether the turn was complete in the series.
    rule : str
        How the reference strain was found (``gradient_crossing``, ``min_lee``, ``event_middle``).
    direction : int
        Sense of a flip's rotation: -1 clockwise (what a positive shear rate
        does in the project's frame), +1 counter-clockwise, 0 for a fold.
    """

    kind: str
    strain: float
    start: float
    end: float
    complete: bool
    rule: str
    direction: int = 0


@dataclass
class _Series:
    """One filament's ok samples, ready to align (internal)."""

    label: str
    clock: np.ndarray
    frame: np.ndarray
    omega: np.ndarray
    chi: np.ndarray
    energy: np.ndarray
    lee: np.ndarray
    events: list
    clock_name: str

    def values(self, name: str) -> np.ndarray:
        return {"omega": self.omega, "chi_rad": self.chi, "energy": self.energy, "lee": self.lee}[name]

    @property
    def step(self) -> float:
        d = np.diff(self.clock)
        d = d[d > 0]
        return float(np.median(d)) if d.size else float("nan")


@dataclass(frozen=True)
class ObservableScore:
    """Agreement of one observable.

    Attributes
    ----------
    observable : str
    score : float
        Trimmed RMS of ``z = (x - m) / sqrt(v + floor^2)`` (module docstring); NaN if not computable.
    rms_difference : float
        RMS of ``x - m`` (the observable's units).
    mean_spread : float
        RMS of the members' spread ``sd`` over the covered samples (without the floor).
    floor : float
        Measurement floor used (for E: at the members' mean excess energy).
    n_samples : int
        Reference samples covered by at least two members.
    coverage : float
        ``n_samples`` over the reference's samples.
    leave_one_out : float
        Median score of each member against the others (the level a true match reaches); NaN below 3 members.
    passed : bool
        ``score <= agree_score``.
    """

    observable: str
    score: float
    rms_difference: float
    mean_spread: float
    floor: float
    n_samples: int
    coverage: float
    leave_one_out: float
    passed: bool


@dataclass
class TableComparison:
    """A reference series compared with an ensemble.

    Attributes
    ----------
    reference_label : str
    member_labels : list of str
    scores : dict
        Observable name -> :class:`ObservableScore`.
    verdict : {"agree", "disagree", "inconclusive"}
    verdict_line : str
        One line that says it all (thresholds included).
    series : DataFrame
        One row per reference sample: ``frame``, ``strain`` (its own clock),
        ``aligned_strain``, then per observable ``<obs>`` (reference),
        ``<obs>_mean``, ``<obs>_sd`` (members' spread, smoothed), ``<obs>_n``
        (members covering the sample) and ``<obs>_z`` (difference in units of
        the score's spread ``S``).
    members : DataFrame
        Long table of every member's aligned samples: ``member``, ``frame``,
        ``strain``, ``aligned_strain`` and the four observables (E as excess).
    alignment : DataFrame
        One row per series (reference first): ``series``, ``role``,
        ``event_kind``, ``event_rule``, ``direction`` (-1 clockwise flip, +1
        counter-clockwise, 0 fold or none), ``reference_strain``, ``offset`` (strain
        subtracted), ``aligned`` (False: no event, aligned at its start),
        ``energy_baseline``, ``n_samples``.
    reference_turns, member_turns : DataFrame
        Turns tables (``classify_turns``) of the reference and of every member
        (``member_turns`` has a ``source`` column).
    params : AgreementParams
    clock : str
        ``strain`` or ``time_s``.
    """

    reference_label: str
    member_labels: list
    scores: dict
    verdict: str
    verdict_line: str
    series: pd.DataFrame
    members: pd.DataFrame
    alignment: pd.DataFrame
    reference_turns: pd.DataFrame
    member_turns: pd.DataFrame
    params: AgreementParams
    clock: str = "strain"

    def scores_table(self) -> pd.DataFrame:
        """The scores as a table (one row per observable)."""
        rows = []
        for name in OBSERVABLES:
            s = self.scores[name]
            row = dataclasses.asdict(s)
            row["label"] = OBSERVABLE_LABELS[name]
            row["agree_score"] = self.params.agree_score
            rows.append(row)
        columns = ["observable", "label", "score", "agree_score", "passed", "rms_difference", "mean_spread",
                   "floor", "n_samples", "coverage", "leave_one_out"]
        return pd.DataFrame(rows)[columns]

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {
            "verdict": self.verdict,
            "verdict_line": self.verdict_line,
            "reference": self.reference_label,
            "members": list(self.member_labels),
            "clock": self.clock,
            "scores": {k: tables.to_jsonable(dataclasses.asdict(v)) for k, v in self.scores.items()},
            "alignment": tables.to_jsonable(self.alignment.to_dict(orient="records")),
            "regimes": {"reference": regime_counts(self.reference_turns),
                        "members": regime_counts(self.member_turns)},
        }


# ---------------------------------------------------------------- series
def _wrap_axis(angle):
    """Wrap axis angles to (-pi/2, pi/2]."""
    a = np.asarray(angle, dtype=float)
    w = np.mod(a + np.pi / 2, np.pi) - np.pi / 2
    w = np.where(w <= -np.pi / 2 + 1e-15, w + np.pi, w)
    return w


def _unwrap_axis(chi: np.ndarray) -> np.ndarray:
    """Continuous axis angle from wrapped chi (period pi, minimal steps)."""
    chi = np.asarray(chi, dtype=float)
    out = np.full_like(chi, np.nan)
    ok = np.isfinite(chi)
    if np.any(ok):
        out[ok] = np.unwrap(2.0 * chi[ok]) / 2.0
    return out


def _clock_of(frames: pd.DataFrame, label: str) -> tuple[np.ndarray, str]:
    strain = pd.to_numeric(frames.get("strain"), errors="coerce") if "strain" in frames else None
    if strain is not None and len(frames) and np.all(np.isfinite(strain.to_numpy(dtype=float))):
        return strain.to_numpy(dtype=float), "strain"
    time_s = pd.to_numeric(frames.get("time_s"), errors="coerce") if "time_s" in frames else None
    if time_s is not None and len(frames) and np.all(np.isfinite(time_s.to_numpy(dtype=float))):
        return time_s.to_numpy(dtype=float), "time_s"
    raise ActintrackError(f"{label}: the frames table has neither a finite strain nor a finite time_s column "
                          "on its ok rows; give the shear rate (--shear-rate) or the frame interval")


_REQUIRED_COLUMNS = ("frame", "status", "length_um", "end_to_end_um", "omega", "chi_rad", "energy")


def _ok_rows(frames: pd.DataFrame, label: str, filament: int = 0) -> pd.DataFrame:
    if not isinstance(frames, pd.DataFrame):
        raise ActintrackError(f"{label}: expected a frames table (pandas DataFrame)")
    missing = [c for c in _REQUIRED_COLUMNS if c not in frames.columns]
    if missing:
        if any(c.endswith("_um") for c in missing) and "length_px" in frames.columns:
            raise ActintrackError(f"{label}: lengths are in pixels; compare needs a calibrated table (um)")
        raise ActintrackError(f"{label}: not a frames table (missing column(s) {', '.join(missing)})")
    df = frames
    if "filament" in df.columns:
        df = df[pd.to_numeric(df["filament"], errors="coerce") == filament]
    df = df[df["status"].astype(str) == "ok"]
    numeric = df[["length_um", "end_to_end_um", "omega", "chi_rad", "energy"]].apply(pd.to_numeric, errors="coerce")
    keep = np.all(np.isfinite(numeric.to_numpy(dtype=float)), axis=1) & (numeric["length_um"].to_numpy() > 0)
    df = df[keep]
    return df.sort_values("frame", kind="stable")


def series_from_frames(frames: pd.DataFrame, label: str = "series", *, filament: int = 0,
                       params: AgreementParams | None = None) -> _Series:
    """The ok samples of one filament with their alignment events.

    Raises
    ------
    ActintrackError
        If the table is not a calibrated frames table, has fewer than
        three ok rows, or has no usable clock.
    """
    params = params or AgreementParams()
    df = _ok_rows(frames, label, filament)
    if len(df) < 3:
        raise ActintrackError(f"{label}: fewer than 3 frames with status ok for filament {filament}; nothing to compare")
    clock, clock_name = _clock_of(df, label)
    order = np.argsort(clock, kind="stable")
    df = df.iloc[order]
    clock = clock[order]
    length = df["length_um"].to_numpy(dtype=float)
    series = _Series(
        label=label, clock=clock, frame=df["frame"].to_numpy().astype(int),
        omega=df["omega"].to_numpy(dtype=float), chi=df["chi_rad"].to_numpy(dtype=float),
        energy=df["energy"].to_numpy(dtype=float),
        lee=df["end_to_end_um"].to_numpy(dtype=float) / length,
        events=[], clock_name=clock_name)
    series.events = alignment_events(df.assign(filament=filament), series, params)
    return series


def alignment_events(frames: pd.DataFrame, series: _Series, params: AgreementParams | None = None) -> list:
    """The turn events of a series with their reference strains (module docstring)."""
    params = params or AgreementParams()
    # find_turns takes strain as its clock when it is finite on every ok row, else time_s: the
    # same rule as the series' clock, so the events' frames map onto the series' samples.
    try:
        windows = find_turns(frames, params.turns,
                             filament=int(frames["filament"].iloc[0]) if "filament" in frames else 0)
    except ActintrackError:
        return []
    if windows.empty:
        return []
    index_of = {int(f): i for i, f in enumerate(series.frame)}
    theta = _unwrap_axis(series.chi)
    lee_smooth = _running_median(series.lee, 3)
    events = []
    for _, w in windows.iterrows():
        i0 = index_of.get(int(w["event_frame_start"]))
        i1 = index_of.get(int(w["event_frame_end"]))
        if i0 is None or i1 is None or i1 < i0:
            continue
        half = w["half_turns"]
        crossing = _gradient_crossing(series.clock, theta, i0, i1)
        # sense of rotation: the band change of the axis, or its net turn over the event
        turn = half if np.isfinite(half) and half != 0 else theta[i1] - theta[i0]
        direction = int(np.sign(turn)) if np.isfinite(turn) else 0
        is_flip = (np.isfinite(half) and half != 0) or (not np.isfinite(half) and crossing is not None
                                                         and not bool(w["fold"]))
        if is_flip and crossing is not None:
            events.append(AlignmentEvent("flip", crossing, float(series.clock[i0]), float(series.clock[i1]),
                                         bool(w["complete"]), "gradient_crossing", direction))
            continue
        if bool(w["fold"]) or (np.isfinite(half) and half == 0):
            j = i0 + int(np.nanargmin(lee_smooth[i0:i1 + 1]))
            events.append(AlignmentEvent("fold", float(series.clock[j]), float(series.clock[i0]),
                                         float(series.clock[i1]), bool(w["complete"]), "min_lee"))
            continue
        if is_flip:
            events.append(AlignmentEvent("flip", 0.5 * float(series.clock[i0] + series.clock[i1]),
                                         float(series.clock[i0]), float(series.clock[i1]), bool(w["complete"]),
                                         "event_middle", direction))
    return events


def _running_median(values: np.ndarray, k: int) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    if values.size < k or k <= 1:
        return values.copy()
    half = k // 2
    padded = np.pad(values, half, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, k)
    return np.nanmedian(windows, axis=1)


def _gradient_crossing(clock: np.ndarray, theta: np.ndarray, i0: int, i1: int) -> float | None:
    """Clock where the axis crosses ``pi/2 + k pi`` inside samples i0..i1 (nearest to the middle)."""
    lo, hi = max(i0 - 1, 0), min(i1 + 1, len(theta) - 1)
    g = (theta[lo:hi + 1] - np.pi / 2) / np.pi
    t = clock[lo:hi + 1]
    found = []
    for j in range(len(g) - 1):
        a, b = g[j], g[j + 1]
        if not (np.isfinite(a) and np.isfinite(b)) or math.floor(a) == math.floor(b):
            continue
        level = math.floor(max(a, b))
        frac = (level - a) / (b - a)
        found.append(float(t[j] + frac * (t[j + 1] - t[j])))
    if not found:
        return None
    middle = 0.5 * (clock[i0] + clock[i1])
    return min(found, key=lambda s: abs(s - middle))


# ---------------------------------------------------------------- alignment and scores
def _quiet_baseline(series: _Series, params: AgreementParams, mask=None) -> float:
    """Median E over quiet samples (extended, aligned with the flow); 10th percentile otherwise."""
    quiet = (series.lee >= params.quiet_lee) & (np.abs(series.chi) <= params.quiet_chi_rad)
    if mask is not None:
        quiet &= mask
        pool = series.energy[mask]
    else:
        pool = series.energy
    if np.count_nonzero(quiet) >= 3:
        return float(np.median(series.energy[quiet]))
    pool = pool[np.isfinite(pool)]
    return float(np.percentile(pool, 10)) if pool.size else 0.0


def _choose_event(member: _Series, target_kind: str | None, target_strain: float, need_before: float,
                  need_after: float, target_direction: int = 0) -> AlignmentEvent | None:
    if not member.events:
        return None
    same = [e for e in member.events if e.kind == target_kind]
    if target_kind == "flip" and target_direction:
        same = [e for e in same if e.direction == target_direction] or same
    candidates = same or list(member.events)
    t0, t1 = float(member.clock[0]), float(member.clock[-1])

    def covered(e):
        lo = max(t0, e.strain - need_before)
        hi = min(t1, e.strain + need_after)
        return max(0.0, hi - lo)

    return max(candidates, key=lambda e: (round(covered(e), 9), -abs(e.strain - target_strain)))


def _interp_member(member: _Series, name: str, at: np.ndarray, params: AgreementParams,
                   energy_baseline: float) -> np.ndarray:
    """Member's observable at clock values ``at`` (NaN outside, or across long gaps)."""
    x = member.clock
    out = np.full(at.shape, np.nan)
    if x.size < 2:
        return out
    if name == "chi_rad":
        y = _unwrap_axis(member.chi)
    elif name == "energy":
        y = member.energy - energy_baseline
    else:
        y = member.values(name)
    inside = (at >= x[0]) & (at <= x[-1]) & np.isfinite(at)
    if not np.any(inside):
        return out
    values = np.interp(at[inside], x, y)
    # never across a long gap in the member's samples
    step = member.step
    if math.isfinite(step):
        right = np.clip(np.searchsorted(x, at[inside], side="left"), 1, x.size - 1)
        gap = x[right] - x[right - 1]
        values = np.where(gap <= params.max_gap_intervals * step * (1 + 1e-9), values, np.nan)
    if name == "chi_rad":
        values = _wrap_axis(values)
    out[inside] = values
    return out


def _ensemble_stats(name: str, values: np.ndarray):
    """Mean, sd and count over members (rows: samples, columns: members)."""
    finite = np.isfinite(values)
    n = finite.sum(axis=1)
    mean = np.full(values.shape[0], np.nan)
    sd = np.full(values.shape[0], np.nan)
    for i in range(values.shape[0]):
        v = values[i, finite[i]]
        if v.size == 0:
            continue
        if name == "chi_rad":
            m = 0.5 * math.atan2(np.sum(np.sin(2 * v)), np.sum(np.cos(2 * v)))
            dev = _wrap_axis(v - m)
            mean[i] = float(_wrap_axis(m))
        else:
            m = float(np.mean(v))
            dev = v - m
            mean[i] = m
        if v.size >= 2:
            sd[i] = float(np.sqrt(np.sum(dev**2) / (v.size - 1)))
    return mean, sd, n


def _window_variance(clock: np.ndarray, sd: np.ndarray, width: float) -> np.ndarray:
    """Members' variance averaged over the samples within ``width / 2`` of each sample's clock.

    A handful of seeds estimates the variance at one instant poorly (3 degrees
    of freedom for 4 seeds); averaging over a window as long as a turn's event
    keeps the time dependence (large during an event, small between them) and
    makes the unit stable.
    """
    var = sd**2
    ok = np.isfinite(var) & np.isfinite(clock)
    out = np.full(var.shape, np.nan)
    if not np.any(ok):
        return out
    order = np.argsort(np.where(ok, clock, np.inf), kind="stable")[: np.count_nonzero(ok)]
    x, v = clock[order], var[order]
    csum = np.concatenate([[0.0], np.cumsum(v)])
    lo = np.searchsorted(x, x - 0.5 * width, side="left")
    hi = np.searchsorted(x, x + 0.5 * width, side="right")
    out[order] = (csum[hi] - csum[lo]) / np.maximum(hi - lo, 1)
    return out


def _score_one(name: str, ref: np.ndarray, stack: np.ndarray, clock: np.ndarray, params: AgreementParams):
    """Score of one observable: (score, rms diff, rms spread, floor, n, mean, spread sd, count, z)."""
    mean, sd, count = _ensemble_stats(name, stack)
    if stack.shape[1] == 1:
        # one compared table: no spread to measure; the floor alone is the unit
        var = np.where(count >= 1, 0.0, np.nan)
        need = 1
    else:
        var = _window_variance(clock, sd, params.spread_window)
        need = 2
    usable = (count >= need) & np.isfinite(ref) & np.isfinite(mean) & np.isfinite(var)
    if name == "chi_rad":
        diff = _wrap_axis(ref - mean)
    else:
        diff = ref - mean
    floor = params.floor(name, float(np.nanmean(np.abs(mean[usable]))) if np.any(usable) else 0.0)
    z = np.full(ref.shape, np.nan)
    spread_sd = np.sqrt(var)
    if not np.any(usable):
        return float("nan"), float("nan"), float("nan"), floor, 0, mean, spread_sd, count, z
    spread = float(np.sqrt(np.mean(var[usable])))
    z[usable] = diff[usable] / np.sqrt(var[usable] + floor**2)
    squares = np.sort(z[usable] ** 2)
    keep = squares.size - int(math.floor(params.trim_fraction * squares.size))
    score = float(np.sqrt(np.mean(squares[:max(keep, 1)])))
    rms = float(np.sqrt(np.mean(diff[usable] ** 2)))
    return score, rms, spread, floor, int(np.count_nonzero(usable)), mean, spread_sd, count, z


def compare_series(reference: _Series, members: list, params: AgreementParams | None = None,
                   reference_turns: pd.DataFrame | None = None,
                   member_turns: pd.DataFrame | None = None) -> TableComparison:
    """Align the members with the reference and score the agreement (module docstring)."""
    params = params or AgreementParams()
    if not members:
        raise ActintrackError("compare: nothing to compare the reference with (no ensemble members)")
    clocks = {reference.clock_name, *(m.clock_name for m in members)}
    if len(clocks) > 1:
        raise ActintrackError("compare: the tables use different clocks (strain in some, time_s in others); "
                              "give the shear rate so that every table has a strain")
    # reference event: first complete one, else the first
    ref_event = next((e for e in reference.events if e.complete), reference.events[0] if reference.events else None)
    ref_strain = ref_event.strain if ref_event is not None else float(reference.clock[0])
    aligned_ref = reference.clock - ref_strain
    need_before = float(ref_strain - reference.clock[0])
    need_after = float(reference.clock[-1] - ref_strain)
    ref_baseline = _quiet_baseline(reference, params)

    rows = [{"series": reference.label, "role": "reference",
             "event_kind": ref_event.kind if ref_event else "none",
             "event_rule": ref_event.rule if ref_event else "start",
             "direction": ref_event.direction if ref_event else 0,
             "reference_strain": ref_strain, "offset": ref_strain, "aligned": ref_event is not None,
             "energy_baseline": ref_baseline, "n_samples": int(reference.clock.size)}]
    member_offsets, member_baselines = [], []
    for m in members:
        if ref_event is None:
            event = None
        else:
            event = _choose_event(m, ref_event.kind, ref_strain, need_before, need_after, ref_event.direction)
        if event is None:
            # no event to align on (in the member or in the reference): start against start
            offset = float(m.clock[0]) + need_before
            aligned_flag = False
            kind, rule = "none", "start"
        else:
            offset = event.strain
            aligned_flag = True
            kind, rule = event.kind, event.rule
        member_offsets.append(offset)
        at = aligned_ref + offset
        covered_mask = (m.clock >= at.min() - 1e-12) & (m.clock <= at.max() + 1e-12)
        baseline = _quiet_baseline(m, params, mask=covered_mask if np.count_nonzero(covered_mask) >= 3 else None)
        member_baselines.append(baseline)
        rows.append({"series": m.label, "role": "member", "event_kind": kind, "event_rule": rule,
                     "direction": event.direction if event is not None else 0,
                     "reference_strain": offset if aligned_flag else float("nan"), "offset": offset,
                     "aligned": aligned_flag, "energy_baseline": baseline, "n_samples": int(m.clock.size)})
    alignment = pd.DataFrame(rows)

    stacks = {}
    for name in OBSERVABLES:
        # one scale for movie and simulations (no per-series baseline taken off E)
        cols = [_interp_member(m, name, aligned_ref + off, params, 0.0)
                for m, off in zip(members, member_offsets)]
        stacks[name] = np.column_stack(cols)
    ref_values = {name: reference.values(name) for name in OBSERVABLES}

    series = pd.DataFrame({"frame": reference.frame, reference.clock_name: reference.clock,
                           "aligned_strain": aligned_ref})
    scores = {}
    for name in OBSERVABLES:
        score, rms, spread, floor, n, mean, sd, count, z = _score_one(name, ref_values[name], stacks[name],
                                                                      aligned_ref, params)
        loo = _leave_one_out(name, stacks[name], aligned_ref, params)
        coverage = n / reference.clock.size if reference.clock.size else 0.0
        scores[name] = ObservableScore(name, score, rms, spread, floor, n, coverage, loo,
                                       bool(math.isfinite(score) and score <= params.agree_score))
        series[name] = ref_values[name]
        series[f"{name}_mean"] = mean
        series[f"{name}_sd"] = sd
        series[f"{name}_n"] = count
        series[f"{name}_z"] = z

    long_rows = []
    for m, off in zip(members, member_offsets):
        piece = pd.DataFrame({"member": m.label, "frame": m.frame, m.clock_name: m.clock,
                              "aligned_strain": m.clock - off, "omega": m.omega, "chi_rad": m.chi,
                              "energy": m.energy, "lee": m.lee})
        long_rows.append(piece)
    members_df = pd.concat(long_rows, ignore_index=True)

    # Sense of rotation: a flip of the reference against flips of the other sense in every member
    # that flips at all is a disagreement with the flow as stated (the sign of the shear rate).
    member_dirs = {e.direction for m in members for e in m.events if e.kind == "flip" and e.direction}
    rotation_mismatch = bool(ref_event is not None and ref_event.kind == "flip" and ref_event.direction
                             and member_dirs and ref_event.direction not in member_dirs)
    verdict, line = _verdict(scores, params, reference_turns, member_turns,
                             rotation_mismatch=ref_event.direction if rotation_mismatch else 0)
    return TableComparison(
        reference_label=reference.label, member_labels=[m.label for m in members], scores=scores,
        verdict=verdict, verdict_line=line, series=series, members=members_df, alignment=alignment,
        reference_turns=reference_turns if reference_turns is not None else pd.DataFrame(),
        member_turns=member_turns if member_turns is not None else pd.DataFrame(),
        params=params, clock=reference.clock_name)


def _leave_one_out(name: str, stack: np.ndarray, clock: np.ndarray, params: AgreementParams) -> float:
    """Median score of each member (at the reference's sample points) against the others."""
    k = stack.shape[1]
    if k < 3:
        return float("nan")
    scores = []
    for j in range(k):
        others = np.delete(stack, j, axis=1)
        s = _score_one(name, stack[:, j], others, clock, params)[0]
        if math.isfinite(s):
            scores.append(s)
    return float(np.median(scores)) if scores else float("nan")


def regime_counts(turns: pd.DataFrame | None) -> dict:
    """Regime -> number of complete turns (all turns when none is complete)."""
    if turns is None or turns.empty or "regime" not in turns:
        return {}
    df = turns
    if "complete" in df and df["complete"].astype(bool).any():
        df = df[df["complete"].astype(bool)]
    return {str(k): int(v) for k, v in df["regime"].value_counts().items()}


def _counts_text(counts: dict) -> str:
    if not counts:
        return "none"
    return ", ".join(f"{k} x{v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))


def _verdict(scores: dict, params: AgreementParams, reference_turns, member_turns,
             rotation_mismatch: int = 0) -> tuple[str, str]:
    names = {"omega": "omega", "chi_rad": "chi", "energy": "E", "lee": "L_ee/L"}
    parts = []
    for name in OBSERVABLES:
        s = scores[name].score
        parts.append(f"{names[name]} {s:.2f}" if math.isfinite(s) else f"{names[name]} n/a")
    ns = [scores[name].n_samples for name in OBSERVABLES]
    cov = [scores[name].coverage for name in OBSERVABLES]
    if min(ns) < params.min_samples or min(cov) < params.min_coverage:
        verdict = "inconclusive"
        why = (f"only {min(ns)} samples ({100 * min(cov):.0f} % of the reference) are covered by the compared "
               f"series (needs {params.min_samples} and {100 * params.min_coverage:.0f} %)")
    elif rotation_mismatch:
        verdict = "disagree"
        sense = {1: "counter-clockwise", -1: "clockwise"}
        why = (f"the reference's axis turns {sense[rotation_mismatch]}, the compared series' "
               f"{sense[-rotation_mismatch]} (check the sign of the shear rate and the flow direction)")
    elif all(scores[name].passed for name in OBSERVABLES):
        verdict = "agree"
        why = f"every score <= {params.agree_score:g}"
    else:
        verdict = "disagree"
        failed = [names[n] for n in OBSERVABLES if not scores[n].passed]
        why = f"{', '.join(failed)} above {params.agree_score:g}"
    regimes = (f"; regimes: reference {_counts_text(regime_counts(reference_turns))}, "
               f"ensemble {_counts_text(regime_counts(member_turns))}")
    line = (f"{verdict.upper()}: {why} (scores: RMS difference in units of the seeds' spread: "
            f"{', '.join(parts)}){regimes}")
    return verdict, line


def _as_frames_list(value, label: str) -> list:
    if isinstance(value, pd.DataFrame):
        return [value]
    if isinstance(value, (str, Path)):
        return [tables.read_table(value)]
    try:
        items = list(value)
    except TypeError:
        raise ActintrackError(f"{label}: expected a frames table or a list of them") from None
    return [tables.read_table(v) if isinstance(v, (str, Path)) else v for v in items]


def _with_strain(frames: pd.DataFrame, shear_rate_s: float | None) -> pd.DataFrame:
    """Fill ``strain = |shear rate| x time_s`` where a table has no finite strain (a table's own strain wins)."""
    if shear_rate_s is None or not isinstance(frames, pd.DataFrame):
        return frames
    if not (math.isfinite(float(shear_rate_s)) and float(shear_rate_s) != 0):
        raise ActintrackError(f"--shear-rate {shear_rate_s!r}: must be a non-zero number (1/s)")
    strain = pd.to_numeric(frames["strain"], errors="coerce") if "strain" in frames else None
    if strain is not None and len(strain) and np.all(np.isfinite(strain.to_numpy(dtype=float))):
        return frames
    if "time_s" not in frames:
        return frames
    out = frames.copy()
    out["strain"] = abs(float(shear_rate_s)) * pd.to_numeric(out["time_s"], errors="coerce")
    return out


def _mirror(frames: pd.DataFrame, centerlines: pd.DataFrame | None):
    """Reflect y -> -y (a flow with negative shear rate seen as one with a positive rate)."""
    f = frames.copy()
    f["chi_rad"] = _wrap_axis(-pd.to_numeric(f["chi_rad"], errors="coerce").to_numpy(dtype=float))
    f.loc[~np.isfinite(pd.to_numeric(frames["chi_rad"], errors="coerce")), "chi_rad"] = np.nan
    if "com_y_um" in f:
        f["com_y_um"] = -f["com_y_um"]
    c = None
    if centerlines is not None:
        c = centerlines.copy()
        c["y_um"] = -c["y_um"]
    return f, c


def compare_tables(a_frames, b_frames, *, a_centerlines=None, b_centerlines=None, a_label: str = "A",
                   b_labels=None, shear_rate_s: float | None = None, a_shear_rate_s: float | None = None,
                   b_shear_rate_s: float | None = None, filament: int = 0,
                   params: AgreementParams | None = None) -> TableComparison:
    """Compare a frames table with another one, or with an ensemble of them.

    Parameters
    ----------
    a_frames : DataFrame or path
        The reference (an experiment, or one run).
    b_frames : DataFrame, path, or a list of them
        What it is compared with: several tables form the ensemble whose
        spread is the unit of the scores; with one table the spread is the
        measurement floor only (:class:`AgreementParams`), so the scores then
        measure the difference in units of the floors.
    a_centerlines, b_centerlines : DataFrame or list, optional
        Centrelines, for the turns' classification (U versus S) and the report.
    a_label, b_labels : str, list of str
        Names in tables and figures.
    shear_rate_s, a_shear_rate_s, b_shear_rate_s : float, optional
        Shear rate (1/s) that turns ``time_s`` into strain, for both tables
        or for one; needed when a table has no strain (an experiment
        processed without a shear rate).
    filament : int
        Track id compared (0: the filament of interest).
    params : AgreementParams, optional

    Returns
    -------
    TableComparison
    """
    params = params or AgreementParams()
    a_list = _as_frames_list(a_frames, a_label)
    if len(a_list) != 1:
        raise ActintrackError(f"{a_label}: give one reference table")
    b_list = _as_frames_list(b_frames, "B")
    if not b_list:
        raise ActintrackError("compare: no table to compare the reference with")
    if b_labels is None:
        b_labels = ["B"] if len(b_list) == 1 else [f"B{k}" for k in range(len(b_list))]
    b_labels = list(b_labels)
    if len(b_labels) != len(b_list):
        raise ActintrackError("compare: one label per compared table")
    a_rate = a_shear_rate_s if a_shear_rate_s is not None else shear_rate_s
    b_rate = b_shear_rate_s if b_shear_rate_s is not None else shear_rate_s
    a = _with_strain(a_list[0], a_rate)
    bs = [_with_strain(b, b_rate) for b in b_list]
    a_lines = a_centerlines
    b_lines = list(b_centerlines) if isinstance(b_centerlines, (list, tuple)) else (
        [b_centerlines] * len(bs) if b_centerlines is not None and len(bs) == 1 else [None] * len(bs))
    if len(b_lines) != len(bs):
        raise ActintrackError("compare: give one centrelines table per compared frames table")
    reference = series_from_frames(a, a_label, filament=filament, params=params)
    members = [series_from_frames(b, lab, filament=filament, params=params) for b, lab in zip(bs, b_labels)]
    ref_turns = _turns(a, a_lines, params, filament)
    pieces = []
    for b, lines, lab in zip(bs, b_lines, b_labels):
        t = _turns(b, lines, params, filament)
        if not t.empty:
            t.insert(0, "source", lab)
            pieces.append(t)
    member_turns = pd.concat(pieces, ignore_index=True) if pieces else pd.DataFrame()
    # With one compared table the members' spread is undefined: the floors alone set the scale.
    return compare_series(reference, members, params, ref_turns, member_turns)


def _turns(frames, centerlines, params: AgreementParams, filament: int) -> pd.DataFrame:
    try:
        return classify_turns(frames, centerlines, params.turns, filament=filament)
    except ActintrackError:
        return pd.DataFrame()


# ---------------------------------------------------------------- experiment parameters
def measure_length(frames: pd.DataFrame, *, filament: int = 0, sigma_length_um: float = 0.5,
                   label: str = "movie") -> tuple[float, float, int]:
    """Contour length L (um) of a filament: median over its ok frames, with its 1-sigma error.

    The error combines in quadrature ``sigma_length_um`` (the systematic
    uncertainty of the ends' positions, 0.5 um in the paper) and the
    statistical error of the median, ``1.2533 * 1.4826 MAD / sqrt(n)``.

    Returns
    -------
    (length_um, length_err_um, n_frames)
    """
    df = _ok_rows(frames, label, filament)
    values = df["length_um"].to_numpy(dtype=float)
    if values.size == 0:
        raise ActintrackError(f"{label}: no frame with status ok for filament {filament}; cannot measure L")
    median = float(np.median(values))
    mad = float(np.median(np.abs(values - median)))
    stat = 1.2533 * 1.4826 * mad / math.sqrt(values.size)
    return median, math.hypot(sigma_length_um, stat), int(values.size)


def shear_rate_from_channel(*, width_um: float, height_um: float, z_um: float, flow_rate_nl_s: float,
                            y_um: float, sigma_shear_rate_s: float = 0.1,
                            sigma_y_um: float = 0.0) -> tuple[float, float, dict]:
    """Local shear rate du/dy (1/s) at ``y_um`` across the channel, its error and its source.

    The error is ``sigma_shear_rate_s`` and ``|d2u/dy2| sigma_y_um`` in quadrature.
    """
    from actintrack.shear import ChannelGeometry

    geometry = ChannelGeometry(width_um=width_um, height_um=height_um, z_um=z_um, flow_rate_nl_s=flow_rate_nl_s)
    if not (math.isfinite(y_um) and 0 < y_um < width_um):
        raise ActintrackError(f"--y-um {y_um!r}: must lie inside the channel, 0 < y < {width_um} um")
    rate = float(geometry.shear_rate(y_um))
    err = float(sigma_shear_rate_s)
    if sigma_y_um > 0:
        h = min(0.5, 0.25 * min(y_um, width_um - y_um))
        curvature = (float(geometry.shear_rate(y_um + h)) - float(geometry.shear_rate(y_um - h))) / (2 * h)
        err = math.hypot(err, curvature * sigma_y_um)
    source = {"kind": "channel", "width_um": width_um, "height_um": height_um, "z_um": z_um,
              "flow_rate_nl_s": flow_rate_nl_s, "y_um": y_um, "sigma_y_um": sigma_y_um,
              "velocity_um_s": float(geometry.velocity(y_um))}
    return rate, err, source


def match_parameters(length_um: float, length_err_um: float, length_n_frames: int, shear_rate_s: float,
                     shear_rate_err_s: float, shear_source: dict, params: CompareParams) -> MatchedParameters:
    """mubar, c, mubar/c and lp/L of the experiment, with errors (:mod:`actintrack.shear`)."""
    from actintrack.shear import PN_UM2_PER_N_M2, bending_rigidity, elasto_viscous_number
    from simulation.theory import c_mode_threshold, uturn_threshold_mubar_over_c

    if not (math.isfinite(shear_rate_s) and shear_rate_s != 0):
        raise ActintrackError(f"shear rate {shear_rate_s!r} 1/s: must be a non-zero number")
    ev = elasto_viscous_number(length_um, shear_rate_s, params.viscosity_pa_s, params.lp_um,
                               params.temperature_c, params.diameter_nm, length_err_um, shear_rate_err_s)
    b = bending_rigidity(params.lp_um, params.temperature_c) * PN_UM2_PER_N_M2
    lp_over_l = params.lp_um / length_um
    lp_over_l_err = lp_over_l * math.hypot(params.sigma_lp_um / params.lp_um, length_err_um / length_um)
    c1 = c_mode_threshold(ev.c)
    c2 = uturn_threshold_mubar_over_c(ev.c)
    ratio = ev.mubar_over_c
    expected = "tumble" if ratio < c1 else ("C" if ratio < c2 else "U")
    return MatchedParameters(
        length_um=length_um, length_err_um=length_err_um, length_n_frames=length_n_frames,
        shear_rate_s=shear_rate_s, shear_rate_err_s=shear_rate_err_s, shear_source=shear_source,
        viscosity_pa_s=params.viscosity_pa_s, lp_um=params.lp_um, diameter_nm=params.diameter_nm,
        temperature_c=params.temperature_c, bending_rigidity_pn_um2=b,
        mubar=ev.mubar, mubar_err=ev.mubar_err, c=ev.c, c_err=ev.c_err, mubar_over_c=ratio,
        mubar_over_c_err=ev.mubar_over_c_err, lp_over_L=lp_over_l, lp_over_L_err=lp_over_l_err,
        c_mode_threshold_mubar_over_c=c1, uturn_threshold_mubar_over_c=c2, expected_regime=expected)


def child_seeds(base_seed: int, n: int) -> list[int]:
    """Seeds of the runs: one 32-bit word from each child of ``SeedSequence(base_seed)``."""
    return [int(child.generate_state(1)[0]) for child in np.random.SeedSequence(int(base_seed)).spawn(int(n))]


# ---------------------------------------------------------------- the movie pipeline
@dataclass
class MovieComparison:
    """What :func:`compare_movie` returns.

    Attributes
    ----------
    movie : Path
    matched : MatchedParameters
    comparison : TableComparison
        Experiment (reference) against the simulations (members).
    experiment_frames, experiment_centerlines : DataFrame
        The processed movie (strain filled; mirrored when the shear rate is negative).
    simulations : list of dict
        Per run: ``label``, ``seed``, ``params`` (SimulationParams), ``frames``,
        ``centerlines``, ``info``.
    process_meta : dict
        meta.json of the ``process`` step.
    params : CompareParams
    mirrored : bool
        Whether the experiment was reflected (negative shear rate).
    movie_options : dict
        How the movie was read (``pixel_size``, ``frame_interval``, ``channel``, ``z``), for the report's images.
    out : Path
    paths : dict
        Output name -> file written.
    seconds : dict
        Wall time of each step.
    turns_verdict : TurnsVerdict or None
        The experiment's turns against the runs' (:mod:`pipelines.compare_verdict`).
    """

    movie: Path
    matched: MatchedParameters
    comparison: TableComparison
    experiment_frames: pd.DataFrame
    experiment_centerlines: pd.DataFrame
    simulations: list
    process_meta: dict
    params: CompareParams
    mirrored: bool
    movie_options: dict
    out: Path
    paths: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    turns_verdict: object = None

    @property
    def verdict(self) -> str:
        """Curves and turns combined (:func:`pipelines.compare_verdict.combine_verdicts`)."""
        from .compare_verdict import combine_verdicts

        if self.turns_verdict is None:
            return self.comparison.verdict
        return combine_verdicts(self.comparison.verdict, self.turns_verdict.verdict)

    def summary(self) -> dict:
        """JSON-ready summary (what ``--json`` prints)."""
        out = {"input": str(self.movie), "out": str(self.out),
               "matched": tables.to_jsonable(self.matched.as_dict()),
               "seeds": [s["seed"] for s in self.simulations], "mirrored": self.mirrored}
        out.update(self.comparison.summary())
        if self.turns_verdict is not None:
            curves, turns = self.comparison.verdict, self.turns_verdict.verdict
            out.update(curves_verdict=curves, curves_verdict_line=out["verdict_line"], verdict=self.verdict,
                       turns_verdict=self.turns_verdict.summary())
            out["verdict_line"] = (f"{self.verdict.upper()} (curves: {curves}, turns: {turns}; disagree when either "
                                   f"disagrees)\n  curves: {out['curves_verdict_line']}\n  turns: "
                                   f"{self.turns_verdict.reason}")
        out["outputs"] = {k: str(v) for k, v in self.paths.items()}
        return tables.to_jsonable(out)


def _shear_spec(shear_rate, channel) -> str:
    if shear_rate is not None and channel:
        raise ActintrackError("give either --shear-rate or the channel (--width-um, --height-um, --z-um, "
                              "--flow-rate-nl-s, --y-um), not both")
    if shear_rate is None and not channel:
        raise ActintrackError("the shear rate is needed: give --shear-rate, or the channel's --flow-rate-nl-s "
                              "and the filament's --y-um (with --width-um, --height-um, --z-um)")
    return "given" if shear_rate is not None else "channel"


def compare_movie(movie_path, *, shear_rate: float | None = None, width_um: float = 150.0,
                  height_um: float = 500.0, z_um: float = 150.0, flow_rate_nl_s: float | None = None,
                  y_um: float | None = None, viscosity: float = 5.6e-3, lp_um: float = 17.0,
                  diameter_nm: float = 8.0, temperature_c: float = 20.0, seeds: int = 8, seed: int = 0,
                  sim_strain: float | None = None, n: int = 64, mobility: str = "nonlocal",
                  out=None, quiet: bool = False, pixel_size: float | None = None,
                  frame_interval: float | None = None, channel: int | None = None, frames=None,
                  process_options: dict | None = None, params: CompareParams | None = None,
                  report: bool = True, figure_formats=("png", "pdf")) -> MovieComparison:
    """Process a movie, simulate it at its own mubar, c and lp/L, align, score and report.

    Parameters
    ----------
    movie_path : path-like
        The fluorescence movie.
    shear_rate : float, optional
        Local shear rate at the filament (1/s). Or give the channel:
    width_um, height_um, z_um, flow_rate_nl_s, y_um : float
        Channel width (y) and height (z), observation plane, flow rate
        (nL/s) and the filament's position across the channel (um from the
        side wall); the shear rate is ``du/dy`` of the duct flow there.
    viscosity, lp_um, diameter_nm, temperature_c : float
        Pa s, um, nm, Celsius.
    seeds : int
        Number of simulations (8, see :class:`CompareParams`).
    seed : int
        Root seed (``SeedSequence``) of the simulations.
    sim_strain : float, optional
        Duration of each simulation (strain); default 1.5 x the movie's strain span + 4.
    n : int
        Points on the simulated filament.
    mobility : {"nonlocal", "local"}
        Slender-body mobility of the simulations.
    out : path-like, optional
        Output folder (default ``<stem>_compare`` next to the movie).
    quiet : bool
        No progress bars.
    pixel_size, frame_interval, channel, frames
        Passed to :func:`actintrack.process.process_movie` (calibration overrides,
        channel, frame range).
    process_options : dict, optional
        More keyword arguments of ``process_movie`` (segmentation, tracking, overlay ...).
    params : CompareParams, optional
        All parameters at once (the keywords above are then ignored, except the inputs).
    report : bool
        Write the figures and ``report.html``.
    figure_formats : tuple of str
        Formats of the figure files (``png`` is needed: the report embeds it).

    Returns
    -------
    MovieComparison
    """
    from actintrack.process import process_movie
    from simulation import SimulationParams, simulate

    started = time.perf_counter()
    seconds = {}
    movie_path = Path(movie_path)
    if not movie_path.exists():
        raise ActintrackError(f"{movie_path}: no such file")
    channel_given = flow_rate_nl_s is not None or y_um is not None
    kind = _shear_spec(shear_rate, channel_given)
    if kind == "channel" and (flow_rate_nl_s is None or y_um is None):
        raise ActintrackError("the channel needs both --flow-rate-nl-s and --y-um")
    if params is None:
        params = CompareParams(viscosity_pa_s=viscosity, lp_um=lp_um, diameter_nm=diameter_nm,
                               temperature_c=temperature_c, seeds=seeds, base_seed=seed, sim_strain=sim_strain,
                               n_points=n, mobility=mobility)
    if kind == "given":
        rate, rate_err, source = float(shear_rate), params.sigma_shear_rate_s, {"kind": "given"}
        if not (math.isfinite(rate) and rate != 0):
            raise ActintrackError(f"--shear-rate {shear_rate!r}: must be a non-zero number (1/s)")
    else:
        rate, rate_err, source = shear_rate_from_channel(
            width_um=width_um, height_um=height_um, z_um=z_um, flow_rate_nl_s=flow_rate_nl_s, y_um=y_um,
            sigma_shear_rate_s=params.sigma_shear_rate_s, sigma_y_um=params.sigma_y_um)
        if rate == 0:
            raise ActintrackError(f"--y-um {y_um}: the shear rate is zero there (the channel's centre line)")
    out_dir = outputs.resolve_folder(Path(out) if out is not None
                                     else movie_path.parent / f"{movie_path.stem}_compare")
    # Locked and staged beside out_dir from here on, swapped in whole at the end: a failure or an
    # interrupt leaves an earlier comparison as it was (process_movie writes into the same staging).
    with outputs.staged_output(out_dir, owns=compare_outputs(movie_path.stem)) as staging:
        write_dir = staging.path
        stem = movie_path.stem

        # 1. process
        t0 = time.perf_counter()
        options = dict(process_options or {})
        options.setdefault("lp_um", params.lp_um)
        result = process_movie(movie_path, out=out_dir, pixel_size=pixel_size, frame_interval=frame_interval,
                               channel=channel, frames=frames, quiet=quiet, shear_rate_s=abs(rate),
                               physics={"viscosity_pa_s": params.viscosity_pa_s, "lp_um": params.lp_um,
                                        "diameter_nm": params.diameter_nm, "temperature_c": params.temperature_c},
                               **options)
        seconds["process"] = time.perf_counter() - t0
        if result.length_unit != "um":
            raise ActintrackError(f"{movie_path}: no pixel size in the file; give --pixel-size (um per pixel)")
        exp_frames = result.frames.copy()
        exp_lines = result.centerlines.copy()
        time_s = pd.to_numeric(exp_frames["time_s"], errors="coerce").to_numpy(dtype=float)
        if not np.all(np.isfinite(time_s)):
            raise ActintrackError(f"{movie_path}: no frame interval in the file; give --frame-interval (s)")
        exp_frames["strain"] = abs(rate) * time_s
        mirrored = rate < 0
        if mirrored:
            exp_frames, exp_lines = _mirror(exp_frames, exp_lines)

        # 2-3. length and dimensionless numbers
        length, length_err, n_len = measure_length(exp_frames, sigma_length_um=params.sigma_length_um,
                                                   label=str(movie_path))
        matched = match_parameters(length, length_err, n_len, rate, rate_err, source, params)

        # 4. simulations
        ok = _ok_rows(exp_frames, str(movie_path))
        if len(ok) < 3:
            raise ActintrackError(f"{movie_path}: fewer than 3 frames with status ok; nothing to compare")
        exp_strain = ok["strain"].to_numpy(dtype=float)
        span = float(exp_strain.max() - exp_strain.min())
        per_frame = float(np.median(np.diff(np.sort(exp_frames["strain"].unique())))) if len(exp_frames) > 1 else span
        duration = params.sim_strain if params.sim_strain is not None else 1.5 * span + 4.0
        interval = params.output_interval_strain or min(per_frame, duration / 50.0)
        interval = max(interval, duration / 5000.0)
        chi0 = float(ok["chi_rad"].iloc[0])
        seeds_list = child_seeds(params.base_seed, params.seeds)
        sims = []
        t0 = time.perf_counter()
        from tqdm.auto import tqdm

        for k, s in enumerate(tqdm(seeds_list, desc="simulations", unit="run", disable=quiet, file=sys.stderr,
                                   leave=False)):
            sp = SimulationParams(mubar=matched.mubar, lp_over_L=matched.lp_over_L, c=matched.c,
                                  n_points=params.n_points, duration=duration, output_interval=interval, seed=s,
                                  initial_angle_deg=math.degrees(chi0), initial_equilibrium=params.initial_equilibrium,
                                  mobility=params.mobility, length_um=length)
            traj = simulate(sp)
            sims.append({"label": f"sim{k}", "seed": s, "params": sp,
                         "frames": traj.frames_table(length_um=length, lp_um=params.lp_um, shear_rate=abs(rate),
                                                     resolution=DEFAULT_RESOLUTION),
                         "centerlines": traj.centerlines_table(length_um=length), "info": traj.info})
        seconds["simulate"] = time.perf_counter() - t0

        # 5. align and score
        t0 = time.perf_counter()
        comparison = compare_tables(exp_frames, [s["frames"] for s in sims], a_centerlines=exp_lines,
                                    b_centerlines=[s["centerlines"] for s in sims], a_label="experiment",
                                    b_labels=[s["label"] for s in sims], params=params.agreement)
        # the experiment's turns against the runs' turns over the movie's strain window
        from .compare_verdict import movie_turns_verdict, write_turns_verdict

        turns_result = movie_turns_verdict(comparison.reference_turns, exp_frames, sims, params.agreement.turns)
        seconds["compare"] = time.perf_counter() - t0

        mc = MovieComparison(movie=movie_path, matched=matched, comparison=comparison, experiment_frames=exp_frames,
                             experiment_centerlines=exp_lines, simulations=sims, process_meta=result.meta,
                             params=params, mirrored=mirrored,
                             movie_options={"pixel_size": pixel_size, "frame_interval": frame_interval,
                                            "channel": channel, "z": options.get("z")},
                             out=out_dir)
        mc.paths.update({f"process_{k}": Path(v) for k, v in result.paths.items()})
        mc.turns_verdict = turns_result

        # 6. tables, figures, report
        t0 = time.perf_counter()
        mc.paths.update(write_comparison_tables(comparison, write_dir, stem))
        mc.paths.update(write_turns_verdict(turns_result, write_dir, stem))
        sim_dir = write_dir / "simulations"
        for s in sims:
            mc.paths[f"{s['label']}_frames"] = tables.write_table(s["frames"], sim_dir / f"{stem}_{s['label']}_frames.csv")
            mc.paths[f"{s['label']}_centerlines"] = tables.write_table(
                s["centerlines"], sim_dir / f"{stem}_{s['label']}_centerlines.csv")
        mc.paths["parameters"] = tables.write_table(parameters_table(matched),
                                                       write_dir / f"{stem}_compare_parameters.csv")
        if report:
            from .report import write_movie_report

            mc.paths.update(write_movie_report(mc, write_dir, stem, formats=figure_formats))
        seconds["report"] = time.perf_counter() - t0
        seconds["total"] = time.perf_counter() - started
        mc.seconds = seconds
        mc.paths = staging.final_paths(mc.paths)  # where the files are once swapped in
        mc.paths["meta"] = staging.final(
            tables.write_meta(write_dir / f"{stem}_compare_meta.json", _movie_meta(mc, movie_path)))
    return mc


def compare_outputs(stem: str):
    """``owns(name)``: what :func:`compare_movie` of ``<stem>`` writes into its folder (and process before it)."""
    from actintrack.process import process_outputs

    of_process = process_outputs(stem)
    return lambda name: (of_process(name) or name.startswith(f"{stem}_compare")
                         or name in ("report.html", "simulations"))


def parameters_table(matched: MatchedParameters) -> pd.DataFrame:
    """The matched parameters as rows of (quantity, value, error, unit)."""
    m = matched
    rows = [
        ("contour length L", m.length_um, m.length_err_um, "um"),
        ("local shear rate", m.shear_rate_s, m.shear_rate_err_s, "1/s"),
        ("viscosity", m.viscosity_pa_s, float("nan"), "Pa s"),
        ("persistence length lp", m.lp_um, float("nan"), "um"),
        ("diameter d", m.diameter_nm, float("nan"), "nm"),
        ("temperature", m.temperature_c, float("nan"), "C"),
        ("bending rigidity B = kB T lp", m.bending_rigidity_pn_um2, float("nan"), "pN um^2"),
        ("elasto-viscous number mubar", m.mubar, m.mubar_err, ""),
        ("slenderness c", m.c, m.c_err, ""),
        ("mubar / c", m.mubar_over_c, m.mubar_over_c_err, ""),
        ("lp / L", m.lp_over_L, m.lp_over_L_err, ""),
        ("C-buckling threshold mubar/c (at c)", m.c_mode_threshold_mubar_over_c, float("nan"), ""),
        ("U-turn threshold mubar/c (J-shape model, at c)", m.uturn_threshold_mubar_over_c, float("nan"), ""),
    ]
    df = pd.DataFrame(rows, columns=["quantity", "value", "error", "unit"])
    return df


def write_comparison_tables(comparison: TableComparison, out_dir, stem: str) -> dict:
    """Write the aligned series, the members' aligned samples, scores, alignment and turns as CSV."""
    out_dir = Path(out_dir)
    paths = {
        "series": tables.write_table(comparison.series, out_dir / f"{stem}_compare_series.csv"),
        "members": tables.write_table(comparison.members, out_dir / f"{stem}_compare_members.csv"),
        "scores": tables.write_table(comparison.scores_table(), out_dir / f"{stem}_compare_scores.csv"),
        "alignment": tables.write_table(comparison.alignment, out_dir / f"{stem}_compare_alignment.csv"),
    }
    turns = combined_turns(comparison)
    paths["turns"] = tables.write_table(turns, out_dir / f"{stem}_compare_turns.csv")
    return paths


def combined_turns(comparison: TableComparison) -> pd.DataFrame:
    """Turns of the reference and of every member in one table (``source`` column first)."""
    pieces = []
    if comparison.reference_turns is not None and not comparison.reference_turns.empty:
        ref = comparison.reference_turns.copy()
        ref.insert(0, "source", comparison.reference_label)
        pieces.append(ref)
    if comparison.member_turns is not None and not comparison.member_turns.empty:
        pieces.append(comparison.member_turns)
    if not pieces:
        return pd.DataFrame({"source": pd.Series(dtype=object),
                             **{c: pd.Series(dtype=float) for c in tables.TURNS_COLUMNS}})
    return pd.concat(pieces, ignore_index=True)


def _movie_meta(mc: MovieComparison, movie_path: Path) -> dict:
    return {
        "command": "compare",
        "input": {"path": str(movie_path.resolve()), "checksum": tables.file_checksum(movie_path)},
        "parameters": dataclasses.asdict(mc.params),
        "matched": mc.matched.as_dict(),
        "mirrored_negative_shear": mc.mirrored,
        "simulations": [{"label": s["label"], "seed": s["seed"], "params": s["params"].to_dict(),
                         "run": s["info"]} for s in mc.simulations],
        "alignment_rule": ("reference strain of an event: gradient crossing of the axis for flips, minimum of "
                           "L_ee/L for folds; experiment aligned on its first complete event, each run on its "
                           "event of the same kind that best covers the experiment"),
        "comparison": mc.comparison.summary(),
        "turns_verdict": mc.turns_verdict.summary() if mc.turns_verdict is not None else None,
        "out": str(mc.out),
        "outputs": {k: str(Path(v).name) for k, v in mc.paths.items()},
        "seconds": mc.seconds,
    }


def save_summary_json(summary: dict, path) -> Path:
    """Write a JSON summary atomically."""
    text = json.dumps(tables.to_jsonable(summary), indent=2, allow_nan=False)
    return tables.atomic_write(Path(path), lambda tmp: Path(tmp).write_text(text + "\n", encoding="utf-8"))
