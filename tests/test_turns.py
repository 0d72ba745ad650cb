"""Tests of actintrack.turns on kinematic sequences of known truth.

Every sequence is built here from analytic shapes (straight rods, circular
arcs, hairpins and S shapes made of straight pieces and semicircles), so chi,
E, the fold radius R and the snaking speed V are known exactly:

- tumble: a straight rod on a Jeffery orbit (aspect ratio 8) in shear
  U = gamma y e_x, tan(theta) = tan(psi) / r_e with psi decreasing at
  gamma r_e / (r_e^2 + 1); chi sweeps (-pi/2, pi/2].
- C: the same rotation, while in the compressional quadrant the rod bends into
  a circular arc of turning Theta_max sin^2(2 chi) (E = Theta^2 / 2).
- U: a J forms at one end (a fold of arclength pi R whose turning grows to
  pi, the arm tilting to +phi0, in the extensional quadrant as in the
  paper's J shape), the fold travels along the filament at V
  (tank-treading: L_ee^2 = (L - pi R - 2 V t)^2 + (2R)^2 exactly), and
  unwinds at the other end; the filament ends up reversed.
- S: two folds of opposite sign form at both ends and travel inwards at V
  each (L_ee changes at 4 V, vertical offset 4 R), merge and unwind.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import simulation
from actintrack import process, render, shape
from actintrack.errors import ActintrackError
from actintrack.tables import (TURNS_COLUMNS, centerlines_table,
                               empty_frame_row, frame_row, frames_table, read_table)
from actintrack.turns import (REGIMES, TURN_EXTRA_COLUMNS, TurnParams, classify_turns,
                              find_folds, find_turns, turns_summary, write_turns)

SHEAR_RATE = 2.0  # 1/s: time_s = strain / SHEAR_RATE
N_POINTS = 121


# --------------------------------------------------------------------------
# analytic shapes
# --------------------------------------------------------------------------

def ramp(x):
    return np.clip(x, 0.0, 1.0)


def from_tangent(theta_fn, length, n=N_POINTS, rotate=0.0, center=(0.0, 0.0)):
    """Polyline of n points whose segment directions are theta_fn(s_mid).

    Each segment of length L/(n-1) points along the tangent angle at its
    midpoint, so the polyline is inextensible with contour length L.
    """
    h = length / (n - 1)
    s_mid = (np.arange(n - 1) + 0.5) * h
    theta = theta_fn(s_mid) + rotate
    r = np.zeros((n, 2))
    r[1:, 0] = np.cumsum(h * np.cos(theta))
    r[1:, 1] = np.cumsum(h * np.sin(theta))
    return r - shape.center_of_mass(r) + np.asarray(center)


def straight(length, angle):
    return from_tangent(lambda s: np.zeros_like(s), length, rotate=angle)


def arc(length, angle, turning):
    """Circular arc of total turning `turning` whose chord points along `angle`."""
    return from_tangent(lambda s: turning * (s / length - 0.5), length, rotate=angle)


# --------------------------------------------------------------------------
# kinematic sequences: list of (strain, centreline)
# --------------------------------------------------------------------------

def jeffery_angle(strain, aspect=8.0, psi0=0.3):
    """Unwrapped rod angle on a Jeffery orbit (clockwise for gamma > 0)."""
    psi = psi0 - strain * aspect / (aspect**2 + 1)
    return np.unwrap(np.arctan2(np.sin(psi), aspect * np.cos(psi)))


def tumble_sequence(length=8.0, n_flips=3, d_strain=0.2, bend=0.0):
    """Rod (bend = 0) or C buckle (bend = Theta_max) tumbling n_flips times.

    The orbit starts and ends aligned with the flow (psi = 0.3 and
    psi = 0.3 - n_flips pi - 0.6), so every flip is complete.
    """
    aspect = 8.0
    total = (n_flips * math.pi + 0.6) * (aspect**2 + 1) / aspect
    strain = np.arange(0.0, total, d_strain)
    theta = jeffery_angle(strain, aspect)
    seq = []
    for g, th in zip(strain, theta):
        chi = (th + math.pi / 2) % math.pi - math.pi / 2
        turning = bend * math.sin(2 * chi) ** 2 if -math.pi / 2 < chi < 0 else 0.0
        seq.append((g, arc(length, th, turning) if turning else straight(length, th)))
    return seq


def u_turn_theta(length, radius, phase, tau_or_sf):
    """Tangent angle of the U-turn shapes (see module docstring)."""
    fold = math.pi * radius
    if phase == "form":  # fold at the B end, turning tau growing to pi
        return lambda s: tau_or_sf * ramp((s - (length - fold)) / fold)
    if phase == "travel":  # fold at material position s_f
        return lambda s: math.pi * ramp((s - tau_or_sf) / fold)
    if phase == "exit":  # fold at the A end unwinding, the rest points along pi
        return lambda s: math.pi - tau_or_sf * (1 - ramp(s / fold))
    raise ValueError(phase)


def u_turn_sequence(length=20.0, radius=1.0, speed=1.5, phi0=0.3, d_strain=0.1,
                    quiet=4.0, form=3.0, exit_=3.0):
    """A U turn; speed V is in um per strain unit (um/s = speed * SHEAR_RATE)."""
    fold = math.pi * radius
    travel = (length - fold) / speed
    seq = []
    g = 0.0
    t_end = quiet + form + travel + exit_ + quiet
    while g <= t_end + 1e-9:
        t = g
        if t < quiet:
            r = straight(length, 0.0)
        elif t < quiet + form:
            x = (t - quiet) / form
            tilt = phi0 * min(1.0, 2 * x)  # tilted fully by mid-formation
            r = from_tangent(u_turn_theta(length, radius, "form", math.pi * x), length, rotate=tilt)
        elif t < quiet + form + travel:
            x = (t - quiet - form) / travel
            tilt = phi0 * max(0.0, 1 - x / 0.3)  # aligns during the first 30 % of travel
            s_f = (length - fold) - speed * (t - quiet - form)
            r = from_tangent(u_turn_theta(length, radius, "travel", s_f), length, rotate=tilt)
        elif t < quiet + form + travel + exit_:
            x = (t - quiet - form - travel) / exit_
            r = from_tangent(u_turn_theta(length, radius, "exit", math.pi * (1 - x)), length)
        else:
            r = straight(length, math.pi)
        seq.append((g, r))
        g += d_strain
    return seq


def s_turn_sequence(length=30.0, radius=1.0, speed=1.5, d_strain=0.1, quiet=4.0, form=3.0,
                    exit_=3.0):
    """An S turn: folds of opposite sign from both ends, travelling inwards at V each."""
    fold = math.pi * radius
    travel = (length - 2 * fold) / (2 * speed)
    seq = []
    g = 0.0
    t_end = quiet + form + travel + exit_ + quiet
    while g <= t_end + 1e-9:
        t = g
        if t < quiet:
            r = straight(length, 0.0)
        elif t < quiet + form:
            x = (t - quiet) / form
            tau = math.pi * x
            r = from_tangent(lambda s: tau * (1 - ramp(s / fold))
                             + tau * ramp((s - (length - fold)) / fold), length)
        elif t < quiet + form + travel:
            d = speed * (t - quiet - form)
            s1, s2 = d, length - fold - d
            r = from_tangent(lambda s: math.pi * (1 - ramp((s - s1) / fold))
                             + math.pi * ramp((s - s2) / fold), length)
        elif t < quiet + form + travel + exit_:
            x = (t - quiet - form - travel)  / exit_
            a = math.pi * (1 - x)
            s1 = (length - 2 * fold) / 2
            tent = lambda s: ramp((s - s1) / fold) - ramp((s - s1 - fold) / fold)  # noqa: E731
            r = from_tangent(lambda s: math.pi - a * tent(s), length)
        else:
            r = straight(length, math.pi)
        seq.append((g, r))
        g += d_strain
    return seq


# --------------------------------------------------------------------------
# tables from sequences, with noise and gaps
# --------------------------------------------------------------------------

def tables_from_sequence(seq, *, position_noise=0.0, observable_noise=False, drop=(), seed=0,
                         drift=(3.0, 0.0), time=True, strain=True):
    """Frames and centrelines tables for filament 0 of a sequence.

    position_noise: standard deviation (um) added to each centreline point.
    observable_noise: add noise to the frames table's observables after the
    shape measurement (chi +- 0.03 rad, E + 0.15 |N|, omega - 0.01 |N|,
    L_ee * (1 +- 0.01)), as a real pipeline's estimates would carry.
    drop: frame numbers whose shape is missing (status no_filament, NaN).
    """
    rng = np.random.default_rng(seed)
    rows, pieces = [], []
    for frame, (g, r) in enumerate(seq):
        g_col = g if strain else float("nan")
        t_col = g / SHEAR_RATE if time else float("nan")
        if frame in drop:
            rows.append(empty_frame_row(frame, 0, "no_filament", time_s=t_col, strain=g_col))
            continue
        r = r + np.asarray(drift) * g
        if position_noise:
            r = r + rng.normal(0.0, position_noise, r.shape)
        rows.append(frame_row(frame, 0, r, time_s=t_col, strain=g_col, lp_um=17.0))
        pieces.append((frame, r))
    frames = frames_table(rows)
    if observable_noise:
        ok = frames["status"] == "ok"
        n = int(ok.sum())
        chi = frames.loc[ok, "chi_rad"].to_numpy() + rng.normal(0, 0.03, n)
        frames.loc[ok, "chi_rad"] = (chi + math.pi / 2) % math.pi - math.pi / 2
        frames.loc[ok, "energy"] += 0.15 * np.abs(rng.normal(0, 1, n))
        frames.loc[ok, "omega"] = np.clip(frames.loc[ok, "omega"] - 0.01 * np.abs(rng.normal(0, 1, n)), 0, 1)
        frames.loc[ok, "end_to_end_um"] *= 1 + rng.normal(0, 0.01, n)
    return frames, centerlines_from_pieces(pieces)


def centerlines_from_pieces(pieces):
    """Centrelines table (the columns of tables.centerline_rows) in one go."""
    if not pieces:
        return centerlines_table([])
    n = [len(r) for _, r in pieces]
    xy = np.concatenate([r for _, r in pieces])
    return pd.DataFrame({
        "frame": np.repeat([f for f, _ in pieces], n),
        "filament": 0,
        "point": np.concatenate([np.arange(k) for k in n]),
        "s_um": np.concatenate([shape.arclength(r) for _, r in pieces]),
        "x_um": xy[:, 0],
        "y_um": xy[:, 1],
    })


def thermal_tumble_sequence(length=8.5, lp=34.0, bend=0.0, seed=0, n_flips=3, d_strain=0.2):
    """Tumbling (bend = 0) or C-buckling rod carrying equilibrium thermal shapes.

    Each frame draws independent tangent-angle modes 1-5 with
    <a_n^2> = (L / lp) / (n pi)^2 (2D equipartition), as frames much longer
    apart than the mode-1 relaxation time would show them.
    """
    rng = np.random.default_rng(seed)
    aspect = 8.0
    total = (n_flips * math.pi + 0.6) * (aspect**2 + 1) / aspect
    strain = np.arange(0.0, total, d_strain)
    theta = jeffery_angle(strain, aspect)
    n = np.arange(1, 6)
    seq = []
    for g, th in zip(strain, theta):
        chi = (th + math.pi / 2) % math.pi - math.pi / 2
        turning = bend * math.sin(2 * chi) ** 2 if -math.pi / 2 < chi < 0 else 0.0
        a = rng.normal(0.0, np.sqrt(length / lp) / (n * math.pi))

        def tangent(s, a=a, turning=turning):
            modes = np.cos(np.outer(n, s / length) * math.pi)
            return turning * (s / length - 0.5) + np.sqrt(2) * (a[:, None] * modes).sum(axis=0)

        seq.append((g, from_tangent(tangent, length, rotate=th)))
    return seq


def mid_travel_energy(length, radius):
    """E / (B/L) of the U-turn hairpin as sampled here (N_POINTS points).

    The polyline smears each fold edge over one segment, so E is 4 % below
    pi L / (2 R) at N = 121; the energy measure of R is checked against the
    energy of the shapes actually fed in.
    """
    r = from_tangent(u_turn_theta(length, radius, "travel", 0.4 * length), length)
    return shape.bending_energy(r)


def mid_travel_energy_s(length, radius):
    """E / (B/L) of the S shape as sampled here, folds halfway in."""
    fold = math.pi * radius
    s1, s2 = 0.25 * (length - 2 * fold), length - fold - 0.25 * (length - 2 * fold)
    r = from_tangent(lambda s: math.pi * (1 - ramp((s - s1) / fold))
                     + math.pi * ramp((s - s2) / fold), length)
    return shape.bending_energy(r)


SEQUENCES = {
    "tumble": (lambda: tumble_sequence(), 3),
    "C": (lambda: tumble_sequence(bend=2.5), 3),
    "U": (lambda: u_turn_sequence(), 1),
    "S": (lambda: s_turn_sequence(), 1),
}


# --------------------------------------------------------------------------
# folds on single shapes
# --------------------------------------------------------------------------

def test_find_folds_measure_semicircular_folds():
    length, radius = 20.0, 1.2
    fold = math.pi * radius
    j_shape = from_tangent(u_turn_theta(length, radius, "form", math.pi), length)
    hairpin = from_tangent(u_turn_theta(length, radius, "travel", 7.0), length)
    s1, s2 = 5.0, length - fold - 5.0
    s_shape = from_tangent(lambda s: math.pi * (1 - ramp((s - s1) / fold))
                           + math.pi * ramp((s - s2) / fold), length)
    # The fold edges are known to within one segment (h = L/120 = 0.17 um),
    # which the half-maximum interpolation reduces to well under 1 %.
    for r, expected_starts in [(j_shape, [length - fold]), (hairpin, [7.0])]:
        folds = find_folds(r)
        assert len(folds) == 1
        assert folds[0].turning_rad == pytest.approx(math.pi, rel=0.01)
        assert folds[0].length_um == pytest.approx(fold, rel=0.01)
        assert folds[0].s_start_um == pytest.approx(expected_starts[0], abs=0.1)
    folds = find_folds(s_shape)
    assert len(folds) == 2
    assert folds[0].turning_rad == pytest.approx(-math.pi, rel=0.01)
    assert folds[1].turning_rad == pytest.approx(math.pi, rel=0.01)
    assert [f.length_um for f in folds] == pytest.approx([fold, fold], rel=0.01)


def test_find_folds_none_on_straight_noisy_or_gently_bent_filaments():
    rng = np.random.default_rng(3)
    noisy = straight(20.0, 0.4) + rng.normal(0, 0.01, (N_POINTS, 2))
    assert find_folds(noisy) == []
    # A C arc turning by pi/2 spreads its turning over the whole length: it
    # reaches the turning threshold only just, so a gentler one is no fold.
    assert find_folds(arc(20.0, 0.0, 1.2)) == []


# --------------------------------------------------------------------------
# classification of each kind of sequence
# --------------------------------------------------------------------------

@pytest.mark.parametrize("kind", list(SEQUENCES))
def test_clean_sequences_are_classified(kind):
    build, n_turns = SEQUENCES[kind]
    frames, lines = tables_from_sequence(build())
    turns = classify_turns(frames, lines)
    assert list(turns.columns) == TURNS_COLUMNS + TURN_EXTRA_COLUMNS
    assert list(turns["regime"]) == [kind] * n_turns
    assert turns["complete"].all()
    # The turns tile the data: each starts where the previous one ended.
    assert turns["frame_start"].iloc[0] == 0
    assert turns["frame_end"].iloc[-1] == len(frames) - 1
    assert (turns["frame_start"].iloc[1:].to_numpy() == turns["frame_end"].iloc[:-1].to_numpy()).all()
    if kind in ("tumble", "C"):
        # chi sweeps (-pi/2, pi/2]; sampled every 0.2 strain units the
        # extremes are missed by up to the step of chi near the gradient
        # direction (0.1 rad each side here).
        assert (turns["delta_chi_rad"] > math.pi - 0.25).all()
        assert (turns["half_turns"] == -1).all()  # clockwise, as shear with +y gradient turns it
    else:
        assert (turns["delta_chi_rad"] < math.pi / 2).all()
        assert (turns["half_turns"] == 0).all()
        assert turns["ee_rotation_rad"].abs().iloc[0] == pytest.approx(math.pi, abs=0.05)
    if kind == "C":
        # Theta_max = 2.5 is reached when chi = -pi/4 is sampled: E = 3.125.
        assert turns["max_energy"].to_numpy() == pytest.approx(2.5**2 / 2, rel=0.02)
    if kind == "tumble":
        assert (turns["max_energy"] < 1e-6).all() and (turns["min_omega"] > 0.999).all()


@pytest.mark.parametrize("kind", list(SEQUENCES))
def test_noisy_sequences_with_short_gaps_are_classified(kind):
    build, n_turns = SEQUENCES[kind]
    seq = build()
    turns0 = classify_turns(*tables_from_sequence(seq))
    # Drop frames inside every event, where the extremes are: 2 consecutive
    # frames in the middle, and 3 more near the start of the long (U, S)
    # events; a tumble's flip lasts only 9 samples here, and with 5 of them
    # gone it would rightly be unclassified (min_ok_fraction).
    drop = set()
    for a, b in zip(turns0["event_frame_start"], turns0["event_frame_end"]):
        mid = (a + b) // 2
        drop |= {mid, mid + 1}
        if b - a > 30:
            drop |= {a + 5, a + 6, a + 7}
    frames, lines = tables_from_sequence(seq, position_noise=0.003, observable_noise=True,
                                         drop=drop, seed=11)
    turns = classify_turns(frames, lines)
    assert list(turns["regime"]) == [kind] * n_turns
    assert (turns["n_missing_frames"] >= 2).all()


@pytest.mark.parametrize("radius, speed, phi0", [(0.7, 1.0, 0.2), (1.0, 1.5, 0.3), (1.5, 2.5, 0.45)])
def test_u_turn_recovers_fold_radius_snaking_speed_and_tilt(radius, speed, phi0):
    length = 20.0
    seq = u_turn_sequence(length=length, radius=radius, speed=speed, phi0=phi0)
    frames, lines = tables_from_sequence(seq, position_noise=0.003, observable_noise=True, seed=5)
    (turn,) = classify_turns(frames, lines).itertuples()
    assert turn.regime == "U" and turn.n_folds == 1
    # Geometric R = delta_s / pi: 3 % covers the centreline noise (3 nm per
    # point) after the 0.3 um curvature smoothing; exact without noise.
    assert turn.fold_radius_um == pytest.approx(radius, rel=0.03)
    assert turn.fold_length_um == pytest.approx(math.pi * radius, rel=0.03)
    # Tilt of the J at onset: the arm is straight, so only the noise of
    # its axis counts (a few mrad); 0.02 rad.
    assert turn.phi_rad == pytest.approx(phi0, abs=0.02)
    # The hairpin law is exact during travel; 1.5 % covers the 1 % noise
    # put on L_ee.
    assert turn.v_snake_um_s == pytest.approx(speed * SHEAR_RATE, rel=0.015)
    assert turn.v_snake_um_per_strain == pytest.approx(speed, rel=0.015)
    # The fold holds the energy: the plateau mean (raw, as in the paper)
    # less the straight filament's noise floor is the hairpin's energy. The
    # formation and exit frames within 15 % of the plateau pull its mean
    # down by up to ~1 %, the noise floor varies by ~1 %; 3 %.
    assert turn.max_energy - turn.baseline_energy == pytest.approx(
        mid_travel_energy(length, radius), rel=0.03)


def test_energy_radius_matches_the_energy_of_the_fold():
    length, radius = 20.0, 1.0
    frames, lines = tables_from_sequence(u_turn_sequence(length=length, radius=radius),
                                         observable_noise=True, seed=2)
    (turn,) = classify_turns(frames, lines).itertuples()
    # R = B pi / (2 <E>) = pi L / (2 E) in units of B/L; against the energy of
    # the shapes fed in (see mid_travel_energy), 2 % for the plateau's
    # formation frames and the noise added to E (+0.15 |N|, then subtracted
    # as the quiet baseline).
    expected = math.pi * length / (2 * mid_travel_energy(length, radius))
    assert turn.fold_radius_energy_um == pytest.approx(expected, rel=0.02)
    # ... and within the discretisation (4 %) plus that of the true radius.
    assert turn.fold_radius_energy_um == pytest.approx(radius, rel=0.08)


def test_s_turn_recovers_fold_radius_and_snaking_speed():
    length, radius, speed = 30.0, 0.8, 1.2
    frames, lines = tables_from_sequence(
        s_turn_sequence(length=length, radius=radius, speed=speed),
        position_noise=0.003, observable_noise=True, seed=8)
    (turn,) = classify_turns(frames, lines).itertuples()
    assert turn.regime == "S" and turn.n_folds == 2
    assert turn.fold_radius_um == pytest.approx(radius, rel=0.03)
    # L_ee changes at 4 V in an S turn (two strands grow, the middle shrinks at 2 V).
    assert turn.v_snake_um_per_strain == pytest.approx(speed, rel=0.015)
    assert math.isnan(turn.phi_rad)
    # Two folds: twice the energy of a U turn with the same fold (the
    # paper's signature). Against the sampled shapes' energy, 4 % as for U;
    # the 10 segments per fold here put that energy 8 % below
    # 2 pi L / (2 R), and the energy radius as far above R.
    assert turn.max_energy - turn.baseline_energy == pytest.approx(
        mid_travel_energy_s(length, radius), rel=0.04)
    expected = 2 * math.pi * length / (2 * mid_travel_energy_s(length, radius))
    assert turn.fold_radius_energy_um == pytest.approx(expected, rel=0.04)


def s_buckled_flip_sequence(length=10.0, fold_turning=3.0, d_strain=0.2):
    """A filament flipping on a Jeffery orbit while buckled into two opposite folds (an S shape).

    Each fold turns the tangent by ``fold_turning`` (growing and relaxing
    with the compression, like the C of :func:`tumble_sequence`) over a
    quarter of the length, with a straight part between: the mode-2 buckle
    of a stiff filament in strong flow (mubar/c = 1e4, lp/L = 5 in the
    sweeps: folds of ~3 rad and 0.25-0.3 L).
    """
    aspect = 8.0
    total = (2 * math.pi + 0.6) * (aspect**2 + 1) / aspect
    strain = np.arange(0.0, total, d_strain)
    seq = []
    for g, th in zip(strain, jeffery_angle(strain, aspect)):
        chi = (th + math.pi / 2) % math.pi - math.pi / 2
        turning = fold_turning * math.sin(2 * chi) ** 2 if -math.pi / 2 < chi < 0 else 0.0

        def tangent(s, turning=turning):
            profile = turning * (ramp((s - 0.15 * length) / (0.25 * length))
                                 - ramp((s - 0.6 * length) / (0.25 * length)))
            return profile - profile.mean()

        seq.append((g, from_tangent(tangent, length, rotate=th)))
    return seq


def test_a_flip_buckled_into_two_opposite_folds_is_s_not_c():
    frames, lines = tables_from_sequence(s_buckled_flip_sequence())
    turns = classify_turns(frames, lines)
    assert (turns["half_turns"] == -1).all() and turns["complete"].all() and len(turns) == 2
    # whole-body bending criteria alone would call it C (E far above 1, omega far below 0.85)
    assert (turns["peak_energy"] > 10).all() and (turns["min_omega"] < 0.5).all()
    assert list(turns["regime"]) == ["S", "S"] and (turns["n_folds"] == 2).all()
    # the same flips with folds too weak to be complete (turning < 3 pi / 4) stay a C
    frames, lines = tables_from_sequence(s_buckled_flip_sequence(fold_turning=2.0))
    assert list(classify_turns(frames, lines)["regime"]) == ["C", "C"]


def test_end_to_end_vector_settles_a_flip_whose_axis_jumped():
    # C buckles whose gyration axis is undefined near the gradient direction (as for a compact,
    # floppy shape with omega near 0): across the gap the axis steps by more than
    # max_chi_step_rad (about 1.2 rad here), so the sense of the flip is open from the axis alone.
    frames, lines = tables_from_sequence(tumble_sequence(bend=2.5))
    chi = frames["chi_rad"].to_numpy()
    garbled = frames.assign(chi_rad=np.where(np.abs(chi) > math.pi / 2 - 0.6, np.nan, chi))
    alone = classify_turns(garbled)
    assert len(alone) == 3
    assert (alone["reason"] == "ambiguous_rotation").all() and (alone["regime"] == "unclassified").all()
    # the end-to-end vector (period 2 pi, small steps) settles it: the C buckles are back
    turns = classify_turns(garbled, lines)
    assert list(turns["regime"]) == ["C"] * 3 and (turns["reason"] == "").all()
    # an end-to-end vector that turned the other way does not: mirrored centrelines (x -> -x
    # turns the end-to-end vector by the opposite sense) leave the turns unclassified
    mirrored = lines.assign(x_um=-lines["x_um"])
    other_way = classify_turns(garbled, mirrored)
    assert len(other_way) == 3 and (other_way["regime"] == "unclassified").all()


def test_thermal_shapes_do_not_make_a_tumble_a_c_buckle():
    # Equilibrium shapes at L/lp = 0.25 in every frame (stiffer than the
    # images show them, since a 65 ms exposure averages over many mode-1
    # relaxation times of a short filament). Raw max E rises well above the
    # quiet baseline by thermal tails alone; the omega criterion and the
    # running median keep the tumbles tumbles, while a Theta = 2 rad C
    # buckle on top of the same noise is found.
    for seed in range(2):
        tumble = classify_turns(*tables_from_sequence(thermal_tumble_sequence(seed=seed)))
        assert list(tumble["regime"]) == ["tumble"] * 3
        assert (tumble["max_energy"] - tumble["baseline_energy"] > TurnParams().c_energy_rise).any()
        c_buckle = classify_turns(*tables_from_sequence(thermal_tumble_sequence(bend=2.0, seed=seed)))
        assert list(c_buckle["regime"]) == ["C"] * 3


def test_thermal_reference_keeps_floppy_tumbles_tumbles():
    # Issue 14: at lp/L = 1 (L = 10 um) every frame of a tumbling rod carries
    # equilibrium thermal shapes (modes 1-5, independent between frames).
    # The fixed thresholds alone read nearly all of these flips as C; against
    # the thermal level of the same filament (effective lp/L from its quiet
    # omega, exact equilibrium shapes at the optical resolution) at least 70 %
    # are tumbles (measured 9 of 12 classified over these 4 seeds: with the 95 %
    # thermal quantiles about one flip in 5-10 still passes). A real C buckle
    # (Theta = 3 rad) carrying the same noise stays C.
    with_reference, without, buckles = [], [], []
    for seed in range(4):
        frames, lines = tables_from_sequence(thermal_tumble_sequence(length=10.0, lp=10.0, seed=seed))
        turns = classify_turns(frames, lines)
        assert turns["thermal_lp_over_l"].between(0.7, 1.5).all()  # the effective lp/L found: ~1
        with_reference += [r for r in turns["regime"] if r != "unclassified"]
        without += [r for r in classify_turns(frames, lines, TurnParams(thermal_reference=False))["regime"]
                    if r != "unclassified"]
        frames, lines = tables_from_sequence(thermal_tumble_sequence(length=10.0, lp=10.0, bend=3.0, seed=seed))
        buckles += [r for r in classify_turns(frames, lines)["regime"] if r != "unclassified"]
    assert without.count("C") >= 0.9 * len(without)
    assert with_reference.count("tumble") >= 0.7 * len(with_reference)
    assert buckles and set(buckles) == {"C"}


def test_mixed_sequence_keeps_each_turn_apart():
    tumble = tumble_sequence(n_flips=2)  # ends pointing along +x
    u_turn = u_turn_sequence()  # from +x to -x, sampled twice as densely
    # Rotated by pi, so that its end-to-end vector starts along -x too.
    c_buckle = [(g, -r) for g, r in tumble_sequence(n_flips=1, bend=2.5)]
    seq, offset = [], 0.0
    for part in (tumble, u_turn, c_buckle):
        seq += [(g + offset, r) for g, r in part]
        offset = seq[-1][0] + 0.2
    turns = classify_turns(*tables_from_sequence(seq, observable_noise=True, seed=4))
    assert list(turns["regime"]) == ["tumble", "tumble", "U", "C"]
    assert turns["ee_rotation_rad"].to_numpy() == pytest.approx([-math.pi, -math.pi, math.pi, -math.pi],
                                                                abs=0.1)


# --------------------------------------------------------------------------
# partial turns, gaps, undecided turns
# --------------------------------------------------------------------------

def test_partial_turns_are_marked_and_classified_when_the_frames_decide():
    # Issue 14: a U turn cut while its fold travels is a U (the fold formed at
    # an end and travelled steadily), still marked partial; cut before its J
    # had travelled it is undecided.
    u_turn = u_turn_sequence()
    frames, lines = tables_from_sequence(u_turn[:130])  # ends while the fold travels
    (turn,) = classify_turns(frames, lines).itertuples()
    assert not turn.complete and turn.regime == "U" and turn.reason == "partial_end" and turn.n_folds == 1
    frames, lines = tables_from_sequence(u_turn[:85])  # ends 8 frames into the event: the fold has barely moved
    (turn,) = classify_turns(frames, lines).itertuples()
    assert not turn.complete and turn.regime == "unclassified" and turn.reason == "partial_end"
    # An S turn cut at both ends, its two folds travelling in from both ends: S.
    s_turn = s_turn_sequence()
    (turn,) = classify_turns(*tables_from_sequence(s_turn[85:140])).itertuples()  # event: frames 73-146
    assert not turn.complete and turn.reason == "partial" and turn.regime == "S" and turn.n_folds == 2
    # A tumble cut after its flip (band to band seen, the quiet end missing): a tumble.
    tumble = tumble_sequence(n_flips=1)
    full = classify_turns(*tables_from_sequence(tumble))
    stop = int(full["event_frame_end"].iloc[0]) + 1
    (turn,) = classify_turns(*tables_from_sequence(tumble[:stop])).itertuples()
    assert not turn.complete and turn.reason == "partial_end" and turn.regime == "tumble"
    c_buckle = tumble_sequence(n_flips=1, bend=2.5)
    (turn,) = classify_turns(*tables_from_sequence(c_buckle[:stop])).itertuples()
    assert not turn.complete and turn.regime == "C"
    # ... and the same flip mirrored (counter-clockwise: not what this flow does) is not classified.
    mirrored = [(g, r * np.array([1.0, -1.0])) for g, r in tumble[:stop]]
    (turn,) = classify_turns(*tables_from_sequence(mirrored)).itertuples()
    assert turn.regime == "unclassified"

    tumble = tumble_sequence()
    full = classify_turns(*tables_from_sequence(tumble))
    start = int(full["event_frame_start"].iloc[0]) + 3  # starts in the middle of the first flip
    turns = classify_turns(*tables_from_sequence(tumble[start:]))
    assert list(turns["regime"]) == ["unclassified", "tumble", "tumble"]
    assert list(turns["complete"]) == [False, True, True]
    assert turns["reason"].iloc[0] == "partial_start"


def test_long_gap_makes_partial_turns():
    tumble = tumble_sequence()
    full = classify_turns(*tables_from_sequence(tumble))
    a, b = int(full["event_frame_start"].iloc[1]), int(full["event_frame_end"].iloc[1])
    # Out of focus from the start of the second flip until after it: the
    # flip is cut at its start, and the data resume in a quiet state.
    turns = classify_turns(*tables_from_sequence(tumble, drop=set(range(a + 2, b + 5))))
    assert list(turns["regime"]) == ["tumble", "unclassified", "tumble"]
    assert list(turns["reason"]) == ["", "partial_end", ""]
    # A 4-frame gap (> max_gap_frames = 3) in the middle of the flip: both
    # halves are partial.
    mid = (a + b) // 2
    turns = classify_turns(*tables_from_sequence(tumble, drop=set(range(mid, mid + 4))))
    assert list(turns["regime"]) == ["tumble", "unclassified", "unclassified", "tumble"]
    assert list(turns["reason"]) == ["", "partial_end", "partial_start", ""]
    summary = turns_summary(turns).set_index("regime")
    assert summary.loc["tumble", "n_turns"] == 2 and summary.loc["unclassified", "n_turns"] == 0
    assert turns_summary(turns, include_partial=True).set_index("regime").loc["unclassified", "n_turns"] == 2
    # With 3 missing frames the gap is bridged and the flip is whole.
    turns = classify_turns(*tables_from_sequence(tumble, drop=set(range(mid, mid + 3))))
    assert list(turns["regime"]) == ["tumble"] * 3


def test_sparse_turn_is_unclassified():
    tumble = tumble_sequence()
    full = classify_turns(*tables_from_sequence(tumble))
    a, b = int(full["frame_start"].iloc[1]), int(full["frame_end"].iloc[1])
    drop = set(range(a + 1, b, 2)) | set(range(a + 2, b, 4))  # 3 of 4 frames missing
    turns = classify_turns(*tables_from_sequence(tumble, drop=drop))
    assert list(turns["regime"]) == ["tumble", "unclassified", "tumble"]
    assert turns["reason"].iloc[1] == "gaps" and turns["complete"].iloc[1]


def test_undersampled_flip_is_not_a_u_turn():
    # One sample every 2 strain units: the fast flip is seen on one sample.
    frames, lines = tables_from_sequence(tumble_sequence(d_strain=2.0))
    turns = classify_turns(frames, lines)
    assert len(turns) == 3
    assert set(turns["regime"]) <= {"tumble", "unclassified"}
    assert (turns.loc[turns["regime"] == "unclassified", "reason"] == "undersampled").all()


def test_fold_that_retracts_is_not_a_u_turn():
    length, radius, speed = 20.0, 1.0, 1.5
    fold = math.pi * radius
    seq = []
    g = 0.0
    for _ in range(30):
        seq.append((g, straight(length, 0.0)))
        g += 0.1
    for tau in np.linspace(0, math.pi, 20):
        seq.append((g, from_tangent(u_turn_theta(length, radius, "form", tau), length)))
        g += 0.1
    # The fold travels to 30 % of the length and back, then unwinds where it formed.
    path = np.concatenate([np.linspace(length - fold, 0.3 * length, 60),
                           np.linspace(0.3 * length, length - fold, 60)])
    for s_f in path:
        seq.append((g, from_tangent(u_turn_theta(length, radius, "travel", s_f), length)))
        g += 0.1
    for tau in np.linspace(math.pi, 0, 20):
        seq.append((g, from_tangent(u_turn_theta(length, radius, "form", tau), length)))
        g += 0.1
    for _ in range(30):
        seq.append((g, straight(length, 0.0)))
        g += 0.1
    (turn,) = classify_turns(*tables_from_sequence(seq)).itertuples()
    assert turn.min_end_to_end_ratio < 0.5
    assert turn.regime == "unclassified" and turn.reason == "fold_retracted"
    assert abs(turn.ee_rotation_rad) < 0.1


def test_noise_around_thresholds_makes_no_events():
    # An aligned rod whose chi noise crosses the band edge (pi/4) and whose
    # L_ee/L wanders between lee_fold and lee_recover: hysteresis means no
    # event, so no turn.
    # (Independent chi noise of that size would be a real random walk of
    # the axis: a step from -1.3 to +1.3 rad is a 0.54 rad rotation through
    # the gradient direction. So chi wanders smoothly, plus small noise.)
    rng = np.random.default_rng(9)
    frames, lines = tables_from_sequence([(0.1 * i, straight(10.0, 0.0)) for i in range(300)])
    chi = 1.1 * np.sin(np.arange(len(frames)) / 7.0) + rng.normal(0, 0.05, len(frames))
    frames["chi_rad"] = chi
    frames["end_to_end_um"] = frames["length_um"] * rng.uniform(0.55, 0.95, len(frames))
    assert (np.abs(chi) > math.pi / 4).sum() > 30
    assert (frames["end_to_end_um"] < 0.75 * frames["length_um"]).sum() > 100
    # The data may start or end in a non-quiet sample (a partial turn); no
    # complete turn may appear.
    turns = classify_turns(frames, lines)
    assert len(turns) <= 2 and not turns["complete"].any()
    assert (turns["reason"].str.startswith("partial")).all()
    assert not find_turns(frames)["complete"].any()


def test_u_turn_without_centerlines_is_unclassified_but_flips_are_not():
    u_frames, _ = tables_from_sequence(u_turn_sequence())
    (turn,) = classify_turns(u_frames).itertuples()
    assert turn.regime == "unclassified" and turn.reason == "no_centerlines"
    assert turn.delta_chi_rad < math.pi / 2 and turn.min_end_to_end_ratio < 0.2
    c_frames, _ = tables_from_sequence(tumble_sequence(bend=2.5))
    assert list(classify_turns(c_frames)["regime"]) == ["C"] * 3


# --------------------------------------------------------------------------
# tables: empty input, clocks, filaments, bad input, summary, writing
# --------------------------------------------------------------------------

def test_no_ok_rows_give_an_empty_turns_table():
    rows = [empty_frame_row(f, 0, "no_filament") for f in range(20)]
    for frames in (frames_table(rows), frames_table([])):
        turns = classify_turns(frames)
        assert len(turns) == 0
        assert list(turns.columns) == TURNS_COLUMNS + TURN_EXTRA_COLUMNS
        assert len(find_turns(frames)) == 0
    summary = turns_summary(classify_turns(frames_table(rows)))
    assert list(summary["regime"]) == list(REGIMES)
    assert (summary["n_turns"] == 0).all()


def test_clock_falls_back_from_strain_to_time_to_frame():
    seq = u_turn_sequence()
    with_strain = classify_turns(*tables_from_sequence(seq)).iloc[0]
    time_only = classify_turns(*tables_from_sequence(seq, strain=False)).iloc[0]
    neither = classify_turns(*tables_from_sequence(seq, strain=False, time=False)).iloc[0]
    for turn in (time_only, neither):
        assert turn["regime"] == "U"
        assert (turn["frame_start"], turn["frame_end"]) == (with_strain["frame_start"], with_strain["frame_end"])
        assert math.isnan(turn["strain_start"]) and math.isnan(turn["v_snake_um_per_strain"])
    assert time_only["v_snake_um_s"] == pytest.approx(with_strain["v_snake_um_s"], rel=1e-9)
    assert math.isnan(neither["v_snake_um_s"])
    assert with_strain["strain_end"] == pytest.approx(seq[int(with_strain["frame_end"])][0])


def test_other_filaments_are_ignored():
    tumble_frames, tumble_lines = tables_from_sequence(tumble_sequence())
    u_frames, u_lines = tables_from_sequence(u_turn_sequence())
    u_frames["filament"] = 1
    u_lines["filament"] = 1
    frames = pd.concat([tumble_frames, u_frames], ignore_index=True)
    lines = pd.concat([tumble_lines, u_lines], ignore_index=True)
    assert list(classify_turns(frames, lines)["regime"]) == ["tumble"] * 3
    other = classify_turns(frames, lines, filament=1)
    assert list(other["regime"]) == ["U"] and (other["filament"] == 1).all()


def test_bad_input_raises_one_line_errors():
    frames, _ = tables_from_sequence(tumble_sequence()[:50])
    with pytest.raises(ActintrackError, match="chi_rad"):
        classify_turns(frames.drop(columns=["chi_rad"]))
    with pytest.raises(ActintrackError, match="more than one ok row"):
        classify_turns(pd.concat([frames, frames.iloc[:3]]))
    with pytest.raises(ActintrackError, match="lee_fold"):
        TurnParams(lee_fold=0.9)
    with pytest.raises(ActintrackError, match="regime"):
        turns_summary(pd.DataFrame({"turn": [0]}))


def test_summary_gives_order_parameters_per_regime():
    tumble = classify_turns(*tables_from_sequence(tumble_sequence()))
    c_buckle = classify_turns(*tables_from_sequence(tumble_sequence(bend=2.5)))
    u_turn = classify_turns(*tables_from_sequence(u_turn_sequence(speed=1.5)))
    summary = turns_summary(pd.concat([tumble, c_buckle, u_turn], ignore_index=True)).set_index("regime")
    assert list(summary.index) == list(REGIMES)
    assert summary["n_turns"].to_dict() == {"tumble": 3, "C": 3, "U": 1, "S": 0, "unclassified": 0}
    assert summary.loc["U", "fraction"] == pytest.approx(1 / 7)
    assert summary.loc["C", "max_energy_mean"] == pytest.approx(2.5**2 / 2, rel=0.02)
    assert summary.loc["tumble", "min_omega_mean"] == pytest.approx(1.0, abs=1e-6)
    assert summary.loc["U", "v_snake_um_s_mean"] == pytest.approx(1.5 * SHEAR_RATE, rel=0.01)
    assert math.isnan(summary.loc["U", "v_snake_um_s_std"])  # one turn: no spread
    assert math.isnan(summary.loc["S", "max_energy_mean"])


@pytest.mark.parametrize("parquet", [False, True])
def test_write_turns_round_trip(tmp_path, parquet):
    frames, lines = tables_from_sequence(s_turn_sequence())
    path = write_turns(frames, lines, tmp_path / "out", "movie", parquet=parquet)
    assert path == tmp_path / "out" / ("movie_turns.parquet" if parquet else "movie_turns.csv")
    back = read_table(path)
    assert list(back.columns) == TURNS_COLUMNS + TURN_EXTRA_COLUMNS
    assert list(back["regime"]) == ["S"]
    assert back["fold_radius_um"].iloc[0] == pytest.approx(1.0, rel=0.01)


def test_params_are_frozen_and_serialisable():
    params = TurnParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.lee_fold = 0.4
    assert dataclasses.asdict(params)["chi_band_rad"] == pytest.approx(math.pi / 4)


# --------------------------------------------------------------------------
# rendered sample movies (sample_data/) and simulations
# --------------------------------------------------------------------------

SAMPLE_DIR = Path(__file__).resolve().parents[1] / "sample_data"
SAMPLES = {"tumbling_rod": "tumble", "c_buckle": "C", "u_turn": "U"}


def sample_truth(stem):
    import json

    frames_path = SAMPLE_DIR / f"{stem}_truth_frames.csv"
    if not frames_path.exists():
        pytest.skip(f"{frames_path} is absent (sample_data/make_samples.py makes it)")
    meta = json.loads((SAMPLE_DIR / f"{stem}_truth_meta.json").read_text())
    return (read_table(frames_path), read_table(SAMPLE_DIR / f"{stem}_truth_centerlines.csv"),
            meta["shape_parameters"])


@pytest.mark.parametrize("stem", list(SAMPLES))
def test_sample_truth_tables_are_classified(stem):
    frames, lines, truth = sample_truth(stem)
    (turn,) = classify_turns(frames, lines).itertuples()
    assert turn.complete and turn.regime == SAMPLES[stem]
    if stem == "u_turn":
        radius, speed = abs(truth["radius_um"]), truth["snake_speed_um_s"]
        # Exact semicircle on a 61-point polyline: delta_s within 1 %.
        assert turn.fold_radius_um == pytest.approx(radius, rel=0.01)
        # The fold travels at constant V on the truth: 0.5 %.
        assert turn.v_snake_um_s == pytest.approx(speed, rel=0.005)
        # Straight along +x when the J forms: no tilt.
        assert turn.phi_rad == pytest.approx(0.0, abs=0.01)
        # The README: the polyline's energy sits 3.5-4 % below pi L / (2R),
        # so the energy radius reads about 0.83 um.
        assert turn.fold_radius_energy_um == pytest.approx(radius / 0.96, rel=0.015)


@pytest.fixture(scope="module")
def processed_samples(tmp_path_factory):
    results = {}
    for stem in SAMPLES:
        movie = SAMPLE_DIR / f"{stem}.tif"
        if not movie.exists():
            pytest.skip(f"{movie} is absent (sample_data/make_samples.py makes it)")
        out = tmp_path_factory.mktemp(stem)
        res = process.process_movie(movie, out=out, quiet=True, overlay=False)
        results[stem] = (res.frames, res.centerlines)
    return results


@pytest.mark.parametrize("stem", list(SAMPLES))
def test_rendered_movies_are_classified_like_their_truth(processed_samples, stem):
    frames, lines = processed_samples[stem]
    truth = classify_turns(*sample_truth(stem)[:2]).iloc[0]
    (turn,) = classify_turns(frames, lines).itertuples()
    assert turn.complete and turn.regime == SAMPLES[stem]
    # Same flip, sampled at the same frames: chi from the image centreline is
    # good to a few 10 mrad.
    assert turn.delta_chi_rad == pytest.approx(truth["delta_chi_rad"], abs=0.1)
    if stem == "u_turn":
        # The image centreline (PSF 1.3 px, SNR 10) smooths the fold a
        # little: 2.8 % measured; 5 %.
        assert turn.fold_radius_um == pytest.approx(truth["fold_radius_um"], rel=0.05)
        # V from L_ee, which the pipeline measures to ~0.05 um: 2 %.
        assert turn.v_snake_um_s == pytest.approx(truth["v_snake_um_s"], rel=0.02)
        assert turn.phi_rad == pytest.approx(0.0, abs=0.05)


def _simulate_tables(mubar_over_c, duration, lp_over_l, seed):
    c = 15.0
    params = simulation.SimulationParams(
        mubar=mubar_over_c * c, lp_over_l=lp_over_l, c=c, n_points=32, duration=duration,
        output_interval=0.1, seed=seed, initial_angle_deg=10.0, length_um=10.0)
    traj = simulation.simulate(params)
    return traj.frames_table(), traj.centerlines_table()


def test_simulated_tumbles_and_c_buckles_are_classified():
    # Weak noise (lp/L = 10), N = 32, c = 15. Below the C-mode threshold
    # mubar/c = 306.4 the filament tumbles; at 1000 it buckles into a C on
    # every flip (paper notes: max E ~ 5, min L_ee/L ~ 0.6 there).
    tumbling = classify_turns(*_simulate_tables(100.0, 60.0, 10.0, seed=1))
    complete = tumbling[tumbling["complete"]]
    assert len(complete) >= 1 and (complete["regime"] == "tumble").all()
    buckling = classify_turns(*_simulate_tables(1000.0, 100.0, 10.0, seed=1))
    complete = buckling[buckling["complete"]]
    assert len(complete) >= 1 and (complete["regime"] == "C").all()
    assert (complete["delta_chi_rad"] > 2.5).all()


@pytest.mark.slow
def test_simulated_u_turns_above_the_second_threshold():
    # mubar/c = 5000 (above ~1700) with lp/L = 1: the transitional regime,
    # in which the paper sees U turns and C buckles in the same run.
    turns = classify_turns(*_simulate_tables(5000.0, 150.0, 1.0, seed=1))
    u_turns = turns[turns["regime"] == "U"]
    assert len(u_turns) >= 1
    assert (u_turns["delta_chi_rad"] < math.pi - 0.5).all()
    assert (u_turns["min_end_to_end_ratio"] < 0.3).all()
    # The paper's two radius measures agree (its Fig. 6B), and R is of
    # the order of the paper's 0.7-1.5 um for a 10 um filament.
    ratio = (u_turns["fold_radius_energy_um"] / u_turns["fold_radius_um"]).median()
    assert 0.7 < ratio < 1.4
    assert ((u_turns["fold_radius_um"] > 0.5) & (u_turns["fold_radius_um"] < 2.5)).all()
    # The J's arm lies in the extensional quadrant.
    assert (u_turns["phi_rad"] > 0).all()


@pytest.mark.parametrize("name", ["mt_beating_knotresolver", "mt_wavy_noisy_knotresolver"])
def test_real_movies_without_flow_give_no_complete_turn(tmp_path, name, real_data):
    # Real microscopy through the whole pipeline (uneven background, blur,
    # ambiguous frames): a pinned, beating microtubule and a wavy one, never
    # straight and aligned. Whatever they do is not a turn in shear flow: the
    # table must be well formed and hold no complete (classified) turn.
    movie = real_data / f"{name}.tif"
    if not movie.exists():
        pytest.skip(f"{movie} is absent")
    res = process.process_movie(movie, out=tmp_path, quiet=True, overlay=False)
    turns = classify_turns(res.frames, res.centerlines)
    assert list(turns.columns) == TURNS_COLUMNS + TURN_EXTRA_COLUMNS
    assert set(turns["regime"]) <= set(REGIMES)
    assert not turns["complete"].any()
    assert (turns["regime"] == "unclassified").all()


def test_rendered_s_turn_movie_is_classified_s(tmp_path):
    # An S turn (two folds of opposite sign travelling in from both ends)
    # rendered like the sample movies (0.103 um/px, PSF 1.3 px, peak SNR ~10)
    # and run through the whole image pipeline must come out as one S turn,
    # as its exact truth does; the U-versus-S decision rests on the fold count
    # measured on image centrelines.
    seq = s_turn_sequence(length=16.0, radius=0.8, speed=1.5, d_strain=0.2)
    strains = np.array([g for g, _ in seq])
    shapes = [r - shape.center_of_mass(r) for _, r in seq]
    params = render.RenderParams(shape=(64, 180), photons_per_um=1.0)
    params = dataclasses.replace(params, photons_per_um=render.photons_per_um_for_snr(10.0, params, shapes[:1]))
    origin = render.origin_for_center(params, (0.0, 0.0))
    movie = tmp_path / "s_turn.tif"
    _, truth = render.render_movie(shapes, params, movie, time_s=strains / SHEAR_RATE, seed=7, origin_um=origin,
                                   shear_rate_s=SHEAR_RATE)
    (truth_turn,) = classify_turns(truth.frames, truth.centerlines).itertuples()
    assert truth_turn.complete and truth_turn.regime == "S"
    res = process.process_movie(movie, out=tmp_path / "out", quiet=True, overlay=False)
    complete = classify_turns(res.frames, res.centerlines).query("complete")
    assert list(complete["regime"]) == ["S"]


@pytest.mark.parametrize("kind", ["U", "S"])
def test_rendered_partial_u_and_s_movies_are_classified_as_partial(tmp_path, kind):
    # Issue 14: movies that end (U) or start and end (S) in the middle of a
    # turn, rendered like the sample movies (0.103 um/px, PSF 1.3 px, SNR ~10)
    # and traced by process: the frames seen decide the regime (one fold
    # travelling; two folds running in from both ends), and the turn stays
    # marked partial.
    if kind == "U":
        seq = u_turn_sequence(length=16.0, radius=0.8, speed=1.5, d_strain=0.2)[:60]  # ends mid-travel (event: 38-77)
        expected_reason = "partial_end"
    else:
        seq = s_turn_sequence(length=16.0, radius=0.8, speed=1.5, d_strain=0.2)[37:50]  # both ends cut (event: 34-54)
        expected_reason = "partial"
    strains = np.array([g for g, _ in seq])
    shapes = [r - shape.center_of_mass(r) for _, r in seq]
    params = render.RenderParams(shape=(80, 180), photons_per_um=1.0)
    params = dataclasses.replace(params, photons_per_um=render.photons_per_um_for_snr(10.0, params, shapes[:1]))
    movie = tmp_path / f"partial_{kind}.tif"
    _, truth = render.render_movie(shapes, params, movie, time_s=strains / SHEAR_RATE, seed=3,
                                   origin_um=render.origin_for_center(params, (0.0, 0.0)), shear_rate_s=SHEAR_RATE)
    (truth_turn,) = classify_turns(truth.frames, truth.centerlines).itertuples()
    assert (truth_turn.regime, truth_turn.complete, truth_turn.reason) == (kind, False, expected_reason)
    res = process.process_movie(movie, out=tmp_path / "out", quiet=True, overlay=False)
    (turn,) = classify_turns(res.frames, res.centerlines).itertuples()
    assert (turn.regime, turn.complete, turn.reason) == (kind, False, expected_reason)
