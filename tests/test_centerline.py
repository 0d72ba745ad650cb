"""Tests of the centreline stage (actintrack.centerline) against rendered filaments of known shape.

Frames come from actintrack.render (0.103 um/px, Gaussian PSF sigma 1.3 px,
Poisson and read noise) at a peak SNR of 10 unless stated; observables are
computed with actintrack.shape on the true and the traced centrelines. The
tolerances are the issue's targets (median |error| over ok frames: L < 2 %,
L_ee < 2 % of L, omega < 0.02, chi < 1.5 deg where omega > 0.3, E < 15 % + 0.5;
>= 95 % of frames ok, 80 % for the 0.45 um fold), checked here on a few frames
per class; benchmarks/bench_centerline.py measures the full table.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from actintrack import coords, render, shape, synthetic as syn
from actintrack.centerline import (CenterlineParams, Prior, detect_filaments, fit_end, prune_graph,
                                   resolve_path, skeleton_graph, smooth_points, trim_end_hooks)
from actintrack.errors import ActintrackError

FRAME = (160, 160)


def _params(snr: float = 10.0) -> render.RenderParams:
    base = render.RenderParams(shape=FRAME)
    return render.RenderParams(shape=FRAME, photons_per_um=render.photons_per_um_for_snr(snr, base))


def _shape(kind: str, rng: np.random.Generator) -> np.ndarray:
    angle = rng.uniform(-np.pi, np.pi)
    sign = rng.choice([-1.0, 1.0])
    length = rng.uniform(6.0, 9.0)
    if kind == "rod":
        return syn.straight_rod(length, angle)
    if kind == "arc":
        return syn.circular_arc(length, turning_angle_rad=sign * rng.uniform(0.5, 2.5), orientation_rad=angle)
    if kind == "C":
        return syn.circular_arc(length, turning_angle_rad=sign * rng.uniform(3.0, 4.5), orientation_rad=angle)
    if kind == "J":
        return syn.j_shape(length, sign * 1.0, orientation_rad=angle)
    if kind == "U_1um":
        return syn.u_hairpin(length, sign * 1.0, orientation_rad=angle)
    if kind == "U_0.45um":
        return syn.u_hairpin(length, sign * 0.45, orientation_rad=angle)
    if kind == "S":
        return syn.s_shape(rng.uniform(9.0, 11.0), sign * 1.0, orientation_rad=angle, n_points=151)
    raise ValueError(kind)


def _frame(truth_um, params, rng, extra=None):
    centre = render.image_center_um(params) + rng.uniform(-0.5, 0.5, 2)
    shift = centre - shape.center_of_mass(truth_um)
    truth = truth_um + shift
    extra = [e(shift) for e in extra] if extra else None
    return render.render_frame(truth, params, rng, extra_objects=extra), truth


def _main_detection(dets, truth_px):
    mid = np.rint(truth_px[len(truth_px) // 2]).astype(int)
    for d in dets:
        r0, c0, r1, c1 = d.bbox
        if r0 <= mid[0] < r1 and c0 <= mid[1] < c1 and d.mask[mid[0] - r0, mid[1] - c0]:
            return d
    return None


def _errors(truth_um, det, params) -> dict:
    t = shape.shape_observables(truth_um)
    m = shape.shape_observables(coords.px_to_um(det.points_rc, params.pixel_size_um, params.ny))
    L = t["length_um"]
    dchi = (m["chi_rad"] - t["chi_rad"] + np.pi / 2) % np.pi - np.pi / 2
    return {"L": abs(m["length_um"] - L) / L,
            "Lee": abs(m["end_to_end_um"] - t["end_to_end_um"]) / L,
            "omega": abs(m["omega"] - t["omega"]),
            "chi": math.degrees(abs(dchi)) if t["omega"] > 0.3 else float("nan"),
            "E": abs(m["energy"] - t["energy"]) / (0.15 * t["energy"] + 0.5)}


def _accuracy_table(kind: str, n: int, snr: float, seed: int):
    rng = np.random.default_rng(seed)
    params = _params(snr)
    rows, n_ok = [], 0
    for _ in range(n):
        img, truth = _frame(_shape(kind, rng), params, rng)
        dets = detect_filaments(img)
        det = _main_detection(dets, coords.um_to_px(truth, params.pixel_size_um, params.ny))
        assert det is not None
        if det.status == "ok":
            n_ok += 1
            rows.append(_errors(truth, det, params))
    return rows, n_ok / n


def _check_table(rows, fraction_ok, min_ok):
    assert fraction_ok >= min_ok
    med = {k: np.nanmedian([r[k] for r in rows]) if any(np.isfinite(r[k]) for r in rows) else 0.0
           for k in rows[0]}
    # the targets (see the module docstring)
    assert med["L"] < 0.02
    assert np.percentile([r["L"] for r in rows], 95) < 0.05
    assert med["Lee"] < 0.02
    assert med["omega"] < 0.02
    assert med["chi"] < 1.5
    assert med["E"] < 1.0


@pytest.mark.parametrize("kind", ["rod", "arc", "C", "J", "U_1um", "U_0.45um", "S"])
def test_accuracy_small_table(kind):
    # 6 frames per class: all must be ok (5/6 for the 0.45 um fold, the
    # nearest whole-frame count to its 80 % target).
    rows, frac = _accuracy_table(kind, 6, 10.0, seed=sum(map(ord, kind)))
    _check_table(rows, frac, 5 / 6 if kind == "U_0.45um" else 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["rod", "arc", "C", "J", "U_1um", "U_0.45um", "S"])
@pytest.mark.parametrize("snr", [10.0, 4.0])
def test_accuracy_full_table(kind, snr):
    # 40 frames per class; at SNR 4 the same median targets still hold (measured),
    # with 90 % ok required (0.75 for the 0.45 um fold).
    rows, frac = _accuracy_table(kind, 40, snr, seed=17 + sum(map(ord, kind)))
    need = (0.8 if kind == "U_0.45um" else 0.95) if snr >= 10 else (0.75 if kind == "U_0.45um" else 0.9)
    _check_table(rows, frac, need)


def test_straight_rod_is_straight_and_ordered():
    # E of a straight rod is 0; noise must not make it bend (E < 0.5, the
    # tolerance's constant); points are uniform in arclength (spacing 1 px).
    rng = np.random.default_rng(11)
    params = _params()
    img, truth = _frame(syn.straight_rod(8.0, 0.37), params, rng)
    det = detect_filaments(img)[0]
    assert det.status == "ok"
    um = coords.px_to_um(det.points_rc, params.pixel_size_um, params.ny)
    assert shape.bending_energy(um) < 0.5
    steps = np.hypot(*np.diff(det.points_rc, axis=0).T)
    assert np.allclose(steps, steps.mean(), rtol=1e-6) and abs(steps.mean() - 1.0) < 0.02
    assert det.length_px == pytest.approx(8.0 / params.pixel_size_um, rel=0.02)


def test_empty_frames_are_never_ok():
    rng = np.random.default_rng(12)
    params = _params()
    for _ in range(5):
        dets = detect_filaments(render.render_frame(None, params, rng))
        assert not any(d.status == "ok" for d in dets)


def test_debris_rod_crossing_the_filament():
    # A short bright rod crossing at 50-130 degrees: the path goes straight
    # through the junction; the length stays within the 2 % target.
    rng = np.random.default_rng(13)
    params = _params()
    for k in range(4):
        truth0 = syn.straight_rod(8.0, rng.uniform(0, np.pi))
        mid = truth0[50]
        direction = truth0[-1] - truth0[0]
        theta = math.atan2(direction[1], direction[0]) + math.radians(rng.uniform(50, 130))
        d = 1.2 * np.array([math.cos(theta), math.sin(theta)])

        def debris(shift, a=mid - d, b=mid + d):
            return render.DebrisSegment(points_um=(tuple(a + shift), tuple(b + shift)),
                                        photons_per_um=1.5 * params.photons_per_um)

        img, truth = _frame(truth0, params, rng, extra=[debris])
        det = _main_detection(detect_filaments(img), coords.um_to_px(truth, params.pixel_size_um, params.ny))
        assert det.status == "ok", det.diagnostics
        assert det.diagnostics["n_junctions"] >= 1
        assert _errors(truth, det, params)["L"] < 0.02


def test_debris_crossing_a_tracked_filament_keeps_its_energy():
    # The tracker passes the previous centreline as a prior, which takes the
    # path through the junctions by another route than without one. That route
    # must exclude the crossing from the profile fits too: a debris fragment's
    # light once pulled a few fits sideways there and E read 30 B/L for an arc
    # of E = 0.32 (length and omega still right, so the frame stayed ok).
    # Frames like the accuracy benchmark's debris class (8 um arc turning by
    # 0.8 rad, a 1.8 um fragment as bright as the filament crossing near its
    # middle); every frame, not the median, must have its E error within the
    # issue's 15 % + 0.5 (the failure was 55 times that), and with or without
    # the prior the traced shape is the same (0.2 % in L: the same skeleton
    # path, refined alike).
    rng = np.random.default_rng(20180501)
    params = _params()
    for k in range(12):
        truth0 = syn.circular_arc(8.0, turning_angle_rad=0.8, orientation_rad=0.3 * np.pi * k / 12)
        mid = truth0[len(truth0) // 2 + int(rng.integers(-15, 15))]
        cross = 0.3 * np.pi * k / 12 + np.pi / 2 + rng.uniform(-0.4, 0.4)
        d = 0.9 * np.array([math.cos(cross), math.sin(cross)])

        def debris(shift, a=mid - d, b=mid + d):
            return render.DebrisSegment(points_um=(tuple(a + shift), tuple(b + shift)),
                                        photons_per_um=params.photons_per_um)

        img, truth = _frame(truth0, params, rng, extra=[debris])
        px = coords.um_to_px(truth, params.pixel_size_um, params.ny)
        prior = Prior(points_rc=px + rng.uniform(-0.5, 0.5, 2), length_px=shape.contour_length(px))
        free = _main_detection(detect_filaments(img), px)
        tracked = _main_detection(detect_filaments(img, priors=[prior]), px)
        assert tracked.prior_index == 0
        for det in (free, tracked):
            if det.status != "ok":
                continue
            assert _errors(truth, det, params)["E"] < 1.0, (k, det.diagnostics)
        if free.status == tracked.status == "ok":
            assert tracked.length_px == pytest.approx(free.length_px, rel=0.002)
            if free.diagnostics.get("crossing_nodes"):
                assert tracked.diagnostics.get("crossing_nodes")


def test_skeleton_end_hook_does_not_bend_a_straight_rod():
    # A frame of benchmarks/bench_process_accuracy.py (straight rods at peak
    # SNR 4, frame 23 of 24: an 8 um rod at 172.5 deg) whose thinned mask
    # starts with a 4 px fork branch at right angles: before end hooks were
    # trimmed, the centreline kept the hook and read E = 16.7 (truth 0) while
    # being ok. Rendered here exactly as there (same seeds and streams). E must
    # be within the tolerance (0.5 for E = 0) and L within 2 %.
    base = render.RenderParams(shape=FRAME, seed=7)
    params = render.RenderParams(shape=FRAME, seed=7, photons_per_um=render.photons_per_um_for_snr(4.0, base))
    rng = np.random.default_rng(20180501)
    jitter = [rng.uniform(-0.5, 0.5, 2) for _ in range(24)][23]
    truth = syn.straight_rod(8.0, np.pi * 23 / 24, render.image_center_um(params) + jitter * params.pixel_size_um)
    img = render.render_frame(truth, params, np.random.default_rng(np.random.SeedSequence(7).spawn(24)[23]))
    det = _main_detection(detect_filaments(img), coords.um_to_px(truth, params.pixel_size_um, params.ny))
    assert det.status == "ok"
    assert det.diagnostics.get("end_hooks_trimmed_px")  # the hook is there, and was cut
    errors = _errors(truth, det, params)
    assert errors["E"] < 1.0 and errors["L"] < 0.02


def test_trim_end_hooks_cuts_corners_not_curls():
    # A 4 px branch at right angles before a straight 60 px body: cut (4 px).
    body = np.column_stack([np.full(61, 50.0), np.arange(10.0, 71.0)])
    hook = np.column_stack([np.arange(46.0, 50.0), np.full(4, 10.0)])
    path = np.vstack([hook, body])
    trimmed, cuts = trim_end_hooks(path)
    assert cuts == [4.0] and np.array_equal(trimmed, body)
    # Both ends.
    trimmed, cuts = trim_end_hooks(np.vstack([hook, body, hook[::-1] + [0, 60]]))
    assert cuts == [4.0, 4.0] and np.array_equal(trimmed, body)
    # A real curl at the end: a semicircle of radius 4.4 px (the 0.45 um fold)
    # ending the path keeps turning beyond any end piece: left alone.
    a = np.linspace(0, np.pi, 15)
    curl = np.column_stack([54.4 - 4.4 * np.cos(a), 10.0 - 4.4 * np.sin(a)])[::-1]
    path = np.vstack([curl, body[1:]])
    trimmed, cuts = trim_end_hooks(path)
    assert cuts == [] and len(trimmed) == len(path)
    # A gently bent end (30 deg) is no hook either, nor is anything on a short path.
    bent = np.column_stack([50.0 - np.arange(4.0, 0.0, -1.0) * np.sin(np.radians(30)),
                            10.0 - np.arange(4.0, 0.0, -1.0) * np.cos(np.radians(30))])
    assert trim_end_hooks(np.vstack([bent, body]))[1] == []
    assert trim_end_hooks(np.vstack([hook, body[:25]]))[1] == []


@pytest.mark.parametrize("radius_um", [0.25, 0.3])
def test_folds_closer_than_the_psf_are_not_ok(radius_um):
    # Arms 5-6 px apart merge into one band whose skeleton misses half the
    # filament: this must never be reported as an ok shape.
    rng = np.random.default_rng(14)
    params = _params()
    img, truth = _frame(syn.u_hairpin(8.0, radius_um, orientation_rad=0.5), params, rng)
    truth_px = coords.um_to_px(truth, params.pixel_size_um, params.ny)
    det = _main_detection(detect_filaments(img), truth_px)
    if det.status == "ok":
        # traced from the raw frame's ridges (issue 13, centerline.folds):
        # then it must be the right shape (the silent-error bounds)
        from actintrack.shape import bending_energy

        assert abs(det.length_px / shape.contour_length(truth_px) - 1.0) < 0.05
        e_true = bending_energy(truth_px)
        assert abs(bending_energy(det.points_rc) - e_true) < 0.15 * e_true + 0.5
    else:
        assert det.status in ("self_contact", "ambiguous")
        assert det.points_rc is None


def test_self_touching_loop_is_not_ok():
    # The end curls back across the filament (a '6'): unresolved, not ok.
    rng = np.random.default_rng(15)
    params = _params()
    r = syn.centerline_from_curvature([3, 5.5, 3], [0, 1 / 0.75, 0], start_angle_rad=0.3)
    img, truth = _frame(r, params, rng)
    det = _main_detection(detect_filaments(img), coords.um_to_px(truth, params.pixel_size_um, params.ny))
    assert det.status in ("self_contact", "ambiguous") and det.points_rc is None


def test_touching_the_border():
    rng = np.random.default_rng(16)
    params = _params()
    r = syn.straight_rod(8.0, 0.3, center_um=render.image_center_um(params) + np.array([6.5, 0.0]))
    dets = detect_filaments(render.render_frame(r, params, rng))
    assert len(dets) == 1 and dets[0].status == "touches_border" and dets[0].touches_border
    assert dets[0].points_rc is not None


def test_prior_picks_the_filament_and_its_orientation():
    # Two filaments cross; each prior selects its own path through the
    # junction and the result runs in the prior's direction.
    rng = np.random.default_rng(17)
    params = _params()
    c = render.image_center_um(params)
    r1 = syn.straight_rod(8.0, 0.3, center_um=c)
    r2 = syn.circular_arc(7.0, turning_angle_rad=1.0, orientation_rad=1.8, center_um=c + 0.3)
    img = render.render_frame([r1, r2], params, rng)
    for truth in (r1, r2, r2[::-1]):
        px = coords.um_to_px(truth, params.pixel_size_um, params.ny)
        prior = Prior(points_rc=px + 0.7, length_px=shape.contour_length(px))
        det = detect_filaments(img, priors=[prior])[0]
        assert det.status == "ok" and det.prior_index == 0
        assert abs(det.length_px - prior.length_px) / prior.length_px < 0.02
        assert np.hypot(*(det.points_rc[0] - px[0])) < 2.0


def test_prior_length_mismatch_is_not_ok():
    rng = np.random.default_rng(18)
    params = _params()
    r = syn.straight_rod(8.0, 0.3, center_um=render.image_center_um(params))
    px = coords.um_to_px(r, params.pixel_size_um, params.ny)
    img = render.render_frame(r, params, rng)
    longer = detect_filaments(img, priors=[Prior(px, 1.3 * shape.contour_length(px))])[0]
    assert longer.status == "self_contact" and longer.points_rc is None
    shorter = detect_filaments(img, priors=[Prior(px, 0.7 * shape.contour_length(px))])[0]
    assert shorter.status == "ambiguous" and shorter.points_rc is None


def test_skeleton_graph_of_a_cross_and_a_staircase():
    plus = np.zeros((11, 11), bool)
    plus[5, 1:10] = True
    plus[1:10, 5] = True
    g = skeleton_graph(plus)
    assert g.kinds.count("junction") == 1 and g.kinds.count("tip") == 4 and len(g.edges) == 4
    # a thinned diagonal staircase has corner pixels with two neighbours:
    # they must not become junctions
    stair = np.zeros((12, 12), bool)
    for i in range(10):
        stair[i + 1, i + 1] = True
        stair[i + 1, i + 2] = True
    g = skeleton_graph(stair)
    assert g.kinds.count("junction") == 0 and len(g.edges) == 1
    ring = np.zeros((9, 9), bool)
    ring[2, 3:6] = ring[6, 3:6] = ring[3:6, 2] = ring[3:6, 6] = True
    g = skeleton_graph(ring)
    assert len(g.edges) == 1 and g.edges[0].a == g.edges[0].b


def test_spur_pruning_and_path():
    line = np.zeros((15, 40), bool)
    line[7, 2:38] = True
    line[3:7, 20] = True  # a 4 px spur
    g = prune_graph(skeleton_graph(line), spur_length_px=8.0)
    assert len(g.edges) == 1
    choice = resolve_path(g, CenterlineParams())
    assert choice.status == "ok" and shape.contour_length(choice.points) == pytest.approx(35.0)


def test_smoothing_recovers_a_circle_from_noisy_points():
    # Points on a circle of radius 20 px with 0.3 px normal noise: the fit
    # is closer to the circle than the data and its bending energy is within
    # 15 % of the exact Theta^2 / 2.
    rng = np.random.default_rng(19)
    theta = np.linspace(0, 2.0, 41)
    circle = 20 * np.column_stack([np.cos(theta), np.sin(theta)])
    normals = np.column_stack([np.cos(theta), np.sin(theta)])
    noisy = circle + rng.normal(0, 0.3, len(theta))[:, None] * normals
    z, info = smooth_points(noisy, np.full(len(theta), 0.3))
    err_fit = np.sqrt(np.mean((np.hypot(*z.T) - 20) ** 2))
    err_raw = np.sqrt(np.mean((np.hypot(*noisy.T) - 20) ** 2))
    assert err_fit < 0.6 * err_raw
    assert shape.bending_energy(z) == pytest.approx(2.0**2 / 2, rel=0.15)


def test_end_fit_finds_the_half_maximum():
    # A straight line ending at x = 60 px: a curve that stops 4 px short is
    # extended by 4 px (within 0.3 px at SNR 10).
    rng = np.random.default_rng(20)
    params = _params()
    ny = params.ny
    r = syn.straight_rod(5.0, 0.0, center_um=render.image_center_um(params))
    img = render.render_frame(r, params, rng).astype(np.float32) - params.offset_adu \
        - params.gain_adu_per_photon * params.background_photons
    px = coords.um_to_px(r, params.pixel_size_um, ny)
    short = np.array([px[0] + [0, 5.0], px[-1] - [0, 4.0]])
    s0, info = fit_end(img, short, "last", 1.3)
    assert s0 == pytest.approx(4.0, abs=0.3)
    s0, _ = fit_end(img, short, "first", 1.3)
    assert s0 == pytest.approx(5.0, abs=0.3)


def test_params_validation():
    with pytest.raises(ActintrackError):
        CenterlineParams(smoothing="spline")
    with pytest.raises(ActintrackError):
        CenterlineParams(spacing_px=0)
    assert "spur_length_px" in CenterlineParams().to_dict()


def test_real_tirf_image_finds_dozens_of_filaments(real_data):
    path = real_data / "actin_tirf_many_filaments.tif"
    import tifffile

    image = tifffile.imread(path)
    dets = detect_filaments(image)
    ok = [d for d in dets if d.status == "ok"]
    lengths_um = np.array([d.length_px for d in ok]) * 0.2667
    # by eye: about 60 filaments of a few to ~15 um, some crossing or at the edge
    assert len(ok) >= 15
    assert np.median(lengths_um) > 2.0 and np.median(lengths_um) < 15.0
    assert sum(d.status == "touches_border" for d in dets) >= 3


# The longest object of each real frame and the status it must get, each
# checked by eye on an overlay of the traced centreline (issue 13):
# beating frame 0: the other filament, lying across the top-left corner
# (its S-shaped neighbour is ok); frame 18: the pinned microtubule, a clean J;
# dynein frame 0: the long microtubule before it loops; frame 21: a '9', its
# end running into its own body at a junction (the end cannot be measured);
# wavy frame 0: a loop whose crossing the skeleton blurs (no prior to choose
# the way round); frame 18: a clean wave; the NEUBIAS network: a long
# microtubule crossing others; napari: one sinuous filament.
REAL_EXPECTED = [
    ("mt_beating_knotresolver.tif", 0, "touches_border"),
    ("mt_beating_knotresolver.tif", 18, "ok"),
    ("mt_dynein_loops_knotresolver.tif", 0, "ok"),
    ("mt_dynein_loops_knotresolver.tif", 21, "self_contact"),
    ("mt_wavy_noisy_knotresolver.tif", 0, "ambiguous"),
    ("mt_wavy_noisy_knotresolver.tif", 18, "ok"),
    ("mt_network_neubias.tif", 0, "ok"),
    ("single_filament_napari_filaments.tif", 0, "ok"),
]


@pytest.mark.parametrize("name, index, expected", REAL_EXPECTED)
def test_real_files_run(name, index, expected, real_data):
    path = real_data / name
    if not path.exists():
        pytest.skip(f"{name} not in {real_data}")
    import tifffile

    stack = tifffile.imread(path)
    frame = stack if stack.ndim == 2 else stack[index]
    dets = detect_filaments(frame)
    longest = max(dets, key=lambda d: d.skeleton_length_px)
    assert longest.status == expected
    if expected == "ok":
        # a traced length within 10 % of the skeleton path's plus the two
        # end extensions (a few px each): not a trace that wandered off
        assert abs(longest.length_px - longest.skeleton_length_px) < 0.1 * longest.skeleton_length_px + 8
    else:
        assert longest.status == "touches_border" or longest.points_rc is None
    for d in dets:
        if d.points_rc is not None:
            assert np.all(np.isfinite(d.points_rc))


@pytest.mark.parametrize("angle_deg", [60, 90])
def test_an_x_crossing_is_two_filaments(angle_deg):
    # A 6 um filament lying across a 9 um one: one object, two filaments.
    # Each is traced straight through the junction (its branches paired by
    # tangent continuity) and reported as its own ok detection of that
    # object, with its own length (within the 2 % target) and centre.
    rng = np.random.default_rng(21 + angle_deg)
    params = _params()
    for _ in range(3):
        a0 = rng.uniform(0, np.pi)
        long_um = syn.straight_rod(9.0, a0)
        short_um = syn.straight_rod(6.0, a0 + math.radians(angle_deg), center_um=(0.5 * math.cos(a0),
                                                                                0.5 * math.sin(a0)))
        centre = render.image_center_um(params) + rng.uniform(-0.5, 0.5, 2)
        truths = [long_um + centre, short_um + centre]
        img = render.render_frame(truths, params, rng)
        dets = [d for d in detect_filaments(img) if d.status == "ok"]
        assert len(dets) == 2 and dets[0].label == dets[1].label, [(d.label, d.status) for d in dets]
        for truth in truths:
            truth_px = coords.um_to_px(truth, params.pixel_size_um, params.ny)
            dist = [np.mean(np.min(np.hypot(d.points_rc[:, None, 0] - truth_px[None, :, 0],
                                             d.points_rc[:, None, 1] - truth_px[None, :, 1]), axis=1))
                    for d in dets]
            det = dets[int(np.argmin(dist))]
            assert min(dist) < 1.0
            assert _errors(truth, det, params)["L"] < 0.02
