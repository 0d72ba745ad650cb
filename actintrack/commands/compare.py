"""``actintrack compare``: an experiment against matched simulations, or any two frames tables."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import ActintrackError
from ._options import add_calibration, add_flow_physics, add_output, flow_from_args, parse_frames, physics_from_args

NAME = "compare"
HELP = "experiment against matched simulations (or two frames tables): alignment, agreement scores, HTML report"
DESCRIPTION = (
    "actintrack compare MOVIE.tif: process the movie, measure the filament's length and take the local shear "
    "rate (--shear-rate, or the channel: --flow-rate-nl-s and --y-um with --width-um/--height-um/--z-um), "
    "compute mubar, c and lp/L with their uncertainties, run --seeds matched Brownian simulations, align them "
    "with the experiment in strain (on the turn's event: the axis crossing the gradient direction for flips, "
    "the minimum of L_ee/L for folds), score omega, chi, E and L_ee/L (RMS difference in units of the seeds' "
    "spread) and write tables (CSV), figures (PNG, PDF) and a self-contained report.html into --out. "
    "actintrack compare A_frames.csv B_frames.csv [C_frames.csv ...]: compare table A with table B (or with "
    "the ensemble B, C, ...), with the same alignment and scores; centrelines next to the tables "
    "(<stem>_centerlines.csv) are used when present."
)
ORDER = 50

_TABLE_SUFFIXES = (".csv", ".parquet")
_MOVIE_SUFFIXES = (".tif", ".tiff")


def add_arguments(parser) -> None:
    parser.add_argument("inputs", nargs="+", type=Path, metavar="INPUT",
                        help="one movie (.tif), or two or more frames tables (.csv/.parquet): "
                             "the first is the reference")
    add_flow_physics(parser)
    g = parser.add_argument_group("matched simulations")
    g.add_argument("--seeds", type=int, default=8, help="number of simulations (independent noise; 8 for the turns verdict)")
    g.add_argument("--seed", type=int, default=0, help="root seed; each run's seed is a SeedSequence child of it")
    g.add_argument("--sim-strain", type=float, default=None, metavar="STRAIN",
                   help="duration of each simulation in strain units [default: 1.5 x the movie's span + 4]")
    g.add_argument("--n", type=int, default=64, help="points on the simulated filament")
    g.add_argument("--mobility", choices=["nonlocal", "local"], default="nonlocal",
                   help="slender-body mobility of the simulations")
    add_calibration(parser)
    g = parser.add_argument_group("report")
    g.add_argument("--no-overlay", action="store_true", help="skip process's overlay video and figure")
    g.add_argument("--no-pdf", action="store_true", help="write the figures as PNG only")
    add_output(parser, parquet=False)


def _kind(inputs: list[Path]) -> str:
    suffixes = {p.suffix.lower() for p in inputs}
    if all(s in _MOVIE_SUFFIXES for s in suffixes):
        if len(inputs) != 1:
            raise ActintrackError(f"give one movie, got {len(inputs)} ({', '.join(p.name for p in inputs)})")
        return "movie"
    if all(s in _TABLE_SUFFIXES for s in suffixes):
        if len(inputs) < 2:
            raise ActintrackError(f"{inputs[0]}: a frames table needs another table to compare it with")
        return "tables"
    raise ActintrackError("inputs: give one movie (.tif/.tiff) or two or more frames tables (.csv/.parquet), "
                          f"got {', '.join(p.name for p in inputs)}")


def _centerlines_beside(frames_path: Path):
    """``<stem>_centerlines.<ext>`` next to ``<stem>_frames.<ext>``, read if it exists."""
    from ..tables import read_table

    name = frames_path.name
    for marker in ("_frames.csv", "_frames.parquet"):
        if name.endswith(marker):
            candidate = frames_path.with_name(name[: -len(marker)] + marker.replace("_frames", "_centerlines"))
            if candidate.exists():
                return read_table(candidate)
    return None


def _label(path: Path) -> str:
    stem = path.stem
    return stem[: -len("_frames")] if stem.endswith("_frames") else stem


def _run_tables(args) -> dict:
    from pipelines.compare import compare_tables, save_summary_json, write_comparison_tables
    from pipelines.compare_report import write_tables_report

    from ..outputs import owned_by_stem, staged_output
    from ..tables import read_table

    for p in args.inputs:
        if not p.exists():
            raise ActintrackError(f"{p}: no such file")
    frames = [read_table(p) for p in args.inputs]
    lines = [_centerlines_beside(p) for p in args.inputs]
    labels = [_label(p) for p in args.inputs]
    if len(set(labels)) != len(labels):
        labels = [f"{lab}[{k}]" for k, lab in enumerate(labels)]
    comparison = compare_tables(frames[0], frames[1:], a_label=labels[0], b_labels=labels[1:],
                                a_centerlines=lines[0], b_centerlines=lines[1:], shear_rate_s=args.shear_rate_s)
    out = Path(args.out or args.inputs[0].parent / f"{labels[0]}_compare")
    stem = labels[0]
    owns = owned_by_stem(stem, prefixes=(f"{stem}_compare",), names=("report.html",))
    with staged_output(out, owns=owns) as staging:  # swapped in whole once everything is written
        paths = write_comparison_tables(comparison, staging.path, stem)
        have_lines = lines[0] is not None and all(c is not None for c in lines[1:])
        paths.update(write_tables_report(comparison, staging.path, stem,
                                         reference_centerlines=lines[0] if have_lines else None,
                                         member_centerlines=lines[1:] if have_lines else None,
                                         formats=("png",) if args.no_pdf else ("png", "pdf")))
        summary = comparison.summary()
        summary.update({"inputs": [str(p) for p in args.inputs], "out": str(staging.out),
                        "outputs": {k: str(v) for k, v in staging.final_paths(paths).items()}})
        save_summary_json(summary, staging.path / f"{stem}_compare_summary.json")
    return summary


def _run_movie(args) -> dict:
    from pipelines.compare import compare_movie

    options = {}
    if args.z is not None:
        options["z"] = args.z
    if args.no_overlay:
        options["overlay"] = False
    if args.pixel_units:
        raise ActintrackError("--pixel-units: compare needs lengths in um (mubar depends on L^4); give --pixel-size")
    result = compare_movie(
        args.inputs[0], flow=flow_from_args(args), physics=physics_from_args(args), seeds=args.seeds,
        seed=args.seed, sim_strain=args.sim_strain, n=args.n, mobility=args.mobility, out=args.out,
        quiet=args.quiet or args.json, pixel_size=args.pixel_size, frame_interval=args.frame_interval,
        channel=args.channel, frames=parse_frames(args.frames) if args.frames else None, process_options=options,
        figure_formats=("png",) if args.no_pdf else ("png", "pdf"))
    return result.summary()


def run(args) -> int:
    kind = _kind(list(args.inputs))
    if kind == "tables":
        movie_only = [name for name, value in (("--flow-rate-nl-s", args.flow_rate_nl_s), ("--y-um", args.y_um),
                                               ("--stage-csv", args.stage_csv),
                                               ("--y-from-velocity", args.y_from_velocity))
                      if value is not None]
        if movie_only:
            raise ActintrackError(f"{', '.join(movie_only)}: only for a movie (tables carry their own strain)")
        summary = _run_tables(args)
    else:
        summary = _run_movie(args)
    if args.json:
        print(json.dumps(summary, allow_nan=False))
        return 0
    print(summary["verdict_line"])
    if "matched" in summary:
        m = summary["matched"]
        print(f"  L = {m['length_um']:.3g} ± {m['length_err_um']:.2g} um, shear rate {m['shear_rate_s']:.3g} 1/s, "
              f"mubar = {m['mubar']:.3g} ± {m['mubar_err']:.2g}, c = {m['c']:.3g}, "
              f"mubar/c = {m['mubar_over_c']:.3g}, lp/L = {m['lp_over_l']:.3g}; seeds {summary['seeds']}")
    print(f"  report: {Path(summary['out']) / 'report.html'}")
    return 0
