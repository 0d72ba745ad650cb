"""How far the Brownian scheme's equilibrium is from the worm-like chain's, by step size and stiffness.

A free filament without flow (local drag, c = 15) is run from an exact
equilibrium sample; the mean discrete bending energy and the variances of
the tangent-angle cosine modes a_1..a_4 are compared with their exact values
for the discrete chain (``simulation.equilibrium``). Each line pools three
seeds; the figures are relative biases (measured / exact - 1) with their
standard errors (batch means within each run, combined over the runs).

``dt`` is given as ``dt lambda_1`` (``lambda_1 = (c + 2) beta_1^4``, the
slowest bending rate). Flow runs use ``0.005 / mubar``, which is
``dt lambda_1 = 2.8 / (mubar/c)`` at c = 15: 3e-3 at mubar/c = 1e3, 3e-4 at 1e4,
2e-5 for the paper's U-turn movie.

By default the Brownian step evaluates the mobility on the deterministic
shape (``simulation.stepper``: the state less the noise-driven part of its
unresolved modes, ``RESOLVED_RATE``); ``--resolved-shape-mobility`` repeats the
table with the resolved modes only (the scheme before, which smoothed folds
in flow) and ``--full-shape-mobility`` with the full shape (the scheme that
was biased here).

Run:  python benchmarks/bench_equilibrium_bias.py            (about 15 minutes)
      python benchmarks/bench_equilibrium_bias.py --quick    (L/lp = 1 only)
      python benchmarks/bench_equilibrium_bias.py --n 32 --quick --full-shape-mobility
      python benchmarks/bench_equilibrium_bias.py --quick --dt 1e-3 1e-2   (chosen rows)
      python benchmarks/bench_equilibrium_bias.py --quick --dt 1 --seeds 4 5 6 7 8 9   (other seeds)
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from simulation.checks import measure_equilibrium  # noqa: E402
from simulation.params import BETA_1  # noqa: E402
from simulation.stepper import RESOLVED_RATE  # noqa: E402

C = 15.0
LAMBDA_1 = (C + 2.0) * BETA_1**4
SEEDS = (1, 2, 3)
#: steps per run for each dt lambda_1 (other values given with --dt: 3e5):
#: ~300 slowest relaxation times or more (150 at 1e-4,
#: where the a_1 figure is correspondingly less certain)
STEPS = {1e-4: 1_500_000, 1e-3: 600_000, 1e-2: 300_000, 1e-1: 100_000, 1.0: 30_000}


def measure(n_points: int, mobility: str, lp_over_l: float, dt_lambda: float, resolved_rate,
            mobility_shape: str = "deterministic", seeds=SEEDS) -> dict:
    """Pooled relative biases over ``seeds``."""
    energy, energy_se, modes, modes_se = [], [], [], []
    for seed in seeds:
        m = measure_equilibrium(n_points, C, mobility, lp_over_l, dt_lambda / LAMBDA_1, STEPS.get(dt_lambda, 300_000),
                                max(1, int(round(5e-3 / dt_lambda))), seed=seed,
                                resolved_rate=resolved_rate, mobility_shape=mobility_shape)
        energy.append(m.energy / m.energy_exact - 1.0)
        energy_se.append(m.energy_se / m.energy_exact)
        modes.append(m.mode_variance / m.mode_variance_exact - 1.0)
        modes_se.append(m.mode_variance_se / m.mode_variance_exact)
    k = len(seeds)
    return {
        "energy": float(np.mean(energy)),
        "energy_se": float(math.sqrt(np.sum(np.square(energy_se))) / k),
        "modes": np.mean(modes, axis=0),
        "modes_se": np.sqrt(np.sum(np.square(modes_se), axis=0)) / k,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="L/lp = 1 only")
    parser.add_argument("--n", type=int, default=16, help="nodes (default 16)")
    parser.add_argument("--mobility", default="local", choices=("local", "nonlocal"))
    parser.add_argument("--full-shape-mobility", action="store_true",
                        help="evaluate the mobility on the full shape every step (the scheme before "
                             "the resolved-shape mobility; shows the bias that removed)")
    parser.add_argument("--resolved-shape-mobility", action="store_true",
                        help="evaluate the mobility and flow force on the resolved modes only (the scheme "
                             "before the deterministic shape; see simulation.stepper)")
    parser.add_argument("--dt", type=float, nargs="+", default=list(STEPS),
                        help="the dt lambda_1 rows to run (default: all of %(default)s)")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS),
                        help="seeds pooled per row (default: %(default)s)")
    args = parser.parse_args(argv)
    rate = None if args.full_shape_mobility else RESOLVED_RATE
    shape = "full" if rate is None else ("resolved" if args.resolved_shape_mobility else "deterministic")
    stiffness = (1.0,) if args.quick else (0.5, 1.0, 2.0)
    print(f"mobility on the {shape} shape "
          f"({'every mode' if rate is None else f'modes with dt lambda_n <= {rate:g} resolved'})")
    print(f"N = {args.n}, {args.mobility} mobility, c = {C:g}; relative bias (measured/exact - 1) "
          f"+- standard error, seeds {' '.join(map(str, args.seeds))} pooled")
    print(f"{'L/lp':>5} {'dt lambda_1':>11}   {'<E>':>16}   " + "   ".join(f"{f'<a_{n}^2>':>16}" for n in range(1, 5)))
    for l_over_lp in stiffness:
        for dt_lambda in args.dt:
            t0 = time.perf_counter()
            r = measure(args.n, args.mobility, 1.0 / l_over_lp, dt_lambda, rate, shape, seeds=args.seeds)
            cells = [f"{100 * r['energy']:+6.2f} +- {100 * r['energy_se']:4.2f} %"]
            cells += [f"{100 * b:+6.2f} +- {100 * s:4.2f} %" for b, s in zip(r["modes"], r["modes_se"])]
            print(f"{l_over_lp:5.2g} {dt_lambda:11.0e}   " + "   ".join(cells)
                  + f"   ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
