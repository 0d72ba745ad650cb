"""Speed and step-size check of the simulator on the paper's U-turn case.

Case (paper, movie 5/6): mubar = 2.1e6, lp/L = 0.84, c for L = 20 um and
d = 8 nm (c = 14.648), non-local mobility, 40 strain units.

Prints, for N = 32, 64 and 128 at the automatic step: wall time, steps per
second and the step used (target: N = 64 in under 60 s on one core); then
the N = 64 run side by side with a run at a 10x smaller step on the *same*
Brownian path (each coarse increment is the sum of ten fine ones), for
``--paths`` paths (default 12) of ``--ensemble-strain`` strain units
(default 60). The turns of every run are found, classified and measured by
``actintrack.turns.classify_turns`` (the package's one turn analysis): max E
(the plateau mean for U and S turns, as in the paper), the peak E, min
L_ee/L, and when they happen (target: within 5 %). A thermal U turn starts
from a noise-triggered instability, so two step sizes do not give the same
turn at the same strain on every path (small differences grow), and the
fast bending modes are redrawn from their equilibrium every coarse step:
the figures that answer the question are the pooled statistics over the
paths (turn rate, mean max E) and their differences, printed with standard
errors; per-path turn strains are printed too. Then the same comparison
without noise (a perturbed filament at -5 degrees, 20 strain units), where
the two runs must agree closely, path by path.

``--small-noise`` prints instead the Brownian scheme at lp/L = 1e9 against
the deterministic SBDF2 run at the same step (``simulation.checks.
brownian_vs_deterministic``) across the phase chart, mubar/c = 1e2..1e6
(N = 32, c = 15, local and non-local, 15 strain units from -5 degrees with
a 0.05 rad perturbation: through a C buckle or a fold), for the three
shapes a Brownian step can take the mobility on (``simulation.stepper``).

Run:  python benchmarks/bench_simulation.py            (about 15 minutes)
      python benchmarks/bench_simulation.py --quick    (N = 64 only, no 10x run)
      python benchmarks/bench_simulation.py --small-noise   (about 1 minute)
      python benchmarks/bench_simulation.py --movies --paths 3 --ensemble-strain 100
          (the 10x-smaller-step comparison at the paper's three movies, N = 32; ~10 CPU-minutes;
          add --n 64 for the paper's N: 25 CPU-minutes, matched turns' max E within +2.5 / +4.3 / +5.0 %
          (+- 3.7 / 3.8 / 7.8 % SE) and turn strains within +1.0 / +0.4 / +0.2 % of dt / 10)
      python benchmarks/bench_simulation.py --speed   (steps/s of the three mobility shapes, 1 minute)
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

# one core, whatever the BLAS (the stepping is compiled numba code, single-threaded anyway)
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from actintrack.shape import bending_energy, resample  # noqa: E402
from actintrack.turns import classify_turns  # noqa: E402
from simulation import SimulationParams, simulate  # noqa: E402
from simulation.checks import turn_events  # noqa: E402
from simulation.run import make_rngs  # noqa: E402
from simulation.stepper import CoarsenedNoise, GaussianNoise  # noqa: E402

MUBAR = 2.1e6
LP_OVER_L = 0.84
STRAIN = 40.0
OUTPUT_INTERVAL = 0.05


def case(n_points: int, dt=None, seed: int = 1, strain: float = STRAIN, **kwargs) -> SimulationParams:
    kwargs.setdefault("lp_over_l", LP_OVER_L)
    return SimulationParams.from_geometry(20.0, 8.0, mubar=MUBAR, n_points=n_points, duration=strain,
                                          output_interval=OUTPUT_INTERVAL, seed=seed, dt=dt, **kwargs)


def summary(traj) -> dict:
    frames = traj.frames_table(length_um=1.0)
    coarse = np.array([bending_energy(resample(r, 16)) for r in traj.centerlines])
    coarser = np.array([bending_energy(resample(r, 9)) for r in traj.centerlines])
    events = turn_events(traj)
    u_turns = [e for e in events if e["min_end_to_end"] < 0.5 and e["max_abs_chi"] < 0.8]
    return {
        "max_E": float(frames["energy"].max()),
        "max_E_16pt": float(coarse.max()),
        "max_E_9pt": float(coarser.max()),
        "min_Lee": float(frames["end_to_end_um"].min()),
        "max_abs_chi": float(frames["chi_rad"].abs().max()),
        "turns": [round(e["strain"], 2) for e in events],
        "u_turns": len(u_turns),
    }


def timed(params, noise=None):
    start = time.perf_counter()
    traj = simulate(params, noise=noise)
    return traj, time.perf_counter() - start


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="N = 64 only, no side-by-side run")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--paths", type=int, default=12, help="Brownian paths in the side-by-side comparison")
    parser.add_argument("--ensemble-strain", type=float, default=60.0, help="strain units per path")
    parser.add_argument("--small-noise", action="store_true",
                        help="only the small-noise comparison with SBDF2 across the phase chart")
    parser.add_argument("--speed", action="store_true",
                        help="only the steps per second of the three mobility shapes of a Brownian step")
    parser.add_argument("--movies", action="store_true",
                        help="only the 10x-smaller-step comparison at the paper's three movies")
    parser.add_argument("--n", type=int, default=32, help="points on the filament for --movies")
    args = parser.parse_args(argv)
    if args.movies:
        return movies_table(args.n, args.paths, args.ensemble_strain, args.seed)
    if args.small_noise:
        return small_noise_table()
    if args.speed:
        return speed_table()

    # compile once outside the timings (cached on disk after the first run)
    t0 = time.perf_counter()
    simulate(SimulationParams(mubar=100.0, lp_over_l=1.0, c=15.0, n_points=8, duration=0.01))
    simulate(SimulationParams(mubar=100.0, c=15.0, n_points=8, duration=0.01))
    print(f"warm-up (numba compile or cache load): {time.perf_counter() - t0:.1f} s")
    print(f"case: mubar = {MUBAR:.3g}, lp/L = {LP_OVER_L}, c = {case(64).slenderness:.4f} "
          f"(L = 20 um, d = 8 nm), non-local, {STRAIN:g} strain units, seed {args.seed}")

    sizes = (64,) if args.quick else (32, 64, 128)
    runs = {}
    for n in sizes:
        params = case(n, seed=args.seed)
        traj, wall = timed(params)
        runs[n] = traj
        s = summary(traj)
        dt = traj.info["dt"]
        print(f"N = {n:3d}: wall {wall:6.1f} s, {traj.info['steps']} steps, {traj.info['steps'] / wall:7.0f} steps/s, "
              f"dt = {dt:.3g} relaxation times = {dt * MUBAR:.4f}/mubar; max E {s['max_E']:.1f}, "
              f"max E(16 pt) {s['max_E_16pt']:.1f}, min Lee/L {s['min_Lee']:.3f}, max|chi| {s['max_abs_chi']:.2f}, "
              f"turns at strain {s['turns']} ({s['u_turns']} U-shaped)")
    if args.quick:
        return 0

    # side by side: the automatic step and 10x smaller, on the same Brownian paths
    strain = args.ensemble_strain
    pairs = side_by_side(lambda seed, dt: case(64, dt=dt, seed=seed, strain=strain), args.seed, args.paths)
    ensemble(pairs, strain)

    # the same without noise (a perturbed straight filament at -5 degrees buckles and flips)
    det = dict(lp_over_l=math.inf, initial_angle_deg=-5.0, perturbation=1e-2)
    coarse_d, wall_cd = timed(case(64, seed=args.seed, strain=20.0, **det))
    dt_d = coarse_d.info["dt"]
    fine_d, wall_fd = timed(case(64, dt=dt_d / FACTOR, seed=args.seed, strain=20.0, **det))
    print(f"\nside by side without noise (N = 64, 20 strain units): dt = {dt_d * MUBAR:.4f}/mubar ({wall_cd:.1f} s) "
          f"vs {dt_d * MUBAR / FACTOR:.5f}/mubar ({wall_fd:.1f} s)")
    compare(coarse_d, fine_d)
    return 0


#: Steps compared side by side (the automatic one and this many times smaller).
FACTOR = 10


def side_by_side(make_params, first_seed: int, paths: int) -> list:
    """Turn tables of runs at the automatic step and ``FACTOR`` x smaller on the same Brownian paths.

    ``make_params(seed, dt)`` gives the run's parameters (``dt`` None: automatic).
    """
    pairs = []
    for seed in range(first_seed, first_seed + paths):
        base = make_params(seed, None)
        dt_coarse = base.steps()[0]
        n = base.n_points
        _, noise_rng = make_rngs(seed)
        fine, wall_f = timed(make_params(seed, dt_coarse / FACTOR), noise=GaussianNoise(noise_rng, n))
        _, noise_rng = make_rngs(seed)
        coarse, wall_c = timed(base, noise=CoarsenedNoise(GaussianNoise(noise_rng, n), FACTOR))
        a, b = turn_table(coarse), turn_table(fine)
        print(f"path {seed}: dt = {dt_coarse * base.mubar:.4f}/mubar ({wall_c:.1f} s) vs "
              f"{dt_coarse * base.mubar / FACTOR:.5f}/mubar ({wall_f:.1f} s); turns at strain {_centres(a)} vs "
              f"{_centres(b)}; regimes {a['regime'].tolist()} vs {b['regime'].tolist()}; max E "
              f"{np.round(a['max_energy'].to_numpy(), 1).tolist()} vs {np.round(b['max_energy'].to_numpy(), 1).tolist()}",
              flush=True)
        pairs.append((a, b))
    return pairs


#: The paper's three movies (tests/test_simulation_regimes.py): lp/L and mubar; lp = 17 um sets L,
#: d = 8 nm sets c.
MOVIES = {"1 (tumble)": (3.75, 2.9e3), "2 (C buckle)": (2.9, 3.9e3), "3 (U turns)": (0.84, 2.1e6)}


def movies_table(n_points: int, paths: int, strain: float, first_seed: int) -> int:
    """The 10x-smaller-step comparison with noise at the paper's three movies."""
    for name, (lp_over_l, mubar) in MOVIES.items():
        length = 17.0 / lp_over_l

        def make(seed, dt, lp_over_l=lp_over_l, mubar=mubar, length=length):
            return SimulationParams.from_geometry(length, 8.0, mubar=mubar, lp_over_l=lp_over_l, n_points=n_points,
                                                  duration=strain, output_interval=OUTPUT_INTERVAL, seed=seed, dt=dt)

        print(f"\nmovie {name}: lp/L = {lp_over_l}, mubar = {mubar:.3g}, L = {length:.2f} um, "
              f"c = {make(first_seed, None).slenderness:.2f}, N = {n_points}, non-local", flush=True)
        ensemble(side_by_side(make, first_seed, paths), strain)
    return 0


