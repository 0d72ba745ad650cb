"""Options shared by several subcommands: same name, same meaning everywhere."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import ActintrackError


def add_calibration(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("calibration (overrides the file's metadata)")
    g.add_argument("--pixel-size", type=float, default=None, metavar="UM",
                   help="pixel size in um per pixel")
    g.add_argument("--pixel-units", action="store_true",
                   help="report lengths in pixels when the file has no calibration")
    g.add_argument("--frame-interval", type=float, default=None, metavar="S",
                   help="time between frames in seconds")
    g.add_argument("--channel", type=int, default=None, help="channel index of a multi-channel file")
    g.add_argument("--z", type=int, default=None, help="z plane of a stack with both Z and T axes")
    g.add_argument("--frames", default=None, metavar="A:B",
                   help="process frames A to B-1 (Python slice; either side may be empty)")


def _default(record, name: str):
    """A field's default, for the help text (the records hold the only copy of each default)."""
    import dataclasses

    return {f.name: f.default for f in dataclasses.fields(record)}[name]


def add_flow_physics(parser: argparse.ArgumentParser, *, flow: bool = True, physics=None) -> None:
    """The flow and physics options, once for every subcommand: the fields of ``Flow`` and ``Physics``.

    ``flow=False`` leaves out the shear-rate options; ``physics`` (field names)
    keeps only those physics options (a simulation sweep needs the diameter only).

    Every option defaults to None ("not given"), so that a campaign's own
    settings are not overridden; :func:`flow_physics_given` collects what was
    given, :func:`flow_from_args` and :func:`physics_from_args` build the
    records with the records' own defaults for the rest.
    """
    from ..flow import Flow, Physics

    g = _Subset(parser.add_argument_group("physical parameters (actintrack.flow.Physics)"), physics)
    g.add_argument("--viscosity", dest="viscosity_pa_s", type=float, default=None, metavar="PA_S",
                   help=f"solvent viscosity in Pa s [default: {_default(Physics, 'viscosity_pa_s'):g}]")
    g.add_argument("--lp-um", dest="lp_um", type=float, default=None,
                   help=f"persistence length in um [default: {_default(Physics, 'lp_um'):g}]")
    g.add_argument("--diameter-nm", dest="diameter_nm", type=float, default=None,
                   help=f"filament diameter in nm [default: {_default(Physics, 'diameter_nm'):g}]")
    g.add_argument("--temperature-c", dest="temperature_c", type=float, default=None,
                   help=f"temperature in degrees Celsius [default: {_default(Physics, 'temperature_c'):g}]")
    g.add_argument("--sigma-length-um", dest="sigma_length_um", type=float, default=None, metavar="UM",
                   help=f"uncertainty of L for mubar_err [default: {_default(Physics, 'sigma_length_um'):g}]")
    if not flow:
        return
    g = parser.add_argument_group(
        "local shear rate (actintrack.flow.Flow): --shear-rate, or the channel flow",
        "The duct flow of the channel (see `actintrack shear`) at the filament's distance from the side "
        "wall, found from the stage record, from the filament's speed, or given.")
    g.add_argument("--shear-rate", dest="shear_rate_s", type=float, default=None, metavar="PER_S",
                   help="a constant shear rate (1/s): strain = shear rate x time, and mubar")
    g.add_argument("--flow-rate-nl-s", dest="flow_rate_nl_s", type=float, default=None, metavar="NL_S",
                   help="flow rate Q through the channel, nL/s")
    g.add_argument("--width-um", dest="width_um", type=float, default=None, metavar="UM",
                   help=f"channel width W along the shear gradient [default: {_default(Flow, 'width_um'):g}]")
    g.add_argument("--height-um", dest="height_um", type=float, default=None, metavar="UM",
                   help=f"channel height H along the optical axis [default: {_default(Flow, 'height_um'):g}]")
    g.add_argument("--z-um", dest="z_um", type=float, default=None, metavar="UM",
                   help=f"focal plane above the bottom wall [default: {_default(Flow, 'z_um'):g}]")
    g.add_argument("--y-um", dest="y_um", type=float, default=None, metavar="UM",
                   help="a fixed distance of the filament from the side wall")
    g.add_argument("--stage-csv", dest="stage_csv", default=None, metavar="FILE",
                   help="stage record: CSV with time_s, stage_x_um, stage_y_um (times on the movie's clock)")
    g.add_argument("--stage-y-offset-um", dest="stage_y_offset_um", type=float, default=None, metavar="UM",
                   help="with --stage-csv: channel y (um from the side wall) imaged at output y = 0 when the "
                        "stage reads 0")
    g.add_argument("--image-y-sign", dest="image_y_sign", type=int, default=None, choices=[1, -1],
                   help="-1 when the stage's y axis points against the output +y [default: 1]")
    g.add_argument("--y-from-velocity", dest="y_from_velocity", nargs="?", const="lower", default=None,
                   choices=["lower", "upper"],
                   help="place each filament where the flow moves at its median speed along the flow (with "
                        "--stage-csv, the stage's motion is added); optional side of the centre line "
                        "(default lower; |du/dy| is the same on both)")
    g.add_argument("--sigma-shear-rate", dest="sigma_shear_rate_s", type=float, default=None, metavar="PER_S",
                   help=f"uncertainty of the shear rate for strain_err and mubar_err "
                        f"[default: {_default(Flow, 'sigma_shear_rate_s'):g}]")


