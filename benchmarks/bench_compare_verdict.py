"""Power of the turns verdict (:mod:`pipelines.compare_verdict`) on movies rendered from simulations (issue 14.4).

"Experiments": ``--movies`` Brownian simulations of a 17 um actin filament
(lp = 17 um, so lp/L = 1; c = 14.3 for d = 8 nm) at mubar/c = 600, inside
the C-buckling regime (threshold 338 at this c; U turns from 1814), each run
for ``--movie-strain`` strain units from -15 degrees with a thermal initial
shape, rendered as a stage-tracked movie (0.103 um/px, PSF sigma 1.3 px,
peak SNR about 10, 192 x 192 px, a frame every 0.1 strain) and processed by
:func:`actintrack.process.process_movie` at the true shear rate. Their turns
are what ``process`` reads from the images.

Ensembles: ``--seeds`` runs at 0.1x, 1x, 3x and 10x the true mubar (same L,
lp/L, c, start) of the duration ``compare`` gives its runs (1.5 x the
movie's strain + 4), their turns classified from the frames table low-passed
to the optical resolution over the movie's strain window, by the function
``compare`` calls (:func:`pipelines.compare_verdict.ensemble_turns`). At 0.1x (mubar/c = 60) the filament tumbles, at 10x
(6000) it makes U turns, at 3x (1800) it still buckles into C shapes, more
strongly. Each ensemble is shared by all movies.

Printed: per movie and ratio the verdict (A agree, D disagree, ? cannot tell)
with its combined p-value; the count per ratio, with the full ensemble and
with only the first ``--subsets`` runs (4 was the default ``--seeds`` of
``compare``); the statistics that most often decide; the image pipeline's
reading of each measure against the movie's own simulation (median relative
difference over matched turns: what the measurement tolerances must absorb);
and the time spent. Targets (issue 14): agree at 1x in >= 9 of 10,
disagree at 10x and at 0.1x in >= 8 of 10.

Run (one core; about 10 CPU-minutes)::

    python benchmarks/bench_compare_verdict.py
    python benchmarks/bench_compare_verdict.py --movies 4 --seeds 4   # a quick look
"""

from __future__ import annotations

import os

# One BLAS/OpenMP thread: the machine's cores are shared, and one worker is the honest baseline.
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from actintrack.process import process_movie  # noqa: E402
from actintrack.render import RenderParams, image_center_um, render_movie  # noqa: E402
from actintrack.resolution import DEFAULT_RESOLUTION  # noqa: E402
from actintrack.shape import center_of_mass  # noqa: E402
from actintrack.shear import elasto_viscous_number, slenderness_c  # noqa: E402
from actintrack.turns import classify_turns  # noqa: E402
from pipelines.compare import child_seeds  # noqa: E402
from pipelines.compare_verdict import (TURN_OBSERVABLES, TurnsVerdictParams, ensemble_turns,  # noqa: E402
                                       turns_verdict, usable_turns)
from simulation import SimulationParams, simulate  # noqa: E402

LENGTH_UM = 17.0
LP_UM = 17.0
MUBAR_OVER_C = 600.0
RATIOS = (0.1, 1.0, 3.0, 10.0)
STRAIN_PER_FRAME = 0.1
INITIAL_ANGLE_DEG = -15.0
CAMERA = RenderParams(pixel_size_um=0.103, shape=(192, 192), photons_per_um=1490.0)


def _run(mubar: float, seed: int, strain: float, n_points: int):
    c = slenderness_c(LENGTH_UM)
    params = SimulationParams(mubar=mubar, lp_over_l=LP_UM / LENGTH_UM, c=c, n_points=n_points, duration=strain,
                              output_interval=STRAIN_PER_FRAME, seed=seed, initial_angle_deg=INITIAL_ANGLE_DEG,
                              mobility="nonlocal", length_um=LENGTH_UM, initial_equilibrium=True)
    return simulate(params)


