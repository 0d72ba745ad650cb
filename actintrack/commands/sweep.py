"""``actintrack sweep``: a phase-diagram sweep of simulations on Dask (local, a running scheduler, or a batch cluster)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import ActintrackError
from ._options import add_execution, add_flow_physics, add_output, merge_execution

NAME = "sweep"
HELP = "phase-diagram sweep: simulations over mubar/c, lp/L and seeds, in parallel on Dask, resumable"
DESCRIPTION = (
    "Simulate every point of a grid in (mubar/c, lp/L) with --seeds replicates, classify each run's turns "
    "(tumble, C, U, S) and write, into --out, one folder per run (tasks/<name>/: frames, turns, meta, "
    "result.json), the tidy table sweep_runs.csv, sweep_points.csv, the phase chart, the order-parameter "
    "figure and the U-turn fraction near the second transition. The grid comes from CONFIG.toml and/or the "
    "options (options win). Runs go to a local Dask cluster (--workers, default: one per core), a running "
    "scheduler (--scheduler tcp://host:8786) or a SLURM/PBS cluster (--cluster slurm --cluster-config FILE, "
    "needs pip install 'actintrack[cluster]'). Re-running the same command skips finished runs, so a killed "
    "sweep resumes where it stopped; failed runs are retried, recorded in errors/ and run again next time. "
    "Exit code 1 when some runs failed."
)
ORDER = 60


def add_arguments(parser) -> None:
    from pipelines.sweep import SweepConfig

    d = SweepConfig()
    parser.add_argument("config", nargs="?", type=Path, default=None, metavar="CONFIG.toml",
                        help="sweep file ([sweep] keys as the options below, [execution] for workers/scheduler/cluster)")
    g = parser.add_argument_group("grid (override the file)")
    g.add_argument("--mu-bar-over-c", default=None, metavar="LIST",
                   help="mubar/c values: comma list, or START:STOP:NUM[:linear] (log-spaced by default) "
                        f"[default: {','.join(f'{v:g}' for v in d.mubar_over_c)}]")
    g.add_argument("--lp-over-l", default=None, metavar="LIST",
                   help=f"lp/L values, as above [default: {','.join(f'{v:g}' for v in d.lp_over_l)}]")
    g.add_argument("--seeds", type=int, default=None, help=f"replicates per point [default: {d.seeds}]")
    g.add_argument("--seed", type=int, default=None,
                   help=f"base seed; each run's seed is a SeedSequence child of it [default: {d.seed}]")
    g = parser.add_argument_group("each simulation (override the file)")
    g.add_argument("--strain", type=float, default=None, help=f"run length in strain units [default: {d.strain:g}]")
    g.add_argument("--n", type=int, default=None, help=f"points on the filament [default: {d.n_points}]")
    g.add_argument("--c", type=float, default=None,
                   help="slenderness c = -ln(eps^2 e) [default: from --length-um and --diameter-nm]")
    g.add_argument("--length-um", type=float, default=None,
                   help=f"filament length in um (sets c and the output scale) [default: {d.length_um:g}]")
    g.add_argument("--mobility", choices=["nonlocal", "local"], default=None,
                   help=f"slender-body mobility [default: {d.mobility}]")
    g.add_argument("--output-every", type=float, default=None, metavar="STRAIN",
                   help=f"strain between saved frames [default: {d.output_every:g}]")
    g.add_argument("--dt", type=float, default=None, help="time step in relaxation times [default: automatic]")
    g.add_argument("--initial-angle-deg", type=float, default=None,
                   help=f"initial orientation from the flow, degrees [default: {d.initial_angle_deg:g}]")
    g.add_argument("--centerlines", action="store_true", default=None,
                   help="also store every run's centrelines table")
    add_flow_physics(parser, flow=False, physics=("diameter_nm",))  # c from the diameter (--diameter-nm)
    add_output(parser, parquet=True)
    add_execution(parser, items="runs")
    g.add_argument("--no-figures", action="store_true", help="write the tables but no figures")


def run(args) -> int:
    from pipelines.sweep import load_sweep_config, run_sweep

    overrides = {
        "mubar_over_c": args.mu_bar_over_c, "lp_over_l": args.lp_over_l, "seeds": args.seeds,
        "seed": args.seed, "strain": args.strain, "n_points": args.n, "c": args.c,
        "length_um": args.length_um, "diameter_nm": args.diameter_nm, "mobility": args.mobility,
        "output_every": args.output_every, "dt": args.dt, "initial_angle_deg": args.initial_angle_deg,
        "keep_centerlines": args.centerlines, "parquet": True if args.parquet else None,
    }
    config, execution = load_sweep_config(args.config, overrides)
    execution = merge_execution(execution, args)
    out = args.out
    if out is None:
        if args.config is None:
            raise ActintrackError("--out DIR is required when no sweep file is given")
        out = args.config.parent / f"{args.config.stem}_sweep"

    result = run_sweep(config, out, workers=execution.get("workers"), scheduler=execution.get("scheduler"),
                       cluster=execution.get("cluster"), cluster_config=execution.get("cluster_config"),
                       retries=execution.get("retries", 1), progress=not args.quiet,
                       figures=not args.no_figures)
    report = result.report
    if args.json:
        print(json.dumps(result.to_dict(), allow_nan=False, default=str))
    else:
        if report.n_done or report.n_failed:
            print(f"sweep: {len(report.outcomes)} runs ({report.executor}): {report.n_done} done, "
                  f"{report.n_skipped} already finished, {report.n_failed} failed ({report.elapsed_s:.1f} s)")
        else:
            print(f"sweep: {len(report.outcomes)} runs, all already finished")
        if len(result.points):
            print(f"{'mubar/c':>10} {'lp/L':>6} {'turns':>6}  tumble/C/U/S/unclassified   dominant")
            for p in result.points.itertuples(index=False):
                counts = "/".join(str(getattr(p, f"n_{r}")) for r in ("tumble", "C", "U", "S", "unclassified"))
                dominant = p.dominant_regime if isinstance(p.dominant_regime, str) else "-"
                print(f"{p.mubar_over_c:>10.6g} {p.lp_over_l:>6.3g} {p.n_turns:>6}  {counts:<27}  {dominant}")
        for note in result.notes:
            print(f"note: {note}")
        print(f"results in {report.out_dir}")
    if not report.ok:
        first = report.failed[0]
        print(f"actintrack sweep: {report.n_failed} of {len(report.outcomes)} runs failed (first: {first.name}: "
              f"{first.error}); see {Path(report.out_dir) / 'errors'}; re-run the command to retry them",
              file=sys.stderr)
        return 1
    return 0
