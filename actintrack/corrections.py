"""Corrections by hand of a ``process`` output folder: ``<stem>_corrections.csv``.

A biophysicist checks every traced movie by eye (in napari, :mod:`actintrack.napari_plugin`,
or in Fiji, :mod:`actintrack.roi`) and fixes what the automatic tracing got wrong. The
fixes are kept in a small table next to the results, one row per fix:

``frame``
    Frame index (as in the frames table).
``filament``
    Track id (0: the filament of interest).
``action``
    ``move``: the frame's centreline is replaced by ``points`` (the user moved its
    vertices, or drew it); the row becomes ``ok`` and its observables are measured
    from the new points with :mod:`actintrack.shape`.
    ``delete``: the trace is wrong and is removed; the row's status becomes
    ``rejected`` (:data:`REJECTED`) with every observable NaN.
    ``set_status``: the row's status becomes ``status``. A status other than ``ok``
    makes the observables NaN (the centre of mass is kept for the statuses whose
    object lies wholly in the image, as ``process`` does) and removes the frame's
    centreline (the centrelines table holds ``ok`` centrelines only); ``ok`` needs a
    centreline: the frame's own, or ``points`` given in the same row.
``points``
    For ``move`` (and ``set_status ok``): the centreline as ``"x y; x y; ..."`` in the
    output frame and length unit of the centrelines table (um, or px with pixel
    units), ordered from one end to the other, at least 2 points. Empty otherwise.
``status``
    For ``set_status``: the new status (lower-case word). Empty otherwise.

Rows are applied in file order; a later row for the same frame and filament
overrides an earlier one (all actions set a state, so applying a file twice gives
the same tables).

Applying (:func:`apply_corrections`) recomputes, for each corrected frame, the
frames-table row (:func:`actintrack.tables.frame_row`, i.e. :mod:`actintrack.shape`)
and its centreline rows; then the per-filament flow columns (``mubar`` uses each
filament's median ``ok`` length; the shear rate of each row is kept as the run found
it), and the turns table (:func:`actintrack.turns.write_turns` with the run's
``TurnParams``). The tables as ``process`` wrote them are kept, the first time, as
``<stem>_frames_uncorrected.csv`` and ``<stem>_centerlines_uncorrected.csv``, and a
corrections file is always applied to those, so removing a row from it and applying
again restores the automatic result. ``meta.json`` records under ``corrections``
the file, its checksum and which frames were corrected by hand. The overlay video and
the observables figure are not redrawn.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from . import shape, tables
from .coords import px_to_um, um_to_px
from .errors import ActintrackError

__all__ = ["CORRECTIONS_COLUMNS", "ACTIONS", "REJECTED", "Results", "load_results", "read_corrections",
           "write_corrections", "format_points", "parse_points", "apply_corrections", "corrections_path",
           "corrected_tables"]

#: Columns of ``<stem>_corrections.csv``, in order.
CORRECTIONS_COLUMNS = ["frame", "filament", "action", "points", "status"]
#: What a row of the corrections file may do.
ACTIONS = ("move", "delete", "set_status")
#: Status of a trace deleted by hand.
REJECTED = "rejected"

_STATUS_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_UNCORRECTED = "_uncorrected"


# ----------------------------------------------------------------------------- a results folder
@dataclass
class Results:
    """A ``process`` output folder, read back.

    Attributes
    ----------
    folder : Path
        The output folder.
    stem : str
        The movie's stem (file names are ``<stem>_frames.csv`` ...).
    meta : dict
        ``<stem>_meta.json``.
    frames, centerlines : DataFrame
        The tables as they are now (corrected, if corrections were applied).
    """

    folder: Path
    stem: str
    meta: dict
    frames: pd.DataFrame
    centerlines: pd.DataFrame

    @property
    def unit(self) -> str:
        """Length unit of the tables: ``"um"`` or ``"px"``."""
        return self.meta["calibration"]["length_unit"]

    @property
    def pixel_scale(self) -> float:
        """Table length units per pixel (the pixel size in um; 1 with pixel units)."""
        size = self.meta["calibration"]["pixel_size_um"]
        return float(size) if size is not None else 1.0

    @property
    def movie_shape(self) -> tuple[int, int, int]:
        """(T, Y, X) of the input movie."""
        return tuple(int(n) for n in self.meta["input"]["shape"])

    @property
    def movie_path(self) -> Path:
        """The input movie, as recorded in meta.json."""
        return Path(self.meta["input"]["path"])

    @property
    def frame_interval_s(self) -> float | None:
        return self.meta["calibration"]["frame_interval_s"]

    def _matrix(self) -> np.ndarray:
        return np.asarray(self.meta["coordinate_frame"]["matrix_image_lab_to_output"], dtype=float)

    def to_rc(self, xy) -> np.ndarray:
        """Output-frame points (table units) to ``(row, col)`` pixels of the movie."""
        lab = np.asarray(xy, dtype=float).reshape(-1, 2) @ self._matrix()  # inverse of an orthogonal matrix
        return um_to_px(lab, self.pixel_scale, self.movie_shape[1])

    def to_xy(self, rc) -> np.ndarray:
        """``(row, col)`` pixels of the movie to output-frame points (table units)."""
        lab = px_to_um(np.asarray(rc, dtype=float).reshape(-1, 2), self.pixel_scale, self.movie_shape[1])
        return lab @ self._matrix().T

    def column(self, name: str) -> str:
        """A length column's name in this folder's unit (``x_um`` -> ``x_px`` with pixel units)."""
        return name if self.unit == "um" else name.replace("_um", "_px")

    def centerline(self, frame: int, filament: int) -> np.ndarray | None:
        """One frame's centreline (output frame, table units), or None."""
        rows = self.centerlines[(self.centerlines["frame"] == frame) & (self.centerlines["filament"] == filament)]
        if rows.empty:
            return None
        rows = rows.sort_values("point")
        return rows[[self.column("x_um"), self.column("y_um")]].to_numpy(dtype=float)

    def path(self, name: str) -> Path:
        """The file of output ``name`` (``frames``, ``centerlines``, ``turns``, ``meta``)."""
        return self.folder / self.meta["outputs"][name]

    @property
    def corrections_file(self) -> Path:
        return corrections_path(self.folder, self.stem)


