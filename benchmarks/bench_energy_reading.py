"""Why ``process`` reads the max E of turns above the simulation's resolution-filtered E (issue 14).

The verdict benchmark (``bench_compare_verdict.py``) found processed max E about 11 % above the
runs' own (median over 44 turns; 5-95 %: -4 to +28 %). This script tells the two candidate causes
apart on one movie rendered as that benchmark renders them (17 um, lp/L = 1, mubar/c = 600,
N = 32 non-local, 0.1 strain per frame, SNR 10), followed by a static circular arc of known
energy (turning 2 rad: E = Theta^2 / 2 = 2 B/L exactly):

1. a biased per-frame reading (either side): the processed E against the filtered E frame by
   frame, and both against the arc's exact E;
2. the maximum of a noisy series: the measured per-frame reading errors, resampled onto the
   run's own filtered E, and the maximum over each of its turns against the noise-free maximum.

Usage: python benchmarks/bench_energy_reading.py [--strain 80]   (about 1.5 min)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from bench_compare_verdict import CAMERA, LENGTH_UM, LP_UM, STRAIN_PER_FRAME, _run  # noqa: E402

from actintrack.process import process_movie  # noqa: E402
from actintrack.render import image_center_um, render_movie  # noqa: E402
from actintrack.resolution import DEFAULT_RESOLUTION, resolved_observables  # noqa: E402
from actintrack.shape import center_of_mass  # noqa: E402
from actintrack.shear import slenderness_c  # noqa: E402
from actintrack.turns import _running_median, classify_turns  # noqa: E402

ARC_TURNING_RAD = 2.0
ARC_FRAMES = 40


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--strain", type=float, default=80.0, help="strain units of the simulated part [80]")
    parser.add_argument("--seed", type=int, default=12345)
    args = parser.parse_args(argv)
    rate = 1.0  # 1/s: one strain unit per second
    trajectory = _run(600.0 * slenderness_c(LENGTH_UM), args.seed, args.strain, 32)
    center = image_center_um(CAMERA)
    lines = [r - center_of_mass(r) + center for r in trajectory.centerlines_um()]
    angle = np.linspace(-ARC_TURNING_RAD / 2, ARC_TURNING_RAD / 2, 200)
    radius = LENGTH_UM / ARC_TURNING_RAD
    arc = np.column_stack([radius * np.sin(angle), radius * (1 - np.cos(angle))])
    arc = arc - center_of_mass(arc) + center
    with tempfile.TemporaryDirectory() as tmp:
        movie = Path(tmp) / "movie.tif"
        render_movie(lines + [arc] * ARC_FRAMES, CAMERA, movie,
                     time_s=np.arange(len(lines) + ARC_FRAMES) * STRAIN_PER_FRAME / rate, shear_rate_s=rate, seed=7)
        result = process_movie(movie, out=Path(tmp) / "out", quiet=True, overlay=False, shear_rate_s=rate,
                               lp_um=LP_UM)
    processed = result.frames.query("filament == 0")
    ok = processed[processed["status"] == "ok"].set_index("frame")
    own = trajectory.frames_table(length_um=LENGTH_UM, lp_um=LP_UM, shear_rate=rate,
                                  resolution=DEFAULT_RESOLUTION).set_index("frame")
    n_sim = len(lines)
    seen = ok.index[ok.index < n_sim]
    rel = ((ok.loc[seen, "energy"] - own.loc[seen, "energy"]) / own.loc[seen, "energy"]).to_numpy()
    rel = rel[np.isfinite(rel)]
    spread = 1.4826 * np.median(np.abs(rel - np.median(rel)))
    print(f"per frame ({len(rel)} ok frames of the run): processed / filtered E - 1: median {np.median(rel):+.1%}, "
          f"robust sd {spread:.1%}, 5-95 % {np.quantile(rel, 0.05):+.1%} / {np.quantile(rel, 0.95):+.1%}")
    arc_frames = ok.index[ok.index >= n_sim]
    exact = ARC_TURNING_RAD**2 / 2
    print(f"static arc, exact E = {exact:.3f} B/L: processed median {ok.loc[arc_frames, 'energy'].median():.3f} "
          f"({len(arc_frames)} frames), resolution filter {resolved_observables(arc)['energy']:.3f}")

    own_turns = classify_turns(own.reset_index(), trajectory.centerlines_table(length_um=LENGTH_UM))
    seen_turns = classify_turns(processed[processed["frame"] < n_sim],
                                result.centerlines.query("filament == 0") if result.centerlines is not None else None)
    matched = []
    for _, t in seen_turns[seen_turns["complete"] & (seen_turns["regime"] != "unclassified")].iterrows():
        mid = 0.5 * (t["event_frame_start"] + t["event_frame_end"])
        m = own_turns[(own_turns["event_frame_start"] <= mid) & (own_turns["event_frame_end"] >= mid)]
        if len(m) == 1:
            matched.append(t["max_energy"] / m.iloc[0]["max_energy"] - 1)
    print(f"matched turns: processed / own max E - 1: {', '.join(f'{x:+.1%}' for x in matched)}; "
          f"median {np.median(matched):+.1%}" if matched else "no matched turns")

    rng = np.random.default_rng(0)
    plain, smoothed = [], []
    for _, t in own_turns[own_turns["complete"] & own_turns["regime"].isin(["C", "tumble"])].iterrows():
        energy = own.loc[t["frame_start"]:t["frame_end"], "energy"].to_numpy()
        draws = energy[None, :] * (1 + rng.choice(rel, (500, energy.size)))  # the measured errors, resampled
        plain.append(np.median(draws.max(axis=1)) / np.nanmax(energy) - 1)
        smoothed.append(np.median([np.nanmax(_running_median(x, 3)) for x in draws])
                        / np.nanmax(_running_median(energy, 3)) - 1)
    print(f"the run's own turns ({len(plain)}) with the measured per-frame errors resampled onto them: max E "
          f"{np.median(plain):+.1%} (median over turns) above the noise-free max; after a 3-frame running "
          f"median {np.median(smoothed):+.1%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
