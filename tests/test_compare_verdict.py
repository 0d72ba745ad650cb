"""Tests of pipelines.compare_verdict: the experiment's turns against the ensemble's.

Synthetic turns tables of known distributions: an experiment drawn from the
ensemble's own distribution must agree at the stated false-alarm rate, a
shifted one must disagree, a known regime split must get its exact
combinatorial p-value, and too few turns or bad tables must say so.
"""

from __future__ import annotations

import math
from math import comb

import numpy as np
import pandas as pd
import pytest

from actintrack.errors import ActintrackError
from pipelines.compare_verdict import (TurnsVerdictParams, combine_verdicts, event_intervals, turns_verdict,
                                       usable_turns)


def _turns(rng, n, *, regimes=("C", "tumble"), shares=(0.7, 0.3), energy=(20.0, 2.0), omega=(0.2, 0.7),
           source=None, complete=True):
    """A turns table of n turns drawn from known distributions (max E normal, min omega uniform)."""
    df = pd.DataFrame({
        "turn": np.arange(n),
        "regime": rng.choice(list(regimes), size=n, p=list(shares)),
        "complete": complete,
        "max_energy": rng.normal(energy[0], energy[1], n),
        "min_omega": rng.uniform(omega[0], omega[1], n),
        "delta_chi_rad": rng.normal(3.0, 0.1, n),
        "fold_radius_um": np.nan,
        "v_snake_um_s": np.nan,
    })
    if source is not None:
        df.insert(0, "source", source)
    return df


def test_an_experiment_from_the_ensembles_distribution_agrees_at_the_stated_false_alarm_rate():
    rng = np.random.default_rng(11)
    params = TurnsVerdictParams(n_permutations=199)
    trials = 200
    disagree = 0
    for _ in range(trials):
        ensemble = _turns(rng, 40, source="sim")
        experiment = _turns(rng, 5)
        disagree += turns_verdict(experiment, ensemble, params).verdict == "disagree"
    # The permutation test is exact for exchangeable turns: P(disagree) = alpha = 0.05 up to the
    # granularity of 200 permutation ranks. 200 trials: mean 10, sd 3.1; the bounds are 3 sd either
    # side (a verdict that never disagrees, or one that is miscalibrated by 2x, falls outside).
    assert 1 <= disagree <= 19, disagree


def test_an_experiment_shifted_beyond_its_tolerance_disagrees_and_says_which_measure():
    rng = np.random.default_rng(3)
    ensemble = _turns(rng, 40, source="sim")
    # max E 20 +- 2, tolerance 0.5 + 20 % of ~20 = 4.5: a shift of 12 leaves 7.5, almost 4 sd.
    experiment = _turns(rng, 5, energy=(32.0, 2.0))
    result = turns_verdict(experiment, ensemble)
    assert result.verdict == "disagree", result.reason
    assert result.p_value < 0.05
    energy = result.observables["max_energy"]
    assert energy.p_value < 0.05 and energy.median_quantile > 0.95
    assert result.observables["min_omega"].p_value > 0.05  # the unshifted measures stay unremarkable
    assert "max E" in result.reason and result.reason.startswith("DISAGREE")
    assert "\n" not in result.reason


def test_a_shift_within_the_measurement_tolerance_agrees_and_without_tolerance_disagrees():
    rng = np.random.default_rng(5)
    ensemble = _turns(rng, 40, energy=(20.0, 0.5), source="sim")
    experiment = _turns(rng, 5, energy=(23.0, 0.5))  # +3 against a tolerance of 4.5
    assert turns_verdict(experiment, ensemble).verdict == "agree"
    strict = TurnsVerdictParams(tolerance_abs={"max_energy": 0.0}, tolerance_rel={"max_energy": 0.0})
    result = turns_verdict(experiment, ensemble, strict)
    assert result.verdict == "disagree", result.reason
    assert result.observables["max_energy"].tolerance == 0.0


def test_regime_shares_get_the_exact_combinatorial_p_value():
    rng = np.random.default_rng(8)
    ensemble = _turns(rng, 20, regimes=("C",), shares=(1.0,), source="sim")
    experiment = _turns(rng, 2, regimes=("U",), shares=(1.0,))
    params = TurnsVerdictParams(n_permutations=20000, seed=1)
    result = turns_verdict(experiment, ensemble, params)
    # Pooled: 2 U and 20 C. Only a split that puts both U on the experiment's side reaches the observed
    # G, with probability 1 / C(22, 2) = 1/231 = 0.00433; the permutation estimate (observed split
    # included) has a binomial sd of sqrt(p / 20000) = 0.00047: 4 sd either side.
    exact = 1.0 / comb(22, 2)
    assert result.observables["regime"].p_value == pytest.approx(exact, abs=4 * math.sqrt(exact / 20000))
    assert result.verdict == "disagree"
    assert result.experiment_regimes == {"U": 2} and result.ensemble_regimes == {"C": 20}