def corrections_path(folder, stem: str) -> Path:
    """Where a folder's corrections file lives: ``<folder>/<stem>_corrections.csv``."""
    return Path(folder) / f"{stem}_corrections.csv"


def _find_meta(where: Path) -> Path:
    if where.is_file():
        if not where.name.endswith("_meta.json"):
            raise ActintrackError(f"{where}: expected a process output folder or its <stem>_meta.json")
        return where
    if not where.is_dir():
        raise ActintrackError(f"{where}: no such folder or file")
    found = sorted(p for p in where.glob("*_meta.json") if not p.name.startswith("."))
    if len(found) != 1:
        what = "no <stem>_meta.json" if not found else f"{len(found)} meta.json files ({', '.join(p.name for p in found)})"
        raise ActintrackError(f"{where}: {what}; give the meta.json of one process run")
    return found[0]


def load_results(where) -> Results:
    """Read a ``process`` output folder (or its ``<stem>_meta.json``).

    Raises
    ------
    ActintrackError
        No (or several) meta.json, not the output of ``process``, or a table missing.
    """
    meta_path = _find_meta(Path(where))
    meta = tables.read_meta(meta_path)
    if meta.get("command") != "process":
        raise ActintrackError(f"{meta_path}: written by {meta.get('command')!r}, not by process")
    stem = meta_path.name[: -len("_meta.json")]
    folder = meta_path.parent
    frames = tables.read_table(folder / meta["outputs"]["frames"])
    centerlines = tables.read_table(folder / meta["outputs"]["centerlines"])
    return Results(folder=folder, stem=stem, meta=meta, frames=frames, centerlines=centerlines)


