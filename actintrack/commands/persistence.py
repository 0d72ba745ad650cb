"""``actintrack persistence``: persistence length from thermal shape fluctuations."""

from __future__ import annotations

import contextlib
import json
import math
import sys
from pathlib import Path

from ..errors import ActintrackError
from ._options import add_calibration, add_output, default_out

NAME = "persistence"
HELP = "persistence length from the thermal shape modes of filaments (movie or centrelines table)"
DESCRIPTION = (
    "Measure the persistence length lp from the fluctuating shapes of filaments without flow "
    "(Gittes et al. 1993): the variances of the tangent-angle cosine modes, with the localisation-noise "
    "floor fitted jointly, an interval that accounts for correlated frames, and two cross-checks "
    "(tangent correlation, end-to-end distance). Inputs: movies (TIFF; every filament is traced with "
    "`process`, only shapes with status ok are used) or centrelines tables (CSV/Parquet written by "
    "`process` or `simulate`; the sibling <stem>_frames table, if present, selects the ok shapes). "
    "Writes <stem>_persistence.json and <stem>_persistence.png into --out."
)
ORDER = 40

_TABLE_SUFFIXES = (".csv", ".parquet")
_MOVIE_SUFFIXES = (".tif", ".tiff")


def add_arguments(parser) -> None:
    parser.add_argument("inputs", type=Path, nargs="+", metavar="FILE",
                        help="movie (.tif) or centrelines table (.csv/.parquet); several files are "
                             "analysed one by one (and together with --combine)")
    g = parser.add_argument_group("analysis")
    g.add_argument("--modes", default=None, metavar="LIST",
                   help="modes to use for lp: N (modes 1..N), A-B (inclusive) or a comma list; "
                        "default: every resolved mode above the noise floor")
    g.add_argument("--max-mode", type=int, default=20, metavar="N",
                   help="highest mode computed (all resolved modes up to it fit the noise floor)")
    g.add_argument("--min-length-um", type=float, default=2.0, metavar="UM",
                   help="leave out filaments shorter than this")
    g.add_argument("--floor-model", default="white", choices=["white", "ends", "none"],
                   help="noise floor: independent point errors (Gittes), separate end/interior terms, or none")
    g.add_argument("--combine", action="store_true",
                   help="also analyse all inputs together (same microscope: one noise floor)")
    add_calibration(parser)
    add_output(parser, parquet=False)


def parse_modes(text: str | None) -> tuple[int, ...] | None:
    """``N`` -> 1..N, ``A-B`` -> A..B, ``a,b,c`` -> those; a one-line error otherwise."""
    if text is None:
        return None
    cleaned = text.replace(" ", "")
    try:
        if "," in cleaned:
            modes = tuple(int(p) for p in cleaned.split(",") if p)
        elif "-" in cleaned:
            a, b = cleaned.split("-")
            modes = tuple(range(int(a), int(b) + 1))
        else:
            modes = tuple(range(1, int(cleaned) + 1))
    except ValueError:
        raise ActintrackError(f"--modes {text!r}: expected N, A-B or a comma list of whole numbers") from None
    if not modes or min(modes) < 1:
        raise ActintrackError(f"--modes {text!r}: modes are whole numbers >= 1")
    return tuple(sorted(set(modes)))


def _stem(path: Path) -> str:
    stem = path.stem
    return stem[: -len("_centerlines")] if stem.endswith("_centerlines") else stem


def _centerlines_from_table(path: Path):
    """The centrelines of a table, restricted to the ok shapes when its frames table is next to it."""
    import pandas as pd

    from ..tables import read_table

    table = read_table(path)
    if "point" not in table.columns:
        raise ActintrackError(f"{path}: not a centrelines table (no 'point' column); give the "
                              "<stem>_centerlines file written by process or simulate")
    note = None
    if path.stem.endswith("_centerlines"):
        prefix = path.stem[: -len("_centerlines")]
        for suffix in _TABLE_SUFFIXES:
            frames_path = path.with_name(f"{prefix}_frames{suffix}")
            if frames_path.exists():
                frames = read_table(frames_path)
                if {"frame", "filament", "status"} <= set(frames.columns):
                    ok = frames.loc[frames["status"] == "ok", ["frame", "filament"]].drop_duplicates()
                    before = table[["frame", "filament"]].drop_duplicates().shape[0]
                    table = table.merge(ok, on=["frame", "filament"], how="inner")
                    after = table[["frame", "filament"]].drop_duplicates().shape[0]
                    note = f"status from {frames_path.name}: {after} of {before} shapes ok"
                break
        meta_path = path.with_name(f"{prefix}_meta.json")
        if meta_path.exists():
            from ..tables import read_meta

            meta = read_meta(meta_path)
            if meta.get("kind") == "simulation":
                mubar = (meta.get("params") or {}).get("mubar", 0.0) or 0.0
                simulated = {"mubar": float(mubar)}
                note = (note + "; " if note else "") + "a simulation (exact discrete chain)"
                return pd.DataFrame(table), note, simulated
    return pd.DataFrame(table), note, None


