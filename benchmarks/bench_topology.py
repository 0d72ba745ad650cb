"""Folds, loops and crossings: is every ``ok`` right, and how many are ``ok`` (issue 13).

Rendered movies of known truth (0.103 um/px, Gaussian PSF sigma 1.3 px,
peak SNR about 10) of the topologically hard classes, each processed by
:func:`actintrack.process.process_movie` (default parameters) and compared
with the renderer's truth:

- ``hairpin 0.45um`` ... ``hairpin 1.2um``: U hairpins whose arms run that far
  apart centre to centre (fold radius half of it), the fold moving along
  the 8 um filament from frame to frame;
- ``J hook``: the fold near one end, the folded-back 0.8-2.5 um hook lying
  0.6 um beside the body;
- ``alpha loop``: a 14 um filament with a loop 1.5-3 um across that crosses
  itself at 60 deg and travels along the filament;
- ``end curl``: an 8 um filament whose end curls round (radius 0.6 um,
  270-340 deg) until its tip touches its own body;
- ``X 30deg`` / ``X 60deg`` / ``X 90deg``: a 6 um filament sliding across a
  9 um one at that angle;
- ``T contact``: a 5 um filament whose end touches the side of an 8 um one;
- ``< contact``: two 6 um filaments whose ends meet at 20-40 deg.

Every ``ok`` row of the output is matched to the true filament its
centreline runs along (mean distance of its points to the true curve) and
scored: ``|dL|/L`` and the energy score ``|dE| / (0.15 E + 0.5)``. A
**silent error** is an ``ok`` row with ``|dL|/L > 5 %`` or score > 1 (a
trace that is not the filament, or that misses part of it). Per class the
table prints: true filament-frames ``n``; ``ok %`` (filament-frames with an
``ok`` row); ``right %`` (with an ``ok`` row that is not a silent error);
the medians of ``|dL|/L`` and ``|dE|`` and of the score over the ``ok``
rows; ``silent`` (silent errors / ``ok`` rows); ``1 id %`` (for classes of
two filaments: the share of a filament's frames that are ``ok`` under its
most frequent track id, the worse of the two filaments); and the other
statuses. The last line is the silent-error share over the whole benchmark
(target below 1 %).

**Peer** (``--peer``): the ``ridge-detection`` package from PyPI (a pure-Python
port of Steger's detector, the algorithm of Fiji's Ridge Detection plugin;
optional, not a dependency: without it the table says "peer not
installed"), run as a competent user would on the hairpin, J hook and end
curl classes: on a square crop of the frame around the filament
(``PEER_CROP_PX`` beyond the truth's extent, as a user draws a ROI: the
port is slow, and on non-square images it traces lines across the
background), converted to 8 bits with the line's peak at 200, line width
3 px, high / low contrast 100 / 40 (half and a fifth of the peak), lines
shorter than 10 px dropped, position correction and line extension on; its
lines are joined end to end where two ends lie within 4 px (it breaks a
filament into several) and the longest joined line is the filament,
smoothed and resampled as our unrefined traces are (``_smooth_resample``
of points 2 px apart). It has no notion of status:
each frame with a line within ``MATCH_UM`` of the filament counts as
``ok``. It runs on the first ``--peer-frames`` frames of each of those
classes (a subset, it is slow); its speed is given per frame as a ratio to
``process_movie``'s time per frame on the same class in the same run.

Run: ``python benchmarks/bench_topology.py [--quick] [--frames N] [--seed K] [--only TEXT] [--peer] [--peer-frames M]``
(``--quick``: 8 frames per class, about a minute; default 16; ``--seed K`` other noise
and placements).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from actintrack import synthetic  # noqa: E402
from actintrack.process import process_movie  # noqa: E402
from actintrack.render import RenderParams, image_center_um, photons_per_um_for_snr, render_movie  # noqa: E402

PIXEL_SIZE_UM = 0.103
PSF_SIGMA_PX = 1.3
SNR = 10.0
SHAPE = (192, 192)  # 19.8 um: room for the 14 um alpha loop
#: A trace whose points lie further than this (um, mean) from every true
#: filament is matched to none (counted as a silent error: a shape made up).
MATCH_UM = 0.5
#: Classes the peer runs on, and the margin of its crop around the truth (px).
PEER_CLASSES = ("hairpin 0.45um", "hairpin 0.6um", "hairpin 0.8um", "J hook", "end curl")
PEER_CROP_PX = 12


def render_params(seed: int = 11, snr: float = SNR) -> RenderParams:
    base = RenderParams(pixel_size_um=PIXEL_SIZE_UM, psf_sigma_px=PSF_SIGMA_PX, shape=SHAPE, seed=seed)
    return RenderParams(pixel_size_um=PIXEL_SIZE_UM, psf_sigma_px=PSF_SIGMA_PX, shape=SHAPE, seed=seed,
                        photons_per_um=photons_per_um_for_snr(snr, base))


def _unit(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)])


def _rod_from(start_um, angle: float, length: float) -> np.ndarray:
    """A straight rod (um) starting at ``start_um`` in direction ``angle``."""
    start = np.asarray(start_um, dtype=float)
    return synthetic.straight_rod(length, angle, start + 0.5 * length * _unit(angle))


def classes(n: int, center, rng: np.random.Generator) -> dict:
    """Per class: n frames, each a list of true centrelines (um), filament 0 first."""
    k = np.arange(n) / max(n - 1, 1)  # 0 .. 1 over the movie
    jitter = lambda: center + rng.uniform(-0.5, 0.5, 2) * PIXEL_SIZE_UM  # sub-pixel placement
    out = {}
    for sep in (0.45, 0.6, 0.8, 1.2):
        radius = sep / 2
        free = 8.0 - np.pi * radius
        out[f"hairpin {sep}um"] = [[synthetic.u_hairpin(8.0, radius, free * (0.15 + 0.7 * f),
                                                        orientation_rad=0.3 + 0.8 * f, center_um=jitter(),
                                                        n_points=321)] for f in k]
    out["J hook"] = [[synthetic.u_hairpin(8.0, 0.3, 8.0 - 0.3 * np.pi - (0.8 + 1.7 * f),
                                          orientation_rad=-0.4 + 0.8 * f, center_um=jitter(), n_points=321)]
                     for f in k]
    out["alpha loop"] = []
    for j, f in enumerate(k):
        radius = 0.75 + 0.75 * ((j * 0.37) % 1.0)  # 1.5-3 um across, in no particular order
        arc = radius * (2 * np.pi - np.pi / 3)
        start = 2.0 + f * (14.0 - arc - 4.0)  # the loop travels along the filament
        out["alpha loop"].append([synthetic.alpha_loop(14.0, radius, start, crossing_angle_rad=np.pi / 3,
                                                       orientation_rad=0.2 * f, center_um=jitter(),
                                                       n_points=401)])
    out["end curl"] = [[synthetic.j_shape(8.0, 0.6, np.pi * (1.5 + 0.4 * f), orientation_rad=-0.3 + 0.6 * f,
                                          center_um=jitter(), n_points=321)] for f in k]
    for angle_deg in (30, 60, 90):
        frames = []
        for f in k:
            a0 = 0.2 + 0.3 * f
            theta = np.radians(angle_deg)
            c0 = jitter()
            fil0 = synthetic.straight_rod(9.0, a0, c0)
            # filament 1 slides across filament 0 along filament 0's normal
            c1 = c0 + _unit(a0) * 1.0 + _unit(a0 + np.pi / 2) * (-2.5 + 5.0 * f)
            fil1 = synthetic.straight_rod(6.0, a0 + theta, c1)
            frames.append([fil0, fil1])
        out[f"X {angle_deg}deg"] = frames
    frames = []
    for f in k:
        a0 = -0.3 + 0.5 * f
        c0 = jitter()
        fil0 = synthetic.straight_rod(8.0, a0, c0)
        contact = c0 + _unit(a0) * (-2.0 + 4.0 * f)
        # the 5 um filament starts at the other's centreline plus the gap
        angle = a0 + np.pi / 2 + np.radians(20.0) * np.sin(7.0 * f)
        fil1 = _rod_from(contact + _unit(angle) * 0.05, angle, 5.0)
        frames.append([fil0, fil1])
    out["T contact"] = frames
    frames = []
    for f in k:
        a0 = 0.4 * f
        opening = np.radians(20.0 + 20.0 * f)
        vertex = jitter() - 2.5 * _unit(a0)
        fil0 = _rod_from(vertex, a0 + opening / 2, 6.0)
        fil1 = _rod_from(vertex + 0.05 * _unit(a0), a0 - opening / 2, 6.0)
        frames.append([fil0, fil1])
    out["< contact"] = frames
    return out


def _curves(centerlines: pd.DataFrame) -> dict:
    """(frame, filament) -> (N, 2) points in um."""
    return {key: g[["x_um", "y_um"]].to_numpy() for key, g in centerlines.groupby(["frame", "filament"])}


def _mean_distance(points: np.ndarray, curve: np.ndarray) -> float:
    """Mean distance (um) of ``points`` to the polyline vertices of ``curve`` (densely sampled)."""
    d = np.hypot(points[:, None, 0] - curve[None, :, 0], points[:, None, 1] - curve[None, :, 1])
    return float(d.min(axis=1).mean())


def compare(frames: pd.DataFrame, centerlines: pd.DataFrame, truth) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Score every ok row against the true filament it runs along.

    Returns (ok rows with their match and errors, one row per true filament-frame).
    """
    true_curves = _curves(truth.centerlines)
    true_rows = truth.frames.set_index(["frame", "filament"])
    got_curves = _curves(centerlines)
    scored = []
    for _, row in frames[frames["status"] == "ok"].iterrows():
        key = (row["frame"], row["filament"])
        pts = got_curves.get(key)
        candidates = [(fil, c) for (fr, fil), c in true_curves.items() if fr == row["frame"]]
        best, best_d = None, np.inf
        if pts is not None:
            for fil, curve in candidates:
                d = _mean_distance(pts[:: max(1, len(pts) // 80)], curve)
                if d < best_d:
                    best, best_d = fil, d
        entry = {"frame": row["frame"], "track": row["filament"], "true_filament": best, "distance_um": best_d}
        if best is not None and best_d < MATCH_UM:
            t = true_rows.loc[(row["frame"], best)]
            entry["dL"] = abs(row["length_um"] - t["length_um"]) / t["length_um"]
            entry["dE"] = abs(row["energy"] - t["energy"])
            entry["E_score"] = entry["dE"] / (0.15 * t["energy"] + 0.5)
        else:  # runs along no true filament: made up
            entry.update(dL=np.inf, dE=np.inf, E_score=np.inf, true_filament=None)
        entry["silent"] = bool(entry["dL"] > 0.05 or entry["E_score"] > 1.0)
        scored.append(entry)
    scored = pd.DataFrame(scored, columns=["frame", "track", "true_filament", "distance_um", "dL", "dE",
                                           "E_score", "silent"])
    per_truth = []
    statuses = frames.groupby("frame")["status"].apply(list).to_dict()
    for (frame, fil), _ in true_rows[true_rows["status"] != "no_filament"].iterrows():
        mine = scored[(scored["frame"] == frame) & (scored["true_filament"] == fil)]
        per_truth.append({"frame": frame, "filament": fil, "ok": len(mine) > 0,
                          "right": bool(len(mine) and (~mine["silent"]).any()),
                          "track": int(mine["track"].iloc[0]) if len(mine) else -1,
                          "statuses": statuses.get(frame, [])})
    return scored, pd.DataFrame(per_truth)


def run_class(name: str, frames_um: list, params: RenderParams, workdir: Path, verbose: bool = False,
              overrides: dict | None = None) -> dict:
    stem = "".join(ch if ch.isalnum() else "_" for ch in name)
    path = workdir / f"{stem}.tif"
    _, truth = render_movie(frames_um, params, path, frame_interval_s=0.1)
    started = time.perf_counter()
    result = process_movie(path, out=workdir / f"{stem}_out", quiet=True, overlay=False, **(overrides or {}))
    seconds_per_frame = (time.perf_counter() - started) / len(frames_um)
    scored, per_truth = compare(result.frames, result.centerlines, truth)
    if verbose and scored["silent"].any():
        print(f"{name}: silent errors\n{scored[scored['silent']].to_string()}")
    n_fil = int(per_truth["filament"].nunique())
    one_id = np.nan
    if n_fil > 1:
        shares = []
        for _, g in per_truth.groupby("filament"):
            ids = Counter(t for t in g["track"] if t >= 0)
            shares.append(ids.most_common(1)[0][1] / len(g) if ids else 0.0)
        one_id = min(shares)
    other = Counter(s for lst in result.frames.groupby("frame")["status"].apply(list) for s in lst if s != "ok")
    ok = scored
    return {"class": name, "n": len(per_truth), "ok": per_truth["ok"].mean(), "right": per_truth["right"].mean(),
            "dL_med": float(np.median(ok["dL"])) if len(ok) else np.nan,
            "dE_med": float(np.median(ok["dE"])) if len(ok) else np.nan,
            "score_med": float(np.median(ok["E_score"])) if len(ok) else np.nan,
            "n_ok_rows": len(ok), "n_silent": int(ok["silent"].sum()), "one_id": one_id,
            "n_bad_length": int((ok["dL"] > 0.05).sum()),
            "other": ", ".join(f"{k} {v}" for k, v in other.most_common()),
            "seconds_per_frame": seconds_per_frame, "movie": path, "truth": truth}


def peer_available() -> bool:
    """Whether the optional ``ridge-detection`` package is installed."""
    import importlib.util

    return importlib.util.find_spec("ridge_detection") is not None


def run_peer(row: dict, params: RenderParams, n_frames: int) -> dict:
    """The ``ridge-detection`` package on the first ``n_frames`` frames of a class (see the module notes)."""
    import contextlib
    import io
    import logging

    import tifffile
    from ridge_detection.basicGeometry import reset_counter
    from ridge_detection.lineDetector import LineDetector

    from actintrack import coords
    from actintrack.centerline.refine import _smooth_resample, _uniform
    from actintrack.shape import bending_energy, contour_length

    logging.disable(logging.CRITICAL)  # the port logs every step
    movie = np.asarray(tifffile.imread(row["movie"]), dtype=float)
    if movie.ndim == 2:
        movie = movie[None]
    truth = row["truth"]
    true_rows = truth.frames.set_index(["frame", "filament"])
    true_curves = _curves(truth.centerlines)
    ny = movie.shape[-2]
    found, dl, de, score, seconds, crashes = [], [], [], [], 0.0, 0
    for frame in range(min(n_frames, len(movie))):
        img = movie[frame]
        curve_um = true_curves[(frame, 0)]
        rc = coords.um_to_px(curve_um, PIXEL_SIZE_UM, ny)
        r0, c0 = (np.floor(rc.min(axis=0)) - PEER_CROP_PX).astype(int).clip(0)
        r1, c1 = (np.ceil(rc.max(axis=0)) + PEER_CROP_PX + 1).astype(int)
        # a square crop: the port traces nonsense (lines across the
        # background) on non-square images
        side = min(max(r1 - r0, c1 - c0), img.shape[0] - r0, img.shape[1] - c0)
        crop = img[r0:r0 + side, c0:c0 + side]
        background = float(np.median(crop))
        peak = float(np.percentile(crop, 99.5) - background)
        # 8 bits, the line's peak at 200, as a Fiji user converts (on the
        # float frame the thresholds let noise lines through)
        crop8 = np.clip((crop - background) / max(peak, 1e-9) * 200.0, 0, 255).astype(np.uint8)
        config = {"path_to_file": "", "mandatory_parameters": {
            "Maximum_Line_Length": 0, "Minimum_Line_Length": 10, "Darkline": "LIGHT", "Overlap_resolution": "NONE"},
            "optional_parameters": {"Line_width": 3.0, "High_contrast": 100.0, "Low_contrast": 40.0},
            "further_options": {"Correct_position": True, "Estimate_width": True, "doExtendLine": True,
                                "Show_junction_points": False, "Show_IDs": False, "Display_results": False,
                                "Preview": False, "save_on_disk": False}}
        started = time.perf_counter()
        reset_counter()
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                lines = LineDetector(params=config).detectLines(crop8)
        except IndexError:  # the port's pruneContours indexes an empty junction list
            lines, crashes = [], crashes + 1
        seconds += time.perf_counter() - started
        pieces = [np.column_stack([np.asarray(ln.row, float) + r0, np.asarray(ln.col, float) + c0])
                  for ln in lines if ln.num >= 2]
        joined = _join_lines(pieces, 4.0)
        if not joined:
            found.append(False)
            continue
        pts_rc = _smooth_resample(_uniform(max(joined, key=contour_length), 2.0), 1.0)
        pts_um = coords.px_to_um(pts_rc, PIXEL_SIZE_UM, ny)
        if _mean_distance(pts_um[:: max(1, len(pts_um) // 80)], curve_um) >= MATCH_UM:
            found.append(False)
            continue
        t = true_rows.loc[(frame, 0)]
        found.append(True)
        dl.append(abs(contour_length(pts_um) - t["length_um"]) / t["length_um"])
        de.append(abs(bending_energy(pts_um) - t["energy"]))
        score.append(de[-1] / (0.15 * t["energy"] + 0.5))
    logging.disable(logging.NOTSET)
    n = len(found)
    return {"class": row["class"], "n": n, "found": float(np.mean(found)) if n else np.nan,
            "right": float(np.mean([d <= 0.05 and e <= 1.0 for d, e in zip(dl, score)] + [False] * (n - len(dl))))
            if n else np.nan,
            "dL_med": float(np.median(dl)) if dl else np.nan, "dE_med": float(np.median(de)) if de else np.nan,
            "score_med": float(np.median(score)) if score else np.nan,
            "speed_ratio": (seconds / max(n, 1)) / row["seconds_per_frame"], "crashes": crashes}


def _join_lines(pieces: list, max_gap_px: float) -> list:
    """Polylines joined end to end where two ends lie within ``max_gap_px`` (nearest first), as a user links them."""
    pieces = [p for p in pieces if len(p) >= 2]
    while True:
        best = None
        for i, a in enumerate(pieces):
            for j in range(i + 1, len(pieces)):
                b = pieces[j]
                for ea, eb in ((0, 0), (0, -1), (-1, 0), (-1, -1)):
                    d = float(np.hypot(*(a[ea] - b[eb])))
                    if d <= max_gap_px and (best is None or d < best[0]):
                        best = (d, i, j, ea, eb)
        if best is None:
            return pieces
        _, i, j, ea, eb = best
        a = pieces[i] if ea == -1 else pieces[i][::-1]
        b = pieces[j] if eb == 0 else pieces[j][::-1]
        pieces = [p for k, p in enumerate(pieces) if k not in (i, j)] + [np.vstack([a, b])]


def print_peer(rows: list, n_frames: int) -> None:
    print(f"\npeer: ridge-detection (PyPI), first {n_frames} frames per class, longest joined line, no status")
    print(f"{'class':15s} {'n':>3s} {'found %':>7s} {'right %':>7s} {'|dL|/L %':>8s} {'|dE|':>6s} {'score':>6s} "
          f"{'time / ours':>11s} {'crashed':>7s}")
    for r in rows:
        print(f"{r['class']:15s} {r['n']:3d} {100 * r['found']:7.0f} {100 * r['right']:7.0f} {100 * r['dL_med']:8.2f} "
              f"{r['dE_med']:6.2f} {r['score_med']:6.2f} {r['speed_ratio']:10.1f}x {r['crashes']:7d}")


def print_table(rows: list) -> None:
    print(f"\n{'class':15s} {'n':>3s} {'ok %':>5s} {'right %':>7s} {'|dL|/L %':>8s} {'|dE|':>6s} "
          f"{'score':>6s} {'silent':>7s} {'1 id %':>6s}  other statuses (rows)")
    for r in rows:
        one_id = "" if not np.isfinite(r["one_id"]) else f"{100 * r['one_id']:.0f}"
        print(f"{r['class']:15s} {r['n']:3d} {100 * r['ok']:5.0f} {100 * r['right']:7.0f} "
              f"{100 * r['dL_med']:8.2f} {r['dE_med']:6.2f} {r['score_med']:6.2f} "
              f"{r['n_silent']:3d}/{r['n_ok_rows']:<3d} {one_id:>6s}  {r['other']}")
    n_ok = sum(r["n_ok_rows"] for r in rows)
    n_silent = sum(r["n_silent"] for r in rows)
    share = n_silent / n_ok if n_ok else float("nan")
    print(f"silent errors over the whole benchmark: {n_silent} of {n_ok} ok rows = {100 * share:.1f} %")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=16, help="frames per class")
    ap.add_argument("--quick", action="store_true", help="8 frames per class")
    ap.add_argument("--only", default=None, help="run only classes whose name contains this text")
    ap.add_argument("--snr", type=float, default=SNR)
    ap.add_argument("--seed", type=int, default=0,
                    help="added to the noise and placement seeds (0: the reference table)")
    ap.add_argument("--verbose", action="store_true", help="print every silent error")
    ap.add_argument("--peer", action="store_true", help="also run the ridge-detection package (if installed)")
    ap.add_argument("--peer-frames", type=int, default=4, help="frames per class the peer runs on")
    args = ap.parse_args(argv)
    n = 8 if args.quick else args.frames
    started = time.perf_counter()
    params = render_params(seed=11 + args.seed, snr=args.snr)
    rng = np.random.default_rng(20240613 + args.seed)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_topology_") as tmp:
        for name, frames_um in classes(n, image_center_um(params), rng).items():
            if args.only and args.only not in name:
                continue
            rows.append(run_class(name, frames_um, params, Path(tmp), args.verbose))
        peer_rows = []
        if args.peer and peer_available():
            peer_rows = [run_peer(r, params, args.peer_frames) for r in rows if r["class"] in PEER_CLASSES]
    print(f"peak SNR {args.snr:g}, {n} frames per class, seed {args.seed}")
    print_table(rows)
    if args.peer:
        if peer_rows:
            print_peer(peer_rows, args.peer_frames)
        elif not peer_available():
            print("\npeer: ridge-detection not installed (pip install ridge-detection)")
    print(f"({time.perf_counter() - started:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
