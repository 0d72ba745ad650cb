"""``actintrack process``: centrelines, tracks and shape observables of a movie."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import ActintrackError
from ._options import add_calibration, add_flow_physics, add_output, flow_from_args, parse_frames, physics_from_args

NAME = "process"
HELP = "centrelines, tracking and shape observables (omega, chi, L_ee, E) of a fluorescence movie"
DESCRIPTION = (
    "Find every filament in each frame (blur, background, threshold, skeleton, sub-pixel centreline), "
    "link them between frames, follow the filament of interest (the longest track, or --select X,Y) "
    "and write <stem>_frames.csv, <stem>_centerlines.csv, <stem>_turns.csv (turns of filament 0 and "
    "their regime), <stem>_meta.json, an overlay video and <stem>_observables.png into --out. "
    "With a shear rate (--shear-rate, or the channel flow: --flow-rate-nl-s and the channel's size, with "
    "--stage-csv and --stage-y-offset-um, --y-from-velocity or --y-um to place the filament), the frames "
    "table also gets strain, mubar and mubar/c with their uncertainties (from --viscosity, --lp-um, "
    "--diameter-nm, --temperature-c)."
)
ORDER = 10

_THRESHOLD_METHODS = ("otsu", "isodata", "triangle", "li", "local")


def add_arguments(parser) -> None:
    # The stages' own defaults, so that --help shows them (both imports are light).
    from ..segment import SegmentParams
    from ..track import TrackParams

    seg, trk = SegmentParams(), TrackParams()
    parser.add_argument("movie", type=Path, help="TIFF / ImageJ / OME-TIFF movie, or a single image")
    add_calibration(parser)
    add_flow_physics(parser)
    add_output(parser, parquet=True)

    g = parser.add_argument_group("filament of interest and flow frame")
    g.add_argument("--select", default=None, metavar="X,Y",
                   help="follow the filament whose centre of mass passes nearest to X,Y "
                        "(um in the output frame; px with --pixel-units); default: the longest track")
    g.add_argument("--flow-direction", default="+x", choices=["+x", "-x", "+y", "-y"],
                   help="direction of the flow in the image (x right, y up); output x is along the flow")
    g.add_argument("--gradient-sign", type=int, default=1, choices=[1, -1],
                   help="+1: flow speed grows 90 degrees counter-clockwise from the flow direction; -1: the other way")

    g = parser.add_argument_group("segmentation (pixels)")
    g.add_argument("--blur-sigma", type=float, default=seg.blur_sigma_px, metavar="PX", help="Gaussian blur sigma")
    g.add_argument("--background", default=seg.background, choices=["none", "blur_subtract", "rolling_ball"],
                   help="background handling for uneven illumination")
    g.add_argument("--background-radius", type=float, default=seg.background_radius_px, metavar="PX",
                   help="scale of the background (blur sigma or rolling-ball radius)")
    g.add_argument("--threshold", default=seg.threshold, metavar="METHOD|VALUE",
                   help=f"threshold method ({', '.join(_THRESHOLD_METHODS)}) or a fixed value in "
                        "background-subtracted intensity units")
    g.add_argument("--local-block-size", type=int, default=seg.local_block_size_px, metavar="PX",
                   help="block size of the local (adaptive) threshold")
    g.add_argument("--min-object-px", type=int, default=seg.min_object_px, metavar="PX",
                   help="remove objects smaller than this many pixels")
    g.add_argument("--max-hole-px", type=int, default=seg.max_hole_px, metavar="PX", help="fill holes up to this size")
    g.add_argument("--opening-radius", type=int, default=seg.opening_radius_px, metavar="PX",
                   help="radius of a morphological opening (0: off)")

    g = parser.add_argument_group("tracking (pixels, frames)")
    g.add_argument("--max-displacement", type=float, default=trk.max_displacement_px, metavar="PX",
                   help="largest move of a filament's centre of mass between frames")
    g.add_argument("--max-gap", type=int, default=trk.max_gap_frames, metavar="FRAMES",
                   help="frames a filament may be missing and still keep its track")

    parser.add_argument("--corrections", type=Path, default=None, metavar="FILE",
                        help="apply these corrections by hand (napari / Fiji) after the run [default: "
                             "<out>/<stem>_corrections.csv when it exists]")

    g = parser.add_argument_group("overlay")
    g.add_argument("--no-overlay", action="store_true", help="write neither the overlay video nor the figure")
    g.add_argument("--overlay-format", default="mp4", choices=["mp4", "gif"], help="overlay video format")
    g.add_argument("--overlay-every", type=int, default=1, metavar="K",
                   help="draw every K-th frame into the overlay video (long movies; the tables keep all)")
    g.add_argument("--overlay-full-frame", action="store_true",
                   help="show the whole frame (default: the region the filament of interest visits, when "
                        "that is clearly smaller)")


def _parse_select(text):
    from ..parsing import parse_xy

    return parse_xy(text, parameter="--select")


def _overrides(args) -> dict:
    """Command-line options -> parameter names of ProcessParams and its stages."""
    from ..segment import SegmentParams

    segment_fields = {f for f in SegmentParams.__dataclass_fields__}
    options = {
        "blur_sigma_px": args.blur_sigma,
        "background": args.background,
        "background_radius_px": args.background_radius,
        "local_block_size_px": args.local_block_size,
        "min_object_px": args.min_object_px,
        "max_hole_px": args.max_hole_px,
        "opening_radius_px": args.opening_radius,
    }
    if args.threshold is not None:
        method = args.threshold.strip().lower()
        if method in _THRESHOLD_METHODS:
            options["threshold"] = method
        else:
            try:
                options["threshold_value"] = float(method)
            except ValueError:
                raise ActintrackError(f"--threshold {args.threshold!r}: expected one of "
                                      f"{', '.join(_THRESHOLD_METHODS)} or a number") from None
            options["threshold"] = "fixed"
    out = {}
    for key, value in options.items():
        if value is None:
            continue
        if key not in segment_fields:
            raise ActintrackError(f"segmentation option for {key!r} is not supported by this version")
        out[key] = value
    if args.max_displacement is not None:
        out["max_displacement_px"] = args.max_displacement
    if args.max_gap is not None:
        out["max_gap_frames"] = args.max_gap
    out.update(flow_direction=args.flow_direction,
               gradient_sign=args.gradient_sign, select_xy_um=_parse_select(args.select),
               overlay_format=args.overlay_format, overlay_every=args.overlay_every,
               overlay_crop=not args.overlay_full_frame)
    return out


def run(args) -> int:
    from ..process import process_movie

    frames = parse_frames(args.frames)
    result = process_movie(
        args.movie, out=args.out, pixel_size=args.pixel_size, frame_interval=args.frame_interval,
        pixel_units=args.pixel_units, channel=args.channel, z=args.z, frames=frames, quiet=args.quiet or args.json,
        parquet=args.parquet, overlay=not args.no_overlay, corrections=args.corrections,
        flow=flow_from_args(args), physics=physics_from_args(args), **_overrides(args))
    summary = result.summary()
    if args.json:
        print(json.dumps(_nan_to_none(summary), allow_nan=False))
        return 0
    unit = summary["length_unit"]
    length = summary[f"filament_length_{unit}"]
    others = ", ".join(f"{k} {v}" for k, v in sorted(summary["status_counts"].items()) if k != "ok")
    print(f"{args.movie.name}: filament 0 ok in {summary['frames_ok']}/{summary['frames_total']} frames"
          + (f" ({others})" if others else ""))
    if length == length:  # not NaN
        print(f"  length {length:.3g} {unit} (median over ok frames); "
              f"{summary['n_filaments']} filament(s) tracked")
    else:
        print(f"  no frame ok; {summary['n_filaments']} filament(s) tracked")
    if summary.get("shear_source"):
        parts = [f"shear rate {summary['shear_rate_s']:.3g} 1/s ({summary['shear_source']})"
                 if _is_number(summary.get("shear_rate_s")) else f"shear rate unknown ({summary['shear_source']})"]
        if _is_number(summary.get("channel_y_um")):
            parts.append(f"{summary['channel_y_um']:.3g} um from the side wall")
        if _is_number(summary.get("mubar_over_c")):
            parts.append(f"mubar {summary['mubar']:.3g}, mubar/c {summary['mubar_over_c']:.3g}")
        print("  " + "; ".join(parts) + " (filament 0, median)")
    for warning in summary.get("flow_warnings") or []:
        print(f"  warning: {warning}")
    if summary.get("turns") is not None:
        counts = summary["turns"]
        print("  turns of filament 0: " + (", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
                                           if counts else "no complete turn"))
    elif summary["length_unit"] == "px":
        print("  turns not classified (lengths in px)")
    if summary["frames_failed"]:
        print(f"  warning: the image stages failed on {summary['frames_failed']} frame(s) (status 'error'; "
              "reasons in meta.json)")
    print(f"  outputs in {summary['out']}: " + ", ".join(Path(p).name for p in summary["outputs"].values()))
    return 0


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _finite(value) -> bool:
    if isinstance(value, float):
        return value == value and value not in (float("inf"), float("-inf"))
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    return True


def _nan_to_none(value):
    if isinstance(value, float) and not _finite(value):
        return None
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_to_none(v) for v in value]
    return value