def _centerlines_from_movie(path: Path, args):
    from ..process import process_movie

    result = process_movie(path, out=args.out if args.out is not None else default_out(path),
                           pixel_size=args.pixel_size, frame_interval=args.frame_interval,
                           pixel_units=args.pixel_units, channel=args.channel, frames=args.frames,
                           quiet=args.quiet or args.json, overlay=False,
                           **({"z": args.z} if getattr(args, "z", None) is not None else {}))
    frames = result.frames
    ok = frames.loc[frames["status"] == "ok", ["frame", "filament"]].drop_duplicates()
    table = result.centerlines.merge(ok, on=["frame", "filament"], how="inner")
    return table, f"traced with process: {len(ok)} ok shapes of {frames['filament'].nunique()} filaments", result


def _load(path: Path, args):
    if not path.exists():
        raise ActintrackError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix in _MOVIE_SUFFIXES:
        table, note, _ = _centerlines_from_movie(path, args)
        out = args.out if args.out is not None else default_out(path)
    elif suffix in _TABLE_SUFFIXES:
        movie_options = (args.pixel_size, args.frame_interval, args.channel, args.frames, getattr(args, "z", None))
        if any(v is not None for v in movie_options):
            raise ActintrackError(f"{path}: --pixel-size, --frame-interval, --channel, --z and --frames apply to "
                                  "movies; a centrelines table is already calibrated")
        table, note, simulated = _centerlines_from_table(path)
        out = args.out if args.out is not None else path.parent
        return table, note, Path(out), simulated
    else:
        raise ActintrackError(f"{path}: expected a movie (.tif) or a centrelines table (.csv, .parquet)")
    return table, note, Path(out), None


def _fmt(value, digits=3):
    return "nan" if value is None or not math.isfinite(value) else f"{value:.{digits}g}"


def _summary(name: str, result, note: str | None) -> str:
    lo, hi = result.lp_ci95_um
    floor = result.noise_floor
    modes = list(result.modes_used)
    if modes and modes == list(range(modes[0], modes[-1] + 1)):
        mode_text = f"{modes[0]}-{modes[-1]}" if len(modes) > 1 else str(modes[0])
    else:
        mode_text = ",".join(map(str, modes)) or "none"
    lines = [
        f"{name}: lp = {_fmt(result.lp_um)} um (95 % CI {_fmt(lo)}-{_fmt(hi)} um, SE {_fmt(result.lp_se_um, 2)} um)",
        f"  modes used: {mode_text}; noise floor ({floor['floor_model']}): "
        + (f"point error {_fmt(floor['point_error_um'], 2)} um, end error {_fmt(floor['end_point_error_um'], 2)} um"
           if floor["detected"] else "not detected in the modes fitted"),
        f"  {result.n_filaments} filament(s), {result.n_frames} frame(s), {result.n_shapes} shapes, "
        f"{_fmt(result.n_independent, 3)} independent",
        f"  cross-checks: tangent correlation {_fmt(result.lp_tangent_um)} um, "
        f"end-to-end distance {_fmt(result.lp_end_to_end_um)} um",
    ]
    if note:
        lines.append(f"  {note}")
    lines.extend(f"  warning: {w}" for w in result.warnings)
    return "\n".join(lines)


def _analyse(name: str, stem: str, table, staging, params, note, args, inputs, simulated=None) -> dict:
    import dataclasses

    from ..persistence import estimate_persistence, plot_mode_spectrum, write_persistence_json

    if simulated is not None:
        # A simulated chain is exact and unsmoothed: its segment angles are the degrees of
        # freedom and every mode down to a few segments is resolved.
        params = dataclasses.replace(params, points_on_curve=False,
                                     min_half_wavelength_um=min(params.min_half_wavelength_um, 0.5))
    result = estimate_persistence(table, params=params)
    if not (result.modes["observed"] > 0).any():
        raise ActintrackError(f"{name}: the shapes do not fluctuate (every mode variance is zero), so there is "
                              "no persistence length to measure; a simulation needs thermal noise (--lp-over-l)")
    if simulated is not None and simulated["mubar"] > 0:
        result = dataclasses.replace(result, warnings=result.warnings + (
            f"the simulation ran in flow (mubar = {simulated['mubar']:g}): its shapes are not thermal",))
    json_path = staging.path / f"{stem}_persistence.json"
    figure_path = staging.path / f"{stem}_persistence.png"
    plot_mode_spectrum(result, figure_path, title=f"{name}: lp = {_fmt(result.lp_um)} um")
    extra = {"inputs": [str(p) for p in inputs], "input_note": note,
             "outputs": {"json": str(staging.final(json_path)), "figure": str(staging.final(figure_path))}}
    from ..tables import file_checksum

    extra["input_checksums"] = {str(p): file_checksum(p) for p in inputs if Path(p).is_file()}
    write_persistence_json(result, json_path, extra)
    if not args.json:
        print(_summary(name, result, note))
        print(f"  wrote {staging.final(json_path)} and {figure_path.name}")
    payload = result.to_dict()
    payload.update(extra)
    return payload