def _simulated_turns(trajectory, rate: float) -> pd.DataFrame:
    """Turns of a run as ``compare`` classifies its members (frames at the optical resolution)."""
    frames = trajectory.frames_table(length_um=LENGTH_UM, lp_um=LP_UM, shear_rate=rate,
                                     resolution=DEFAULT_RESOLUTION)
    return classify_turns(frames, trajectory.centerlines_table(length_um=LENGTH_UM))


def make_movies(n_movies: int, mubar: float, rate: float, strain: float, n_points: int, folder: Path):
    """Experiments: (processed turns, the run's own turns) per movie."""
    out = []
    center = image_center_um(CAMERA)
    interval = STRAIN_PER_FRAME / rate
    for k, seed in enumerate(child_seeds(2026, n_movies)):
        trajectory = _run(mubar, seed, strain, n_points)
        lines = [r - center_of_mass(r) + center for r in trajectory.centerlines_um()]
        path = folder / f"movie{k}.tif"
        render_movie(lines, CAMERA, path, time_s=np.arange(len(lines)) * interval, shear_rate_s=rate, seed=100 + k)
        result = process_movie(path, out=folder / f"movie{k}_out", quiet=True, overlay=False, shear_rate_s=rate,
                               lp_um=LP_UM)
        ok = float((result.frames.query("filament == 0")["status"] == "ok").mean())
        out.append({"turns": result.turns, "truth": _simulated_turns(trajectory, rate), "ok_fraction": ok})
        print(f"  movie {k}: {len(usable_turns(result.turns))} usable turns "
              f"({ {k: int(v) for k, v in result.turns['regime'].value_counts().items()} }), {100 * ok:.0f} % frames ok", flush=True)
    return out


def make_ensemble(mubar: float, rate: float, seeds: int, strain: float, window: float, n_points: int) -> pd.DataFrame:
    """Turns of ``seeds`` runs of ``strain`` units over their first ``window`` (what compare scores)."""
    runs = []
    for k, seed in enumerate(child_seeds(7, seeds)):
        trajectory = _run(mubar, seed, strain, n_points)
        runs.append({"label": f"sim{k}",
                     "frames": trajectory.frames_table(length_um=LENGTH_UM, lp_um=LP_UM, shear_rate=rate,
                                                       resolution=DEFAULT_RESOLUTION),
                     "centerlines": trajectory.centerlines_table(length_um=LENGTH_UM)})
    return ensemble_turns(runs, window)