def test_quantiles_place_the_experiments_values_in_the_ensemble():
    ensemble = pd.DataFrame({"turn": range(19), "regime": "C", "complete": True,
                             "max_energy": np.arange(19, dtype=float)})
    experiment = pd.DataFrame({"turn": [0, 1], "regime": "C", "complete": True, "max_energy": [100.0, 9.0]})
    params = TurnsVerdictParams(tolerance_abs={"max_energy": 0.0}, tolerance_rel={"max_energy": 0.0})
    result = turns_verdict(experiment, ensemble, params)
    q = result.turn_quantiles["max_energy_quantile"].to_numpy()
    # mid-rank with a half count among 19 values: above all (19 + 0.5) / 20; equal to the 10th
    # value (9 below, 1 equal) (9 + 0.5 + 0.5) / 20 = 0.5
    assert q == pytest.approx([19.5 / 20, 0.5])
    row = result.observables_table().set_index("observable").loc["max_energy"]
    assert row["ensemble_median"] == 9.0 and row["experiment_median"] == 54.5 and row["n_ensemble"] == 19


def test_too_few_usable_turns_cannot_tell():
    rng = np.random.default_rng(2)
    ensemble = _turns(rng, 30, source="sim")
    one = turns_verdict(_turns(rng, 1), ensemble)
    assert one.verdict == "cannot tell" and math.isnan(one.p_value)
    assert "1 usable turns in the experiment (needs 2)" in one.reason
    # partial and unclassified turns do not count
    experiment = _turns(rng, 4)
    experiment.loc[[0, 1], "complete"] = False
    experiment.loc[2, "regime"] = "unclassified"
    assert turns_verdict(experiment, ensemble).verdict == "cannot tell"
    small = turns_verdict(_turns(rng, 5), _turns(rng, 9, source="sim"))
    assert small.verdict == "cannot tell" and "9 in the ensemble (needs 10" in small.reason


def test_measures_with_too_few_ensemble_values_are_not_scored():
    rng = np.random.default_rng(4)
    ensemble = _turns(rng, 30, source="sim")
    ensemble.loc[:3, "fold_radius_um"] = 1.0  # 4 values, fewer than min_values = 5
    experiment = _turns(rng, 3)
    experiment["fold_radius_um"] = 1.0
    result = turns_verdict(experiment, ensemble)
    assert not result.observables["fold_radius_um"].scored
    assert math.isnan(result.observables["fold_radius_um"].p_value)
    assert result.observables["max_energy"].scored


def test_event_intervals_are_the_strain_between_consecutive_event_middles():
    # 0.1 strain per frame; events centred on frames 10, 40, 75 and 130 (after a 10-frame gap)
    df = pd.DataFrame({
        "source": ["a"] * 4 + ["b"] * 2,
        "turn": [0, 1, 2, 3, 0, 1],
        "frame_start": [0, 25, 58, 110, 0, 25],
        "frame_end": [24, 57, 100, 150, 24, 57],
        "event_frame_start": [8, 38, 70, 125, 8, 38],
        "event_frame_end": [12, 42, 80, 135, 12, 42],
        "complete": [True, True, True, True, False, True],
        "regime": "C",
    })
    df["strain_start"] = 0.1 * df["frame_start"]
    df["strain_end"] = 0.1 * df["frame_end"]
    got = event_intervals(df, max_gap_frames=3).to_numpy()
    # run a: middles at strain 1.0, 4.0, 7.5 and 13.0, so 3.0 and 3.5; turn 3 follows a 10-frame gap (more than 3 + 1): NaN.
    # run b: its first turn is partial, so the second has no interval.
    np.testing.assert_allclose(got, [np.nan, 3.0, 3.5, np.nan, np.nan, np.nan])
    assert usable_turns(df)["event_interval_strain"].notna().sum() == 2


