"""Alignment in strain and agreement scores of frames tables (the core of ``actintrack compare``).

:func:`compare_tables` aligns a reference frames table with one table or an
ensemble of them on their turns' events (a flip's crossing of the gradient
direction, a fold's minimum of L_ee/L) and scores omega, chi, E and L_ee/L as
RMS differences in units of the ensemble's spread, with a verdict. No file
is read or written here; :mod:`pipelines.compare` orchestrates a movie's
comparison and :mod:`pipelines.compare_report` draws it.

The alignment rule, the scores and the verdict are described in
docs/compare.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from actintrack import tables
from actintrack.errors import ActintrackError
from actintrack.turns import TurnParams, classify_turns, find_turns

__all__ = ["OBSERVABLES", "OBSERVABLE_LABELS", "AgreementParams", "AlignmentEvent", "ObservableScore",
           "TableComparison", "series_from_frames", "alignment_events", "compare_series", "compare_tables",
           "regime_counts", "combined_turns", "write_comparison_tables"]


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
    #: Why no event could be found (the turn finder refused the series), None when it ran.
    events_error: str | None = None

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
        ``energy_baseline``, ``n_samples``, ``no_event_reason`` (why the turn
        finder found no event, when it refused the series; else empty).
    reference_turns, member_turns : DataFrame
        Turns tables (``classify_turns``) of the reference and of every member
        (``member_turns`` has a ``source`` column).
    turns_errors : dict
        Series label -> why its turns could not be classified (an empty
        turns table then means "not classified", not "no turns").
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
    turns_errors: dict = field(default_factory=dict)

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
            "turns_errors": dict(self.turns_errors),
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
                          "on its ok rows; give the shear rate (shear_rate_s) or the frame interval", parameter="shear_rate_s")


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
    except ActintrackError as exc:
        # No events, and the reason kept: the alignment table says why this series is aligned at its start.
        series.events_error = str(exc)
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
                   member_turns: pd.DataFrame | None = None, turns_errors: dict | None = None) -> TableComparison:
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
             "energy_baseline": ref_baseline, "n_samples": int(reference.clock.size),
             "no_event_reason": reference.events_error}]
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
                     "aligned": aligned_flag, "energy_baseline": baseline, "n_samples": int(m.clock.size),
                     "no_event_reason": m.events_error})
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
        turns_errors=dict(turns_errors or {}),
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
        raise ActintrackError(f"shear_rate_s {shear_rate_s!r}: must be a non-zero number (1/s)",
                              parameter="shear_rate_s")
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
                   params: AgreementParams | None = None, a_turns: pd.DataFrame | None = None) -> TableComparison:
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
    a_turns : DataFrame, optional
        The reference's turns when they are already known (the turns table
        ``process`` wrote with ``params.turns``): not classified again.

    Examples
    --------
    A rigid rod tumbling once, against itself:

    >>> from actintrack import synthetic, tables
    >>> rod = synthetic.tumbling_rod_sequence(6.0, n_frames=40)
    >>> frames = tables.frames_table([tables.frame_row(k, 0, r, time_s=t, strain=rod.shear_rate_s * t)
    ...                               for k, (r, t) in enumerate(zip(rod.centerlines, rod.time_s))])
    >>> comparison = compare_tables(frames, frames, a_label="rod", b_labels=["same rod"])
    >>> comparison.verdict, list(comparison.alignment["event_kind"])
    ('agree', ['flip', 'flip'])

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
    errors = {}
    ref_turns = a_turns if a_turns is not None else _turns(a, a_lines, params, filament, errors, a_label)
    pieces = []
    for b, lines, lab in zip(bs, b_lines, b_labels):
        t = _turns(b, lines, params, filament, errors, lab)
        if not t.empty:
            t.insert(0, "source", lab)
            pieces.append(t)
    member_turns = pd.concat(pieces, ignore_index=True) if pieces else pd.DataFrame()
    # With one compared table the members' spread is undefined: the floors alone set the scale.
    return compare_series(reference, members, params, ref_turns, member_turns, turns_errors=errors)


def _turns(frames, centerlines, params: AgreementParams, filament: int, errors: dict, label: str) -> pd.DataFrame:
    """The series' turns; when the classifier refuses it, an empty table and the reason in ``errors[label]``."""
    try:
        return classify_turns(frames, centerlines, params.turns, filament=filament)
    except ActintrackError as exc:
        errors[label] = str(exc)
        return pd.DataFrame()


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
