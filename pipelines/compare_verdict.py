"""The turns verdict: an experiment's turns against the turns of its matched simulations.

The curves' verdict (:mod:`pipelines.compare`) scores one aligned event at a
time. This module asks the other question a physicist asks of a movie with
several turns: *are these turns what the matched model produces?* It takes
two tidy turns tables as :func:`actintrack.turns.classify_turns` writes them
(one row per turn, with ``regime`` and the per-turn measures; the ensemble's
table may hold many runs, told apart by a ``source`` column) and places every
turn of the experiment in the distribution of the simulations' turns.

What is scored
--------------
Only **complete** turns with a **decided** regime (``tumble``, ``C``, ``U``,
``S``) count: a partial turn's extremes were not seen, and an
``unclassified`` turn's reading is doubtful by definition. On these turns:

- **regime shares**: a likelihood-ratio (G) statistic of the experiment's
  regime counts against the ensemble's shares (shares smoothed by half a
  turn per regime, so that a regime the ensemble never shows gives a large
  but finite statistic);
- the measures ``max_energy`` (E in B/L), ``min_omega``, ``delta_chi_rad``,
  ``fold_radius_um``, ``v_snake_um_s`` (NaN for flips: only U and S turns
  enter these two) and ``event_interval_strain``, the strain between the
  middle of a turn's event and the middle of the previous turn's event in
  the same run (:func:`event_intervals`). The last is not a column of the
  turns table but the period of the motion: at fixed lp/L and c the
  rotational Peclet number grows with mubar, and so does the time between
  turns (about as mubar^(1/3) for a Brownian rod), which makes it the
  measure most sensitive to mubar where thermal bending blurs E and omega
  (lp/L ~ 1).

For a measure, each experimental value ``x`` gets its **ensemble quantile**
``q = (#(y < x) + #(y == x) / 2 + 1/2) / (n + 1)`` among the ``n``
ensemble values ``y`` (a mid-rank with a half count, so 0 < q < 1), and the
statistic is ``|sum Phi^-1(q)| / sqrt(k)`` over the experiment's ``k``
values (a Stouffer sum: about N(0, 1) when the experiment is one more draw
of the ensemble, large when its values sit to one side). Before ranking,
each experimental value is moved towards the median of the pooled values by
at most its **measurement tolerance** (:class:`TurnsVerdictParams`), so that a
systematic reading difference of the image pipeline smaller than that
cannot decide the verdict.

How the statistics become one verdict
-------------------------------------
All statistics are calibrated together by one **permutation test**: the
experiment's and the ensemble's turns are pooled, and ``n_permutations``
times a random set of as many turns as the experiment has plays the
experiment (the tolerance always applied to that side). If the experiment
is one more run of the model, cut to the same strain window (the caller
classifies the runs' turns over the experiment's strain span, so that
censoring by the window's ends treats both sides alike), its turns are
exchangeable with the ensemble's and every permutation is as likely as the
observed split. Each statistic's p-value is its rank among the
permutations; the **combined p-value** is the rank of Fisher's
``-sum log p`` among the permutations' own Fisher sums. Fisher's sum gains
when several statistics lean the same way (a tumbling ensemble against a
buckling filament differs a little in regime shares, E and the time between
turns at once), and the calibration by the same permutations accounts for
the correlation of the statistics (max E and min omega move together)
without Bonferroni's loss. The verdict is

- ``disagree`` when the combined p-value is below ``alpha`` (0.05), so the
  false-alarm rate is ``alpha`` for an experiment that is a run of the
  matched model (exact for exchangeable turns, whatever their distribution
  and however few);
- ``agree`` otherwise;
- ``cannot tell`` when the experiment has fewer than
  ``min_experiment_turns`` (2) usable turns, the ensemble fewer than
  ``min_ensemble_turns`` (10), or no statistic can be computed.

"agree" means "no detectable difference with this many turns", not proof
of a match: the power grows with the number of the experiment's turns
(``benchmarks/bench_compare_verdict.py`` measures it on rendered movies).

Example
-------
>>> import numpy as np, pandas as pd
>>> rng = np.random.default_rng(1)
>>> def turns(n, regime, energy):
...     return pd.DataFrame({"turn": range(n), "regime": regime, "complete": True,
...                          "max_energy": rng.normal(energy, 1.0, n),
...                          "min_omega": rng.uniform(0.3, 0.6, n)})
>>> ensemble = turns(40, "C", 20.0)
>>> turns_verdict(turns(5, "C", 20.0), ensemble).verdict
'agree'
>>> result = turns_verdict(turns(5, "U", 35.0), ensemble)
>>> result.verdict, result.p_value < 0.05
('disagree', True)
>>> turns_verdict(turns(1, "C", 20.0), ensemble).verdict
'cannot tell'
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.special import ndtri

from actintrack import tables
from actintrack.errors import ActintrackError

__all__ = [
    "DECIDED_REGIMES",
    "TURN_OBSERVABLES",
    "TURN_OBSERVABLE_LABELS",
    "TurnsVerdictParams",
    "ObservableVerdict",
    "TurnsVerdict",
    "event_intervals",
    "usable_turns",
    "turns_verdict",
    "combine_verdicts",
    "ensemble_turns",
    "movie_turns_verdict",
    "write_turns_verdict",
]

#: Regimes that count in the shares (``unclassified`` turns are left out).
DECIDED_REGIMES = ("tumble", "C", "U", "S")

#: Per-turn measures scored, in the order of the report.
TURN_OBSERVABLES = ("max_energy", "min_omega", "delta_chi_rad", "fold_radius_um", "v_snake_um_s",
                    "event_interval_strain")

#: How each statistic is labelled in tables and in the verdict line.
TURN_OBSERVABLE_LABELS = {
    "regime": "regime shares",
    "max_energy": "max E",
    "min_omega": "min omega",
    "delta_chi_rad": "delta chi",
    "fold_radius_um": "fold radius",
    "v_snake_um_s": "V_snake",
    "event_interval_strain": "strain between turns",
}


@dataclass(frozen=True)
class TurnsVerdictParams:
    """How the turns are scored (recorded in the comparison's meta.json).

    Attributes
    ----------
    alpha : float
        False-alarm rate: ``disagree`` when the combined p-value is below it
        (0.05: ten movies that are runs of the matched model then have at
        most one false alarm with probability 0.91).
    min_experiment_turns : int
        Fewer usable experimental turns give ``cannot tell`` (2: one turn
        decides nothing about a distribution, and a single misclassified
        turn would decide the verdict).
    min_ensemble_turns : int
        Fewer usable ensemble turns give ``cannot tell`` (10: below that the
        ensemble's quantiles are coarser than a tenth, and the permutations
        too few to reach small p-values); raise ``--seeds``.
    min_values : int
        A measure is scored only when the ensemble has at least this many
        finite values of it (5; fold radius and V_snake exist only for U and
        S turns).
    n_permutations : int
        Permutations of the pooled turns (2000: the combined p-value is then
        known to +-0.005 at 0.05).
    seed : int
        Seed of the permutations (the verdict is reproducible).
    tolerance_abs, tolerance_rel : dict
        Measurement tolerance per measure, absolute (the measure's units) and
        relative (fraction of the pooled median); they add. Defaults:
        max E 0.5 + 20 % (on the rendered movies of the benchmark,
        ``process`` read max E of the turns 11 % above the movie's own run's
        resolution-filtered E (median over 44 turns; 5-95 %: -4 to +28 %);
        0.5 is the curves' E floor),
        min omega 0.02 (the curves' omega floor), delta chi 0.05 rad (the
        chi floor), fold radius 0.1 um + 10 % (about a pixel, and the 10 %
        to which the PSF-smoothed fold is known), V_snake 10 %, strain
        between turns 5 % (the shear rate's typical uncertainty, which scales
        an experiment's strains).
    """

    alpha: float = 0.05
    min_experiment_turns: int = 2
    min_ensemble_turns: int = 10
    min_values: int = 5
    n_permutations: int = 2000
    seed: int = 0
    tolerance_abs: dict = field(default_factory=lambda: {
        "max_energy": 0.5, "min_omega": 0.02, "delta_chi_rad": 0.05, "fold_radius_um": 0.1,
        "v_snake_um_s": 0.0, "event_interval_strain": 0.0})
    tolerance_rel: dict = field(default_factory=lambda: {
        "max_energy": 0.2, "min_omega": 0.0, "delta_chi_rad": 0.0, "fold_radius_um": 0.1,
        "v_snake_um_s": 0.1, "event_interval_strain": 0.05})

    def __post_init__(self):
        if not (isinstance(self.alpha, (int, float)) and 0 < self.alpha < 1):
            raise ActintrackError(f"TurnsVerdictParams.alpha: must be in (0, 1), got {self.alpha!r}")
        for name, least in (("min_experiment_turns", 1), ("min_ensemble_turns", 2), ("min_values", 2),
                            ("n_permutations", 99), ("seed", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise ActintrackError(f"TurnsVerdictParams.{name}: must be a whole number >= {least}, "
                                      f"got {value!r}")
        for which in ("tolerance_abs", "tolerance_rel"):
            values = getattr(self, which)
            unknown = sorted(set(values) - set(TURN_OBSERVABLES))
            if unknown:
                raise ActintrackError(f"TurnsVerdictParams.{which}: unknown measure(s) {', '.join(unknown)}")
            bad = [k for k, v in values.items() if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0)]
            if bad:
                raise ActintrackError(f"TurnsVerdictParams.{which}: must be non-negative numbers ({', '.join(bad)})")

    def tolerance(self, name: str, median: float) -> float:
        """Measurement tolerance of a measure at the pooled median (its units)."""
        rel = self.tolerance_rel.get(name, 0.0) * abs(median) if math.isfinite(median) else 0.0
        return self.tolerance_abs.get(name, 0.0) + rel


@dataclass(frozen=True)
class ObservableVerdict:
    """Where the experiment's values of one statistic fall in the ensemble.

    Attributes
    ----------
    observable : str
        ``regime`` or a name of :data:`TURN_OBSERVABLES`.
    n_experiment, n_ensemble : int
        Values scored on each side.
    experiment_median : float
        Median of the experiment's values (NaN for regimes).
    ensemble_q05, ensemble_median, ensemble_q95 : float
        The ensemble's 5 %, 50 % and 95 % quantiles (NaN for regimes).
    median_quantile : float
        Median of the experiment's values' ensemble quantiles (0.5 for a
        typical experiment, near 0 or 1 when its values sit to one side);
        NaN for regimes.
    tolerance : float
        Measurement tolerance applied (the measure's units).
    statistic : float
        Stouffer statistic (measures) or G (regimes); NaN when not scored.
    p_value : float
        Permutation p-value of this statistic alone (NaN when not scored).
    scored : bool
        Whether it entered the combined test.
    """

    observable: str
    n_experiment: int
    n_ensemble: int
    experiment_median: float
    ensemble_q05: float
    ensemble_median: float
    ensemble_q95: float
    median_quantile: float
    tolerance: float
    statistic: float
    p_value: float
    scored: bool


@dataclass
class TurnsVerdict:
    """The experiment's turns against the ensemble's.

    Attributes
    ----------
    verdict : {"agree", "disagree", "cannot tell"}
    reason : str
        One line that says why, with the numbers.
    p_value : float
        Combined p-value (Fisher's combination, permutation-calibrated); NaN for ``cannot tell``.
    n_experiment_turns, n_ensemble_turns : int
        Usable turns (complete, regime decided).
    n_members : int
        Runs in the ensemble (distinct ``source`` values; 1 without the column).
    experiment_regimes, ensemble_regimes : dict
        Regime -> number of usable turns.
    observables : dict
        Statistic name -> :class:`ObservableVerdict` (``regime`` first).
    turn_quantiles : DataFrame
        One row per usable experimental turn: ``turn``, ``regime`` and the
        ensemble quantile of each measure (``<measure>_quantile``, NaN where
        the turn has no value or the measure is not scored).
    params : TurnsVerdictParams
    """

    verdict: str
    reason: str
    p_value: float
    n_experiment_turns: int
    n_ensemble_turns: int
    n_members: int
    experiment_regimes: dict
    ensemble_regimes: dict
    observables: dict
    turn_quantiles: pd.DataFrame
    params: TurnsVerdictParams

    def observables_table(self) -> pd.DataFrame:
        """One row per statistic (regime shares first), with its label and the verdict's alpha."""
        rows = []
        for name, ov in self.observables.items():
            row = dataclasses.asdict(ov)
            row["label"] = TURN_OBSERVABLE_LABELS[name]
            row["alpha"] = self.params.alpha
            rows.append(row)
        columns = ["observable", "label", "scored", "n_experiment", "n_ensemble", "experiment_median",
                   "ensemble_q05", "ensemble_median", "ensemble_q95", "median_quantile", "tolerance",
                   "statistic", "p_value", "alpha"]
        return pd.DataFrame(rows, columns=columns)

    def summary(self) -> dict:
        """JSON-ready summary."""
        return tables.to_jsonable({
            "verdict": self.verdict,
            "reason": self.reason,
            "p_value": self.p_value,
            "alpha": self.params.alpha,
            "n_experiment_turns": self.n_experiment_turns,
            "n_ensemble_turns": self.n_ensemble_turns,
            "n_members": self.n_members,
            "regimes": {"experiment": self.experiment_regimes, "ensemble": self.ensemble_regimes},
            "observables": {k: dataclasses.asdict(v) for k, v in self.observables.items()},
            "params": dataclasses.asdict(self.params),
        })


# ---------------------------------------------------------------- inputs
def _check_table(turns, label: str) -> pd.DataFrame:
    if not isinstance(turns, pd.DataFrame):
        raise ActintrackError(f"{label}: expected a turns table (pandas DataFrame), got {type(turns).__name__}")
    if "regime" not in turns.columns:
        raise ActintrackError(f"{label}: not a turns table (missing column regime)")
    unknown = sorted(set(turns["regime"].dropna().astype(str)) - set(DECIDED_REGIMES) - {"unclassified"})
    if unknown:
        raise ActintrackError(f"{label}: unknown regime(s) {', '.join(unknown)} (expected tumble, C, U, S, "
                              "unclassified)")
    return turns


def _numeric(df: pd.DataFrame, name: str) -> np.ndarray:
    if name not in df.columns:
        return np.full(len(df), np.nan)
    return pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)


def event_intervals(turns: pd.DataFrame, max_gap_frames: int = 3) -> pd.Series:
    """Strain from the previous turn's event to each turn's event, in the same run.

    The middle of a turn's event is ``(event_frame_start + event_frame_end) / 2``,
    turned into strain by the turn's own frames and strains (``frame_start``,
    ``frame_end``, ``strain_start``, ``strain_end``; frames evenly spaced in
    strain, as in a movie at constant shear rate or a simulation's output).
    The interval is defined for a turn whose previous turn (by ``turn``, in
    the same ``source`` and ``filament``) is complete as well and ends at
    most ``max_gap_frames + 1`` frames before it starts (no long gap, where an
    event could hide); NaN otherwise, and for the first turn of each run.

    Parameters
    ----------
    turns : DataFrame
        A turns table; ``source`` and ``filament`` are optional.
    max_gap_frames : int
        Longest gap between consecutive turns that still counts as adjacent
        (:attr:`actintrack.turns.TurnParams.max_gap_frames`).

    Returns
    -------
    Series
        Indexed like ``turns``.
    """
    needed = ("turn", "frame_start", "frame_end", "strain_start", "strain_end", "event_frame_start",
              "event_frame_end")
    out = pd.Series(np.nan, index=turns.index, dtype=float, name="event_interval_strain")
    if any(c not in turns.columns for c in needed) or turns.empty:
        return out
    df = turns
    f0, f1 = _numeric(df, "frame_start"), _numeric(df, "frame_end")
    s0, s1 = _numeric(df, "strain_start"), _numeric(df, "strain_end")
    e0, e1 = _numeric(df, "event_frame_start"), _numeric(df, "event_frame_end")
    with np.errstate(invalid="ignore", divide="ignore"):
        per_frame = np.where(f1 > f0, (s1 - s0) / (f1 - f0), np.nan)
    middle = s0 + (0.5 * (e0 + e1) - f0) * per_frame
    complete = (df["complete"].astype(bool).to_numpy() if "complete" in df.columns
                else np.ones(len(df), dtype=bool))
    keys = [c for c in ("source", "filament") if c in df.columns]
    frame = pd.DataFrame({"turn": _numeric(df, "turn"), "middle": middle, "f0": f0, "f1": f1,
                          "complete": complete}, index=df.index)
    for c in keys:
        frame[c] = df[c].to_numpy()
    groups = frame.groupby(keys, sort=False) if keys else [(None, frame)]
    for _, g in groups:
        g = g.sort_values("turn", kind="stable")
        prev = g.shift(1)
        adjacent = (prev["complete"].fillna(False).astype(bool) & g["complete"]
                    & (g["f0"] - prev["f1"] <= max_gap_frames + 1))
        value = np.where(adjacent, g["middle"] - prev["middle"], np.nan)
        out.loc[g.index] = value
    return out


def usable_turns(turns: pd.DataFrame, label: str = "turns", max_gap_frames: int = 3) -> pd.DataFrame:
    """The turns that count: complete, regime decided; with ``event_interval_strain`` added.

    Raises
    ------
    ActintrackError
        If ``turns`` is not a turns table (no ``regime`` column, unknown regimes).
    """
    turns = _check_table(turns, label)
    df = turns.copy()
    df["event_interval_strain"] = event_intervals(df, max_gap_frames)
    keep = df["regime"].astype(str).isin(DECIDED_REGIMES)
    if "complete" in df.columns:
        keep &= df["complete"].astype(bool)
    return df[keep.to_numpy()].reset_index(drop=True)


# ---------------------------------------------------------------- statistics
def _quantiles(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Mid-rank ensemble quantile of each x among the finite y (module docstring)."""
    y = np.sort(y[np.isfinite(y)])
    less = np.searchsorted(y, x, side="left")
    equal = np.searchsorted(y, x, side="right") - less
    return (less + 0.5 * equal + 0.5) / (y.size + 1)


def _measure_statistics(values: np.ndarray, valid: np.ndarray, shifted: np.ndarray, picks: np.ndarray,
                        min_values: int) -> np.ndarray:
    """Stouffer statistic of every permutation (row of ``picks``) for one measure.

    ``values`` are the pooled turns' values, ``shifted`` the same after the
    tolerance transform (what a turn reads as when it plays the experiment).
    Counts over the ensemble side are counts over the pool minus counts over
    the picked turns, so every permutation costs ``k^2`` comparisons only.
    """
    finite_sorted = np.sort(values[valid])
    less_pool = np.searchsorted(finite_sorted, shifted, side="left").astype(float)
    equal_pool = np.searchsorted(finite_sorted, shifted, side="right") - less_pool
    pv = values[picks]                        # (M, k) picked values
    pvalid = valid[picks]
    ps = shifted[picks]                       # (M, k) their shifted readings
    # comparisons of each picked reading (axis 1) with each picked value (axis 2)
    other = np.where(pvalid, pv, np.nan)[:, None, :]
    less_picked = np.sum(other < ps[:, :, None], axis=2)
    equal_picked = np.sum(other == ps[:, :, None], axis=2)
    n_ensemble = valid.sum() - pvalid.sum(axis=1)
    q = (less_pool[picks] - less_picked + 0.5 * (equal_pool[picks] - equal_picked) + 0.5) / (n_ensemble[:, None] + 1)
    z = np.where(pvalid, ndtri(np.clip(q, 1e-12, 1 - 1e-12)), 0.0)
    k = pvalid.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        stat = np.abs(z.sum(axis=1)) / np.sqrt(k)
    return np.where((k >= 1) & (n_ensemble >= min_values), stat, np.nan)


def _regime_statistics(codes: np.ndarray, picks: np.ndarray) -> np.ndarray:
    """G statistic of the picked turns' regime counts against the others' smoothed shares."""
    onehot = np.eye(len(DECIDED_REGIMES))[codes]              # (N, R)
    total = onehot.sum(axis=0)
    counts = onehot[picks].sum(axis=1)                         # (M, R)
    rest = total[None, :] - counts
    shares = (rest + 0.5) / (rest.sum(axis=1, keepdims=True) + 0.5 * len(DECIDED_REGIMES))
    expected = counts.sum(axis=1, keepdims=True) * shares
    with np.errstate(invalid="ignore", divide="ignore"):
        terms = np.where(counts > 0, counts * np.log(counts / expected), 0.0)
    return 2.0 * terms.sum(axis=1)


def _upper_p_values(stats: np.ndarray) -> np.ndarray:
    """p-value of every row of one column: the fraction of rows with a statistic at least as large."""
    s = np.where(np.isfinite(stats), stats, -np.inf)
    ordered = np.sort(s)
    at_least = s.size - np.searchsorted(ordered, s, side="left")
    return at_least / s.size


def _regime_counts(df: pd.DataFrame) -> dict:
    counts = df["regime"].astype(str).value_counts()
    return {r: int(counts.get(r, 0)) for r in DECIDED_REGIMES if counts.get(r, 0)}


def _shares_text(counts: dict, total: int, as_share: bool) -> str:
    if not counts:
        return "none"
    items = sorted(counts.items(), key=lambda kv: -kv[1])
    if as_share:
        return ", ".join(f"{r} {100 * n / total:.0f} %" for r, n in items)
    return ", ".join(f"{r} x{n}" for r, n in items)


def turns_verdict(experiment_turns: pd.DataFrame, ensemble_turns: pd.DataFrame,
                  params: TurnsVerdictParams | None = None, *, max_gap_frames: int = 3) -> TurnsVerdict:
    """Score an experiment's turns against the distribution of an ensemble's turns.

    Parameters
    ----------
    experiment_turns : DataFrame
        Turns table of the experiment (``classify_turns``, or
        ``<stem>_turns.csv``): ``regime`` is required; ``complete``, the
        measures of :data:`TURN_OBSERVABLES` and the frame and strain
        columns (for the strain between turns) are used where present.
    ensemble_turns : DataFrame
        Turns of the matched simulations, all runs in one table told apart
        by ``source`` (as :func:`pipelines.compare.compare_tables` gives them).
    params : TurnsVerdictParams, optional
    max_gap_frames : int
        Longest gap between consecutive turns of a run for the strain between
        them to count (:func:`event_intervals`).

    Returns
    -------
    TurnsVerdict

    Raises
    ------
    ActintrackError
        If a table is not a turns table.
    """
    params = params or TurnsVerdictParams()
    exp = usable_turns(experiment_turns, "experiment turns", max_gap_frames)
    ens = usable_turns(ensemble_turns, "ensemble turns", max_gap_frames)
    n_members = int(ensemble_turns["source"].nunique()) if "source" in ensemble_turns.columns else 1
    exp_counts, ens_counts = _regime_counts(exp), _regime_counts(ens)
    k, n = len(exp), len(ens)
    base = dict(n_experiment_turns=k, n_ensemble_turns=n, n_members=n_members, experiment_regimes=exp_counts,
                ensemble_regimes=ens_counts, params=params)
    regimes_text = (f"regimes: experiment {_shares_text(exp_counts, k, False)}; "
                    f"ensemble {_shares_text(ens_counts, n, True)} of {n} turns from {n_members} runs")
    if k < params.min_experiment_turns or n < params.min_ensemble_turns:
        why = (f"CANNOT TELL: {k} usable turns in the experiment (needs {params.min_experiment_turns}) and "
               f"{n} in the ensemble (needs {params.min_ensemble_turns}; complete turns with a decided regime); "
               f"{regimes_text}")
        return TurnsVerdict(verdict="cannot tell", reason=why, p_value=float("nan"), observables={},
                            turn_quantiles=pd.DataFrame({"turn": exp.get("turn", pd.Series(dtype=float)),
                                                         "regime": exp["regime"]}), **base)

    pool = pd.concat([exp, ens], ignore_index=True)
    rng = np.random.default_rng(params.seed)
    observed = np.arange(k)[None, :]
    shuffled = np.argsort(rng.random((params.n_permutations, k + n)), axis=1)[:, :k]
    picks = np.vstack([observed, shuffled])                   # row 0: the actual split

    names = ["regime"]
    columns = [_regime_statistics(pool["regime"].astype(str).map(DECIDED_REGIMES.index).to_numpy(), picks)]
    details = {}
    quantiles = pd.DataFrame({"turn": exp["turn"] if "turn" in exp else np.arange(k), "regime": exp["regime"]})
    for name in TURN_OBSERVABLES:
        values = _numeric(pool, name)
        valid = np.isfinite(values)
        ensemble_values = values[k:][valid[k:]]
        # the pooled median, a function of the pool alone: every split is then treated alike
        median = float(np.median(values[valid])) if ensemble_values.size else float("nan")
        tol = params.tolerance(name, median)
        shifted = values - np.clip(values - median, -tol, tol) if math.isfinite(median) else values
        stats = _measure_statistics(values, valid, shifted, picks, params.min_values)
        names.append(name)
        columns.append(stats)
        x = values[:k]
        q = np.where(np.isfinite(x), _quantiles(x, ensemble_values), np.nan) if ensemble_values.size else \
            np.full(k, np.nan)
        scored_here = bool(np.isfinite(stats[0]))
        quantiles[f"{name}_quantile"] = q if scored_here else np.nan
        details[name] = dict(values=x[np.isfinite(x)], ensemble=ensemble_values, quantiles=q[np.isfinite(x)],
                             tolerance=tol)

    stats = np.column_stack(columns)                          # (M, statistics)
    scored = np.isfinite(stats[0])
    p_each = np.column_stack([_upper_p_values(stats[:, j]) for j in range(stats.shape[1])])
    # Fisher's combination of the statistics' p-values, itself calibrated by the same permutations
    # (so the correlation of the statistics costs no level): large when several are small.
    fisher = -np.sum(np.where(scored[None, :], np.log(p_each), 0.0), axis=1)
    p_combined = float(np.mean(fisher >= fisher[0]))

    observables = {}
    for j, name in enumerate(names):
        p = float(p_each[0, j]) if scored[j] else float("nan")
        if name == "regime":
            observables[name] = ObservableVerdict(name, k, n, *(float("nan"),) * 6, float(stats[0, j]), p, True)
            continue
        d = details[name]
        ens_v = d["ensemble"]
        qs = np.quantile(ens_v, [0.05, 0.5, 0.95]) if ens_v.size else [float("nan")] * 3
        observables[name] = ObservableVerdict(
            observable=name, n_experiment=int(d["values"].size), n_ensemble=int(ens_v.size),
            experiment_median=float(np.median(d["values"])) if d["values"].size else float("nan"),
            ensemble_q05=float(qs[0]), ensemble_median=float(qs[1]), ensemble_q95=float(qs[2]),
            median_quantile=float(np.median(d["quantiles"])) if d["quantiles"].size and scored[j] else float("nan"),
            tolerance=float(d["tolerance"]), statistic=float(stats[0, j]) if scored[j] else float("nan"),
            p_value=p, scored=bool(scored[j]))

    n_scored = int(scored.sum())
    test = (f"Fisher combination of {n_scored} statistics, calibrated by {params.n_permutations} "
            "permutations")
    if p_combined < params.alpha:
        verdict = "disagree"
        ranked = sorted((ov for ov in observables.values() if ov.scored), key=lambda ov: ov.p_value)
        # the statistics below alpha alone, or (when only their combination is) the two smallest
        worst = [ov for ov in ranked if ov.p_value < params.alpha] or ranked[:2]
        parts = []
        for ov in worst:
            where = ("" if ov.observable == "regime"
                     else f" at ensemble quantile {ov.median_quantile:.2f}")
            parts.append(f"{TURN_OBSERVABLE_LABELS[ov.observable]}{where} (p = {ov.p_value:.3g})")
        why = (f"DISAGREE: {', '.join(parts)}; combined p = {p_combined:.3g} < "
               f"{params.alpha:g} ({test}); {regimes_text}")
    else:
        verdict = "agree"
        why = (f"AGREE: the experiment's {k} turns lie within the ensemble's (combined p = {p_combined:.3g} >= "
               f"{params.alpha:g}, {test}); {regimes_text}")
    return TurnsVerdict(verdict=verdict, reason=why, p_value=p_combined, observables=observables,
                        turn_quantiles=quantiles, **base)


def combine_verdicts(curves: str, turns: str) -> str:
    """The overall verdict of a comparison from the curves' and the turns' verdicts.

    ``disagree`` when either disagrees (each test alone would reject the
    model, so the false-alarm rate is at most the sum of the two); ``agree``
    when both agree, or when one agrees and the other cannot decide;
    ``inconclusive`` when neither decides.

    >>> combine_verdicts("agree", "cannot tell"), combine_verdicts("agree", "disagree")
    ('agree', 'disagree')
    """
    undecided = {"inconclusive", "cannot tell"}
    for v, what in ((curves, "curves"), (turns, "turns")):
        if v not in {"agree", "disagree"} | undecided:
            raise ActintrackError(f"{what} verdict {v!r}: expected agree, disagree, inconclusive or cannot tell")
    if "disagree" in (curves, turns):
        return "disagree"
    if "agree" in (curves, turns):
        return "agree"
    return "inconclusive"


# ---------------------------------------------------------------- for compare_movie
def ensemble_turns(simulations, strain_span: float, turn_params=None) -> pd.DataFrame:
    """Turns of each run over the experiment's strain window, in one table with a ``source`` column.

    Parameters
    ----------
    simulations : list of dict
        Runs as :func:`pipelines.compare.compare_movie` keeps them: ``label``,
        ``frames`` (at the optical resolution) and ``centerlines``.
    strain_span : float
        The experiment's strain span; each run is cut to its first
        ``strain_span`` strain units before its turns are classified, so that
        a run is observed as long as the experiment was (the runs are longer,
        for the alignment of the curves, and a longer window would see longer
        intervals between turns more often than the experiment can).
    turn_params : TurnParams, optional
        Thresholds of :func:`actintrack.turns.classify_turns` (those of the experiment's turns).
    """
    from actintrack.turns import classify_turns

    pieces = []
    for run in simulations:
        frames = run["frames"]
        strain = pd.to_numeric(frames["strain"], errors="coerce")
        cut = frames[(strain - strain.min() <= strain_span + 1e-9).to_numpy()]
        lines = run.get("centerlines")
        if lines is not None:
            lines = lines[lines["frame"].isin(cut["frame"])]
        try:
            turns = classify_turns(cut, lines, turn_params)
        except ActintrackError:
            continue  # a run too short to classify adds no turn
        if not turns.empty:
            turns.insert(0, "source", run["label"])
            pieces.append(turns)
    if not pieces:
        return pd.DataFrame({"source": pd.Series(dtype=object), "regime": pd.Series(dtype=object)})
    return pd.concat(pieces, ignore_index=True)


def movie_turns_verdict(experiment_turns: pd.DataFrame, experiment_frames: pd.DataFrame, simulations,
                        turn_params=None, params: TurnsVerdictParams | None = None,
                        filament: int = 0) -> TurnsVerdict:
    """The turns verdict of :func:`pipelines.compare.compare_movie`: the movie's turns against its runs'.

    The runs' turns are classified over the movie's strain span (of filament
    ``filament``'s frames) by :func:`ensemble_turns`.
    """
    frames = experiment_frames
    if "filament" in frames.columns:
        frames = frames[pd.to_numeric(frames["filament"], errors="coerce") == filament]
    strain = pd.to_numeric(frames["strain"], errors="coerce").to_numpy(dtype=float)
    strain = strain[np.isfinite(strain)]
    if strain.size < 2:
        raise ActintrackError("experiment: no strain axis for the turns verdict (give the shear rate)")
    ensemble = ensemble_turns(simulations, float(strain.max() - strain.min()), turn_params)
    gap = turn_params.max_gap_frames if turn_params is not None else 3
    experiment = experiment_turns if isinstance(experiment_turns, pd.DataFrame) and "regime" in experiment_turns \
        else pd.DataFrame({"regime": pd.Series(dtype=object)})
    return turns_verdict(experiment, ensemble, params, max_gap_frames=gap)


def write_turns_verdict(result: TurnsVerdict, out_dir, stem: str) -> dict:
    """Write ``<stem>_compare_turns_verdict.csv`` (one row per statistic) and ``.json`` (the summary)."""
    import json
    from pathlib import Path

    out_dir = Path(out_dir)
    summary = result.summary()
    summary["turn_quantiles"] = tables.to_jsonable(result.turn_quantiles.to_dict(orient="records"))
    text = json.dumps(tables.to_jsonable(summary), indent=2, allow_nan=False)
    json_path = tables.atomic_write(out_dir / f"{stem}_compare_turns_verdict.json",
                                    lambda tmp: Path(tmp).write_text(text + "\n", encoding="utf-8"))
    return {"turns_verdict": tables.write_table(result.observables_table(),
                                                out_dir / f"{stem}_compare_turns_verdict.csv"),
            "turns_verdict_json": json_path}
