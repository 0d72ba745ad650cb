"""Phase-diagram sweeps (pipelines.sweep, ``actintrack sweep``).

Two parts: the sweep's configuration, tasks, tables and figures, checked with
a stand-in task whose regimes are known exactly (fast, in this process); and
real sweeps with the simulator and the turn classifier on a local Dask
cluster: a short sweep killed midway and resumed, and the regimes of the
paper at lp/L = 2 (tumble at mubar/c = 100, C at 600, U at 1e4).
"""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _killing import result_folders, sigkill_after_results

from actintrack.errors import ActintrackError
from actintrack.tables import TURNS_COLUMNS, write_table
from pipelines.execution import RESULT_FILE, task_seed
from pipelines.sweep import (
    SweepConfig,
    load_sweep_config,
    parse_values,
    run_sweep,
    sweep_tasks,
    uturn_fraction_figure,
    uturn_fraction_table,
)

REPO = Path(__file__).resolve().parents[1]


def _simulator_available() -> bool:
    try:
        from simulation import simulate  # noqa: F401
        from simulation import SimulationParams  # noqa: F401
        from actintrack.turns import classify_turns  # noqa: F401
    except ImportError:
        return False
    return True


needs_simulator = pytest.mark.skipif(not _simulator_available(),
                                     reason="simulation.simulate or actintrack.turns is not available yet")


# --------------------------------------------------------------------------- configuration

def test_default_grid_and_slenderness():
    config = SweepConfig()
    assert config.mubar_over_c == (100.0, 300.0, 1000.0, 3000.0, 1e4)
    assert config.lp_over_l == (0.8, 2.0, 4.0) and config.seeds == 3 and config.strain == 100.0
    # c = -ln((d/L)^2 e) = 2 ln(L/d) - 1 with L = 10 um, d = 8 nm: 2 ln(1250) - 1
    assert config.slenderness == pytest.approx(2 * math.log(1250.0) - 1, rel=1e-12)
    assert SweepConfig(c=15.0).slenderness == 15.0
    assert config.n_runs == 45


def test_values_from_lists_ranges_and_strings():
    assert parse_values("100,300,1e4", "x") == (100.0, 300.0, 1e4)
    geometric = parse_values("100:10000:5", "x")
    assert geometric == pytest.approx((100.0, 316.227766, 1000.0, 3162.27766, 10000.0), rel=1e-8)
    assert parse_values({"start": 1, "stop": 3, "num": 3, "spacing": "linear"}, "x") == (1.0, 2.0, 3.0)
    assert parse_values([0.8, 2], "x") == (0.8, 2.0)
    for bad in ("", "1,abc", "1:2", "-1,2", "1:10:x"):
        with pytest.raises(ActintrackError):
            parse_values(bad, "--mu-bar-over-c")


def test_toml_file_with_overrides(tmp_path):
    path = tmp_path / "phase.toml"
    path.write_text(textwrap.dedent("""
        [sweep]
        mu-bar-over-c = {start = 100, stop = 10000, num = 3}
        lp_over_l = [2]
        seeds = 2
        seed = 5
        strain = 40
        n = 32
        length_um = 20
        [execution]
        cluster = "slurm"
        cluster_config = "slurm.toml"
        retries = 2
    """))
    config, execution = load_sweep_config(path, {"strain": 30.0, "seeds": None})
    assert config.mubar_over_c == pytest.approx((100.0, 1000.0, 10000.0))
    assert config.lp_over_l == (2.0,) and config.seeds == 2 and config.seed == 5 and config.n_points == 32
    assert config.strain == 30.0  # the option wins over the file; None leaves the file's value
    assert config.slenderness == pytest.approx(2 * math.log(2500.0) - 1)
    assert execution == {"cluster": "slurm", "cluster_config": str(tmp_path / "slurm.toml"), "retries": 2}
    path.write_text("[sweep]\nmubar = 3\n")
    with pytest.raises(ActintrackError, match="unknown sweep key 'mubar'"):
        load_sweep_config(path)
    path.write_text("[sweep]\nseeds = 0\n")
    with pytest.raises(ActintrackError, match="seeds"):
        load_sweep_config(path)
    path.write_text("seeds = [\n")
    with pytest.raises(ActintrackError, match="not valid TOML"):
        load_sweep_config(path)