def reading_differences(movies) -> pd.DataFrame:
    """Processed minus the run's own value, relative to the run's, over turns matched by event frames."""
    rows = []
    for m in movies:
        a, b = usable_turns(m["turns"]), usable_turns(m["truth"])
        for _, t in a.iterrows():
            mid = 0.5 * (t["event_frame_start"] + t["event_frame_end"])
            inside = b[(b["event_frame_start"] <= mid) & (b["event_frame_end"] >= mid)]
            if len(inside) != 1:
                continue
            s = inside.iloc[0]
            row = {"same_regime": t["regime"] == s["regime"]}
            for name in TURN_OBSERVABLES:
                x, y = float(t[name]), float(s[name])
                row[name] = (x - y) / abs(y) if np.isfinite(x) and np.isfinite(y) and y != 0 else np.nan
            rows.append(row)
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--movies", type=int, default=10)
    parser.add_argument("--seeds", type=int, default=12, help="runs per ensemble")
    parser.add_argument("--subsets", type=int, nargs="*", default=[4, 8],
                        help="also score with only the first SUBSET runs of each ensemble")
    parser.add_argument("--movie-strain", type=float, default=60.0)
    parser.add_argument("--n", type=int, default=32)
    args = parser.parse_args(argv)

    started = time.perf_counter()
    c = slenderness_c(LENGTH_UM)
    mubar = MUBAR_OVER_C * c
    rate = mubar / elasto_viscous_number(LENGTH_UM, 1.0, lp_um=LP_UM).mubar
    ens_strain = 1.5 * args.movie_strain + 4.0
    print(f"L = {LENGTH_UM} um, lp/L = {LP_UM / LENGTH_UM:g}, c = {c:.2f}, true mubar = {mubar:.0f} "
          f"(mubar/c = {MUBAR_OVER_C:g}), shear rate {rate:.4f} 1/s, N = {args.n}, nonlocal")
    print(f"{args.movies} movies of {args.movie_strain:g} strain; ensembles of {args.seeds} runs x "
          f"{ens_strain:g} strain (turns over the first {args.movie_strain:g}) at {', '.join(f'{r:g}x' for r in RATIOS)}")
    seconds = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        movies = make_movies(args.movies, mubar, rate, args.movie_strain, args.n, Path(tmp))
    seconds["movies (simulate, render, process)"] = time.perf_counter() - t0
    ensembles = {}
    t0 = time.perf_counter()
    for ratio in RATIOS:
        ensembles[ratio] = make_ensemble(ratio * mubar, rate, args.seeds, ens_strain, args.movie_strain, args.n)
        counts = usable_turns(ensembles[ratio])["regime"].value_counts().to_dict()
        print(f"  ensemble {ratio:g}x: {len(usable_turns(ensembles[ratio]))} usable turns {counts}", flush=True)
    seconds["ensembles"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    params = TurnsVerdictParams()
    sizes = [args.seeds] + [k for k in args.subsets if k < args.seeds]
    results = {}
    for size in sizes:
        sources = {f"sim{k}" for k in range(size)}
        for ratio in RATIOS:
            ens = ensembles[ratio][ensembles[ratio]["source"].isin(sources)]
            results[size, ratio] = [turns_verdict(m["turns"], ens, params) for m in movies]
    seconds["verdicts"] = time.perf_counter() - t0

    symbol = {"agree": "A", "disagree": "D", "cannot tell": "?"}
    print(f"\nper movie (verdict, combined p), ensemble of {args.seeds} runs:")
    print("movie  " + "  ".join(f"{r:>10g}x" for r in RATIOS))
    for k in range(len(movies)):
        cells = [f"{symbol[results[args.seeds, r][k].verdict]} p={results[args.seeds, r][k].p_value:6.3f}" for r in RATIOS]
        print(f"{k:5d}  " + "  ".join(f"{c:>11}" for c in cells))
    for runs in sizes:
        print(f"\nverdicts with {runs} runs per ensemble (target: agree >= 9/10 at 1x, disagree >= 8/10 at "
              f"0.1x and 10x):")
        print(f"{'ratio':>6} {'ens. turns':>10} {'agree':>6} {'disagree':>9} {'cannot':>7}  deciding statistics")
        for ratio in RATIOS:
            rs = results[runs, ratio]
            n_turns = rs[0].n_ensemble_turns
            deciding = pd.Series([ov.observable for r in rs if r.verdict == "disagree"
                                  for ov in r.observables.values() if ov.scored and ov.p_value < params.alpha])
            print(f"{ratio:>5g}x {n_turns:>10d} {sum(r.verdict == 'agree' for r in rs):>6d} "
                  f"{sum(r.verdict == 'disagree' for r in rs):>9d} {sum(r.verdict == 'cannot tell' for r in rs):>7d}"
                  f"  { {k: int(v) for k, v in deciding.value_counts().items()} if len(deciding) else '-'}")

    diffs = reading_differences(movies)
    print("\nimage pipeline against the movie's own run, over matched usable turns "
          f"({len(diffs)} turns, {int(diffs['same_regime'].sum()) if len(diffs) else 0} of the same regime):")
    for name in TURN_OBSERVABLES:
        d = diffs[name].dropna() if len(diffs) else pd.Series(dtype=float)
        if len(d):
            print(f"  {name:>22}: median relative difference {100 * d.median():+.1f} %, "
                  f"central 90 % [{100 * d.quantile(0.05):+.1f}, {100 * d.quantile(0.95):+.1f}] % ({len(d)} turns)")
    exp_turns = [r.n_experiment_turns for r in results[args.seeds, 1.0]]
    print(f"\nusable turns per movie: {exp_turns} (median {np.median(exp_turns):g})")
    seconds["total"] = time.perf_counter() - started
    print("seconds: " + ", ".join(f"{k} {v:.0f}" for k, v in seconds.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
