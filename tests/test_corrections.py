"""Corrections by hand (actintrack.corrections) on a processed sample movie.

The truth a corrected frame is checked against is actintrack.shape applied to
the edited points themselves: the frames-table row of a moved centreline must be
exactly what shape_observables gives for those points (same code, same floats:
compared to 1e-12 relative, i.e. to the CSV round trip of repr-formatted floats,
which is exact). Rows not corrected must stay bit-identical.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from actintrack import corrections as corr
from actintrack import shape, tables
from actintrack.errors import ActintrackError
from actintrack.process import process_movie
from actintrack.turns import TurnParams, classify_turns

REPO = Path(__file__).resolve().parents[1]
MOVIE = REPO / "sample_data" / "tumbling_rod.tif"
OBSERVABLES = ["length_um", "end_to_end_um", "omega", "chi_rad", "energy", "energy_kT", "com_x_um", "com_y_um"]


@pytest.fixture(scope="module")
def processed(processed_sample):
    """The tumbling rod, all 30 frames (one complete tumble), processed once for the session (conftest)."""
    return processed_sample("tumbling_rod")


@pytest.fixture
def folder(processed, tmp_path):
    """A private copy of the processed folder (tests rewrite its tables)."""
    from conftest import private_copy

    return private_copy(processed, tmp_path, "rod")


def _bent(points: np.ndarray) -> np.ndarray:
    """The centreline with its last third lifted by up to 0.6 um (a hand-made bend)."""
    r = points.copy()
    n = len(r)
    lift = np.clip((np.arange(n) - 2 * n / 3) / (n / 3), 0, 1) * 0.6
    r[:, 1] += lift
    return r


def test_move_delete_and_status_recompute_rows_turns_and_meta(folder):
    results = corr.load_results(folder)
    auto = results.frames.copy()
    bent = _bent(results.centerline(5, 0))
    rows = [{"frame": 5, "filament": 0, "action": "move", "points": corr.format_points(bent)},
            *({"frame": f, "filament": 0, "action": "delete"} for f in range(12, 18)),
            {"frame": 20, "filament": 0, "action": "set_status", "status": "ambiguous"}]
    corr.write_corrections(rows, results.corrections_file)
    fixed = corr.apply_corrections(folder)
    frames = fixed.frames.set_index("frame")

    # the moved frame: exactly actintrack.shape on the edited points
    truth = shape.shape_observables(bent, lp=fixed.meta["parameters"]["physics"]["lp_um"])
    for name in OBSERVABLES:
        assert frames.at[5, name] == pytest.approx(truth[name], rel=1e-12, abs=1e-15), name
    assert frames.at[5, "status"] == "ok" and frames.at[5, "n_points"] == len(bent)
    assert frames.at[5, "energy"] > 10 * auto.set_index("frame").at[5, "energy"]  # the bend is real
    np.testing.assert_allclose(fixed.centerline(5, 0), bent, rtol=0, atol=1e-12)
    # deleted: rejected, nothing measured, no centreline left
    assert (frames.loc[12:17, "status"] == corr.REJECTED).all()
    assert frames.loc[12:17, OBSERVABLES].isna().all().all()
    assert all(fixed.centerline(f, 0) is None for f in range(12, 18))
    # set_status: NaN shape, centre of mass kept (an ambiguous object lies wholly inside)
    assert frames.at[20, "status"] == "ambiguous" and np.isnan(frames.at[20, "omega"])
    assert frames.at[20, "com_x_um"] == auto.set_index("frame").at[20, "com_x_um"]
    # every other row is untouched
    others = [f for f in auto["frame"] if f not in (5, 20, *range(12, 18))]
    pd.testing.assert_frame_equal(fixed.frames.set_index("frame").loc[others], auto.set_index("frame").loc[others])

    # the turns were classified again from the corrected tables: the tumble is cut in two
    turns = tables.read_table(fixed.path("turns"))
    expected = classify_turns(fixed.frames, fixed.centerlines, TurnParams(**fixed.meta["turns"]), filament=0)
    # (with the physics stage's per-turn shear rate and mubar after the classification's columns)
    pd.testing.assert_frame_equal(turns[list(expected.columns)], expected, check_dtype=False)
    assert len(turns) == 2 and not turns["complete"].any()
    assert fixed.meta["turns_result"]["n_complete"] == 0

    record = fixed.meta["corrections"]
    assert record["frames_corrected_by_hand"] == [5, 12, 13, 14, 15, 16, 17, 20]
    assert record["checksum"] == tables.file_checksum(results.corrections_file)
    assert fixed.meta["status_counts_filament_0"] == {"ok": 23, "rejected": 6, "ambiguous": 1}


def test_applying_again_is_the_same_and_an_emptied_file_restores_the_automatic_result(folder):
    results = corr.load_results(folder)
    auto_frames = results.frames.copy()
    auto_turns = tables.read_table(results.path("turns"))
    corr.write_corrections([{"frame": 3, "filament": 0, "action": "delete"}], results.corrections_file)
    once = corr.apply_corrections(folder).frames
    twice = corr.apply_corrections(folder).frames
    pd.testing.assert_frame_equal(once, twice)
    corr.write_corrections([], results.corrections_file)
    restored = corr.apply_corrections(folder)
    pd.testing.assert_frame_equal(restored.frames, auto_frames)
    pd.testing.assert_frame_equal(tables.read_table(restored.path("turns")), auto_turns)


def test_process_applies_the_folders_corrections_file(folder):
    """Rerunning process into a folder with <stem>_corrections.csv applies it (the Python API and the CLI)."""
    results = corr.load_results(folder)
    bent = _bent(results.centerline(8, 0))
    corr.write_corrections([{"frame": 8, "filament": 0, "action": "move", "points": corr.format_points(bent)}],
                           results.corrections_file)
    rerun = process_movie(MOVIE, out=folder, overlay=False, quiet=True)
    row = rerun.frames[rerun.frames["frame"] == 8].iloc[0]
    assert row["energy"] == pytest.approx(shape.shape_observables(bent)["energy"], rel=1e-12)
    assert rerun.meta["corrections"]["frames_corrected_by_hand"] == [8]
    on_disk = json.loads(results.path("meta").read_text())
    assert on_disk["corrections"]["frames_corrected_by_hand"] == [8]
    # --corrections FILE from elsewhere, through the command line
    elsewhere = folder.parent / "mine.csv"
    corr.write_corrections([{"frame": 9, "filament": 0, "action": "delete"}], elsewhere)
    results.corrections_file.unlink()
    done = subprocess.run([sys.executable, "-m", "actintrack", "process", str(MOVIE), "--out", str(folder),
                           "--no-overlay", "--quiet", "--corrections", str(elsewhere), "--json"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    frames = tables.read_table(results.path("frames")).set_index("frame")
    assert frames.at[9, "status"] == corr.REJECTED and frames.at[8, "status"] == "ok"
    assert frames.at[8, "energy"] != pytest.approx(shape.shape_observables(bent)["energy"], rel=1e-6)


@pytest.mark.parametrize("text, message", [
    ("frame,filament,action,points,status\n2,0,stretch,,\n", "action 'stretch'"),
    ("frame,filament,action,points,status\n2,0,move,1 2,\n", "N >= 2"),
    ("frame,filament,action,points,status\n2,0,move,1 2; 3,\n", "two numbers"),
    ("frame,filament,action,points,status\n-1,0,delete,,\n", "whole number"),
    ("frame,filament,action,points,status\n2,0,set_status,,\n", "needs a status"),
    ("frame,action\n2,delete\n", "missing column"),
    ("frame,filament,action,points,status\n99,0,delete,,\n", "not in the frames table"),
])
def test_bad_corrections_are_one_line_errors(folder, text, message):
    results = corr.load_results(folder)
    results.corrections_file.write_text(text)
    before = results.path("frames").read_bytes()
    with pytest.raises(ActintrackError, match=message):
        corr.apply_corrections(folder)
    assert results.path("frames").read_bytes() == before  # nothing rewritten


def test_set_status_ok_needs_a_centreline(folder):
    results = corr.load_results(folder)
    corr.write_corrections([{"frame": 4, "filament": 0, "action": "delete"}], results.corrections_file)
    corr.apply_corrections(folder)
    corr.write_corrections([{"frame": 4, "filament": 0, "action": "delete"},
                            {"frame": 4, "filament": 0, "action": "set_status", "status": "ok"}],
                           results.corrections_file)
    # the later row wins, and it applies to the automatic tables, where frame 4 has its centreline
    fixed = corr.apply_corrections(folder)
    assert fixed.frames.set_index("frame").at[4, "status"] == "ok"
    # a frame whose automatic result has no centreline cannot become ok without points
    kept = folder / "tumbling_rod_centerlines_uncorrected.csv"
    automatic = tables.read_table(kept)
    tables.write_table(automatic[automatic["frame"] != 4], kept)
    corr.write_corrections([{"frame": 4, "filament": 0, "action": "set_status", "status": "ok"}],
                           results.corrections_file)
    with pytest.raises(ActintrackError, match="needs a centreline"):
        corr.apply_corrections(folder)
