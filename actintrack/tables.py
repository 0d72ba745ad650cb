"""The output tables shared by ``process``, ``simulate`` and every analysis.

Column names and order follow the project's conventions; every writer in
the package goes through :func:`write_table` and :func:`write_meta`, which
write atomically (a temporary file renamed into place) so that an
interrupted run never leaves a half-written table behind.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import ActintrackError
from .shape import OBSERVABLE_NAMES, shape_observables

__all__ = [
    "FRAMES_COLUMNS",
    "CENTERLINES_COLUMNS",
    "TURNS_COLUMNS",
    "frame_row",
    "empty_frame_row",
    "centerline_rows",
    "frames_table",
    "centerlines_table",
    "atomic_write",
    "write_table",
    "read_table",
    "write_meta",
    "read_meta",
    "file_checksum",
    "to_jsonable",
]

FRAMES_COLUMNS = ["frame", "time_s", "strain", "filament", "status", *OBSERVABLE_NAMES]

CENTERLINES_COLUMNS = ["frame", "filament", "point", "s_um", "x_um", "y_um"]

#: Statuses whose object lies wholly in the image, so that its centre of mass
#: is trustworthy even though its shape is not. (``touches_border``: part of
#: the filament is outside, its centre of mass is biased, so NaN.)
COM_TRUSTED_STATUSES = ("self_contact", "ambiguous", "length_mismatch", "out_of_focus")

TURNS_COLUMNS = [
    "turn",
    "frame_start",
    "frame_end",
    "strain_start",
    "strain_end",
    "regime",
    "max_energy",
    "min_omega",
    "delta_chi_rad",
    "phi_rad",
    "fold_length_um",
    "fold_radius_um",
    "v_snake_um_s",
]


def frame_row(frame: int, filament: int, centerline_um, *, time_s=float("nan"),
              strain=float("nan"), lp_um: float | None = None, status: str = "ok") -> dict:
    """One row of the frames table for a measured centreline (in um)."""
    row = {"frame": int(frame), "time_s": time_s, "strain": strain,
           "filament": int(filament), "status": status}
    row.update(shape_observables(centerline_um, lp=lp_um))
    return row


def empty_frame_row(frame: int, filament: int, status: str, *, time_s=float("nan"),
                    strain=float("nan"), **known) -> dict:
    """A frames-table row whose shape could not be measured.

    Every observable is NaN except those passed in ``known`` (for example
    the centre of mass of a filament that touches the border).
    """
    if status == "ok":
        raise ValueError("a row without a shape cannot have status 'ok'")
    row = {"frame": int(frame), "time_s": time_s, "strain": strain,
           "filament": int(filament), "status": status}
    row.update({name: float("nan") for name in OBSERVABLE_NAMES})
    row["n_points"] = 0
    unknown = set(known) - set(OBSERVABLE_NAMES)
    if unknown:
        raise ValueError(f"unknown frames-table columns: {sorted(unknown)}")
    row.update(known)
    return row


def centerline_rows(frame: int, filament: int, centerline_um) -> pd.DataFrame:
    """The centreline table's rows for one filament in one frame."""
    r = np.asarray(centerline_um, dtype=float)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(r, axis=0).T))])
    return pd.DataFrame({
        "frame": np.full(len(r), int(frame)),
        "filament": np.full(len(r), int(filament)),
        "point": np.arange(len(r)),
        "s_um": s,
        "x_um": r[:, 0],
        "y_um": r[:, 1],
    })


def frames_table(rows) -> pd.DataFrame:
    """Frames table from an iterable of row dicts, with the standard columns first."""
    df = pd.DataFrame(list(rows))
    if df.empty:
        return pd.DataFrame({c: pd.Series(dtype=float) for c in FRAMES_COLUMNS})
    for column in FRAMES_COLUMNS:
        if column not in df:
            df[column] = np.nan
    extra = [c for c in df.columns if c not in FRAMES_COLUMNS]
    df = df[FRAMES_COLUMNS + extra]
    df["n_points"] = df["n_points"].fillna(0).astype(int)
    return df.sort_values(["frame", "filament"], kind="stable").reset_index(drop=True)


def centerlines_table(pieces) -> pd.DataFrame:
    """Concatenate centreline pieces (from :func:`centerline_rows`)."""
    pieces = [p for p in pieces if len(p)]
    if not pieces:
        return pd.DataFrame({c: pd.Series(dtype=float) for c in CENTERLINES_COLUMNS})
    return pd.concat(pieces, ignore_index=True)[CENTERLINES_COLUMNS]