class _Subset:
    """An argument group that adds only the options whose ``dest`` is in ``keep`` (None: all)."""

    def __init__(self, group, keep):
        self.group, self.keep = group, None if keep is None else set(keep)

    def add_argument(self, *flags, **kwargs):
        if self.keep is None or kwargs.get("dest") in self.keep:
            self.group.add_argument(*flags, **kwargs)


def flow_physics_given(args: argparse.Namespace) -> dict:
    """The flow and physics options given on the command line, by field name."""
    from ..flow import FLOW_FIELDS, PHYSICS_FIELDS

    return {name: getattr(args, name) for name in (*FLOW_FIELDS, *PHYSICS_FIELDS)
            if getattr(args, name, None) is not None}


def flow_from_args(args: argparse.Namespace):
    """The :class:`~actintrack.flow.Flow` of the options given (the record's defaults for the rest)."""
    from ..flow import records_from_mapping

    given = flow_physics_given(args)
    if given.get("flow_rate_nl_s") is None:
        # The channel's size means nothing without its flow rate.
        for name in ("width_um", "height_um", "z_um", "image_y_sign"):
            if name in given:
                raise ActintrackError(f"{FLAGS[name]}: describes the channel flow; give --flow-rate-nl-s too")
    return records_from_mapping(given)[0]


def physics_from_args(args: argparse.Namespace):
    """The :class:`~actintrack.flow.Physics` of the options given (the record's defaults for the rest)."""
    from ..flow import records_from_mapping

    return records_from_mapping(flow_physics_given(args))[1]


def add_output(parser: argparse.ArgumentParser, parquet: bool = True) -> None:
    g = parser.add_argument_group("output")
    g.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default: a folder next to the input)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    if parquet:
        g.add_argument("--parquet", action="store_true", help="write Parquet tables instead of CSV")


def add_execution(parser: argparse.ArgumentParser, items: str = "runs") -> None:
    """Where parallel tasks go: a local Dask cluster, a running scheduler or a batch system."""
    g = parser.add_argument_group(f"where the {items} go (default: a local Dask cluster, one worker per core)")
    g.add_argument("--workers", type=int, default=None,
                   help="worker processes of the local cluster (0: in this process, without Dask), "
                        "or with --cluster the number of workers to ask the batch system for")
    where = g.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                       help="address of a running Dask scheduler (its workers must see the inputs and --out)")
    where.add_argument("--cluster", choices=["slurm", "pbs"], default=None,
                       help="submit Dask workers as SLURM/PBS jobs (dask-jobqueue)")
    g.add_argument("--cluster-config", type=Path, default=None, metavar="FILE",
                   help="TOML/YAML with the dask-jobqueue options (queue, account, cores, processes, memory, "
                        "walltime, jobs, ...) [default: dask's jobqueue configuration]")
    g.add_argument("--retries", type=int, default=None, help="extra attempts for a task that raises [default: 1]")


def merge_execution(from_file: dict, args: argparse.Namespace) -> dict:
    """The file's ``[execution]`` table with the command line's choices on top.

    A scheduler or cluster given on the command line replaces the file's
    choice of where tasks go (workers, scheduler and cluster together).
    """
    execution = dict(from_file)
    if args.scheduler or args.cluster:
        execution = {k: v for k, v in execution.items() if k not in ("workers", "scheduler", "cluster")}
        execution.update(scheduler=args.scheduler, cluster=args.cluster)
    if args.workers is not None:
        execution["workers"] = args.workers
    if args.cluster_config is not None:
        execution["cluster_config"] = str(args.cluster_config)
    if args.retries is not None:
        execution["retries"] = args.retries
    if execution.get("cluster_config") and not execution.get("cluster"):
        raise ActintrackError("--cluster-config needs --cluster slurm or --cluster pbs")
    return execution


