"""Campaigns: many movies processed in parallel, one summary, one phase chart (``actintrack batch``).

Every movie of a :class:`~pipelines.campaign_settings.Campaign` is a task of
:mod:`pipelines.execution` (:func:`campaign_tasks`, keyed by a fingerprint of
its inputs so that a rerun skips what is done): :func:`process_campaign_movie`
runs both stages of :func:`actintrack.process.process_movie` once, or only the
physics stage (:func:`actintrack.physics_stage.physics_stage`) when the
image-stage inputs are unchanged, then adds the per-turn physics and a
thumbnail. :func:`run_batch` runs the tasks and writes the campaign's tables,
figures and report (:mod:`pipelines.campaign_report`). The settings live in
:mod:`pipelines.campaign_settings`; their public names are re-exported here.
Resuming, the shear rate of a movie and the tumbling frequency: docs/campaigns.md.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from actintrack.deprecation import deprecated_method
from actintrack.errors import ActintrackError

from .execution import RunReport, Task, TaskContext, read_result, run_tasks, task_key, to_jsonable

if TYPE_CHECKING:  # heavy imports where used: `actintrack --help` stays fast
    import pandas as pd

from .campaign_settings import (_COSMETIC_KEYS, _IMAGE_KEYS, _RESULTS_DIR, _STEM, BATCH_TASK_VERSION,  # noqa: F401
                                CAMPAIGN_KEYS, CHANNEL_KEYS,
                                EXECUTION_KEYS, Campaign, MovieSettings, _read_any_table, load_campaign,
                                load_channel_config)
from .campaign_report import (MOVIE_COLUMNS, SUMMARY_COLUMNS, PowerLawFit, campaign_figures,  # noqa: F401
                              collect_campaign, fit_power_law, read_sweep_thermal, read_sweep_turns,
                              tumbling_frequency_figure, tumbling_frequency_fits, write_campaign_outputs,
                              write_campaign_report)

__all__ = [
    "BATCH_TASK_VERSION",
    "MovieSettings",
    "Campaign",
    "PowerLawFit",
    "BatchResult",
    "SUMMARY_COLUMNS",
    "MOVIE_COLUMNS",
    "load_campaign",
    "load_channel_config",
    "campaign_tasks",
    "process_campaign_movie",
    "run_batch",
    "collect_campaign",
    "fit_power_law",
    "tumbling_frequency_fits",
    "tumbling_frequency_figure",
    "read_sweep_turns",
    "campaign_figures",
    "write_campaign_outputs",
    "write_campaign_report",
]



_CHECKSUM_CACHE = ".checksums.json"


#: Added to the frames table by the batch task (besides the overwritten ``strain``).
_FLOW_EXTRA = ("channel_y_um", "flow_velocity_um_s")


class _ChecksumCache:
    """SHA-256 of files, remembered against (size, mtime) so unchanged movies are read once."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.entries = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(self.entries, dict):
                self.entries = {}
        except (OSError, ValueError):
            self.entries = {}
        self.changed = False

    def checksum(self, file: Path) -> tuple[str, int]:
        from actintrack.tables import file_checksum

        try:
            stat = file.stat()
        except OSError as exc:
            raise ActintrackError(f"{file}: cannot read ({exc.strerror})") from None
        stamp = [stat.st_size, stat.st_mtime_ns]
        entry = self.entries.get(str(file))
        if isinstance(entry, dict) and entry.get("stamp") == stamp and isinstance(entry.get("checksum"), str):
            return entry["checksum"], stat.st_size
        value = file_checksum(file)
        self.entries[str(file)] = {"stamp": stamp, "checksum": value}
        self.changed = True
        return value, stat.st_size

    def save(self) -> None:
        if not self.changed:
            return
        from actintrack.tables import atomic_write

        text = json.dumps(self.entries, indent=1, sort_keys=True)
        with contextlib.suppress(OSError):  # a cache that cannot be written only costs time
            atomic_write(self.path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def campaign_tasks(campaign: Campaign, out_dir) -> list[Task]:
    """One :class:`~pipelines.execution.Task` per movie, keyed by its inputs' fingerprint."""
    out = Path(out_dir).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    cache = _ChecksumCache(out / _CHECKSUM_CACHE)
    tasks = []
    try:
        for name, settings in zip(campaign.names, campaign.movies):
            movie = Path(settings.path)
            checksum, size = cache.checksum(movie)
            stage = None
            if settings.flow.stage_csv:
                stage_path = Path(settings.flow.stage_csv)
                # a missing stage record fails this movie only (its task reports it), not the campaign
                checksum_stage = cache.checksum(stage_path)[0] if stage_path.is_file() else None
                stage = {"path": str(stage_path), "checksum": checksum_stage}
            record = settings.to_dict()
            image_inputs = {"version": BATCH_TASK_VERSION, "checksum": checksum, "parquet": campaign.parquet,
                            **{k: record[k] for k in _IMAGE_KEYS if k in record},
                            "lp_um": record["physics"]["lp_um"]}  # energy_kT of the image stage
            image_key = task_key(image_inputs)
            params = {
                "version": BATCH_TASK_VERSION,
                "movie": {"path": str(movie), "checksum": checksum, "size_bytes": size},
                "stage": stage,
                "settings": record,
                "parquet": campaign.parquet,
                "image_key": image_key,
                "previous": str(out / _RESULTS_DIR / name),
            }
            # The key leaves out where files are (a moved campaign is not redone) and what changes nothing.
            keyed = {k: v for k, v in params.items() if k not in ("previous",)}
            keyed = dict(keyed, movie={"checksum": checksum},
                         stage=None if stage is None else {"checksum": stage["checksum"]},
                         settings={**{k: v for k, v in record.items() if k not in ("path", *_COSMETIC_KEYS)},
                                   # the stage record is keyed by its checksum, not by where it lies
                                   "flow": {k: v for k, v in record["flow"].items() if k != "stage_csv"}})
            tasks.append(Task(name=name, params=params, key=task_key(keyed)))
    finally:
        cache.save()
    return tasks


def _reuse_image_stages(params: Mapping, workdir: Path, stem: str):
    """Copy the image stages' outputs of an earlier result with the same image key; None if there is none."""
    from actintrack.tables import read_meta

    previous = Path(params["previous"])
    record = read_result(previous.parent.parent, previous.name, _RESULTS_DIR)
    if not record or record.get("status") != "ok":
        return None
    summary = record.get("result") or {}
    if summary.get("image_key") != params["image_key"]:
        return None
    try:
        meta = read_meta(previous / f"{stem}_meta.json")
        frames = _read_any_table(previous, stem, "frames")
        centerlines = _read_any_table(previous, stem, "centerlines")
        if frames is None or centerlines is None:
            return None
        for name in (meta.get("outputs") or {}).values():
            source = previous / name
            if source.is_file() and not name.endswith(("_meta.json", "_turns.csv", "_turns.parquet")):
                shutil.copy2(source, workdir / name)
        thumb = previous / f"{stem}_thumbnail.png"
        if thumb.is_file():
            shutil.copy2(thumb, workdir / thumb.name)
    except (OSError, ActintrackError):
        return None
    from actintrack.shear import FLOW_COLUMNS

    drop = [c for c in (*FLOW_COLUMNS, *_FLOW_EXTRA) if c in frames.columns and c != "strain"]
    frames = frames.drop(columns=drop)
    meta.pop("batch", None)
    meta.pop("turns", None)
    return frames, centerlines, meta


def _nanmedian(values) -> float:
    import numpy as np

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def _quality_flags(summary: dict) -> list[str]:
    flags = []
    if not summary["ok_fraction"] >= 0.8:
        flags.append("low_ok_fraction")
    if not math.isfinite(summary["shear_rate_s"]):
        flags.append("no_shear_rate")
    if not math.isfinite(summary["duration_s"]):
        flags.append("no_frame_interval")
    if summary["length_um"] > 0 and summary["length_iqr_um"] / summary["length_um"] > 0.1:
        flags.append("length_varies")
    if summary["shear_rate_spread"] > 0.2:
        flags.append("shear_rate_varies")
    if summary["n_complete_turns"] == 0:
        flags.append("no_complete_turn")
    if summary["regime_counts"].get("unclassified", 0):
        flags.append("unclassified_turns")
    return flags


#: Flags that make a movie's numbers doubtful (``quality = "check"``); the others are information.
_SERIOUS_FLAGS = ("low_ok_fraction", "no_shear_rate", "no_frame_interval", "length_varies", "shear_rate_varies")


def _thumbnail(settings: MovieSettings, frames, centerlines, turns, meta, path: Path) -> str | None:
    """A PNG of one representative frame with its centreline (the turn's most bent frame)."""
    import cv2
    import numpy as np

    from actintrack.coords import um_to_px
    from actintrack.io import read_movie
    from actintrack.overlay import Drawing, contrast_limits, render_frame, to_bgr

    interest = frames[frames["filament"] == 0]
    ok = interest[interest["status"] == "ok"]
    frame = None
    if len(turns):
        done = turns[turns["complete"].astype(bool) & (turns["regime"] != "unclassified")]
        if len(done):
            first = done.iloc[0]
            event = ok[(ok["frame"] >= first["event_frame_start"]) & (ok["frame"] <= first["event_frame_end"])]
            if len(event) and event["omega"].notna().any():
                frame = int(event.loc[event["omega"].idxmin(), "frame"])
    if frame is None and len(ok):
        frame = int(ok["frame"].iloc[len(ok) // 2])
    if frame is None:
        frame = int(interest["frame"].iloc[0]) if len(interest) else 0
    scale_um = meta["calibration"]["pixel_size_um"]
    matrix = np.asarray(meta["coordinate_frame"]["matrix_image_lab_to_output"], dtype=float)
    with read_movie(settings.path, channel=settings.channel, pixel_size=settings.pixel_size,
                    frame_interval=settings.frame_interval, z=settings.z) as movie:
        image = np.asarray(movie[frame])
    n_rows, n_cols = image.shape
    line = centerlines[(centerlines["frame"] == frame) & (centerlines["filament"] == 0)].sort_values("point")
    drawings, crop = [], (0, n_rows, 0, n_cols)
    if len(line) >= 2:
        out_xy = line[["x_um", "y_um"]].to_numpy(float)
        points_rc = um_to_px(out_xy @ matrix, scale_um, n_rows)  # output frame -> image lab frame -> pixels
        lo, hi = points_rc.min(axis=0), points_rc.max(axis=0)
        half = max(32.0, 0.6 * float((hi - lo).max()))
        centre = 0.5 * (lo + hi)
        r0, c0 = (max(0, int(centre[k] - half)) for k in (0, 1))
        r1, c1 = min(n_rows, int(centre[0] + half) + 1), min(n_cols, int(centre[1] + half) + 1)
        crop = (r0, r1, c0, c1)
        shifted = points_rc - np.array([r0, c0], dtype=float)
        drawings.append(Drawing(0, "ok", shifted, tuple(shifted.mean(axis=0))))
    r0, r1, c0, c1 = crop
    window = image[r0:r1, c0:c1]
    side = max(window.shape)
    scale = int(max(1, min(6, math.ceil(180 / side))))
    picture = to_bgr(render_frame(window, contrast_limits(window), drawings, scale, label=f"frame {frame}"))
    if max(picture.shape[:2]) > 240:
        factor = 240 / max(picture.shape[:2])
        picture = cv2.resize(picture, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA)
    ok_png, data = cv2.imencode(".png", picture)
    if not ok_png:
        return None
    path.write_bytes(data.tobytes())
    return path.name


def process_campaign_movie(context: TaskContext) -> dict:
    """The task of one movie: process it (both stages), or rerun only the physics stage on a reused image stage.

    Writes into ``context.workdir``: the ``process`` outputs (frames with the flow
    columns, centrelines, overlay, observables figure), ``<stem>_turns.csv``
    (with the turn's local shear rate, mubar and mubar/c), ``<stem>_thumbnail.png``
    and ``<stem>_meta.json`` (process's record plus ``batch`` and ``turns``).
    Returns the movie's summary (what ``campaign_movies.csv`` lists).
    """
    import numpy as np

    from actintrack import tables
    from actintrack.flow import FlowPlan
    from actintrack.physics_stage import physics_stage
    from actintrack.turns import TurnParams, turn_params_dict

    params = context.params
    settings = MovieSettings.from_dict(params["settings"])
    movie = Path(params["movie"]["path"])
    stem = movie.stem
    workdir = context.workdir
    parquet = bool(params.get("parquet"))
    flow, physics, turn_params = settings.flow, settings.physics, TurnParams(**settings.turns)
    if params.get("stage") and params["stage"]["checksum"] is None:
        # checked first: a missing stage record fails the movie before any image work
        raise ActintrackError(f"{params['stage']['path']}: no such stage file (stage_csv of {movie.name})")
    reused = _reuse_image_stages(params, workdir, stem)
    if reused is None:
        from actintrack.process import process_movie

        # process runs both stages once: the flow columns and the turns come with its tables.
        result = process_movie(movie, out=workdir, pixel_size=settings.pixel_size,
                               frame_interval=settings.frame_interval, channel=settings.channel, z=settings.z,
                               frames=settings.frames, quiet=True, parquet=parquet, overlay=settings.overlay,
                               flow=flow, physics=physics, turns=turn_params, flow_direction=settings.flow_direction,
                               gradient_sign=settings.gradient_sign, select=settings.select, **settings.process)
        frames, centerlines, meta, turns = result.frames, result.centerlines, dict(result.meta), result.turns
        image_stages = "computed"
        frames_path = Path(result.paths["frames"])
        turns_path = Path(result.paths["turns"]) if "turns" in result.paths else None
    else:
        # Only the physics stage again, on the earlier run's image-stage tables.
        frames, centerlines, meta = reused
        if meta["calibration"].get("length_unit") != "um":
            raise ActintrackError(f"{movie}: no pixel size (give pixel_size): mubar needs lengths in um")
        plan = FlowPlan.prepare(flow, "um", meta["calibration"].get("frame_interval_s"))
        physical = physics_stage(frames, centerlines, physics=physics, turns=turn_params, plan=plan)
        frames, turns = physical.frames, physical.turns
        meta.update(physical.meta)
        frames_path = tables.write_table(frames, workdir / f"{stem}_frames.csv", parquet)
        turns_path = tables.write_table(turns, workdir / f"{stem}_turns.csv", parquet)
        image_stages = "reused"
    if meta["input"].get("checksum") != params["movie"]["checksum"]:
        raise ActintrackError(f"{movie}: the file changed while the campaign ran (checksum differs); run again")
    if meta["calibration"].get("length_unit") != "um":
        raise ActintrackError(f"{movie}: no pixel size (give pixel_size): mubar needs lengths in um")
    if "shear_rate_s" not in frames:  # no way to find the shear rate: NaN columns, flagged no_shear_rate
        frames = frames.assign(shear_rate_s=np.nan, mubar=np.nan)
    if "channel_y_um" not in frames:
        frames = frames.assign(channel_y_um=np.nan, flow_velocity_um_s=np.nan)

    interest = frames[frames["filament"] == 0]
    ok = interest[interest["status"] == "ok"]
    lengths = ok["length_um"].to_numpy(float)
    lengths = lengths[np.isfinite(lengths)]
    length = float(np.median(lengths)) if lengths.size else float("nan")
    # The physics stage wrote the turns once, with their local shear rate and mubar.

    frame_interval = meta["calibration"].get("frame_interval_s")
    n_frames = int(len(interest))
    duration = n_frames * float(frame_interval) if frame_interval else float("nan")
    abs_rate = np.abs(ok["shear_rate_s"].to_numpy(float)) if len(ok) else np.array([])
    movie_rate = _nanmedian(abs_rate)
    finite_rates = abs_rate[np.isfinite(abs_rate)]
    spread = (float((finite_rates.max() - finite_rates.min()) / movie_rate)
              if finite_rates.size and movie_rate > 0 else 0.0)
    from actintrack.shear import elasto_viscous_number

    numbers = elasto_viscous_number(length, movie_rate, physics.viscosity_pa_s, physics.lp_um, physics.temperature_c,
                                    physics.diameter_nm, physics.sigma_length_um, flow.sigma_shear_rate_s)
    complete = turns[turns["complete"].astype(bool)] if len(turns) else turns
    counts = {str(k): int(v) for k, v in complete["regime"].value_counts().items()} if len(complete) else {}
    classified = {r: counts.get(r, 0) for r in ("tumble", "C", "U", "S")}
    dominant = max(classified, key=classified.get) if sum(classified.values()) else None
    q25, q75 = (np.percentile(lengths, [25, 75]) if lengths.size else (np.nan, np.nan))
    summary = {
        "stem": stem,
        "image_stages": image_stages,
        "image_key": params["image_key"],
        "n_frames": n_frames,
        "n_ok": int(len(ok)),
        "ok_fraction": len(ok) / n_frames if n_frames else 0.0,
        "status_counts": {str(k): int(v) for k, v in interest["status"].value_counts().items()},
        "length_um": length,
        "length_iqr_um": float(q75 - q25),
        "lp_over_l": physics.lp_um / length if length > 0 else float("nan"),
        "shear_source": settings.shear_source,
        "shear_rate_s": movie_rate,
        "shear_rate_spread": spread,
        "channel_y_um": _nanmedian(ok["channel_y_um"]) if len(ok) else float("nan"),
        "mubar": float(numbers.mubar),
        "mubar_err": float(numbers.mubar_err),
        "c": float(numbers.c),
        "mubar_over_c": float(numbers.mubar_over_c),
        "mubar_over_c_err": float(numbers.mubar_over_c_err),
        "frame_interval_s": frame_interval,
        "duration_s": duration,
        "n_turns": int(len(turns)),
        "n_complete_turns": int(len(complete)),
        "regime_counts": counts,
        "dominant_regime": dominant,
        "tumbling_frequency_hz": len(complete) / duration if duration > 0 else float("nan"),
    }
    flags = _quality_flags(summary)
    summary["quality_flags"] = flags
    summary["quality"] = "check" if any(f in _SERIOUS_FLAGS for f in flags) else "ok"
    try:
        thumb = _thumbnail(settings, frames, centerlines, turns, meta, workdir / f"{stem}_thumbnail.png")
    except Exception as exc:  # noqa: BLE001 -- a picture that cannot be drawn must not lose the movie's results
        thumb = None
        summary["thumbnail_error"] = f"{type(exc).__name__}: {exc}"[:300]
    summary["thumbnail"] = thumb

    outputs = dict(meta.get("outputs") or {})
    outputs.update(frames=frames_path.name, turns=turns_path.name, meta=f"{stem}_meta.json")
    if thumb:
        outputs["thumbnail"] = thumb
    meta.pop("actintrack_version", None)
    meta.pop("written_utc", None)
    meta["outputs"] = outputs
    meta["out"] = params["previous"]  # the task's folder is renamed into place there when the task returns
    meta["physics"] = {**physics.to_dict(), "shear_rate_s": movie_rate, "shear_source": settings.shear_source}
    meta["turns"] = turn_params_dict(turn_params)
    meta["batch"] = {"task": context.task.name, "task_key": context.task.key, "settings": settings.to_dict(),
                     "stage": params.get("stage"), "image_key": params["image_key"], "image_stages": image_stages,
                     "version": BATCH_TASK_VERSION,
                     "summary": {k: v for k, v in summary.items() if k not in ("image_key",)}}
    tables.write_meta(workdir / f"{stem}_meta.json", meta)
    return to_jsonable(summary)


@dataclasses.dataclass
class BatchResult:
    """What :func:`run_batch` returns."""

    campaign: Campaign
    report: RunReport
    movies: "pd.DataFrame"
    summary: "pd.DataFrame"
    fits: dict
    files: dict
    notes: list

    def to_dict(self) -> dict:
        movies = self.movies
        keep = [c for c in ("movie", "run_status", "dominant_regime", "length_um", "shear_rate_s", "mubar",
                            "mubar_over_c", "lp_over_l", "n_complete_turns", "tumbling_frequency_hz", "quality",
                            "quality_flags", "error") if c in movies]
        return to_jsonable({**self.report.to_dict(), "title": self.campaign.title,
                            "n_movies": len(self.campaign),
                            "movies": movies[keep].to_dict(orient="records") if len(movies) else [],
                            "fits": {k: v.to_dict() for k, v in self.fits.items()},
                            "files": {k: str(v) for k, v in self.files.items()}, "notes": list(self.notes)})

    as_dict = deprecated_method("to_dict", "as_dict")


def run_batch(campaign: Campaign, out_dir=None, *, workers: int | None = None, scheduler: str | None = None,
              cluster: str | None = None, cluster_config=None, retries: int = 1, progress: bool = True,
              sweep=None, report: bool = True, task_function=None) -> BatchResult:
    """Process (or resume) a campaign and write its summary, figures and report.

    Parameters
    ----------
    campaign : Campaign
        From :func:`load_campaign`.
    out_dir : path, optional
        Default: :meth:`Campaign.default_out`.
    workers, scheduler, cluster, cluster_config, retries, progress
        As for :func:`pipelines.execution.run_tasks` (default: a local Dask
        cluster with one worker per core, at most one per pending movie).
    sweep : path, optional
        A folder written by ``actintrack sweep``: its simulations are drawn as
        open symbols (default: the campaign's ``sweep``).
    report : bool
        Write the figures and the HTML report (the tables are always written).
    task_function : callable, optional
        Replaces :func:`process_campaign_movie` (tests, other pipelines).

    Examples
    --------
    A rendered rod tumbling once, in a constant shear rate, in this process:

    >>> import pathlib, tempfile
    >>> from actintrack.render import example_movie
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     movie = pathlib.Path(tmp) / "rod.tif"
    ...     rod = example_movie(movie)
    ...     campaign = load_campaign([movie], options={"shear_rate_s": float(rod.shear_rate_s), "overlay": False})
    ...     result = run_batch(campaign, pathlib.Path(tmp) / "campaign", workers=0, progress=False, report=False)
    >>> result.movies[["movie", "shear_source", "n_complete_turns"]].to_dict("records")
    [{'movie': 'rod', 'shear_source': 'constant', 'n_complete_turns': 1}]
    """
    from .execution import _check_options

    _check_options(workers, retries)  # before anything is written into the folder
    out = Path(out_dir if out_dir is not None else campaign.default_out()).expanduser().resolve()
    from actintrack.outputs import check_folder

    check_folder(out)
    sweep = sweep if sweep is not None else campaign.sweep
    sweep_turns = read_sweep_turns(sweep) if sweep else None  # fail early on a bad folder
    tasks = campaign_tasks(campaign, out)
    from actintrack.outputs import output_lock

    # Resumable in place (finished movies stay), so not staged whole: the lock (beside out) keeps a
    # second campaign out for the whole run, summaries included; every file is written atomically.
    with output_lock(out):
        run_report = run_tasks(tasks, task_function or process_campaign_movie, out, workers=workers,
                               scheduler=scheduler, cluster=cluster, cluster_config=cluster_config,
                               retries=retries, progress=progress, results_dir=_RESULTS_DIR, description="movies")
        files, movies, summary, fits, notes = write_campaign_outputs(
            out, tasks, campaign=campaign, report=run_report, sweep_turns=sweep_turns, sweep_dir=sweep,
            figures=report)
    return BatchResult(campaign=campaign, report=run_report, movies=movies, summary=summary, fits=fits,
                       files=files, notes=notes)