def test_tasks_have_stable_names_keys_and_seeds():
    config = SweepConfig(mubar_over_c=(100, 600), lp_over_l=(2,), seeds=2, seed=9, strain=20)
    tasks = sweep_tasks(config)
    assert [t.name for t in tasks] == ["mbc100_lpL2_r0", "mbc100_lpL2_r1", "mbc600_lpL2_r0", "mbc600_lpL2_r1"]
    c = config.slenderness
    for task in tasks:
        sim, point = task.params["simulation"], task.params["point"]
        assert sim["mubar"] == pytest.approx(point["mubar_over_c"] * c, rel=1e-15)
        assert sim["seed"] == task_seed(9, point["seed_identity"])
        assert sim["duration"] == 20.0 and sim["lp_over_l"] == 2.0
    assert len({t.params["simulation"]["seed"] for t in tasks}) == 4
    # growing the grid leaves the existing runs (keys, hence results) untouched
    bigger = sweep_tasks(SweepConfig(mubar_over_c=(30, 100, 600, 3000), lp_over_l=(2, 4), seeds=3, seed=9, strain=20))
    keys = {t.name: t.key for t in bigger}
    assert all(keys[t.name] == t.key for t in tasks)
    # a changed physical parameter changes every key
    assert not {t.key for t in tasks} & {t.key for t in sweep_tasks(SweepConfig(
        mubar_over_c=(100, 600), lp_over_l=(2,), seeds=2, seed=9, strain=25))}


# --------------------------------------------------------------------------- tables and figures (stand-in task)

def _stand_in_regime(mbc: float, u: float) -> str:
    # regimes by the paper's thresholds, with a C/U mixture between 1000 and 3000
    if mbc < 306.4:
        return "tumble"
    if mbc < 1000:
        return "C"
    if mbc < 3000:
        return "U" if u < 0.5 else "C"
    return "U"


def stand_in_task(ctx):
    """Writes a turns table of 4 complete turns (regimes known) and one partial turn."""
    point = ctx.params["point"]
    rng = ctx.rng()
    rows = []
    for turn in range(5):
        row = {c: np.nan for c in TURNS_COLUMNS}
        complete = turn < 4
        regime = _stand_in_regime(point["mubar_over_c"], rng.random()) if complete else "unclassified"
        row.update(turn=turn, regime=regime, complete=complete,
                   max_energy={"tumble": 0.3, "C": 5.0, "U": 20.0}.get(regime, np.nan),
                   min_omega=0.5, delta_chi_rad=math.pi if regime in ("tumble", "C") else 1.0)
        rows.append(row)
    write_table(pd.DataFrame(rows), ctx.workdir / f"{ctx.task.name}_turns.csv")
    return {"n_frames": 10, "simulate_s": 0.0}


def test_sweep_tables_and_figures_with_a_stand_in_task(tmp_path):
    config = SweepConfig(mubar_over_c=(100, 600, 2000, 1e4), lp_over_l=(2, 4), seeds=2, strain=10)
    result = run_sweep(config, tmp_path, workers=0, progress=False, task_function=stand_in_task)
    assert result.report.ok and result.report.n_done == 16
    runs = pd.read_csv(tmp_path / "sweep_runs.csv")
    assert len(runs) == 16 * 5 and set(runs["run_status"]) == {"ok"}
    assert list(runs.columns[:6]) == ["task", "run_status", "error", "source", "mubar_over_c", "lp_over_l"]
    assert set(runs["source"]) == {"simulation"}
    points = result.points.set_index(["mubar_over_c", "lp_over_l"])
    for lp in (2.0, 4.0):
        assert points.loc[(100.0, lp), "dominant_regime"] == "tumble"
        assert points.loc[(600.0, lp), "dominant_regime"] == "C"
        assert points.loc[(1e4, lp), "dominant_regime"] == "U"
        assert points.loc[(100.0, lp), "n_tumble"] == 8  # 2 runs x 4 complete turns
        assert points.loc[(100.0, lp), "n_unclassified"] == 0  # partial turns are not counted
    fractions = uturn_fraction_table(result.runs).set_index(["mubar_over_c", "lp_over_l"])
    assert fractions.loc[(600.0, 2.0), "uturn_fraction"] == 0.0
    assert fractions.loc[(1e4, 2.0), "uturn_fraction"] == 1.0
    assert math.isnan(fractions.loc[(100.0, 2.0), "uturn_fraction"])  # no C or U turn
    mixed = fractions.loc[(2000.0, 2.0)]
    assert mixed["n_C"] + mixed["n_U"] == 8
    assert mixed["uturn_fraction"] == mixed["n_U"] / 8
    assert mixed["uturn_fraction_low"] <= mixed["uturn_fraction"] <= mixed["uturn_fraction_high"]
    for key in ("runs", "points", "uturn_fraction_table", "uturn_fraction", "meta"):
        assert Path(result.files[key]).exists()
    meta = json.loads((tmp_path / "sweep_meta.json").read_text())
    assert meta["sweep"]["seeds"] == 2 and meta["report"]["n_done"] == 16
    assert meta["theory"]["c_mode_threshold_large_c"] == pytest.approx(306.4, abs=0.05)
    again = run_sweep(config, tmp_path, workers=0, progress=False, task_function=stand_in_task)
    assert again.report.n_skipped == 16
    pd.testing.assert_frame_equal(again.runs, result.runs)


