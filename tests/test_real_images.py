"""``process`` on the real fluorescence images of ../shared/data/real/.

These files have no ground-truth centrelines; what is checked is what an
eye sees in them (their README) and what must hold for any correct run:
every file is processed without error; no row that is not ``ok`` carries a
shape; the filaments found are about as many and as long as the README
says; a filament's contour length stays nearly constant over the frames
reported ``ok`` (microtubules and phalloidin actin neither grow nor shrink
within these movies, so a centreline that took a wrong path through a loop
or crossing shows up as a length jump).

Skipped, with a message, when the folder is absent.
"""

from __future__ import annotations


import numpy as np
import pytest

from actintrack.process import process_movie

SHAPE_COLUMNS = ["length_um", "end_to_end_um", "omega", "chi_rad", "energy"]


@pytest.fixture(scope="module")
def results(real_data, tmp_path_factory):  # real_data (conftest): skips where the images are absent
    out = tmp_path_factory.mktemp("real")
    done = {}
    for path in sorted(real_data.glob("*.tif")):
        # Two files carry no pixel size: lengths in px for those (pixel_units
        # has no effect where the file is calibrated). Overlays are written
        # for one movie only, to keep the suite quick.
        done[path.stem] = process_movie(path, out=out / path.stem, quiet=True, pixel_units=True,
                                        overlay=path.stem == "mt_wavy_noisy_knotresolver")
    return done


def get(results, stem):
    if stem not in results:
        pytest.skip(f"{stem}.tif not among the real images")
    return results[stem]


def test_every_file_processes_and_rows_not_ok_have_no_shape(results, real_data):
    assert set(results) == {p.stem for p in real_data.glob("*.tif")}
    for stem, result in results.items():
        frames = result.frames
        unit = result.length_unit
        columns = [c.replace("_um", f"_{unit}") for c in SHAPE_COLUMNS]
        bad = frames[frames["status"] != "ok"]
        assert bad[columns].isna().all().all(), stem
        good = frames[frames["status"] == "ok"]
        assert good[columns[:4]].notna().all().all(), stem
        assert (good["omega"].between(0, 1)).all(), stem
        assert (good[columns[1]] <= good[columns[0]] * (1 + 1e-9)).all(), stem  # L_ee <= L
        assert set(result.centerlines["frame"]) <= set(good["frame"]), stem


def test_no_frame_fails(results):
    # A frame whose image stage raised is recorded as failed (status
    # "error") and loses every filament in it. mt_wavy_noisy frame 1 did
    # (KeyError: a crossing partner of a trail then found too small was
    # traced without its graph's pruned branches); nothing may fail.
    for stem, result in results.items():
        assert not result.meta.get("failed_frames"), (stem, result.meta.get("failed_frames"))
        assert "error" not in set(result.frames["status"]), stem


def test_the_wavy_movie_holds_one_filament(results):
    # README: one wavy microtubule on a noisy background (the other tracks
    # are specks at the border). In frame 32 (an "R": its end touching its
    # own body, the trace refused) that end was traced as a T's foot on
    # it and reported ok, running on into the background: a filament
    # invented. A foot ends on a filament traced as one.
    frames = get(results, "mt_wavy_noisy_knotresolver").frames
    assert (frames.loc[frames["status"] == "ok", "filament"] == 0).all()


def test_tirf_actin_finds_dozens_of_filaments_of_plausible_length(results):
    # README: about 60 filaments, a few um to about 15 um long, some crossing
    # (a crossing pair is one object) and some cut by the border. Dozens must
    # be found; the median ok length must lie in the README's range.
    result = get(results, "actin_tirf_many_filaments")
    frames = result.frames
    assert 30 <= frames["filament"].nunique() <= 90
    ok = frames[frames["status"] == "ok"]
    assert len(ok) >= 20
    assert 2.0 <= ok["length_um"].median() <= 15.0