def atomic_write(path, write) -> Path:
    """Call ``write(tmp_path)`` and move the result onto ``path`` atomically.

    The temporary file sits in the destination folder (so the final rename
    never crosses file systems) and is removed if ``write`` fails, so a
    reader sees either the old file or the complete new one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    # mkstemp creates the file private (0600); give it the permissions of
    # an ordinary new file so collaborators can read the results.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_table(df: pd.DataFrame, path, parquet: bool = False) -> Path:
    """Write a table atomically as CSV (default) or Parquet.

    With ``parquet=True`` the suffix of ``path`` is replaced by ``.parquet``.
    Returns the path written. A CSV is the text of ``df.to_csv(index=False)``
    (for tables of plain int64 and float64 columns, such as the centrelines
    table, the same text is formatted by :func:`_numeric_csv_chunks`, about
    twice as fast).
    """
    path = Path(path)
    if parquet:
        path = path.with_suffix(".parquet")
        return atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False))
    chunks = _numeric_csv_chunks(df)
    if chunks is None:
        return atomic_write(path, lambda tmp: df.to_csv(tmp, index=False))

    def write(tmp):
        with open(tmp, "w", encoding="utf-8", newline="") as handle:
            for text in chunks:
                handle.write(text)

    return atomic_write(path, write)


#: Rows formatted at a time by :func:`_numeric_csv_chunks` (bounds the memory of a long table's text).
_CSV_CHUNK_ROWS = 20000


def _numeric_csv_chunks(df: pd.DataFrame):
    """The text of ``df.to_csv(index=False)`` in pieces, for a table of int64 and float64 columns.

    None for any other table (pandas writes those). pandas formats a float64
    column with numpy's ``astype(str)``, which is Python's shortest
    round-trip ``repr`` of each value (``inf``, ``-0.0`` and ``1e-05``
    included), NaN as an empty field, and an int64 column with ``str``; its
    per-cell machinery (quoting checks, the csv module) costs more than the
    formatting. Column names that would need quoting go to pandas too.
    """
    if len(df.columns) == 0 or any(not isinstance(c, str) or any(ch in c for ch in ',"\r\n') or c != c.strip()
                                   for c in df.columns):
        return None
    arrays = [df[name].to_numpy() for name in df.columns]
    if any(a.dtype not in (np.int64, np.float64) for a in arrays):
        return None

    def pieces():
        yield ",".join(df.columns) + "\n"
        for start in range(0, len(df), _CSV_CHUNK_ROWS):
            columns = []
            for a in arrays:
                part = a[start:start + _CSV_CHUNK_ROWS]
                if part.dtype == np.int64:
                    columns.append(list(map(str, part.tolist())))
                    continue
                text = list(map(repr, part.tolist()))
                for k in np.flatnonzero(np.isnan(part)).tolist():
                    text[k] = ""
                columns.append(text)
            yield "\n".join(map(",".join, zip(*columns))) + "\n"

    return pieces()


def _numeric_csv_text(df: pd.DataFrame) -> str | None:
    """All of :func:`_numeric_csv_chunks` as one string (None where pandas writes the table)."""
    chunks = _numeric_csv_chunks(df)
    return None if chunks is None else "".join(chunks)


def read_table(path) -> pd.DataFrame:
    """Read a table written by :func:`write_table` (CSV or Parquet)."""
    path = Path(path)
    if not path.exists():
        raise ActintrackError(f"{path}: no such file")
    try:
        if path.suffix == ".parquet":
            return pd.read_parquet(path)
        table = pd.read_csv(path)
    except Exception as exc:  # pandas raises many types for a bad file
        raise ActintrackError(f"{path}: cannot read table ({exc.__class__.__name__}: {exc})") from None
    _check_last_row(path, table)
    return table


def _check_last_row(path: Path, table: pd.DataFrame) -> None:
    """A CSV cut short (a copy or a write that stopped midway) ends in a row with too few fields.

    pandas fills the missing fields with NaN, so the table would be read as if the
    file were whole; every row that :func:`write_table` writes has all its commas.
    """
    if table.empty:
        return
    with open(path, "rb") as handle:
        handle.seek(0, os.SEEK_END)
        handle.seek(max(0, handle.tell() - 65536))
        tail = handle.read().rstrip(b"\r\n").rsplit(b"\n", 1)[-1]
    if b'"' in tail:
        return  # quoted fields may hold commas: counting them says nothing
    fields = tail.count(b",") + 1
    if fields < table.shape[1]:
        raise ActintrackError(f"{path}: truncated table (its last line has {fields} of {table.shape[1]} fields); "
                              "write or copy it again")


def to_jsonable(value):
    """Convert dataclasses, numpy scalars/arrays, paths and NaN for JSON."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_jsonable(dataclasses.asdict(value))
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return to_jsonable(value.item())
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def file_checksum(path, algorithm: str = "sha256", chunk: int = 1 << 22) -> str:
    """Hex digest of a file, read in chunks (movies can be many GB)."""
    digest = hashlib.new(algorithm)
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(chunk), b""):
            digest.update(block)
    return f"{algorithm}:{digest.hexdigest()}"


def write_meta(path, meta: dict) -> Path:
    """Write ``meta.json`` atomically, adding the package version and a timestamp."""
    from . import __version__

    full = {"actintrack_version": __version__,
            "written_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    full.update(meta)
    text = json.dumps(to_jsonable(full), indent=2, sort_keys=False, allow_nan=False)

    def write(tmp):
        with open(tmp, "w", encoding="utf-8") as handle:
            handle.write(text + "\n")

    return atomic_write(Path(path), write)


def read_meta(path) -> dict:
    """Read a ``meta.json`` file."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ActintrackError(f"{path}: no such file") from None
    except json.JSONDecodeError as exc:
        raise ActintrackError(f"{path}: not valid JSON ({exc})") from None