# ----------------------------------------------------------------------------- the file
def format_points(points) -> str:
    """``(N, 2)`` points as the text of the ``points`` column (``"x y; x y"``, exact repr)."""
    r = np.asarray(points, dtype=float).reshape(-1, 2)
    return "; ".join(f"{x!r} {y!r}" for x, y in r.tolist())


def parse_points(text, where: str = "points") -> np.ndarray:
    """The ``points`` column's text as an ``(N, 2)`` array (``ActintrackError`` when malformed)."""
    if not isinstance(text, str) or not text.strip():
        raise ActintrackError(f"{where}: no points given")
    try:
        pairs = [[float(v) for v in part.split()] for part in text.split(";") if part.strip()]
    except ValueError:
        raise ActintrackError(f"{where}: {text[:60]!r} is not 'x y; x y; ...'") from None
    if any(len(p) != 2 for p in pairs):
        raise ActintrackError(f"{where}: each point needs two numbers 'x y', got {text[:60]!r}")
    r = np.array(pairs, dtype=float).reshape(-1, 2)
    try:
        return shape.as_centerline(r)
    except ValueError as exc:
        raise ActintrackError(f"{where}: {exc}") from None


def edits_as_corrections(results: Results, before: dict, after: dict, tolerance_px: float) -> pd.DataFrame:
    """The ``delete`` and ``move`` rows that take the traces ``before`` to ``after``.

    Both map ``(frame, filament)`` to an (n, 2) array of (row, col) pixel
    positions (what a viewer shows). A trace missing from ``after`` is
    ``delete``; one new, or with a vertex moved by more than ``tolerance_px``,
    is ``move`` with its points in the table's frame and unit.
    """
    rows = []
    for key in sorted(set(before) | set(after)):
        frame, filament = key
        if key not in after:
            rows.append({"frame": frame, "filament": filament, "action": "delete", "points": "", "status": ""})
            continue
        rc, old = after[key], before.get(key)
        if old is not None and old.shape == rc.shape and np.max(np.abs(old - rc)) <= tolerance_px:
            continue
        rows.append({"frame": frame, "filament": filament, "action": "move",
                     "points": format_points(results.to_xy(rc)), "status": ""})
    return pd.DataFrame(rows, columns=CORRECTIONS_COLUMNS)


def write_corrections(rows, path) -> Path:
    """Write a corrections table (a DataFrame, or dicts with :data:`CORRECTIONS_COLUMNS`) atomically."""
    df = pd.DataFrame(list(rows) if not isinstance(rows, pd.DataFrame) else rows)
    for column in CORRECTIONS_COLUMNS:
        if column not in df:
            df[column] = ""
    df = df[CORRECTIONS_COLUMNS].fillna("")
    _validate(df, Path(path))
    return tables.write_table(df, path)


def read_corrections(path) -> pd.DataFrame:
    """Read and check ``<stem>_corrections.csv`` (one-line ``ActintrackError`` for a bad row)."""
    path = Path(path)
    if not path.exists():
        raise ActintrackError(f"{path}: no such corrections file")
    try:
        df = pd.read_csv(path, dtype={"points": str, "status": str, "action": str}, keep_default_na=False)
    except Exception as exc:  # pandas raises many kinds for a bad file
        raise ActintrackError(f"{path}: cannot read ({type(exc).__name__}: {exc})") from None
    missing = [c for c in ("frame", "filament", "action") if c not in df]
    if missing:
        raise ActintrackError(f"{path}: missing column(s) {', '.join(missing)} (expected "
                              f"{', '.join(CORRECTIONS_COLUMNS)})")
    for column in ("points", "status"):
        if column not in df:
            df[column] = ""
    df = df[CORRECTIONS_COLUMNS]
    _validate(df, path)
    return df.astype({"frame": int, "filament": int})


