"""Trajectory tables (same schema as the image pipeline), files, meta.json, blow-up, command line."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from actintrack.cli import main
from actintrack.shape import shape_observables
from actintrack.tables import CENTERLINES_COLUMNS, FRAMES_COLUMNS, TURNS_COLUMNS, read_meta, read_table, to_jsonable
from actintrack.turns import turn_params_dict
from simulation import SimulationBlowUpError, SimulationParams, Trajectory, simulate


@pytest.fixture(scope="module")
def noisy_run():
    p = SimulationParams(mubar=3000.0, lp_over_l=2.0, c=15.0, n_points=16, duration=2.0, output_interval=0.25,
                         seed=5, mobility="local", length_um=12.0)
    return simulate(p)


def test_frames_table_has_the_pipeline_schema(noisy_run):
    frames = noisy_run.frames_table()
    assert list(frames.columns) == FRAMES_COLUMNS
    assert len(frames) == noisy_run.n_frames == 9
    assert (frames["status"] == "ok").all() and (frames["filament"] == 0).all()
    np.testing.assert_allclose(frames["strain"], np.arange(9) * 0.25, atol=1e-12)
    assert frames["time_s"].isna().all()  # no shear rate given
    np.testing.assert_allclose(frames["length_um"], 12.0, rtol=1e-12)  # inextensible, scaled to 12 um
    # observables are those of actintrack.shape on the centreline in um
    k = 5
    expected = shape_observables(noisy_run.centerlines[k] * 12.0, lp=2.0 * 12.0)
    for name, value in expected.items():
        assert frames[name].iloc[k] == pytest.approx(value, rel=1e-12, abs=1e-12)
    with_rate = noisy_run.frames_table(shear_rate=2.0)
    np.testing.assert_allclose(with_rate["time_s"], with_rate["strain"] / 2.0)


def test_centerlines_table_schema_and_units(noisy_run):
    table = noisy_run.centerlines_table(length_um=20.0)
    assert list(table.columns) == CENTERLINES_COLUMNS
    assert len(table) == noisy_run.n_frames * 16
    last = table[table["frame"] == 8]
    np.testing.assert_allclose(last[["x_um", "y_um"]].to_numpy(), noisy_run.centerlines[8] * 20.0)
    assert last["s_um"].iloc[-1] == pytest.approx(20.0, rel=1e-12)


@pytest.mark.parametrize("parquet", [False, True])
def test_write_tables_and_meta(tmp_path, noisy_run, parquet):
    paths = noisy_run.write(tmp_path / "out", "run1", parquet=parquet)
    suffix = ".parquet" if parquet else ".csv"
    assert paths["frames"].name == f"run1_frames{suffix}" and paths["centerlines"].name == f"run1_centerlines{suffix}"
    frames = read_table(paths["frames"])
    pd.testing.assert_frame_equal(frames, noisy_run.frames_table(), check_dtype=False, atol=1e-9)
    assert len(read_table(paths["centerlines"])) == noisy_run.n_frames * 16
    meta = read_meta(paths["meta"])
    assert meta["actintrack_version"] and meta["seed"] == 5
    assert meta["params"]["mubar"] == 3000.0 and meta["params"]["derived"]["c_used"] == 15.0
    assert meta["run"]["scheme"] == "modified-backward-euler+rfd" and meta["run"]["steps"] > 0
    # a run with flow also writes its turns table, in the turns schema
    turns = read_table(paths["turns"])
    assert paths["turns"].name == f"run1_turns{suffix}"
    assert list(turns.columns[:len(TURNS_COLUMNS)]) == TURNS_COLUMNS
    assert meta["turns"] == to_jsonable(turn_params_dict())


def test_run_without_flow_writes_no_turns(tmp_path):
    p = SimulationParams(mubar=0.0, lp_over_l=1.0, c=15.0, n_points=12, duration=1e-4, mobility="local", seed=2)
    paths = simulate(p).write(tmp_path, "still")
    assert "turns" not in paths and not (tmp_path / "still_turns.csv").exists()
    assert "no flow" in read_meta(paths["meta"])["turns"]


def test_same_seed_same_run_other_seed_other_run():
    kwargs = dict(mubar=1000.0, lp_over_l=1.0, c=15.0, n_points=12, duration=1.0, mobility="local")
    a = simulate(SimulationParams(seed=1, **kwargs)).centerlines
    b = simulate(SimulationParams(seed=1, **kwargs)).centerlines
    c = simulate(SimulationParams(seed=2, **kwargs)).centerlines
    assert np.array_equal(a, b)
    assert not np.allclose(a[-1], c[-1])


def test_initial_shape_options():
    p = SimulationParams(mubar=1.0, c=15.0, n_points=20, duration=1e-6, initial_angle_deg=30.0, mobility="local")
    r = simulate(p).centerlines[0]
    assert np.degrees(math.atan2(*(r[-1] - r[0])[::-1])) == pytest.approx(30.0, abs=1e-9)
    np.testing.assert_allclose(r.mean(axis=0), 0.0, atol=1e-12)  # centred (uniform segments)
    arc = [(math.sin(t), 1 - math.cos(t)) for t in np.linspace(0, 1.0, 50)]
    q = SimulationParams(mubar=1.0, c=15.0, n_points=20, duration=1e-6, initial_centerline=arc, mobility="local")
    r = simulate(q).centerlines[0]
    s = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(r, axis=0).T))])
    assert s[-1] == pytest.approx(1.0, rel=1e-12)  # scaled to unit length
    turning = math.atan2(*(r[-1] - r[-2])[::-1]) - math.atan2(*(r[1] - r[0])[::-1])
    assert turning == pytest.approx(1.0 * (1 - 1 / 19), rel=0.02)  # total turning of the arc, chord-sampled


def test_blow_up_stops_with_a_clear_error_and_writes_nothing(tmp_path):
    # the implicit bending keeps the scheme stable to steps of ~2/mubar; at 5/mubar the
    # explicit flow turns segments by more than a step can resolve: a runaway
    p = SimulationParams(mubar=1e5, c=15.0, n_points=24, initial_angle_deg=-10, perturbation=0.05,
                         duration=20.0, output_interval=5.0, dt=5.0 / 1e5, mobility="local")
    with pytest.raises(SimulationBlowUpError) as info:
        simulate(p).write(tmp_path, "blown")
    message = str(info.value)
    assert "dt" in message and "\n" not in message
    assert not list(tmp_path.iterdir())


def test_non_positive_mobility_is_reported():
    # with c = 3 the discrete non-local mobility is indefinite at the grid scale (N = 64)
    p = SimulationParams(mubar=100.0, c=3.0, n_points=64, duration=1.0)
    with pytest.raises(SimulationBlowUpError, match="positive definite"):
        simulate(p)


def test_cli_writes_the_three_files(tmp_path, capsys):
    out = tmp_path / "sim"
    rc = main(["simulate", "--mu-bar-over-c", "500", "--c", "15", "--lp-over-l", "3", "--n", "12",
               "--strain", "2", "--output-every", "0.5", "--seed", "3", "--mobility", "local",
               "--length-um", "15", "--out", str(out), "--quiet", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mubar"] == pytest.approx(7500.0) and summary["n_frames"] == 5
    frames = read_table(out / "simulation_frames.csv")
    assert list(frames.columns) == FRAMES_COLUMNS
    assert frames["length_um"].iloc[-1] == pytest.approx(15.0)
    meta = read_meta(out / "simulation_meta.json")
    assert meta["params"]["seed"] == 3 and meta["params"]["lp_over_l"] == 3.0
    assert (out / "simulation_centerlines.csv").exists()


def test_cli_without_flow_uses_relaxation_times_and_accepts_inf(tmp_path, capsys):
    out = tmp_path / "relax"
    rc = main(["simulate", "--lp-over-l", "inf", "--c", "15", "--n", "10", "--relaxation-times", "1e-4",
               "--output-every", "5e-5", "--perturbation", "0.01", "--out", str(out), "--quiet", "--parquet"])
    assert rc == 0
    frames = read_table(out / "simulation_frames.parquet")
    assert len(frames) == 3 and frames["strain"].isna().all()  # no flow: no strain
    assert frames["energy"].iloc[-1] < frames["energy"].iloc[0]  # it relaxes


@pytest.mark.parametrize("argv, words", [
    (["--n", "-3"], "--n"),
    (["--dt", "0"], "--dt"),
    (["--dt=-1e-6"], "--dt"),
    (["--mu-bar", "-5"], "--mu-bar"),
    (["--lp-over-l", "0"], "--lp-over-l"),
    (["--mu-bar", "100", "--relaxation-times", "1"], "--relaxation-times"),
    (["--strain", "5"], "--strain"),
    (["--aspect-ratio", "2"], "--aspect-ratio"),
    (["--c", "0"], "--c"),
    (["--mu-bar", "100", "--strain", "1", "--output-every", "3"], "output_interval"),
])
def test_cli_bad_values_give_one_line_errors(argv, words, capsys, tmp_path):
    rc = main(["simulate", "--quiet", "--out", str(tmp_path / "x"), *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert words in err and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def test_trajectory_is_exported():
    assert Trajectory.__name__ == "Trajectory"


def test_meta_records_what_a_rerun_needs(tmp_path, noisy_run):
    meta = read_meta(noisy_run.write(tmp_path / "out", "run1")["meta"])
    run = meta["run"]
    assert run["mobility_shape"] == "deterministic" and run["ito_drift"] is True
    assert run["exact_bending_noise"] is True and run["rfd_epsilon"] == pytest.approx(1e-6)
    assert run["noise_source"] == "GaussianNoise" and run["mobility_resolved_rate"] == pytest.approx(0.1)
    assert set(run["versions"]) == {"numpy", "numba"}
    # the recorded parameters alone rebuild the run, bit for bit
    recorded = {k: v for k, v in meta["params"].items() if k != "derived"}
    rerun = simulate(SimulationParams(**recorded))
    np.testing.assert_array_equal(rerun.centerlines, noisy_run.centerlines)
    # a deterministic run has no Brownian options to record
    quiet = simulate(SimulationParams(mubar=3000.0, c=15.0, n_points=8, duration=0.5, output_interval=0.25))
    assert quiet.info["scheme"] == "sbdf2" and quiet.info["mobility_shape"] is None
