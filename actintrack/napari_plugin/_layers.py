"""The napari layers of a ``process`` output folder, and the corrections made on them.

Kept free of Qt so that it can be used (and tested) with napari's layer classes
alone. Every layer is in the movie's pixel grid, with the scale of the
calibration: world coordinates are (frame, y um, x um) from the top-left
pixel's centre; data coordinates are (frame, row, col), actintrack's pixel
convention, so a centreline's vertices are :meth:`Results.to_rc` of its table
points.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..corrections import CORRECTIONS_COLUMNS, REJECTED, Results, edits_as_corrections

__all__ = ["STATUS_COLOURS", "CORRECTED_COLOUR", "METADATA_KEY", "layer_data", "lazy_movie",
           "corrections_from_layer", "frame_summary", "status_colour"]

#: Colours of the statuses (napari colour names or hex): ok traces green, hand-corrected magenta.
STATUS_COLOURS = {
    "ok": "#00ff00",
    "touches_border": "#ff8c00",
    "self_contact": "#ff0000",
    "ambiguous": "#ffff00",
    "length_mismatch": "#00ffff",
    "merged": "#a0a0a0",
    "out_of_focus": "#4060ff",
    "no_filament": "#606060",
    "error": "#ffffff",
    REJECTED: "#ffffff",
}
#: Colour of an ``ok`` trace corrected by hand.
CORRECTED_COLOUR = "#ff00ff"
#: Key of ``layer.metadata`` where the plugin keeps what a layer shows.
METADATA_KEY = "actintrack"
_OTHER = "#ff80c0"  # a status without a colour of its own
_AXES = ("frame", "y", "x")  # the slider shows "frame", not napari's default "-3"


def status_colour(status: str, corrected: bool = False) -> str:
    """The colour a trace or a frame marker of this status is drawn in."""
    if corrected and status == "ok":
        return CORRECTED_COLOUR
    return STATUS_COLOURS.get(status, _OTHER)


def lazy_movie(results: Results, movie_path: Path | None = None):
    """The movie as a lazy dask array (T, Y, X): each frame is read only when napari shows it."""
    import dask
    import dask.array as da

    from ..io import read_movie

    path = Path(movie_path) if movie_path is not None else results.movie_path
    meta_input = results.meta["input"]
    cal = results.meta["calibration"]
    options = {"channel": meta_input.get("channel"), "z": meta_input.get("z"),
               "pixel_size": cal["pixel_size_um"], "pixel_units": cal["pixel_size_um"] is None}
    with read_movie(path, **options) as movie:  # fails here, with one line, if the movie moved or changed shape
        shape, dtype = movie.shape, movie.dtype
    if tuple(shape) != results.movie_shape:
        from ..errors import ActintrackError

        raise ActintrackError(f"{path}: {shape} frames x rows x columns, but the results are of a "
                              f"{results.movie_shape} movie")

    def read(index):
        # one open per frame: no file handle stays open behind the viewer's back
        with read_movie(path, **options) as movie:
            return movie[index]

    frames = [da.from_delayed(dask.delayed(read)(t), shape=shape[1:], dtype=dtype) for t in range(shape[0])]
    return da.stack(frames)


def _corrected_keys(results: Results) -> set:
    record = results.meta.get("corrections") or {}
    return {(int(c["frame"]), int(c["filament"])) for c in record.get("corrected", [])}


def _trace_table(results: Results):
    """Vertices (frame, row, col) and features of every centreline in the folder."""
    xy = [results.column("x_um"), results.column("y_um")]
    corrected = _corrected_keys(results)
    frames = results.frames.set_index(["frame", "filament"])
    length, e2e = results.column("length_um"), results.column("end_to_end_um")
    paths, rows = [], []
    for (frame, filament), group in results.centerlines.groupby(["frame", "filament"], sort=True):
        rc = results.to_rc(group.sort_values("point")[xy].to_numpy(dtype=float))
        paths.append(np.column_stack([np.full(len(rc), float(frame)), rc]))
        row = frames.loc[(frame, filament)]
        rows.append({"frame": int(frame), "filament": int(filament), "status": row["status"],
                     "corrected": (frame, filament) in corrected, "length": float(row[length]),
                     "end_to_end": float(row[e2e]), "omega": float(row["omega"]), "chi_rad": float(row["chi_rad"]),
                     "energy": float(row["energy"])})
    columns = ["frame", "filament", "status", "corrected", "length", "end_to_end", "omega", "chi_rad", "energy"]
    return paths, pd.DataFrame(rows, columns=columns)


def layer_data(results: Results, movie_path: Path | None = None, with_image: bool = True) -> list:
    """napari ``LayerDataTuple``\\ s of a results folder: movie, centrelines, ends, tracks, statuses.

    Parameters
    ----------
    results : Results
        The folder (:func:`actintrack.corrections.load_results`).
    movie_path : path-like, optional
        The movie, when it no longer lies where meta.json says.
    with_image : bool
        Include the movie (False: only the layers of the results).
    """
    p = results.pixel_scale
    scale = (1.0, p, p)
    unit = results.unit
    tag = {"folder": str(results.folder), "stem": results.stem}
    out = []
    if with_image:
        out.append((lazy_movie(results, movie_path), {
            "name": results.stem, "scale": scale, "colormap": "gray", "units": ("", unit, unit), "axis_labels": _AXES,
            "metadata": {METADATA_KEY: {**tag, "role": "movie"}}}, "image"))
    paths, features = _trace_table(results)
    colours = [status_colour(s, c) for s, c in zip(features["status"], features["corrected"])]
    out.append((paths, {
        "name": f"{results.stem} centrelines", "shape_type": "path", "scale": scale, "features": features,
        "edge_color": colours if colours else "#00ff00", "edge_width": 1.5, "units": ("", unit, unit), "axis_labels": _AXES,
        # a path drawn by hand: frame -1 means "the frame of its first vertex", filament 0
        "feature_defaults": {"frame": -1, "filament": 0, "status": "ok", "corrected": True, "length": np.nan,
                             "end_to_end": np.nan, "omega": np.nan, "chi_rad": np.nan, "energy": np.nan},
        "metadata": {METADATA_KEY: {**tag, "role": "centrelines",
                                    "baseline": _baseline(paths, features), "status_edits": {}}}}, "shapes"))
    ends = np.array([np.vstack([path[0], path[-1]]) for path in paths]).reshape(-1, 3) if paths else np.empty((0, 3))
    end_features = pd.DataFrame({"filament": np.repeat(features["filament"].to_numpy(), 2),
                                 "end": np.tile(["first", "last"], len(paths))})
    out.append((ends, {"name": f"{results.stem} ends", "scale": scale, "size": 4, "face_color": "#ffa500",
                       "border_color": "#000000", "features": end_features, "units": ("", unit, unit), "axis_labels": _AXES,
                       "metadata": {METADATA_KEY: {**tag, "role": "ends"}}}, "points"))
    com, com_features = _com_table(results)
    track_rows = com[np.isfinite(com).all(axis=1)]
    if len(track_rows):
        tracks = track_rows[:, [0, 1, 2, 3]]  # filament, frame, row, col
        out.append((tracks, {"name": f"{results.stem} tracks (centre of mass)", "scale": scale,
                             "tail_length": 30, "units": ("", unit, unit), "axis_labels": _AXES,
                             "metadata": {METADATA_KEY: {**tag, "role": "tracks"}}}, "tracks"))
    placed = np.isfinite(com[:, 2:]).all(axis=1)
    marker_features = com_features[placed].reset_index(drop=True)
    out.append((com[placed][:, 1:], {
        "name": f"{results.stem} statuses", "scale": scale, "size": 5, "symbol": "disc",
        "face_color": [status_colour(s, c) for s, c in zip(marker_features["status"], marker_features["corrected"])]
        or "#00ff00",
        "features": marker_features, "units": ("", unit, unit), "axis_labels": _AXES,
        "text": {"string": "{status}", "size": 9, "color": "white", "anchor": "upper_left",
                 "translation": (0, -4 * p, 4 * p)} if len(marker_features) else None,
        "metadata": {METADATA_KEY: {**tag, "role": "statuses"}}}, "points"))
    return out


def _com_table(results: Results):
    """(filament, frame, row, col) of every row's centre of mass (NaN where unknown), with status features."""
    frames = results.frames
    xy = frames[[results.column("com_x_um"), results.column("com_y_um")]].to_numpy(dtype=float)
    rc = results.to_rc(xy) if len(xy) else np.empty((0, 2))
    com = np.column_stack([frames["filament"].to_numpy(float), frames["frame"].to_numpy(float), rc])
    corrected = _corrected_keys(results)
    features = pd.DataFrame({"frame": frames["frame"].to_numpy(int), "filament": frames["filament"].to_numpy(int),
                             "status": frames["status"].astype(str).to_numpy(),
                             "corrected": [(f, k) in corrected for f, k in zip(frames["frame"], frames["filament"])]})
    return com, features