def _validate(df: pd.DataFrame, path: Path) -> None:
    for i, row in enumerate(df.itertuples(index=False), start=2):  # line 1 is the header
        where = f"{path.name} line {i}"
        for name in ("frame", "filament"):
            value = getattr(row, name)
            try:
                whole = float(value)
            except (TypeError, ValueError):
                whole = math.nan
            if not (math.isfinite(whole) and whole == int(whole) and whole >= 0):
                raise ActintrackError(f"{where}: {name} {value!r} is not a whole number >= 0")
        if row.action not in ACTIONS:
            raise ActintrackError(f"{where}: action {row.action!r}: expected one of {', '.join(ACTIONS)}")
        if row.action == "move":
            parse_points(row.points, where)
        if row.action == "set_status":
            if not isinstance(row.status, str) or not _STATUS_RE.match(row.status):
                raise ActintrackError(f"{where}: set_status needs a status (a lower-case word), "
                                      f"got {row.status!r}")
            if row.points:
                parse_points(row.points, where)


# ----------------------------------------------------------------------------- applying
def _uncorrected_path(path: Path) -> Path:
    return path.with_name(path.stem + _UNCORRECTED + path.suffix)


def corrected_tables(results: Results, corrections: pd.DataFrame, frames: pd.DataFrame | None = None,
                     centerlines: pd.DataFrame | None = None):
    """The frames and centrelines tables with ``corrections`` applied (nothing is written).

    Parameters
    ----------
    results : Results
        The folder (for its calibration, units and physics).
    corrections : DataFrame
        From :func:`read_corrections`.
    frames, centerlines : DataFrame, optional
        The automatic tables to correct (default: those of ``results``).

    Returns
    -------
    frames, centerlines : DataFrame
    corrected : list of dict
        One ``{"frame", "filament", "action", "status"}`` per frame and filament corrected.
    """
    frames = (results.frames if frames is None else frames).copy()
    centerlines = results.centerlines if centerlines is None else centerlines
    unit = results.unit
    lp = _records(results)[1].lp_um if unit == "um" else None
    final = {}
    for row in corrections.itertuples(index=False):
        final[(int(row.frame), int(row.filament))] = row  # a later row wins
    lines = {key: group for key, group in centerlines.groupby(["frame", "filament"], sort=False)}
    xy = [results.column("x_um"), results.column("y_um")]
    rename = {} if unit == "um" else {k: k.replace("_um", "_px") for k in ("length_um", "end_to_end_um",
                                                                            "com_x_um", "com_y_um")}
    from .tables import COM_TRUSTED_STATUSES

    corrected = []
    for (frame, filament), row in final.items():
        match = np.flatnonzero((frames["frame"].to_numpy() == frame) & (frames["filament"].to_numpy() == filament))
        done = results.meta["frames_processed"]
        if match.size == 0 and row.action == "move" and done["start"] <= frame < done["stop"]:
            # a trace drawn by hand where the run found none (a filament it missed): a new row
            frames = pd.concat([frames, _new_row(results, frame, filament, frames.columns)], ignore_index=True)
            match = np.array([len(frames) - 1])
        if match.size == 0:
            raise ActintrackError(f"{results.stem}_corrections.csv: frame {frame}, filament {filament} is "
                                  f"not in the frames table (frames processed: {done['start']}:{done['stop']}; "
                                  "only move can add a trace)")
        index = frames.index[match[0]]
        status = {"move": "ok", "delete": REJECTED}.get(row.action, row.status)
        points = None
        if status == "ok":
            if row.points:
                points = parse_points(row.points, f"frame {frame}, filament {filament}")
            elif (frame, filament) in lines:
                points = lines[(frame, filament)].sort_values("point")[xy].to_numpy(dtype=float)
            else:
                raise ActintrackError(f"frame {frame}, filament {filament}: set_status ok needs a centreline "
                                      "(this frame has none: give its points, or use move)")
        time_s, strain = frames.at[index, "time_s"], frames.at[index, "strain"]
        if points is not None:
            new = tables.frame_row(frame, filament, points, time_s=time_s, strain=strain, lp_um=lp)
            lines[(frame, filament)] = tables.centerline_rows(frame, filament, points).rename(
                columns={"s_um": results.column("s_um"), "x_um": xy[0], "y_um": xy[1]})
        else:
            known = {}
            com = [frames.at[index, results.column("com_x_um")], frames.at[index, results.column("com_y_um")]]
            if status in COM_TRUSTED_STATUSES and np.all(np.isfinite(np.asarray(com, dtype=float))):
                known = {"com_x_um": float(com[0]), "com_y_um": float(com[1])}
            new = tables.empty_frame_row(frame, filament, status, time_s=time_s, strain=strain, **known)
            lines.pop((frame, filament), None)
        for name, value in new.items():
            frames.at[index, rename.get(name, name)] = value
        corrected.append({"frame": frame, "filament": filament, "action": row.action, "status": status})
    frames = frames.sort_values(["frame", "filament"], kind="stable").reset_index(drop=True)
    columns = centerlines.columns
    centerlines = (pd.concat([lines[k] for k in sorted(lines)], ignore_index=True)[columns]
                   if lines else centerlines.iloc[:0])
    frames["n_points"] = frames["n_points"].astype(int)
    frames = _recompute_flow(frames, results)
    return frames, centerlines, corrected