def test_beating_microtubule_is_followed(results):
    # README: the pinned microtubule is about 6-8 um long, its shape goes
    # from S to a loop; a second straight filament drifts through.
    result = get(results, "mt_beating_knotresolver")
    frames = result.frames
    assert frames["filament"].nunique() >= 2  # the drifting filament is tracked apart
    pinned = frames[frames["filament"] == 0]
    assert len(pinned) == 36
    ok = pinned[pinned["status"] == "ok"]
    assert len(ok) >= 0.6 * len(pinned)  # the rest are marked, not guessed
    length = ok["length_um"]
    assert 6.0 <= length.median() <= 8.0
    # 15 %: the largest length change a correct centreline shows here is the
    # ends' localisation (about 0.2 um each) plus out-of-plane tilt; a path that
    # skips a loop lobe (about 1.5 um) would exceed it.
    assert (length.max() - length.min()) / length.median() < 0.15
    # Pinned: its centre of mass stays within 3 um of its median position.
    com = pinned[["com_x_um", "com_y_um"]].dropna()
    spread = np.hypot(*(com - com.median()).to_numpy().T)
    assert spread.max() < 3.0
    # It forms S shapes and loops: omega must fall well below a rod's 1.
    assert ok["omega"].min() < 0.3


def test_looping_and_wavy_microtubules_keep_their_length(results):
    # Looked at in the overlays: in about a quarter of the dynein frames and a
    # third of the wavy ones the filament crosses itself (loops, an "e"); such
    # frames may honestly be refused (self_contact / ambiguous), the others
    # should be measured. Dynein: since the topology rework (issue 13) frames 5-8 (an end
    # running into a debris blob, the trail 7 % short) and 21-28 (a "9" whose best trail is
    # 18-23 % short) are refused; they were `ok` with those wrong lengths before, which the
    # 90 % quantile below let through. Seen in the overlays; 38 % of frames are `ok` now.
    # Where a junction merges a loop's crossing with a tight bend that the previous
    # frame's centreline had at the same place (the "e" of the wavy movie, frames 9-10
    # and 31; the dynein "9", frames 22-23), the prior predicts the bend and the trail
    # through it is traced: wavy 56 -> 64 %, dynein 36 -> 40 % (looked at frame by frame).
    # Light beyond a tight bend net of the trace's own other parts (a loop's arm crossing
    # there: dynein 18, 37-39; wavy 35), not refusing the prior's filament for a speck of
    # debris beyond a bend (dynein 5-6), and the prior's ends in the trail score (the end
    # turning into the debris cluster, not the speck running straight on: dynein 11):
    # dynein 40 -> 52 % (22-23 lost: see docs/topology.md), wavy 64 -> 67 %, every new ok
    # frame looked at in the overlays.
    for stem, min_ok in (("mt_dynein_loops_knotresolver", 0.5), ("mt_wavy_noisy_knotresolver", 0.66)):
        result = get(results, stem)
        main = result.frames[result.frames["filament"] == 0]
        ok = main[main["status"] == "ok"]
        assert len(ok) >= min_ok * len(main), (stem, main["status"].value_counts().to_dict())
        length = ok["length_um"]
        # A wrong path through a crossing changes L by 7 % or more (the dynein frames above);
        # the traced length of an inextensible filament scatters by about 1-2 % (CV 0.9-1.1 %
        # measured), so every `ok` frame must lie within 5 % of the median.
        assert ((length - length.median()).abs() / length.median()).max() < 0.05, stem
    wavy = get(results, "mt_wavy_noisy_knotresolver")
    assert wavy.paths["overlay"].exists() and wavy.paths["observables"].exists()


def test_uncalibrated_images_report_pixels(results):
    single = get(results, "single_filament_napari_filaments")
    assert single.length_unit == "px"
    assert list(single.frames["status"]) == ["ok"]  # one sinuous filament in noise
    assert 30 <= single.frames["length_px"].iloc[0] <= 128 * 1.5
    network = get(results, "mt_network_neubias")
    assert network.length_unit == "px"
    assert network.frames["filament"].nunique() >= 5  # about ten microtubules