def _baseline(paths, features) -> dict:
    """What the centrelines layer showed when it was made: the reference of "save corrections"."""
    # napari keeps a path's vertices as float32: the reference is rounded the same way, so that a
    # path nobody touched compares equal
    return {(int(f), int(k)): np.asarray(path, dtype=np.float32)[:, 1:].astype(float)
            for path, f, k in zip(paths, features["frame"], features["filament"])}


def corrections_from_layer(results: Results, layer, tolerance_px: float = 1e-4) -> pd.DataFrame:
    """The corrections that the edits of a centrelines layer stand for.

    A path whose vertices moved by more than ``tolerance_px`` becomes ``move``
    (napari stores vertices as float32, compared with a reference rounded the same
    way, so an untouched path differs by nothing, and an edit by hand moves a vertex
    by far more than 1e-4 px; the points written are napari's, to float32 precision,
    about 1e-5 px for a 1000 px image);
    a path deleted from the layer ``delete``; a path drawn anew ``move`` on the
    frame of its first vertex, for its ``filament`` feature (0 by default). The
    statuses set with the review widget (``metadata['actintrack']['status_edits']``)
    follow as ``set_status`` rows.
    """
    info = layer.metadata[METADATA_KEY]
    baseline = info["baseline"]
    features = layer.features
    now = {}
    for i, path in enumerate(layer.data):
        path = np.asarray(path, dtype=float)
        frame = features["frame"].iloc[i] if "frame" in features else math.nan
        if not np.isfinite(frame) or frame < 0:  # drawn by hand: napari gave it the default feature
            frame = round(float(path[0, 0]))
        filament = features["filament"].iloc[i] if "filament" in features else 0
        filament = int(filament) if np.isfinite(filament) and filament >= 0 else 0
        now[(int(frame), filament)] = path[:, 1:]
    moved = edits_as_corrections(results, baseline, now, tolerance_px)
    statuses = pd.DataFrame([{"frame": int(frame), "filament": int(filament), "action": "set_status", "points": "",
                              "status": status} for (frame, filament), status in sorted(info["status_edits"].items())],
                            columns=CORRECTIONS_COLUMNS)
    return pd.concat([moved, statuses], ignore_index=True) if len(statuses) else moved


def frame_summary(results: Results, frame: int) -> str:
    """A few lines on one frame: each filament's status and observables (for the review widget)."""
    rows = results.frames[results.frames["frame"] == frame]
    if rows.empty:
        return f"frame {frame}: not processed"
    unit = results.unit
    corrected = _corrected_keys(results)
    time_s = rows["time_s"].iloc[0]
    lines = [f"frame {frame}" + (f"  t = {time_s:.3g} s" if np.isfinite(time_s) else "")]
    for row in rows.itertuples(index=False):
        row = row._asdict()
        text = f"filament {row['filament']}: {row['status']}"
        if (row["frame"], row["filament"]) in corrected:
            text += " (corrected by hand)"
        if row["status"] == "ok":
            text += (f"  L {row[results.column('length_um')]:.3g} {unit}, L_ee "
                     f"{row[results.column('end_to_end_um')]:.3g} {unit}, omega {row['omega']:.3f}, "
                     f"chi {row['chi_rad']:.3f} rad, E {row['energy']:.3g}")
        lines.append(text)
    return "\n".join(lines)