def print_result(result: dict, as_json: bool) -> None:
    """Print a flat result as one JSON object, or as ``key: value`` lines."""
    import json

    from ..tables import to_jsonable

    if as_json:
        print(json.dumps(to_jsonable(result)))
        return
    for key, value in result.items():
        print(f"{key}: {value:.6g}" if isinstance(value, float) else f"{key}: {value}")


def parse_frames(text: str | None) -> slice:
    """``--frames A:B`` as a slice (:func:`actintrack.parsing.parse_frames`); errors name ``--frames``."""
    from ..parsing import parse_frames as parse

    return parse(text, parameter="--frames")


#: Python parameter (library field, campaign key) -> the command line's flag for it.
FLAGS = {
    "frames": "--frames", "select_xy_um": "--select", "pixel_size": "--pixel-size",
    "frame_interval": "--frame-interval",
    "viscosity_pa_s": "--viscosity", "lp_um": "--lp-um", "temperature_c": "--temperature-c",
    "diameter_nm": "--diameter-nm", "sigma_length_um": "--sigma-length-um",
    "sigma_shear_rate_s": "--sigma-shear-rate",
    "shear_rate_s": "--shear-rate", "flow_rate_nl_s": "--flow-rate-nl-s", "width_um": "--width-um",
    "height_um": "--height-um", "z_um": "--z-um", "y_um": "--y-um", "stage_csv": "--stage-csv",
    "stage_y_offset_um": "--stage-y-offset-um", "image_y_sign": "--image-y-sign",
    "y_from_velocity": "--y-from-velocity", "flow_direction": "--flow-direction",
    "gradient_sign": "--gradient-sign", "overlay_every": "--overlay-every",
    "seeds": "--seeds", "n_points": "--n", "seed": "--seed", "sim_strain": "--sim-strain",
    "pixel_units": "--pixel-units", "channel": "--channel", "z": "--z", "out": "--out",
    "threshold": "--threshold", "blur_sigma_px": "--blur-sigma", "min_object_px": "--min-object-px",
    "modes": "--modes", "min_length_um": "--min-length-um",
    "cluster": "--cluster", "scheduler": "--scheduler", "workers": "--workers", "sweep": "--sweep",
}


def as_flags(message: str, parameter: str | None) -> str:
    """A library message in the command line's words: its Python parameters become flags.

    Only messages that say which parameter they are about (``ActintrackError(...,
    parameter=...)``) are translated, so a campaign file's keys in an error about
    that file stay as written. Names with an underscore are translated wherever
    they stand (no English word has one); a plain word (``channel``, ``frames``,
    ``out``) only where it is one of ``parameter`` (a name or a tuple of names),
    and only its first occurrence, so that the words of the sentence stay words.
    Paths are left alone.

    Examples
    --------
    >>> as_flags("shear_rate_s and flow_rate_nl_s: give one", "shear_rate_s")
    '--shear-rate and --flow-rate-nl-s: give one'
    >>> as_flags("viscosity_pa_s in file.toml", None)
    'viscosity_pa_s in file.toml'
    >>> as_flags("a/frames.tif: frames 5:3 selects no frames of its 4", "frames")
    'a/frames.tif: --frames 5:3 selects no frames of its 4'
    >>> as_flags("scheduler and cluster: give one or the other", ("scheduler", "cluster"))
    '--scheduler and --cluster: give one or the other'
    """
    import re

    if parameter is None:
        return message
    named = {parameter} if isinstance(parameter, str) else set(parameter)
    words = [n for n in FLAGS if "_" not in n and n in named]
    names = sorted([n for n in FLAGS if "_" in n] + words, key=len, reverse=True)
    # not inside a word, a flag or a path (a/frames.tif, frames_0/)
    pattern = re.compile(r"(?<![\w./\\-])(" + "|".join(map(re.escape, names)) + r")(?![\w/\\]|\.\w)")
    seen: set = set()

    def flag(match) -> str:
        name = match.group(1)
        if "_" not in name:
            if name in seen:
                return name
            seen.add(name)
        return FLAGS[name]

    return pattern.sub(flag, message)


def default_out(input_path: Path, suffix: str = "_actintrack") -> Path:
    input_path = Path(input_path)
    return input_path.parent / f"{input_path.stem}{suffix}"