def _new_row(results: Results, frame: int, filament: int, columns) -> pd.DataFrame:
    """An empty frames-table row for a trace drawn by hand (its time and, with a constant shear rate, strain)."""
    interval = results.frame_interval_s
    time_s = frame * interval if interval is not None else math.nan
    rate = _records(results)[0].shear_rate_s
    row = {name: math.nan for name in columns}
    row.update(frame=frame, filament=filament, status="no_filament", time_s=time_s, n_points=0,
               strain=rate * time_s if rate is not None else math.nan)
    if "shear_rate_s" in row and rate is not None:
        row["shear_rate_s"] = float(rate)
    return pd.DataFrame([row], columns=list(columns))


def _recompute_flow(frames: pd.DataFrame, results: Results) -> pd.DataFrame:
    """mubar and its kin again (they use each filament's median ok length); the shear rate per row is kept."""
    if "mubar" not in frames or results.unit != "um":
        return frames
    from .shear import add_flow_columns

    flow, physics = _records(results)
    out = add_flow_columns(frames, frames["shear_rate_s"].to_numpy(dtype=float),
                           viscosity_pa_s=physics.viscosity_pa_s, lp_um=physics.lp_um,
                           temperature_c=physics.temperature_c, diameter_nm=physics.diameter_nm,
                           sigma_length_um=physics.sigma_length_um, sigma_shear_rate_s=flow.sigma_shear_rate_s)
    return out[frames.columns]


def _records(results: Results):
    """The run's :class:`~actintrack.flow.Flow` and :class:`~actintrack.flow.Physics` from its meta.json.

    Folders written before the two records existed kept ``lp_um`` and
    ``shear_rate_s`` at the top of ``parameters`` and the physics inside ``flow``.
    """
    from .flow import records_from_mapping

    params = results.meta["parameters"]
    flat = {k: v for k, v in params.items() if k in ("lp_um", "shear_rate_s")}
    flat.update(params.get("flow") or {})
    flat.update(params.get("physics") or {})
    return records_from_mapping(flat)