@pytest.mark.parametrize("experiment, ensemble, message", [
    ("turns.csv", pd.DataFrame({"regime": ["C"]}), "expected a turns table"),
    (pd.DataFrame({"max_energy": [1.0]}), pd.DataFrame({"regime": ["C"]}), "missing column regime"),
    (pd.DataFrame({"regime": ["C"]}), pd.DataFrame({"regime": ["zigzag"]}), "unknown regime(s) zigzag"),
])
def test_bad_tables_are_one_line_errors(experiment, ensemble, message):
    with pytest.raises(ActintrackError) as info:
        turns_verdict(experiment, ensemble)
    assert message in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("kwargs, message", [
    ({"alpha": 1.5}, "alpha"),
    ({"n_permutations": 10}, "n_permutations"),
    ({"min_experiment_turns": 0}, "min_experiment_turns"),
    ({"tolerance_abs": {"length": 1.0}}, "unknown measure(s) length"),
    ({"tolerance_rel": {"max_energy": -0.1}}, "non-negative"),
])
def test_bad_parameters_are_one_line_errors(kwargs, message):
    with pytest.raises(ActintrackError, match=None) as info:
        TurnsVerdictParams(**kwargs)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_combined_verdict_disagrees_when_either_does_and_agrees_when_one_agrees_and_none_disagrees():
    assert combine_verdicts("agree", "agree") == "agree"
    assert combine_verdicts("agree", "disagree") == "disagree"
    assert combine_verdicts("disagree", "agree") == "disagree"
    assert combine_verdicts("disagree", "cannot tell") == "disagree"
    assert combine_verdicts("inconclusive", "agree") == "agree"
    assert combine_verdicts("inconclusive", "cannot tell") == "inconclusive"
    with pytest.raises(ActintrackError):
        combine_verdicts("maybe", "agree")


def _flipping_rod_run(label: str, events, strain_end: float, length_um: float = 8.0):
    """A straight rod whose axis makes a clockwise half turn (tanh-shaped, 1 strain wide) at each event."""
    from actintrack.synthetic import straight_rod
    from actintrack.tables import centerline_rows, centerlines_table, frame_row, frames_table

    strain = np.arange(0.0, strain_end + 1e-9, 0.1)
    angle = -0.5 * np.pi * sum(1 + np.tanh(2.0 * (strain - s)) for s in events)
    lines = [straight_rod(length_um, a, n_points=41) for a in angle]
    frames = frames_table(frame_row(k, 0, r, time_s=float(s), strain=float(s)) for k, (r, s) in
                          enumerate(zip(lines, strain)))
    centerlines = centerlines_table(centerline_rows(k, 0, r) for k, r in enumerate(lines))
    return {"label": label, "frames": frames, "centerlines": centerlines}


def test_ensemble_turns_are_classified_over_the_experiments_strain_window_only():
    from pipelines.compare_verdict import ensemble_turns, movie_turns_verdict

    runs = [_flipping_rod_run(f"sim{k}", [5 + k, 15 + k, 25 + k, 35 + k, 45 + k], 50.0) for k in range(3)]
    full = ensemble_turns(runs, 50.0)
    window = ensemble_turns(runs, 30.0)
    assert set(full["source"]) == {"sim0", "sim1", "sim2"}
    # five flips per run in 50 strain, three in the first 30 (events at 5-7, 15-17, 25-27)
    assert (full.groupby("source")["turn"].count() == 5).all()
    assert (window.groupby("source")["turn"].count() == 3).all()
    assert window["strain_end"].max() <= 30.0 + 1e-9
    assert set(window["regime"]) == {"tumble"}  # straight rods
    # the same thing through movie_turns_verdict: an experiment of 30 strain sees 3 x 3 ensemble turns
    experiment = _flipping_rod_run("exp", [5, 15, 25], 30.0)
    from actintrack.turns import classify_turns

    exp_turns = classify_turns(experiment["frames"], experiment["centerlines"])
    result = movie_turns_verdict(exp_turns, experiment["frames"], runs,
                                 params=TurnsVerdictParams(min_ensemble_turns=5))
    assert result.n_ensemble_turns == 9 and result.n_members == 3 and result.n_experiment_turns == 3
    assert result.ensemble_regimes == {"tumble": 9}


def test_the_turns_verdict_is_written_as_a_table_and_a_json_summary(tmp_path):
    import json

    from pipelines.compare_verdict import write_turns_verdict

    rng = np.random.default_rng(6)
    result = turns_verdict(_turns(rng, 4), _turns(rng, 30, source="sim"))
    paths = write_turns_verdict(result, tmp_path, "movie")
    table = pd.read_csv(paths["turns_verdict"])
    assert list(table["observable"])[:3] == ["regime", "max_energy", "min_omega"]
    summary = json.loads(paths["turns_verdict_json"].read_text())
    assert summary["verdict"] == result.verdict and summary["p_value"] == pytest.approx(result.p_value)
    assert len(summary["turn_quantiles"]) == 4