def small_noise_table() -> int:
    """Brownian scheme at lp/L = 1e9 against SBDF2 at the same step, mubar/c = 1e2..1e6."""
    from simulation.checks import brownian_vs_deterministic

    print("Brownian (lp/L = 1e9) vs SBDF2 at dt = 0.005/mubar; N = 32, c = 15, 15 strain units from -5 deg, "
          "perturbation 0.05 rad; targets: shape <= 0.02 L, max E within 1 %, min L_ee within 0.01 L")
    for mobility in ("local", "nonlocal"):
        for mu_over_c in (1e2, 1e3, 1e4, 1e5, 1e6):
            mubar = 15.0 * mu_over_c
            p = SimulationParams(mubar=mubar, c=15.0, n_points=32, mobility=mobility, duration=15.0,
                                 output_interval=0.05, initial_angle_deg=-5.0, perturbation=0.05, seed=1,
                                 dt=0.005 / mubar)
            for shape in ("deterministic", "resolved", "full"):
                r = brownian_vs_deterministic(p, mobility_shape=shape)
                (eb, ed), (lb, ld) = r["max_energy"], r["min_end_to_end"]
                print(f"  {mobility:8s} mubar/c = {mu_over_c:7.0e}  {shape:13s} ({r['resolved_modes']:2d} of 31 modes "
                      f"resolved): shape {r['shape_difference']:.4f} L, max E {eb:8.3f} vs {ed:8.3f} "
                      f"({100 * (eb / ed - 1):+.2f} %), min L_ee/L {lb:.4f} vs {ld:.4f} ({lb - ld:+.4f})", flush=True)
    return 0


