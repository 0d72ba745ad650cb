"""``actintrack simulate``: a Brownian slender-body simulation written in the tables of ``process``."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from ..errors import ActintrackError
from ._options import add_output

NAME = "simulate"
HELP = "simulate a Brownian inextensible filament in shear flow (same tables as process)"
DESCRIPTION = (
    "Simulate an inextensible Euler-Bernoulli filament in the shear flow U0 = mubar y e_x with "
    "slender-body hydrodynamics (local drag plus the non-local operator by default) and thermal noise, "
    "in 2D (Liu et al. 2018, supporting information). Lengths are in the contour length L, time in "
    "8 pi mu L^4 / B; the tables report time as strain = mubar t and positions in um for --length-um. "
    "Writes <stem>_frames.csv, <stem>_centerlines.csv and <stem>_meta.json (stem 'simulation')."
)
ORDER = 40

STEM = "simulation"


def _float_or_inf(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'inf', got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("physics")
    flow = g.add_mutually_exclusive_group()
    flow.add_argument("--mu-bar", type=float, default=None, metavar="MUBAR",
                      help="elasto-viscous number 8 pi mu gamma_dot L^4 / B (default 0: no flow)")
    flow.add_argument("--mu-bar-over-c", type=float, default=None, metavar="X",
                      help="give mubar as a multiple of the slenderness c")
    g.add_argument("--lp-over-l", type=_float_or_inf, default=math.inf, metavar="LP_OVER_L",
                   help="persistence length over contour length; 'inf' switches the noise off")
    slender = g.add_mutually_exclusive_group()
    slender.add_argument("--c", type=float, default=None,
                         help="slenderness c = -ln(eps^2 e) (default: from --length-um and d = 8 nm)")
    slender.add_argument("--aspect-ratio", type=float, default=None, metavar="EPS",
                         help="aspect ratio eps = d / L (sets c)")
    g.add_argument("--mobility", choices=("nonlocal", "local"), default="nonlocal",
                   help="slender-body mobility: local drag plus non-local K, or local drag only")
    g.add_argument("--length-um", type=float, default=10.0,
                   help="contour length in um, to scale positions (and the default c)")

    n = parser.add_argument_group("numerics and run")
    n.add_argument("--n", type=int, default=64, help="points on the filament")
    n.add_argument("--dt", type=float, default=None,
                   help="time step in relaxation times 8 pi mu L^4 / B (default: automatic)")
    n.add_argument("--strain", type=float, default=None,
                   help="duration in strain units mubar t (with a flow; default 20)")
    n.add_argument("--relaxation-times", type=float, default=None, metavar="T",
                   help="duration in relaxation times (without flow; default 0.01)")
    n.add_argument("--output-every", type=float, default=None, metavar="INTERVAL",
                   help="time between saved frames, in strain units (with flow) or relaxation times "
                        "(default: duration / 200)")
    n.add_argument("--seed", type=int, default=0, help="random seed")
    n.add_argument("--initial-angle-deg", type=float, default=0.0,
                   help="initial angle of the filament from the flow direction, degrees counter-clockwise")
    n.add_argument("--perturbation", type=float, default=0.0, metavar="RAD",
                   help="RMS of a random initial perturbation of the tangent angle (radians)")
    add_output(parser, parquet=True)
    for action in parser._actions:  # the shared help speaks of an input file; a simulation has none
        if action.dest == "out":
            action.help = f"output folder (default: ./{STEM})"


def _positive(name: str, value, allow_zero: bool = False):
    if value is None:
        return
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise ActintrackError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value}")


def params_from_args(args):
    """Build :class:`simulation.SimulationParams` from parsed options (one-line errors on bad values)."""
    from simulation import SimulationParams, slenderness_from_aspect_ratio

    if args.n < 8:
        raise ActintrackError(f"--n must be at least 8, got {args.n}")
    if args.n > 1024:
        raise ActintrackError(f"--n must be at most 1024, got {args.n}")
    _positive("--dt", args.dt)
    _positive("--strain", args.strain)
    _positive("--relaxation-times", args.relaxation_times)
    _positive("--output-every", args.output_every)
    _positive("--length-um", args.length_um)
    _positive("--c", args.c)
    _positive("--mu-bar", args.mu_bar, allow_zero=True)
    _positive("--mu-bar-over-c", args.mu_bar_over_c, allow_zero=True)
    _positive("--perturbation", args.perturbation, allow_zero=True)
    if args.seed < 0:
        raise ActintrackError(f"--seed must be >= 0, got {args.seed}")
    if math.isnan(args.lp_over_l) or args.lp_over_l <= 0:
        raise ActintrackError(f"--lp-over-l must be > 0 (or 'inf'), got {args.lp_over_l}")
    if args.aspect_ratio is not None:
        if not (0 < args.aspect_ratio < math.exp(-0.5)):
            raise ActintrackError(f"--aspect-ratio must be between 0 and {math.exp(-0.5):.3f}, got {args.aspect_ratio}")
        c = slenderness_from_aspect_ratio(args.aspect_ratio)
    elif args.c is not None:
        c = args.c
    else:
        c = slenderness_from_aspect_ratio(8e-3 / args.length_um)
    if args.mu_bar_over_c is not None:
        mubar = args.mu_bar_over_c * c
    else:
        mubar = args.mu_bar if args.mu_bar is not None else 0.0
    if mubar > 0:
        if args.relaxation_times is not None:
            raise ActintrackError("--relaxation-times is for runs without flow; with --mu-bar > 0 give --strain")
        duration = args.strain
    else:
        if args.strain is not None:
            raise ActintrackError("--strain needs a flow (--mu-bar > 0); without flow give --relaxation-times")
        duration = args.relaxation_times
    return SimulationParams(
        mubar=mubar, lp_over_l=args.lp_over_l, c=c, n_points=args.n, dt=args.dt, duration=duration,
        output_interval=args.output_every, seed=args.seed, initial_angle_deg=args.initial_angle_deg,
        perturbation=args.perturbation, mobility=args.mobility, length_um=args.length_um)


def simulation_outputs(stem: str):
    """``owns(name)``: the files :meth:`simulation.Trajectory.write` writes for ``stem``."""
    from ..outputs import owned_by_stem

    return owned_by_stem(stem, suffixes=[f"_{t}{ext}" for t in ("frames", "centerlines", "turns")
                                         for ext in (".csv", ".parquet")] + ["_meta.json"])


def run(args) -> int:
    from simulation import simulate

    from ..outputs import staged_output

    params = params_from_args(args)
    out = Path(args.out) if args.out is not None else Path.cwd() / STEM
    dt, per_output, n_out = params.steps()
    if not args.quiet and not args.json:
        print(f"simulate: mubar = {params.mubar:.6g}, lp/L = {params.lp_over_l:g}, c = {params.slenderness:.4g}, "
              f"N = {params.n_points}, dt = {dt:.3g} relaxation times, {per_output * (n_out - 1)} steps, "
              f"{params.mobility} mobility", file=sys.stderr)
    # Locked and staged from the start: a second run on the same folder refuses before simulating,
    # and a failed or interrupted run leaves the folder as it was.
    with staged_output(out, owns=simulation_outputs(STEM)) as staging:
        trajectory = simulate(params, progress=not args.quiet)
        paths = staging.final_paths(trajectory.write(staging.path, STEM, parquet=args.parquet))
    frames = trajectory.frames_table()
    summary = {
        "out": str(out),
        "files": {k: str(v) for k, v in paths.items()},
        "mubar": params.mubar,
        "c": params.slenderness,
        "lp_over_l": params.lp_over_l if math.isfinite(params.lp_over_l) else "inf",
        "n_points": params.n_points,
        "dt": dt,
        "steps": trajectory.info["steps"],
        "n_frames": trajectory.n_frames,
        "wall_time_s": trajectory.info["wall_time_s"],
        "max_energy": float(frames["energy"].max()),
        "min_omega": float(frames["omega"].min()),
        "min_end_to_end_over_L": float(frames["end_to_end_um"].min() / params.length_um),
    }
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        print(f"simulate: wrote {paths['frames']}, {paths['centerlines'].name}, {paths['meta'].name} "
              f"({trajectory.n_frames} frames, {summary['wall_time_s']:.2f} s)")
    return 0