def test_failed_runs_keep_a_row_in_the_table(tmp_path):
    def broken(ctx):
        if ctx.params["point"]["mubar_over_c"] > 500:
            raise RuntimeError("blew up")
        return stand_in_task(ctx)

    config = SweepConfig(mubar_over_c=(100, 600), lp_over_l=(2,), seeds=1, strain=10)
    result = run_sweep(config, tmp_path, workers=0, retries=0, progress=False, task_function=broken, figures=False)
    assert result.report.n_failed == 1
    failed = result.runs[result.runs["run_status"] == "failed"]
    assert list(failed["task"]) == ["mbc600_lpL2_r0"] and failed["error"].iloc[0] == "RuntimeError: blew up"
    assert result.points.set_index("mubar_over_c").loc[600.0, "n_failed"] == 1


def test_wilson_interval_of_the_uturn_fraction():
    runs = pd.DataFrame({"task": [f"t{i}" for i in range(10)], "run_status": "ok", "mubar_over_c": 2000.0,
                         "lp_over_l": 1.2, "regime": ["U"] * 5 + ["C"] * 5, "complete": True})
    row = uturn_fraction_table(runs).iloc[0]
    # 5 of 10: the 95 % Wilson interval is 0.5 -+ 0.2634 (textbook value 0.2366 - 0.7634)
    assert row["uturn_fraction"] == 0.5
    assert row["uturn_fraction_low"] == pytest.approx(0.2366, abs=5e-5)
    assert row["uturn_fraction_high"] == pytest.approx(0.7634, abs=5e-5)
    fig = uturn_fraction_figure(runs.assign(c=13.26))
    line = [ln for ln in fig.axes[0].get_lines() if ln.get_linestyle() == "--"]
    from actintrack.theory import uturn_threshold_mubar_over_c

    assert line and line[0].get_xdata()[0] == pytest.approx(uturn_threshold_mubar_over_c(13.26))


# --------------------------------------------------------------------------- real sweeps on Dask

@pytest.fixture(scope="module")
def scheduler_address():
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def _child_env() -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}


# The sweep of the kill test: three regimes at lp/L = 2, two replicates, short runs at N = 32.
# 40 strain units hold about two periods at mubar/c = 1e4 (a U turn takes ~20 strain at N = 32).
_KILL_OPTIONS = ["--mu-bar-over-c", "100,600,1e4", "--lp-over-l", "2", "--seeds", "2", "--strain", "40", "--n", "32"]
_KILL_CONFIG = dict(mubar_over_c=(100, 600, 1e4), lp_over_l=(2,), seeds=2, strain=40, n_points=32)