#: Steps timed per shape and N in ``--speed`` (after a warm-up), and the repeats (best kept).
SPEED_STEPS = 3000
SPEED_REPEATS = 3


def speed_table() -> int:
    """Steps per second of a Brownian step on each mobility shape, at the U-turn case, one core."""
    from simulation.run import build_model, initial_state
    from simulation.stepper import MOBILITY_SHAPES, Integrator

    print(f"Brownian steps per second at the U-turn case (mubar = {MUBAR:.3g}, lp/L = {LP_OVER_L}, non-local, "
          f"automatic dt), best of {SPEED_REPEATS} x {SPEED_STEPS} steps, shapes timed in turn:")
    for n in (32, 64):
        params = case(n, seed=1)
        dt = params.steps()[0]
        model = build_model(params)
        init_rng, noise_rng = make_rngs(1)
        q0 = initial_state(params, model, init_rng)
        best = {}
        for _ in range(SPEED_REPEATS):
            for shape in MOBILITY_SHAPES:  # interleaved, so that a busy moment hits all three alike
                integrator = Integrator(model, dt, params.kT, noise=GaussianNoise(np.random.default_rng(7), n),
                                        mobility_shape=shape)
                q = integrator.advance(q0, 50)  # compiled, and the slice length measured
                start = time.perf_counter()
                integrator.advance(q, SPEED_STEPS)
                best[shape] = max(best.get(shape, 0.0), SPEED_STEPS / (time.perf_counter() - start))
        ref = best["resolved"]
        print(f"  N = {n:3d}, dt = {dt * MUBAR:.4f}/mubar: "
              + "; ".join(f"{shape} {rate:7.0f} steps/s ({rate / ref:.2f} x resolved)" for shape, rate in best.items()),
              flush=True)
    return 0


