"""``actintrack batch``: a whole campaign of movies in parallel on Dask, one summary, one phase chart."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from ..errors import ActintrackError
from ._options import add_calibration, add_execution, add_flow_physics, add_output, flow_physics_given, merge_execution

NAME = "batch"
HELP = "a campaign of movies: process them in parallel (Dask), resumable; summary table, phase chart, HTML report"
DESCRIPTION = (
    "Process every movie of a campaign (CAMPAIGN.toml, a CSV manifest with one row per movie, or movie files "
    "and quoted globs such as 'movies/*.tif') as 'actintrack process' would, add the local shear rate, mubar "
    "and mubar/c, classify the turns (tumble, C, U, S) and write, into --out, one folder per movie "
    "(movies/<name>/), the tidy table campaign_summary.csv (one row per movie and turn), campaign_movies.csv, "
    "the phase chart and order-parameter figures (experiments filled; with --sweep DIR the simulations of "
    "'actintrack sweep' open), the tumbling frequency against the shear rate with its fitted exponent, and "
    "campaign_report.html (offline, every movie with a thumbnail, sortable). The shear rate of a movie is "
    "--shear-rate / shear_rate, or the duct flow of the channel (--channel-config, flow_rate_nl_s) at the "
    "filament's position (y_um, a stage record, or its speed). Command-line values override the campaign's "
    "[defaults] but not what a [[movies]] entry sets. Movies run on a local Dask cluster (--workers, default: "
    "one per core), a running scheduler (--scheduler tcp://host:8786) or a SLURM/PBS cluster. Re-running "
    "skips finished movies and redoes those whose file or settings changed; a failing movie is reported "
    "(errors/<name>.json) and does not stop the others. Physical parameters not given anywhere are "
    "the paper's (the defaults listed with each option). Exit code 1 when some movies failed."
)
ORDER = 55


def add_arguments(parser) -> None:
    parser.add_argument("inputs", nargs="+", metavar="CAMPAIGN.toml|MANIFEST.csv|MOVIE",
                        help="a campaign file, a CSV manifest, or movie files and globs (quote globs)")
    add_calibration(parser)
    add_flow_physics(parser)
    g = parser.add_argument_group("campaign flow (the options above override the campaign's defaults)")
    g.add_argument("--channel-config", type=Path, default=None, metavar="CHANNEL.toml",
                   help="channel geometry and flow: width_um, height_um, z_um, flow_rate_nl_s, and how filaments "
                        "are placed (y_um, stage_csv + stage_y_offset_um, or y_from_velocity); in --stage-csv "
                        "'{stem}' stands for the movie's stem")
    g.add_argument("--flow-direction", choices=["+x", "-x", "+y", "-y"], default=None,
                   help="direction of the flow in the image [default: +x]")
    g.add_argument("--gradient-sign", type=int, choices=[1, -1], default=None, help="[default: 1]")
    add_output(parser, parquet=True)
    g = parser.add_argument_group("campaign outputs")
    g.add_argument("--sweep", type=Path, default=None, metavar="DIR",
                   help="folder of an 'actintrack sweep' run: its simulations are drawn beside the experiments")
    g.add_argument("--title", default=None, help="title of the report [default: the campaign's]")
    g.add_argument("--no-overlay", action="store_true", help="no overlay video or observables figure per movie")
    g.add_argument("--no-report", action="store_true", help="write the tables but no figures and no HTML report")
    add_execution(parser, items="movies")

def _options(args) -> dict:
    from ._options import parse_frames

    if args.pixel_units:
        raise ActintrackError("--pixel-units: a campaign needs lengths in um (mubar); give --pixel-size")
    if args.frames is not None:
        parse_frames(args.frames)
    return {
        "pixel_size": args.pixel_size, "frame_interval": args.frame_interval, "channel": args.channel,
        "z": args.z, "frames": args.frames, **flow_physics_given(args),
        "flow_direction": args.flow_direction, "gradient_sign": args.gradient_sign,
        "overlay": False if args.no_overlay else None,
    }


def _fmt(value, spec=".3g") -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "-"
    return format(v, spec) if math.isfinite(v) else "-"


def run(args) -> int:
    from pipelines.batch import load_campaign, run_batch

    campaign = load_campaign(args.inputs, options=_options(args), channel_config=args.channel_config,
                             title=args.title)
    if args.parquet:
        import dataclasses

        campaign = dataclasses.replace(campaign, parquet=True)
    execution = merge_execution(campaign.execution, args)

    result = run_batch(campaign, args.out, workers=execution.get("workers"), scheduler=execution.get("scheduler"),
                       cluster=execution.get("cluster"), cluster_config=execution.get("cluster_config"),
                       retries=execution.get("retries", 1), progress=not (args.quiet or args.json),
                       sweep=args.sweep, report=not args.no_report)
    report = result.report
    if args.json:
        print(json.dumps(result.to_dict(), allow_nan=False, default=str))
    else:
        print(f"batch: {len(report.outcomes)} movies ({report.executor}): {report.n_done} processed, "
              f"{report.n_skipped} already finished, {report.n_failed} failed ({report.elapsed_s:.1f} s)")
        movies = result.movies
        if len(movies):
            print(f"{'movie':<28} {'regime':<8} {'turns':>5} {'L um':>6} {'shear/s':>8} {'mubar/c':>9} "
                  f"{'lp/L':>6}  quality")
            for m in movies.sort_values("mubar", na_position="last").itertuples(index=False):
                if m.run_status != "ok":
                    print(f"{m.movie:<28} {'FAILED':<8} {str(m.error)[:90]}")
                    continue
                regime = m.dominant_regime if isinstance(m.dominant_regime, str) else "-"
                flags = f" ({m.quality_flags})" if isinstance(m.quality_flags, str) and m.quality_flags else ""
                print(f"{m.movie:<28} {regime:<8} {int(m.n_complete_turns):>5} {_fmt(m.length_um):>6} "
                      f"{_fmt(m.shear_rate_s):>8} {_fmt(m.mubar_over_c, '.4g'):>9} {_fmt(m.lp_over_l):>6}  "
                      f"{m.quality}{flags}")
        fit = result.fits.get("shear_rate")
        if fit is not None and math.isfinite(fit.exponent):
            err = f" +- {fit.exponent_err:.2f}" if math.isfinite(fit.exponent_err) else ""
            print(f"tumbling frequency ~ shear rate^{fit.exponent:.3f}{err} ({fit.n} movies; "
                  "the paper: 2/3, towards 3/4 in strong flows)")
        for note in result.notes:
            print(f"note: {note}")
        if "report" in result.files:
            print(f"report: {result.files['report']}")
        print(f"results in {report.out_dir}")
    if not report.ok:
        first = report.failed[0]
        print(f"actintrack batch: {report.n_failed} of {len(report.outcomes)} movies failed (first: {first.name}: "
              f"{first.error}); see {Path(report.out_dir) / 'errors'}; re-run the command to retry them",
              file=sys.stderr)
        return 1
    return 0