def run(args) -> int:
    from ..outputs import staged_output
    from ..persistence import PersistenceParams

    modes = parse_modes(args.modes)
    if args.max_mode < 1:
        raise ActintrackError(f"--max-mode {args.max_mode}: must be at least 1")
    params = PersistenceParams(modes=modes, max_mode=max(args.max_mode, max(modes) if modes else 1),
                               min_length_um=args.min_length_um, floor_model=args.floor_model)
    params.validate()

    for path in args.inputs:  # before any output folder is touched
        if not path.exists():
            raise ActintrackError(f"{path}: no such file")
        if path.suffix.lower() not in _MOVIE_SUFFIXES + _TABLE_SUFFIXES:
            raise ActintrackError(f"{path}: expected a movie (.tif) or a centrelines table (.csv, .parquet)")
    with contextlib.ExitStack() as stack:
        # Every output folder is locked and staged before any work, and swapped in only when every
        # input is analysed: a failure or an interrupt leaves all of them as they were.
        stagings = {}
        for out, owns in _output_folders(args).items():
            stagings[out] = stack.enter_context(staged_output(out, owns=owns))
        return _run_staged(args, params, stagings)


def _output_folders(args) -> dict:
    """``{output folder: owns(name)}``: where each input's results go, and which names they are."""
    from ..outputs import resolve_folder, owned_by_stem
    from ..process import process_outputs

    owners: dict = {}
    for path in args.inputs:
        out = resolve_folder(_out_for(path, args))
        owners.setdefault(out, []).append(owned_by_stem(_stem(path), suffixes=_OUTPUT_SUFFIXES))
        if path.suffix.lower() in _MOVIE_SUFFIXES:
            owners[out].append(process_outputs(path.stem))
    if args.combine and len(args.inputs) > 1:
        out = resolve_folder(args.out if args.out is not None else _out_for(args.inputs[0], args))
        owners.setdefault(out, []).append(owned_by_stem("combined", suffixes=_OUTPUT_SUFFIXES))
    return {out: (lambda name, fs=tuple(fs): any(f(name) for f in fs)) for out, fs in sorted(owners.items())}


_OUTPUT_SUFFIXES = ("_persistence.json", "_persistence.png")


def _out_for(path: Path, args) -> Path:
    if args.out is not None:
        return Path(args.out)
    return default_out(path) if path.suffix.lower() in _MOVIE_SUFFIXES else path.parent


def _run_staged(args, params, stagings) -> int:
    import pandas as pd

    from ..outputs import resolve_folder

    results, loaded = [], []
    for path in args.inputs:
        table, note, out, simulated = _load(path, args)
        if table.empty:
            raise ActintrackError(f"{path}: no centreline with status ok")
        loaded.append((path, table, note, stagings[resolve_folder(out)], simulated))
    for path, table, note, staging, simulated in loaded:
        results.append(_analyse(path.name, _stem(path), table, staging, params, note, args, [path], simulated))
    if args.combine and len(loaded) > 1:
        pieces, offset = [], 0
        for _, table, _, _, _ in loaded:
            piece = table.copy()
            ids = {old: new for new, old in enumerate(sorted(piece["filament"].unique()), start=offset)}
            piece["filament"] = piece["filament"].map(ids)
            offset += len(ids)
            pieces.append(piece)
        combined = pd.concat(pieces, ignore_index=True)
        staging = stagings[resolve_folder(args.out)] if args.out is not None else loaded[0][3]
        # Analysed as simulations only if every input is one (else as image centrelines).
        sims = [item[4] for item in loaded]
        simulated = ({"mubar": max(s["mubar"] for s in sims)} if all(s is not None for s in sims) else None)
        combined_result = _analyse("combined", "combined", combined, staging, params,
                                   f"{len(loaded)} inputs analysed together", args, [p for p, *_ in loaded],
                                   simulated)
        if args.json:
            print(json.dumps({"files": results, "combined": combined_result}, allow_nan=False))
            return 0
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else {"files": results}, allow_nan=False))
    sys.stdout.flush()
    return 0