def turn_table(traj):
    """The run's turns, classified and measured by :func:`actintrack.turns.classify_turns` (complete ones only)."""
    table = classify_turns(traj.frames_table(), traj.centerlines_table())
    return table[table["complete"]].reset_index(drop=True)


def _centres(table) -> list:
    """Strain at the middle of each turn's event (where the shape changes)."""
    mid = 0.5 * (table["event_frame_start"].to_numpy() + table["event_frame_end"].to_numpy())
    return np.round(mid * OUTPUT_INTERVAL, 2).tolist()


def ensemble(pairs, strain):
    """Turn statistics pooled over the paths at both steps, with standard errors."""
    print(f"\nover {len(pairs)} Brownian paths of {strain:g} strain units each "
          "(automatic step vs 10x smaller; +- standard errors):")
    rows = []
    for label, k in (("automatic dt", 0), ("dt / 10", 1)):
        turns = pd.concat([p[k] for p in pairs], ignore_index=True)
        n = len(turns)
        rate = 100.0 * n / (strain * len(pairs))
        rows.append((label, n, rate, turns))
        def mean_se(col):
            x = turns[col].to_numpy(dtype=float)
            x = x[np.isfinite(x)]
            return (x.mean(), x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else (float("nan"), float("nan"))
        e, se_e = mean_se("max_energy")
        pk, se_pk = mean_se("peak_energy")
        lee, se_lee = mean_se("min_end_to_end_ratio")
        kinds = turns["regime"].value_counts().to_dict()
        print(f"  {label:12s}: {n} turns, {rate:.2f} +- {rate / math.sqrt(max(n, 1)):.2f} per 100 strain; "
              f"max E (plateau mean for U/S turns, as in the paper) {e:.2f} +- {se_e:.2f}; "
              f"peak E {pk:.2f} +- {se_pk:.2f}; min L_ee/L {lee:.3f} +- {se_lee:.3f}; regimes {kinds}")
    (_, n_a, rate_a, t_a), (_, n_b, rate_b, t_b) = rows
    if min(n_a, n_b) < 2:
        print("  too few turns to compare; run more or longer paths")
        return
    for col, name in (("max_energy", "max E"), ("peak_energy", "peak E")):
        a, b = t_a[col].to_numpy(float), t_b[col].to_numpy(float)
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        se = math.hypot(a.std(ddof=1) / math.sqrt(len(a)), b.std(ddof=1) / math.sqrt(len(b)))
        print(f"  {name}: difference {100 * (a.mean() - b.mean()) / b.mean():+.2f} % "
              f"+- {100 * se / b.mean():.2f} % (standard error of the difference)")
    se_rate = math.hypot(rate_a / math.sqrt(n_a), rate_b / math.sqrt(n_b))
    print(f"  turn rate: difference {100 * (rate_a - rate_b) / rate_b:+.2f} % +- {100 * se_rate / rate_b:.2f} %")
    matched = []
    for a, b in pairs:
        matched += match_turns(a, b)
    if len(matched) > 1:
        print(f"  the same turn at both steps (centres within {MATCH_STRAIN:g} strain units; {len(matched)} turns "
              "on the same paths), paired differences relative to dt / 10, mean +- standard error:")
        for key, name in (("max_energy", "max E"), ("peak_energy", "peak E"), ("centre", "turn strain")):
            rel = np.array([(x[key] - y[key]) / y[key] for x, y in matched])
            rel = rel[np.isfinite(rel)]
            print(f"    {name:11s} {100 * rel.mean():+6.2f} % +- {100 * rel.std(ddof=1) / math.sqrt(len(rel)):.2f} %  "
                  f"(median |difference| {100 * np.median(np.abs(rel)):.1f} %, largest {100 * np.abs(rel).max():.1f} %)")
        shift = np.array([x["centre"] - y["centre"] for x, y in matched])
        print(f"    turn strain, absolute: median |difference| {np.median(np.abs(shift)):.2f}, largest "
              f"{np.abs(shift).max():.2f} strain units; same regime in {sum(x['regime'] == y['regime'] for x, y in matched)}"
              f" of {len(matched)}")


#: two turns on the same path, one per step size, are the same turn if their centres are this close
MATCH_STRAIN = 3.0


def match_turns(a, b) -> list:
    """Pairs of the same turn in two runs on one path (nearest centres within :data:`MATCH_STRAIN`)."""
    ca, cb = _centres(a), _centres(b)
    pairs, used = [], set()
    for i, x in enumerate(ca):
        if not cb:
            break
        j = int(np.argmin([abs(x - y) if k not in used else np.inf for k, y in enumerate(cb)]))
        if j in used or abs(x - cb[j]) > MATCH_STRAIN:
            continue
        used.add(j)
        row_a = {"max_energy": a["max_energy"].iloc[i], "peak_energy": a["peak_energy"].iloc[i], "centre": x,
                 "regime": a["regime"].iloc[i]}
        row_b = {"max_energy": b["max_energy"].iloc[j], "peak_energy": b["peak_energy"].iloc[j], "centre": cb[j],
                 "regime": b["regime"].iloc[j]}
        pairs.append((row_a, row_b))
    return pairs


def compare(a_traj, b_traj):
    """Print max E and the turn strains of two runs (a: automatic step, b: 10x smaller)."""
    a, b = summary(a_traj), summary(b_traj)
    for key in ("max_E", "max_E_16pt", "max_E_9pt", "min_Lee", "max_abs_chi"):
        rel = abs(a[key] - b[key]) / abs(b[key])
        print(f"  {key:12s} {a[key]:9.4f} vs {b[key]:9.4f}   relative difference {100 * rel:5.2f} %")
    print(f"  turns at strain {a['turns']} vs {b['turns']}")
    if a["turns"] and len(a["turns"]) == len(b["turns"]):
        diffs = np.abs(np.array(a["turns"]) - np.array(b["turns"]))
        rel = diffs / np.array(b["turns"])
        print(f"  turn strains differ by {np.round(diffs, 2).tolist()} strain units "
              f"(at most {100 * rel.max():.2f} % of the strain at the turn)")
    else:
        print("  the runs have different numbers of turns")


if __name__ == "__main__":
    raise SystemExit(main())