@needs_simulator
def test_sweep_killed_midway_resumes_without_recomputing(tmp_path, scheduler_address):
    pytest.importorskip("psutil")
    out = tmp_path / "sweep"
    child = subprocess.Popen([sys.executable, "-m", "actintrack", "sweep", *_KILL_OPTIONS, "--workers", "2",
                              "--out", str(out), "--quiet"], cwd=REPO, env=_child_env(),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    sigkill_after_results(child, out, 2, timeout_s=240)
    finished = result_folders(out)
    assert 2 <= len(finished) < 6, "the kill should land midway through the 6 runs"
    assert not (out / "sweep_runs.csv").exists()  # the summary is written only at the end
    for name in finished:  # what was published is complete: tables and the record
        folder = out / "tasks" / name
        assert {f"{name}_frames.csv", f"{name}_turns.csv", f"{name}_meta.json", RESULT_FILE} <= {
            p.name for p in folder.iterdir()}
        assert len(pd.read_csv(folder / f"{name}_frames.csv")) == 161  # 40 strain every 0.25, both ends
    mtimes = {name: (out / "tasks" / name / RESULT_FILE).stat().st_mtime_ns for name in finished}

    # resume the same sweep (built here from the same parameters as the command's options)
    result = run_sweep(SweepConfig(**_KILL_CONFIG), out, scheduler=scheduler_address, progress=False)
    assert result.report.ok
    assert {o.name for o in result.report.outcomes if o.status == "skipped"} == finished
    assert result.report.n_done == 6 - len(finished)
    for name in finished:
        assert (out / "tasks" / name / RESULT_FILE).stat().st_mtime_ns == mtimes[name]
    runs = pd.read_csv(out / "sweep_runs.csv")
    assert set(runs["task"]) == {t.name for t in sweep_tasks(SweepConfig(**_KILL_CONFIG))}
    assert set(runs["run_status"]) == {"ok"}
    for key in ("phase_chart", "order_parameters", "uturn_fraction"):
        assert Path(result.files[key]).stat().st_size > 10_000
    # the regimes of the paper at lp/L = 2 (fast version: 2 x 40 strain per point; the slow test has more)
    dominant = result.points.set_index("mubar_over_c")["dominant_regime"].to_dict()
    assert dominant == {100.0: "tumble", 600.0: "C", 1e4: "U"}, result.points.to_string()

    # the command again: everything is finished, nothing starts, the JSON summary says so
    done = subprocess.run([sys.executable, "-m", "actintrack", "sweep", *_KILL_OPTIONS, "--out", str(out),
                           "--quiet", "--json", "--no-figures"], cwd=REPO, env=_child_env(), capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout)
    assert summary["n_skipped"] == 6 and summary["n_done"] == 0 and summary["executor"] == "nothing to do"
    assert {p["mubar_over_c"]: p["dominant_regime"] for p in summary["points"]} == dominant


@needs_simulator
def test_command_line_errors_are_one_line(tmp_path):
    bad = subprocess.run([sys.executable, "-m", "actintrack", "sweep", "--mu-bar-over-c", "100,abc",
                          "--out", str(tmp_path)], cwd=REPO, env=_child_env(), capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0
    assert "mu_bar_over_c" in bad.stderr or "mu-bar-over-c" in bad.stderr
    no_out = subprocess.run([sys.executable, "-m", "actintrack", "sweep", "--seeds", "1"], cwd=REPO,
                            env=_child_env(), capture_output=True, text=True)
    assert no_out.returncode == 2 and "--out" in no_out.stderr


@pytest.mark.slow
@needs_simulator
def test_regimes_at_lp2_match_the_paper(tmp_path, scheduler_address):
    """Tumble at mubar/c = 100, C at 600, U at 1e4 for lp/L = 2 (4 replicates x 60 strain, N = 32).

    Each point needs a clear majority (> 1/2) of its complete turns in the expected regime:
    noise blurs the transitions (the paper's transitional regimes), so a minority of other
    turns is expected, but not a majority.
    """
    config = SweepConfig(mubar_over_c=(100, 600, 1e4), lp_over_l=(2,), seeds=4, strain=60, n_points=32)
    result = run_sweep(config, tmp_path, scheduler=scheduler_address, progress=False)
    assert result.report.ok
    points = result.points.set_index("mubar_over_c")
    for mbc, regime in ((100.0, "tumble"), (600.0, "C"), (1e4, "U")):
        assert points.loc[mbc, "n_turns"] >= 8, points.to_string()
        assert points.loc[mbc, "dominant_regime"] == regime, points.to_string()
        assert points.loc[mbc, "dominant_fraction"] > 0.5, points.to_string()
    # and the order parameters move as in Fig. 3: min omega falls, delta chi drops below pi for U
    assert points.loc[100.0, "min_omega_median"] > points.loc[600.0, "min_omega_median"] > points.loc[1e4, "min_omega_median"]
    assert points.loc[1e4, "delta_chi_rad_median"] < 0.5 * math.pi < points.loc[600.0, "delta_chi_rad_median"]


@needs_simulator
def test_a_sweep_run_folder_reads_as_a_simulation_in_persistence(tmp_path):
    """A sweep run's meta.json is the trajectory's own (``params``), so ``persistence`` sees its mubar.

    Before, sweep wrote the parameters under ``simulation`` and the reader found mubar = 0,
    so its "not thermal" warning never fired for sweep runs.
    """
    from actintrack.commands.persistence import _centerlines_from_table

    config = SweepConfig(mubar_over_c=(100,), lp_over_l=(2,), seeds=1, strain=2, n_points=16, keep_centerlines=True)
    result = run_sweep(config, tmp_path, workers=0, progress=False, figures=False)
    assert result.report.ok
    lines = sorted(tmp_path.rglob("*_centerlines.csv"))
    assert len(lines) == 1
    meta = json.loads(lines[0].with_name(lines[0].name.replace("_centerlines.csv", "_meta.json")).read_text())
    assert meta["seed"] == meta["params"]["seed"]
    _table, note, simulated = _centerlines_from_table(lines[0])
    assert simulated is not None, note
    assert simulated["mubar"] == pytest.approx(meta["params"]["mubar"]) and simulated["mubar"] > 0