def apply_corrections(where, corrections=None) -> Results:
    """Apply a corrections file to a ``process`` output folder and rewrite its tables.

    Parameters
    ----------
    where : path-like or Results
        The output folder (or its meta.json).
    corrections : path-like, optional
        The corrections file; default ``<folder>/<stem>_corrections.csv``. A file
        given elsewhere is applied as it is (and its path recorded).

    Returns
    -------
    Results
        The folder with the corrected tables.

    Raises
    ------
    ActintrackError
        No corrections file, a malformed row, or a frame that was not processed.
    """
    results = where if isinstance(where, Results) else load_results(where)
    path = Path(corrections) if corrections is not None else results.corrections_file
    table = read_corrections(path)
    frames_path, lines_path = results.path("frames"), results.path("centerlines")
    originals = {}
    for name, current in (("frames", frames_path), ("centerlines", lines_path)):
        kept = _uncorrected_path(current)
        if not kept.exists():
            # The automatic result, kept once, is what every later application starts from.
            tables.atomic_write(kept, lambda tmp, src=current: Path(tmp).write_bytes(src.read_bytes()))
        originals[name] = tables.read_table(kept)
    frames, centerlines, corrected = corrected_tables(results, table, originals["frames"], originals["centerlines"])
    parquet = frames_path.suffix == ".parquet"
    tables.write_table(frames, frames_path, parquet)
    tables.write_table(centerlines, lines_path, parquet)
    meta = dict(results.meta)
    if results.unit == "um" and meta.get("turns") is not None:
        from .flow import Physics
        from .physics_stage import turn_flow_columns, turns_meta
        from .turns import TurnParams, classify_turns

        turn_params = TurnParams(**meta["turns"])
        turns = classify_turns(frames, centerlines, turn_params, filament=0)
        # the same columns as the physics stage writes: each turn's local shear rate and mubar
        physics = Physics(**meta["physics"]) if meta.get("physics") else Physics()
        sigma_rate = ((meta.get("parameters") or {}).get("flow") or {}).get("sigma_shear_rate_s")
        turns = turn_flow_columns(turns, frames, physics, sigma_rate)
        tables.write_table(turns, results.folder / f"{results.stem}_turns.csv", parquet)
        meta.update(turns_meta(turns, turn_params, "um"))
    interest = frames[frames["filament"] == 0]
    meta["status_counts_filament_0"] = {str(k): int(v) for k, v in interest["status"].value_counts().items()}
    meta["corrections"] = {
        "file": str(path.resolve()),
        "checksum": tables.file_checksum(path),
        "n_rows": int(len(table)),
        "frames_corrected_by_hand": sorted({c["frame"] for c in corrected}),
        "corrected": corrected,
        "uncorrected_tables": [_uncorrected_path(frames_path).name, _uncorrected_path(lines_path).name],
        "recomputed": ["frames rows of the corrected frames (actintrack.shape)", "centrelines",
                       "mubar from the median ok length", "turns"],
        "not_redrawn": ["overlay", "observables"],
    }
    tables.write_meta(results.path("meta"), {k: v for k, v in meta.items()
                                             if k not in ("actintrack_version", "written_utc")})
    return load_results(results.path("meta"))


def apply_to_result(result, corrections=None):
    """``process_movie``'s hook: apply ``corrections`` (or the folder's own file, if any) to a fresh run.

    Returns the :class:`~actintrack.process.ProcessResult` unchanged when there is
    nothing to apply, else one with the corrected tables, turns and meta.
    """
    meta_path = Path(result.paths["meta"])
    stem = meta_path.name[: -len("_meta.json")]
    own = corrections_path(meta_path.parent, stem)
    # A fresh run has just written new automatic tables: they replace any kept from an earlier run.
    for name in ("frames", "centerlines"):
        _uncorrected_path(Path(result.paths[name])).unlink(missing_ok=True)
    if corrections is None and not own.exists():
        return result
    fixed = apply_corrections(meta_path, corrections if corrections is not None else own)
    turns = tables.read_table(fixed.path("turns")) if "turns" in fixed.meta["outputs"] else None
    return type(result)(frames=fixed.frames, centerlines=fixed.centerlines, meta=fixed.meta, paths=result.paths,
                        turns=turns)
