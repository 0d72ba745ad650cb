"""Campaigns: many movies processed in parallel, one summary, one phase chart.

A campaign is a list of movies, each with the metadata that a single
``actintrack process`` run would need plus what turns its shapes into
physics: the local shear rate (given, or from the channel's duct flow at the
filament's position), the viscosity and the persistence length. Every movie
is a task of :mod:`pipelines.execution` (the execution layer of the sweeps):
it runs :func:`actintrack.process.process_movie`, adds the flow columns
(:func:`actintrack.shear.add_flow_columns`: strain, mubar, mubar/c), finds and
classifies the turns (:func:`actintrack.turns.classify_turns`) and draws a
thumbnail, all into its own folder ``<out>/movies/<name>/``, published
atomically. Then the campaign writes, into ``<out>``:

- ``campaign_summary.csv``: the tidy table, one row per movie and turn (the
  movie's name, file, length, lp/L, local shear rate, mubar, mubar/c, quality
  flags, then the turn's regime and order parameters). A movie without a
  turn, or one that failed, keeps one row with empty turn columns
  (``run_status`` says why);
- ``campaign_movies.csv``: one row per movie (turns of each regime, dominant
  regime, tumbling frequency, quality);
- ``campaign_phase_chart.png`` and ``campaign_order_parameters.png`` (Figs. 4
  and 3 of Liu et al. 2018): the experiments as filled symbols, the theory
  lines, and with ``sweep=DIR`` the simulations of ``actintrack sweep`` as
  open symbols;
- ``campaign_tumbling_frequency.png``: turns per second against the shear
  rate with a fitted power law (the paper recovers 2/3, drifting towards 3/4
  in strong flows);
- ``campaign_report.html``: one offline page (figures embedded) listing every
  movie with a thumbnail, its regime and quality, sortable by any column;
- ``campaign_meta.json``: the campaign, the fits, the run report.

Resuming
--------
Each movie's task key is a fingerprint of its inputs: the movie's checksum
(SHA-256 of the file, cached in ``<out>/.checksums.json`` against its size
and modification time so that an unchanged movie is not read again), the
stage record's checksum, every setting and this module's
:data:`BATCH_TASK_VERSION`. A re-run skips every movie whose key is
unchanged; a movie whose file or settings changed is redone. When only the
physics changed (shear rate, flow rate, viscosity, turn thresholds...) and the
image-side inputs did not (same file, calibration and process parameters:
the ``image_key``), the task reuses the previous result's frames and
centrelines and redoes only the flow columns, the turns and the summary
(``image_stages: "reused"`` in its result). A movie that fails (corrupt file,
no filament found, ...) is recorded in ``<out>/errors/<name>.json`` and
listed in the summary and the report; the others go on.

Shear rate of a movie (the first that applies)
----------------------------------------------
1. ``shear_rate`` (1/s): given directly; constant.
2. ``flow_rate_nl_s`` with the channel (``width_um``, ``height_um``, ``z_um``)
   and the filament's position across it, one of

   - ``y_um``: a fixed distance from the side wall at y = 0 (um);
   - ``stage_csv`` + ``stage_y_offset_um``: the stage record
     (:func:`actintrack.shear.channel_y_from_stage`), frame by frame;
   - ``y_from_velocity = "lower"|"upper"``: from the filament's mean speed
     (:func:`actintrack.shear.y_from_com_velocity`, with the stage record when
     given).

   giving ``du/dy`` from :func:`actintrack.shear.duct_shear_rate`.
3. Neither: mubar is NaN and the movie is flagged ``no_shear_rate``.

Where settings are layered, the most specific wins: the built-in defaults,
the campaign's ``[defaults]``, ``--channel-config``, the command-line options,
then each ``[[movies]]`` entry that matches the file, in order. An entry that
sets a way to find the shear rate (a flow rate or a position) replaces the
inherited one (a default ``shear_rate`` does not override a movie's own flow
rate and position).

Tumbling frequency
------------------
Per movie, ``n_complete_turns / duration_s`` (1/s) with ``duration_s = n_frames
* frame_interval`` of the frames processed: every complete turn flips the
end-to-end vector once. :func:`fit_power_law` fits ``f = A x^beta`` by least
squares in log-log (movies with at least one complete turn and a finite x),
with the standard error of ``beta`` from the residuals and its 95 % interval
(Student t); it is done against the shear rate and against mubar.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import json
import math
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from actintrack.errors import ActintrackError
from actintrack.flow import FLOW_FIELDS, PHYSICS_FIELDS, Flow, Physics, records_from_mapping

from .execution import (RunReport, Task, TaskContext, read_error, read_result, run_tasks, safe_name, task_key,
                        to_jsonable)

if TYPE_CHECKING:  # heavy imports where used: `actintrack --help` stays fast
    import pandas as pd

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

#: Part of every task's key: bump it when the per-movie computation changes in a way
#: that invalidates stored results (a re-run then redoes every movie).
BATCH_TASK_VERSION = 2  # 2: settings hold the Flow and Physics records (actintrack.flow)

_RESULTS_DIR = "movies"
_STEM = "campaign"
_CHECKSUM_CACHE = ".checksums.json"
_MOVIE_SUFFIXES = (".tif", ".tiff")

#: Added to the frames table by the batch task (besides the overwritten ``strain``).
_FLOW_EXTRA = ("channel_y_um", "flow_velocity_um_s")


# --------------------------------------------------------------------------- settings

@dataclasses.dataclass(frozen=True)
class MovieSettings:
    """Everything a campaign knows about one movie (recorded in its meta.json).

    The flow and the physics are the records :class:`actintrack.flow.Flow`
    and :class:`actintrack.flow.Physics`, held as they are; a campaign file's
    keys are their field names (and the fields below), one to one.

    Attributes
    ----------
    path : str
        The movie file (absolute).
    label : str
        Free text shown in the summary and the report (a condition, a date).
    pixel_size : float or None
        um per pixel; None: from the file's metadata.
    frame_interval : float or None
        s between frames; None: from the file's metadata.
    channel : int or None
        Channel of a multi-channel file (image channel, not the flow channel).
    z : int or None
        Z plane of a file with Z and T axes.
    frames : str or None
        Frames processed, ``"A:B"`` (Python slice).
    flow : Flow
        Where the local shear rate comes from (``stage_csv``: ``{stem}`` in a
        campaign file stands for the movie's file stem).
    physics : Physics
        Viscosity, lp, temperature, diameter and their uncertainties.
    flow_direction : {"+x", "-x", "+y", "-y"}
        Direction of the flow in the image.
    gradient_sign : int
        +1 or -1 (see ``actintrack process --help``).
    select : (x, y) or None
        Follow the filament passing nearest to this point (um, output frame).
    overlay : bool
        Write the overlay video and the observables figure.
    process : dict
        Further parameters of :func:`actintrack.process.process_movie` (fields of
        ``ProcessParams`` or of its stages: ``threshold``, ``blur_sigma_px``,
        ``max_gap_frames``, ...).
    turns : dict
        Fields of :class:`actintrack.turns.TurnParams` to change.

    Examples
    --------
    >>> from actintrack.flow import Flow
    >>> s = MovieSettings(path="/data/m.tif", flow=Flow(flow_rate_nl_s=5.0, y_um=40.0))
    >>> s.shear_source, s.physics.viscosity_pa_s
    ('channel_y', 0.0056)
    >>> MovieSettings.from_flat({"path": "/data/m.tif", "shear_rate_s": 2.0}).flow.shear_rate_s
    2.0
    """

    path: str
    label: str = ""
    pixel_size: float | None = None
    frame_interval: float | None = None
    channel: int | None = None
    z: int | None = None
    frames: str | None = None
    flow: Flow = dataclasses.field(default_factory=Flow)
    physics: Physics = dataclasses.field(default_factory=Physics)
    flow_direction: str = "+x"
    gradient_sign: int = 1
    select: tuple | None = None
    overlay: bool = True
    process: dict = dataclasses.field(default_factory=dict)
    turns: dict = dataclasses.field(default_factory=dict)

    @property
    def shear_source(self) -> str:
        """How the shear rate is found (:data:`actintrack.flow.SHEAR_SOURCES`), ``none`` when it is not."""
        return self.flow.source or "none"

    def as_dict(self) -> dict:
        return to_jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, record: Mapping) -> "MovieSettings":
        """The settings of :meth:`as_dict` (a task's parameters) again."""
        record = dict(record)
        record["flow"] = Flow(**record.get("flow") or {})
        record["physics"] = Physics(**record.get("physics") or {})
        if record.get("select") is not None:
            record["select"] = tuple(record["select"])
        return cls(**record)

    @classmethod
    def from_flat(cls, values: Mapping) -> "MovieSettings":
        """The settings of one flat layer of keys (a campaign entry): the records' fields are theirs."""
        flow, physics = records_from_mapping(values)
        own = {k: v for k, v in values.items() if k in _OWN_FIELDS}
        return cls(**own, flow=flow, physics=physics)


_OWN_FIELDS = {f.name for f in dataclasses.fields(MovieSettings)} - {"flow", "physics"}
#: Keys of a campaign entry: the settings' own fields and those of its two records.
_FIELDS = _OWN_FIELDS | set(FLOW_FIELDS) | set(PHYSICS_FIELDS)
#: Ways of placing the filament across the channel: a layer that sets one replaces the others.
_POSITION_KEYS = ("y_um", "stage_y_offset_um", "y_from_velocity")
#: Keys that mean "find the shear rate from the duct flow".
_DUCT_KEYS = ("flow_rate_nl_s",) + _POSITION_KEYS
#: Keys a channel file (--channel-config) may hold.
CHANNEL_KEYS = ("width_um", "height_um", "z_um", "flow_rate_nl_s", "y_um", "stage_csv", "stage_y_offset_um",
                "image_y_sign", "y_from_velocity")
#: Settings that change what the image stages produce (frames and centrelines tables).
_IMAGE_KEYS = ("pixel_size", "frame_interval", "channel", "z", "frames", "lp_um", "flow_direction",
               "gradient_sign", "select", "overlay", "process")
#: Settings that do not change any result (left out of the task key).
_COSMETIC_KEYS = ("label",)
#: Keys of the ``[execution]`` table (how to run, not what).
EXECUTION_KEYS = ("workers", "scheduler", "cluster", "cluster_config", "retries")
#: Keys of the ``[campaign]`` table.
CAMPAIGN_KEYS = ("title", "out", "sweep", "parquet")
#: Process parameters the campaign sets through its own keys (not through ``process``).
_MANAGED_PROCESS = ("lp_um", "shear_rate_s", "flow_direction", "gradient_sign", "select_xy_um", "select",
                    "frames", "segment", "centerline", "track", "flow", "turns")


def _where(where: str, key: str) -> str:
    return f"{where}: {key}" if where else key


def _as_float(where, key, value, *, positive=False, allow_none=True):
    if value is None and allow_none:
        return None
    if isinstance(value, bool):
        raise ActintrackError(f"{_where(where, key)}: expected a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ActintrackError(f"{_where(where, key)}: expected a number, got {value!r}") from None
    if not math.isfinite(v) or (positive and v <= 0):
        raise ActintrackError(f"{_where(where, key)}: must be a {'positive ' if positive else ''}finite number, "
                              f"got {value!r}")
    return v


def _as_int(where, key, value, minimum=None):
    if value is None:
        return None
    if isinstance(value, bool):
        raise ActintrackError(f"{_where(where, key)}: expected a whole number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ActintrackError(f"{_where(where, key)}: expected a whole number, got {value!r}") from None
    if not math.isfinite(v) or int(v) != v or (minimum is not None and v < minimum):
        raise ActintrackError(f"{_where(where, key)}: expected a whole number"
                              + (f" >= {minimum}" if minimum is not None else "") + f", got {value!r}")
    return int(v)


def _as_bool(where, key, value):
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in ("true", "yes", "1", "false", "no", "0"):
        return value.strip().lower() in ("true", "yes", "1")
    raise ActintrackError(f"{_where(where, key)}: expected true or false, got {value!r}")


def _as_choice(where, key, value, choices):
    if value is None:
        return None
    if value not in choices:
        raise ActintrackError(f"{_where(where, key)}: expected one of {', '.join(map(str, choices))}, got {value!r}")
    return value


def _as_sign(where, key, value):
    v = _as_int(where, key, value)
    if v not in (1, -1):
        raise ActintrackError(f"{_where(where, key)}: expected 1 or -1, got {value!r}")
    return v


def _as_frames(where, key, value):
    if value is None:
        return None
    from actintrack.parsing import parse_frames

    text = str(value).strip()
    parse_frames(text, parameter=_where(where, key))  # raises a one-line error when malformed
    return text


def _as_select(where, key, value):
    if value is None:
        return None
    if isinstance(value, str):
        value = value.replace(";", ",").split(",")
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ActintrackError(f"{_where(where, key)}: expected two numbers X,Y, got {value!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ActintrackError(f"{_where(where, key)}: expected two finite numbers, got {value!r}")
    return (x, y)


def _process_fields() -> set:
    from actintrack.centerline import CenterlineParams
    from actintrack.process import ProcessParams
    from actintrack.segment import SegmentParams
    from actintrack.track import TrackParams

    names = {f.name for f in dataclasses.fields(ProcessParams)} - set(_MANAGED_PROCESS)
    for cls in (SegmentParams, CenterlineParams, TrackParams):
        names |= {f.name for f in dataclasses.fields(cls)}
    return names


def _plain(value, where, key):
    """A JSON/TOML scalar or list of them (parameters must be recordable)."""
    if isinstance(value, (bool, int, float, str)) or value is None:
        if isinstance(value, float) and not math.isfinite(value):
            raise ActintrackError(f"{_where(where, key)}: must be finite, got {value!r}")
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(v, where, key) for v in value]
    raise ActintrackError(f"{_where(where, key)}: expected a number, text, true/false or a list, got {value!r}")


def _as_table(where, key, value, allowed: set, what: str) -> dict:
    if not isinstance(value, Mapping):
        raise ActintrackError(f"{_where(where, key)}: expected a table of {what} parameters, got {value!r}")
    out = {}
    for name, v in value.items():
        name = str(name).replace("-", "_")
        if name not in allowed:
            hint = " (set it as a campaign key)" if name in _MANAGED_PROCESS else ""
            raise ActintrackError(f"{_where(where, key)}: unknown {what} parameter {name!r}{hint}")
        out[name] = _plain(v, where, f"{key}.{name}")
    return out


def _turn_fields() -> set:
    from actintrack.turns import TurnParams

    return {f.name for f in dataclasses.fields(TurnParams)}


def _check_value(where: str, key: str, value):
    """Validate and normalise one setting (``where`` names the file and entry for errors)."""
    if key in ("pixel_size", "frame_interval", "viscosity_pa_s", "lp_um", "diameter_nm", "width_um", "height_um",
               "flow_rate_nl_s"):
        return _as_float(where, key, value, positive=True, allow_none=key in ("pixel_size", "frame_interval",
                                                                               "flow_rate_nl_s"))
    if key in ("shear_rate_s", "y_um", "stage_y_offset_um", "z_um"):
        return _as_float(where, key, value, allow_none=key != "z_um")
    if key in ("temperature_c",):
        return _as_float(where, key, value, allow_none=False)
    if key in ("sigma_length_um", "sigma_shear_rate_s", "sigma_y_um", "sigma_lp_um"):
        v = _as_float(where, key, value, allow_none=False)
        if v < 0:
            raise ActintrackError(f"{_where(where, key)}: must be >= 0, got {value!r}")
        return v
    if key in ("channel", "z"):
        return _as_int(where, key, value, minimum=0)
    if key == "frames":
        return _as_frames(where, key, value)
    if key in ("image_y_sign", "gradient_sign"):
        return _as_sign(where, key, value)
    if key == "y_from_velocity":
        return _as_choice(where, key, value, ("lower", "upper"))
    if key == "flow_direction":
        return _as_choice(where, key, value, ("+x", "-x", "+y", "-y"))
    if key == "select":
        return _as_select(where, key, value)
    if key == "overlay":
        return _as_bool(where, key, value)
    if key in ("label", "stage_csv", "path"):
        if not isinstance(value, str):
            raise ActintrackError(f"{_where(where, key)}: expected text, got {value!r}")
        if key == "stage_csv" and not value.strip():
            return None  # "" unsets an inherited stage record (TOML has no null)
        return value
    if key == "process":
        return _as_table(where, key, value, _process_fields(), "process")
    if key == "turns":
        return _as_table(where, key, value, _turn_fields(), "turn")
    raise ActintrackError(f"{_where(where, key)}: unknown setting (known: {', '.join(sorted(_FIELDS - {'path'}))})")


def _check_layer(layer: Mapping, where: str, base_dir: Path | None, *, allow=None) -> dict:
    """Validate a layer of settings (a table of a campaign file, a CSV row, options)."""
    out = {}
    from actintrack.flow import canonical_key

    for key, value in layer.items():
        key = canonical_key(str(key).replace("-", "_"), where)  # old spellings: a DeprecationWarning
        if allow is not None and key not in allow:
            raise ActintrackError(f"{_where(where, key)}: not allowed here (allowed: {', '.join(allow)})")
        if key == "channel_config":
            continue  # expanded by the caller
        out[key] = _check_value(where, key, value)
    if "stage_csv" in out and out["stage_csv"] is not None and base_dir is not None:
        text = out["stage_csv"]
        # relative to the file that names it; "{stem}" stays a template until a movie is known
        if not Path(text.replace("{stem}", "x")).is_absolute():
            out["stage_csv"] = str(base_dir / text)
    positions = [k for k in _POSITION_KEYS if out.get(k) is not None]
    if len(positions) > 1:
        raise ActintrackError(f"{where}: give one way to place the filament across the channel, "
                              f"not {' and '.join(positions)}")
    return out


def _merge(base: dict, layer: dict) -> dict:
    """Lay ``layer`` over ``base``: the most specific setting wins (see the module docstring)."""
    merged = dict(base)
    if any(layer.get(k) is not None for k in _POSITION_KEYS):
        for k in _POSITION_KEYS:
            if k not in layer:
                merged.pop(k, None)
    if any(layer.get(k) is not None for k in _DUCT_KEYS) and layer.get("shear_rate_s") is None:
        merged.pop("shear_rate_s", None)
    for key, value in layer.items():
        if key in ("process", "turns"):
            merged[key] = {**merged.get(key, {}), **value}
        else:
            merged[key] = value
    return merged


def load_channel_config(path) -> dict:
    """Read a channel file: geometry, flow rate and how filaments are placed (TOML).

    Keys (at the top level or in a ``[channel]`` table): ``width_um``,
    ``height_um``, ``z_um``, ``flow_rate_nl_s``, and optionally ``y_um``,
    ``stage_csv``, ``stage_y_offset_um``, ``image_y_sign``, ``y_from_velocity``.
    """
    path = Path(path)
    data = _read_toml(path, "channel config")
    if isinstance(data.get("channel"), dict):
        data = data["channel"]
    return _check_layer(data, str(path), path.parent.resolve(), allow=CHANNEL_KEYS)


def _read_toml(path: Path, what: str) -> dict:
    import tomllib

    if not path.is_file():
        raise ActintrackError(f"{path}: {what} file not found")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ActintrackError(f"{path}: not a valid TOML file ({exc})") from None


# --------------------------------------------------------------------------- the campaign

@dataclasses.dataclass(frozen=True)
class Campaign:
    """The movies of a campaign with their settings, and how to run them.

    Attributes
    ----------
    movies : tuple of MovieSettings
    names : tuple of str
        Task name of each movie (its file stem; made unique with its folders when stems repeat).
    title : str
    source : str or None
        The campaign file or manifest (None for movies given on the command line).
    out : str or None
        Output folder named by the campaign file.
    sweep : str or None
        Sweep folder whose simulations are drawn beside the experiments.
    parquet : bool
        Parquet tables instead of CSV.
    execution : dict
        ``[execution]`` of the campaign file (workers, scheduler, cluster, cluster_config, retries).
    """

    movies: tuple
    names: tuple
    title: str = "actintrack campaign"
    source: str | None = None
    out: str | None = None
    sweep: str | None = None
    parquet: bool = False
    execution: dict = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.movies)

    def default_out(self) -> Path:
        """``<campaign file's folder>/<stem>_batch``, or ``actintrack_batch`` beside the first movie."""
        if self.out:
            return Path(self.out)
        if self.source:
            source = Path(self.source)
            return source.parent / f"{source.stem}_batch"
        return Path(self.movies[0].path).parent / "actintrack_batch"


def _expand(pattern: str, base_dir: Path, where: str) -> list[Path]:
    text = os.path.expanduser(pattern)
    if not Path(text).is_absolute():
        text = str(base_dir / text)
    if glob.has_magic(text):
        found = sorted(Path(p) for p in glob.glob(text, recursive=True))
        found = [p for p in found if p.is_file()]
        if not found:
            raise ActintrackError(f"{where}: {pattern!r} matches no file")
        return [p.resolve() for p in found]
    path = Path(text)
    if not path.is_file():
        raise ActintrackError(f"{where}: {pattern}: no such movie file")
    return [path.resolve()]


def _task_names(paths: Sequence[Path]) -> list[str]:
    """File stems, made unique by the folders above them where two movies share a stem."""
    parts = [p.with_suffix("").parts for p in paths]
    depth = {i: 1 for i in range(len(paths))}
    while True:
        names = {}
        for i, p in enumerate(parts):
            names.setdefault("__".join(p[-depth[i]:]), []).append(i)
        clashes = [idx for idx in names.values() if len(idx) > 1]
        if not clashes:
            break
        grown = False
        for idx in clashes:
            for i in idx:
                if depth[i] < len(parts[i]):
                    depth[i] += 1
                    grown = True
        if not grown:
            raise ActintrackError(f"the same movie is listed twice: {paths[clashes[0][0]]}")
    out = [safe_name("__".join(p[-depth[i]:])) for i, p in enumerate(parts)]
    if len(set(out)) != len(out):  # characters replaced by safe_name made two names equal
        out = [f"{n}-{i}" for i, n in enumerate(out)]
    return out


def _settings_for(path: Path, layers: Sequence[dict]) -> MovieSettings:
    merged: dict = {}
    for layer in layers:
        merged = _merge(merged, layer)
    merged["path"] = str(path)
    if merged.get("stage_csv"):
        merged["stage_csv"] = str(Path(os.path.expanduser(merged["stage_csv"].replace("{stem}", path.stem))).resolve())
    unknown = set(merged) - _FIELDS
    if unknown:  # cannot happen after _check_layer; kept as a guard for API callers
        raise ActintrackError(f"unknown settings: {', '.join(sorted(unknown))}")
    settings = MovieSettings.from_flat(merged)
    if settings.flow.stage_y_offset_um is not None and not settings.flow.stage_csv:
        raise ActintrackError(f"{path.name}: stage_y_offset_um needs a stage_csv (the stage record)")
    return settings


def load_campaign(inputs, *, options: Mapping | None = None, channel_config=None, title: str | None = None,
                  base_dir=None) -> Campaign:
    """Read a campaign: a TOML campaign file, a CSV manifest, or movie paths and globs.

    Parameters
    ----------
    inputs : path, str or sequence of them
        One ``.toml`` campaign file, one ``.csv`` manifest (one row per movie, a
        ``path`` column and one column per setting, ``process.<name>`` and
        ``turns.<name>`` columns for those tables; empty cells are unset), or any
        number of movie paths and globs (relative to ``base_dir``, default the
        current folder).
    options : mapping, optional
        Settings from the command line (None values are ignored); they override
        the campaign's ``[defaults]``, but not what a movie entry sets.
    channel_config : path, optional
        A channel file (:func:`load_channel_config`), laid over the campaign's defaults.
    title : str, optional
        Overrides the campaign's title.
    base_dir : path, optional
        Folder that relative movie paths given as ``inputs`` refer to.

    Raises
    ------
    ActintrackError
        A file that cannot be read, an unknown or malformed setting (named with
        its file and entry), a glob that matches nothing, no movie at all.
    """
    if isinstance(inputs, (str, Path)):
        inputs = [inputs]
    inputs = [str(i) for i in inputs]
    if not inputs:
        raise ActintrackError("give a campaign file (.toml), a manifest (.csv) or movies")
    cli = _check_layer({k: v for k, v in (options or {}).items() if v is not None}, "command line", None)
    channel = load_channel_config(channel_config) if channel_config else {}
    suffixes = [Path(i).suffix.lower() for i in inputs]
    if any(s in (".toml", ".csv") for s in suffixes):
        if len(inputs) != 1:
            raise ActintrackError("give one campaign file or manifest, not several inputs beside it")
        path = Path(inputs[0]).expanduser()
        if suffixes[0] == ".toml":
            campaign = _load_toml_campaign(path, cli, channel)
        else:
            campaign = _load_csv_manifest(path, cli, channel)
    else:
        base = Path(base_dir) if base_dir is not None else Path.cwd()
        entries = []
        for text in inputs:
            for movie in _expand(text, base, "movies"):
                entries.append((movie, [channel, cli]))
        campaign = _build_campaign(entries, source=None)
    if title:
        campaign = dataclasses.replace(campaign, title=str(title))
    return campaign


def _layers_with_config(layer: Mapping, where: str, base_dir: Path) -> list[dict]:
    """A table's channel_config (if any) first, then its own keys."""
    out = []
    ref = layer.get("channel_config") if isinstance(layer, Mapping) else None
    if ref is not None:
        if not isinstance(ref, str):
            raise ActintrackError(f"{where}: channel_config: expected a file name")
        ref_path = Path(os.path.expanduser(ref))
        out.append(load_channel_config(ref_path if ref_path.is_absolute() else base_dir / ref_path))
    out.append(_check_layer(layer, where, base_dir))
    return out


def _load_toml_campaign(path: Path, cli: dict, channel: dict) -> Campaign:
    data = _read_toml(path, "campaign")
    base_dir = path.parent.resolve()
    known = {"campaign", "defaults", "movies", "execution", "process", "turns"}
    unknown = set(data) - known
    if unknown:
        raise ActintrackError(f"{path}: unknown table(s) {', '.join(sorted(unknown))} "
                              f"(expected {', '.join(sorted(known))})")
    meta = data.get("campaign", {})
    if not isinstance(meta, dict):
        raise ActintrackError(f"{path}: [campaign] must be a table")
    bad = set(meta) - set(CAMPAIGN_KEYS)
    if bad:
        raise ActintrackError(f"{path}: [campaign]: unknown key(s) {', '.join(sorted(bad))} "
                              f"(known: {', '.join(CAMPAIGN_KEYS)})")
    execution = data.get("execution", {})
    if not isinstance(execution, dict) or set(execution) - set(EXECUTION_KEYS):
        raise ActintrackError(f"{path}: [execution]: known keys are {', '.join(EXECUTION_KEYS)}")
    if execution.get("cluster_config"):
        cfg = Path(os.path.expanduser(str(execution["cluster_config"])))
        execution = dict(execution, cluster_config=str(cfg if cfg.is_absolute() else base_dir / cfg))
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        raise ActintrackError(f"{path}: [defaults] must be a table")
    default_layers = _layers_with_config(defaults, f"{path}: [defaults]", base_dir)
    for table in ("process", "turns"):  # top-level [process] / [turns] tables: defaults for every movie
        if table in data:
            default_layers.append(_check_layer({table: data[table]}, f"{path}: [{table}]", base_dir))
    movies = data.get("movies")
    if not isinstance(movies, list) or not movies:
        raise ActintrackError(f"{path}: no movies: add [[movies]] entries with a path (globs allowed)")
    per_movie: dict[Path, list] = {}
    for index, entry in enumerate(movies, start=1):
        where = f"{path}: movies[{index}]"
        if not isinstance(entry, dict) or "path" not in entry:
            raise ActintrackError(f"{where}: needs a path (a movie file or a glob)")
        pattern = entry["path"]
        if not isinstance(pattern, str):
            raise ActintrackError(f"{where}: path: expected text, got {pattern!r}")
        layers = _layers_with_config({k: v for k, v in entry.items() if k != "path"}, where, base_dir)
        for movie in _expand(pattern, base_dir, where):
            per_movie.setdefault(movie, []).extend(layers)
    entries = [(movie, [*default_layers, channel, cli, *layers]) for movie, layers in per_movie.items()]
    out = meta.get("out")
    if out is not None:
        out = str(Path(os.path.expanduser(str(out))) if Path(str(out)).is_absolute() else base_dir / str(out))
    sweep = meta.get("sweep")
    if sweep is not None:
        sweep = str(Path(os.path.expanduser(str(sweep))) if Path(str(sweep)).is_absolute() else base_dir / str(sweep))
    return _build_campaign(entries, source=str(path.resolve()), title=str(meta.get("title") or path.stem),
                           out=out, sweep=sweep, parquet=_as_bool(str(path), "parquet", meta.get("parquet", False)),
                           execution=execution)


def _parse_cell(text: str):
    """A manifest cell: a number, true/false, or text (TOML-like literals)."""
    t = text.strip()
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    try:
        return int(t)
    except ValueError:
        pass
    try:
        return float(t)
    except ValueError:
        return t


def _load_csv_manifest(path: Path, cli: dict, channel: dict) -> Campaign:
    import csv

    if not path.is_file():
        raise ActintrackError(f"{path}: manifest file not found")
    base_dir = path.parent.resolve()
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.DictReader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ActintrackError(f"{path}: cannot read the manifest ({exc})") from None
    if not rows:
        raise ActintrackError(f"{path}: the manifest has no rows (one row per movie, with a path column)")
    if "path" not in rows[0]:
        raise ActintrackError(f"{path}: the manifest needs a 'path' column")
    per_movie: dict[Path, list] = {}
    for number, row in enumerate(rows, start=2):  # line 1 is the header
        where = f"{path}: line {number}"
        if None in row:
            raise ActintrackError(f"{where}: more cells than columns")
        values, tables = {}, {"process": {}, "turns": {}}
        for column, cell in row.items():
            column = (column or "").strip()
            if column == "path" or cell is None or not cell.strip():
                continue
            head, dot, name = column.partition(".")
            if dot and head in tables:
                tables[head][name] = _parse_cell(cell)
            elif column in ("label", "stage_csv", "frames", "flow_direction", "y_from_velocity", "select",
                            "channel_config"):
                values[column] = cell.strip()
            else:
                values[column] = _parse_cell(cell)
        values.update({k: v for k, v in tables.items() if v})
        if not (row.get("path") or "").strip():
            raise ActintrackError(f"{where}: empty path")
        layers = _layers_with_config(values, where, base_dir)
        for movie in _expand(row["path"].strip(), base_dir, where):
            per_movie.setdefault(movie, []).extend(layers)
    entries = [(movie, [channel, cli, *layers]) for movie, layers in per_movie.items()]
    return _build_campaign(entries, source=str(path.resolve()), title=path.stem)


def _build_campaign(entries, *, source, title="actintrack campaign", out=None, sweep=None, parquet=False,
                    execution=None) -> Campaign:
    if not entries:
        raise ActintrackError("the campaign lists no movie")
    paths = [p for p, _ in entries]
    for p in paths:
        if p.suffix.lower() not in _MOVIE_SUFFIXES:
            raise ActintrackError(f"{p}: not a TIFF movie (expected {', '.join(_MOVIE_SUFFIXES)})")
    settings = tuple(_settings_for(p, layers) for p, layers in entries)
    names = tuple(_task_names(paths))
    return Campaign(movies=settings, names=names, title=title, source=source, out=out, sweep=sweep,
                    parquet=bool(parquet), execution=dict(execution or {}))


# --------------------------------------------------------------------------- tasks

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
            record = settings.as_dict()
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


def _read_any_table(folder: Path, stem: str, what: str):
    from actintrack.tables import read_table

    for suffix in ("parquet", "csv"):
        path = folder / f"{stem}_{what}.{suffix}"
        if path.exists():
            return read_table(path)
    return None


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


def _turn_physics(turns, frames, settings: MovieSettings, length_um: float):
    """Per-turn local shear rate (median |du/dy| over the turn's frames) and the numbers that follow from it."""
    import numpy as np

    from actintrack.shear import elasto_viscous_number

    interest = frames[frames["filament"] == 0]
    frame_no = interest["frame"].to_numpy()
    rate = np.abs(interest["shear_rate_s"].to_numpy(float))
    rates = []
    for a, b in zip(turns["frame_start"].to_numpy(), turns["frame_end"].to_numpy()):
        inside = (frame_no >= a) & (frame_no <= b)
        rates.append(_nanmedian(rate[inside]))
    rates = np.asarray(rates, dtype=float)
    physics = settings.physics
    numbers = elasto_viscous_number(np.full(len(turns), length_um), rates, physics.viscosity_pa_s, physics.lp_um,
                                    physics.temperature_c, physics.diameter_nm, physics.sigma_length_um,
                                    settings.flow.sigma_shear_rate_s)
    out = turns.copy()
    out["length_um"] = length_um
    out["lp_over_l"] = physics.lp_um / length_um if length_um > 0 else np.nan
    out["shear_rate_s"] = rates
    for name in ("mubar", "mubar_err", "c", "mubar_over_c", "mubar_over_c_err"):
        out[name] = np.asarray(getattr(numbers, name), dtype=float) * np.ones(len(turns))
    return out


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
    """The task of one movie: process it (or reuse its image stages), add the flow columns, classify its turns.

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
    turns = _turn_physics(turns, frames, settings, length)

    # The turns gain the campaign's per-turn columns (local shear rate, mubar): written once more.
    turns_path = tables.write_table(turns, workdir / f"{stem}_turns.csv", parquet)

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
    meta["physics"] = {**physics.as_dict(), "shear_rate_s": movie_rate, "shear_source": settings.shear_source}
    meta["turns"] = turn_params_dict(turn_params)
    meta["batch"] = {"task": context.task.name, "task_key": context.task.key, "settings": settings.as_dict(),
                     "stage": params.get("stage"), "image_key": params["image_key"], "image_stages": image_stages,
                     "version": BATCH_TASK_VERSION,
                     "summary": {k: v for k, v in summary.items() if k not in ("image_key",)}}
    tables.write_meta(workdir / f"{stem}_meta.json", meta)
    return to_jsonable(summary)


# --------------------------------------------------------------------------- the run

@dataclasses.dataclass(frozen=True)
class PowerLawFit:
    """``y = prefactor * x ** exponent``, fitted in log-log.

    Attributes
    ----------
    exponent, exponent_err : float
        Slope of ``log y`` against ``log x`` and its standard error (NaN below three points).
    exponent_ci95 : (float, float)
        95 % interval of the slope (Student t with n - 2 degrees of freedom).
    prefactor : float
        ``A`` in the units of y over x**exponent.
    n : int
        Points used (positive, finite x and y).
    x_name : str
    """

    exponent: float
    exponent_err: float
    exponent_ci95: tuple
    prefactor: float
    n: int
    x_name: str = "x"

    def as_dict(self) -> dict:
        return to_jsonable(dataclasses.asdict(self))


def fit_power_law(x, y, x_name: str = "x") -> PowerLawFit:
    """Least-squares fit of ``log y = log A + beta log x`` over the positive, finite points.

    With ``n`` points the standard error of ``beta`` is ``s / sqrt(Sxx)``, ``s^2``
    the residual variance with ``n - 2`` degrees of freedom (NaN for ``n < 3``);
    ``n < 2`` (or all x equal) gives NaN everywhere.
    """
    import numpy as np
    from scipy import stats

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    use = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    lx, ly = np.log(x[use]), np.log(y[use])
    n = int(use.sum())
    nan = float("nan")
    if n < 2 or np.ptp(lx) == 0:
        return PowerLawFit(nan, nan, (nan, nan), nan, n, x_name)
    mx, my = lx.mean(), ly.mean()
    sxx = float(((lx - mx) ** 2).sum())
    slope = float(((lx - mx) * (ly - my)).sum() / sxx)
    intercept = my - slope * mx
    if n >= 3:
        residual = ly - (intercept + slope * lx)
        se = math.sqrt(float((residual ** 2).sum()) / (n - 2) / sxx)
        t = float(stats.t.ppf(0.975, n - 2))
        ci = (slope - t * se, slope + t * se)
    else:
        se, ci = nan, (nan, nan)
    return PowerLawFit(slope, se, ci, float(math.exp(intercept)), n, x_name)


def tumbling_frequency_fits(movies: "pd.DataFrame") -> dict:
    """Power laws of the tumbling frequency against the shear rate and against mubar (movies with turns)."""
    import numpy as np

    if movies is None or not len(movies):
        return {}
    ok = movies[(movies["run_status"] == "ok")]
    f = ok["tumbling_frequency_hz"].to_numpy(float)
    return {"shear_rate": fit_power_law(np.abs(ok["shear_rate_s"].to_numpy(float)), f, "shear_rate_s"),
            "mubar": fit_power_law(ok["mubar"].to_numpy(float), f, "mubar")}


def tumbling_frequency_figure(movies: "pd.DataFrame", fit: PowerLawFit | None = None, x: str = "shear_rate_s"):
    """Turns per second against the shear rate (log-log), the fit, and slopes 2/3 and 3/4 for reference."""
    import numpy as np
    from matplotlib.figure import Figure

    from actintrack.plots import REGIME_STYLES

    fig = Figure(figsize=(5.6, 4.0), layout="constrained")
    ax = fig.add_subplot()
    ok = movies[(movies["run_status"] == "ok")] if len(movies) else movies
    xs = np.abs(ok[x].to_numpy(float)) if len(ok) else np.array([])
    fs = ok["tumbling_frequency_hz"].to_numpy(float) if len(ok) else np.array([])
    use = np.isfinite(xs) & np.isfinite(fs) & (xs > 0) & (fs > 0)
    regimes = ok["dominant_regime"].fillna("unclassified").astype(str).to_numpy() if len(ok) else np.array([])
    for regime, style in REGIME_STYLES.items():
        pick = use & (regimes == regime)
        if pick.any():
            ax.scatter(xs[pick], fs[pick], marker=style["marker"], color=style["color"], label=style["label"],
                       zorder=3)
    if fit is not None and math.isfinite(fit.exponent) and use.sum() >= 2:
        grid = np.geomspace(xs[use].min(), xs[use].max(), 50)
        err = f" ± {fit.exponent_err:.2f}" if math.isfinite(fit.exponent_err) else ""
        ax.plot(grid, fit.prefactor * grid ** fit.exponent, color="black",
                label=f"fit: exponent {fit.exponent:.2f}{err} (n = {fit.n})")
        xm = math.exp(np.log(xs[use]).mean())
        ym = fit.prefactor * xm ** fit.exponent
        for slope, style in ((2 / 3, ":"), (3 / 4, "--")):
            ax.plot(grid, ym * (grid / xm) ** slope, color="grey", linestyle=style, linewidth=1,
                    label=f"slope {'2/3' if slope < 0.7 else '3/4'}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"shear rate $\dot\gamma$ (1/s)" if x == "shear_rate_s" else r"$\bar\mu$")
    ax.set_ylabel("tumbling frequency (complete turns / s)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, frameon=False)
    if not use.any():
        ax.text(0.5, 0.5, "no movie with a complete turn and a shear rate", transform=ax.transAxes,
                ha="center", va="center", color="grey")
    return fig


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

    def as_dict(self) -> dict:
        movies = self.movies
        keep = [c for c in ("movie", "run_status", "dominant_regime", "length_um", "shear_rate_s", "mubar",
                            "mubar_over_c", "lp_over_l", "n_complete_turns", "tumbling_frequency_hz", "quality",
                            "quality_flags", "error") if c in movies]
        return to_jsonable({**self.report.as_dict(), "title": self.campaign.title,
                            "n_movies": len(self.campaign),
                            "movies": movies[keep].to_dict(orient="records") if len(movies) else [],
                            "fits": {k: v.as_dict() for k, v in self.fits.items()},
                            "files": {k: str(v) for k, v in self.files.items()}, "notes": list(self.notes)})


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


# --------------------------------------------------------------------------- collecting

#: Movie-level columns that open ``campaign_summary.csv`` (the turn's own columns follow).
SUMMARY_COLUMNS = ["movie", "file", "label", "run_status", "error", "source", "length_um", "lp_um", "lp_over_l",
                   "shear_source", "shear_rate_s", "mubar", "mubar_err", "c", "mubar_over_c", "mubar_over_c_err",
                   "viscosity_pa_s", "duration_s", "n_frames", "ok_fraction", "status_counts", "quality",
                   "quality_flags", "image_stages"]
#: Columns of ``campaign_movies.csv``.
MOVIE_COLUMNS = ["movie", "file", "label", "run_status", "error", "length_um", "lp_over_l", "shear_source",
                 "shear_rate_s", "channel_y_um", "mubar", "mubar_err", "c", "mubar_over_c", "mubar_over_c_err",
                 "n_frames", "n_ok", "ok_fraction", "status_counts", "duration_s", "n_turns", "n_complete_turns",
                 "n_tumble", "n_C", "n_U", "n_S", "n_unclassified", "dominant_regime", "tumbling_frequency_hz",
                 "quality", "quality_flags", "image_stages", "thumbnail"]
#: Per-turn physics columns written by the task (they replace the movie's values in turn rows).
_TURN_PHYSICS = ("shear_rate_s", "mubar", "mubar_err", "c", "mubar_over_c", "mubar_over_c_err", "length_um",
                 "lp_over_l")


def _status_text(counts: Mapping) -> str:
    return ";".join(f"{k}:{v}" for k, v in sorted(counts.items(), key=lambda kv: (kv[0] != "ok", kv[0])))


def collect_campaign(out_dir, tasks: Sequence[Task]) -> tuple["pd.DataFrame", "pd.DataFrame"]:
    """The campaign's two tables: one row per movie, and the tidy one row per movie and turn."""
    import numpy as np
    import pandas as pd

    from actintrack.tables import TURNS_COLUMNS

    out = Path(out_dir)
    movie_rows, pieces = [], []
    for task in tasks:
        record = read_result(out, task.name, _RESULTS_DIR)
        current = record is not None and record.get("status") == "ok" and record.get("key") == task.key
        settings = MovieSettings.from_dict(task.params["settings"])
        base = {"movie": task.name, "file": task.params["movie"]["path"], "label": settings.label,
                "source": "experiment", "lp_um": settings.physics.lp_um,
                "viscosity_pa_s": settings.physics.viscosity_pa_s, "shear_source": settings.shear_source,
                "error": None}
        if not current:
            error = read_error(out, task.name)
            base["run_status"] = "failed" if error else "missing"
            base["error"] = error.get("error") if error else None
            movie_rows.append(dict(base))
            pieces.append(pd.DataFrame([base]))
            continue
        s = record.get("result") or {}
        counts = s.get("regime_counts") or {}
        movie = {**base, **{k: s.get(k, np.nan) for k in MOVIE_COLUMNS if k in s and k not in base},
                 "run_status": "ok", "status_counts": _status_text(s.get("status_counts") or {}),
                 "quality_flags": ";".join(s.get("quality_flags") or []),
                 **{f"n_{r}": int(counts.get(r, 0)) for r in ("tumble", "C", "U", "S", "unclassified")}}
        thumb = s.get("thumbnail")
        movie["thumbnail"] = str(out / _RESULTS_DIR / task.name / thumb) if thumb else None
        movie_rows.append(movie)
        row = {k: movie.get(k, np.nan) for k in SUMMARY_COLUMNS}
        turns = _read_any_table(out / _RESULTS_DIR / task.name, s.get("stem", ""), "turns")
        if turns is None or turns.empty:
            row["run_status"] = "no_turns"
            pieces.append(pd.DataFrame([row]))
            continue
        block = turns.copy()
        for key in reversed(SUMMARY_COLUMNS):
            if key in _TURN_PHYSICS and key in block:
                block.insert(0, key, block.pop(key))
            else:
                block.insert(0, key, row[key])
        pieces.append(block)
    movies = pd.DataFrame(movie_rows)
    for column in MOVIE_COLUMNS:
        if column not in movies:
            movies[column] = np.nan
    movies = movies[MOVIE_COLUMNS]
    if not pieces:
        return movies, pd.DataFrame(columns=SUMMARY_COLUMNS + TURNS_COLUMNS)
    with_data = [p.dropna(axis=1, how="all") if len(p) == 1 else p for p in pieces]  # no all-NA concat warning
    summary = pd.concat(with_data, ignore_index=True)
    for column in SUMMARY_COLUMNS + TURNS_COLUMNS:
        if column not in summary:
            summary[column] = np.nan
    extra = [c for c in summary.columns if c not in SUMMARY_COLUMNS + TURNS_COLUMNS]
    return movies, summary[SUMMARY_COLUMNS + TURNS_COLUMNS + extra]


def _is_true(series) -> "pd.Series":
    return series.astype(str).str.lower().isin(["true", "1", "1.0"])


def _complete_turns(summary: "pd.DataFrame") -> "pd.DataFrame":
    """Complete turns of finished movies (a partial turn's extremes were not observed)."""
    if not len(summary) or "regime" not in summary:
        return summary
    df = summary[(summary["run_status"] == "ok") & summary["regime"].notna()]
    if "complete" in df:
        df = df[_is_true(df["complete"])]
    return df


def read_sweep_turns(sweep_dir) -> "pd.DataFrame":
    """Complete turns of the finished runs of an ``actintrack sweep`` folder (``sweep_runs.csv``), source simulation."""
    from actintrack.tables import read_table

    folder = Path(sweep_dir).expanduser()
    for name in ("sweep_runs.parquet", "sweep_runs.csv"):
        path = folder / name
        if path.is_file():
            runs = read_table(path)
            break
    else:
        raise ActintrackError(f"--sweep {folder}: no sweep_runs.csv in it (the folder of an 'actintrack sweep' run)")
    needed = ("run_status", "regime", "mubar_over_c", "lp_over_l")
    missing = [c for c in needed if c not in runs]
    if missing:
        raise ActintrackError(f"{path}: not a sweep table (lacks {', '.join(missing)})")
    turns = _complete_turns(runs).copy()
    turns["source"] = "simulation"
    return turns


def _figure_bytes(fig, dpi: int = 130) -> bytes:
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def _experiment_turns(summary: "pd.DataFrame") -> "pd.DataFrame":
    """Complete turns of finished movies with a finite mubar/c (what the phase chart shows)."""
    import numpy as np
    import pandas as pd

    turns = _complete_turns(summary)
    if not len(turns):
        return turns
    return turns[np.isfinite(pd.to_numeric(turns["mubar_over_c"], errors="coerce").to_numpy(float))]


def _theory_c(summary: "pd.DataFrame") -> float | None:
    """The slenderness of the theory lines: the median c of the experiments' turns."""
    import numpy as np

    turns = _experiment_turns(summary)
    values = turns["c"].to_numpy(float) if len(turns) else np.array([])
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else None


def read_sweep_thermal(sweep_dir) -> "pd.DataFrame | None":
    """The sweep's thermal levels at the optical resolution (``sweep_thermal.csv``), if it wrote them.

    Drawn in the campaign's order-parameter figure, so that a reader sees which
    turns rise above thermal bending; ``None`` without a sweep or that file.
    """
    if not sweep_dir:
        return None
    from actintrack.tables import read_table

    path = Path(sweep_dir) / "sweep_thermal.csv"
    return read_table(path) if path.is_file() else None


def campaign_figures(movies: "pd.DataFrame", summary: "pd.DataFrame", fits: dict, sweep_turns=None,
                     thermal=None):
    """The campaign's figures: ``phase_chart``, ``order_parameters`` (when a turn has a known mubar)
    and ``tumbling_frequency``; returns ``(figures, notes)``.

    Experiments are filled symbols; ``sweep_turns`` (:func:`read_sweep_turns`) are
    drawn as open ones. The theory lines are for the experiments' median ``c``;
    ``thermal`` (:func:`read_sweep_thermal`) adds the thermal levels to the
    order-parameter figure.
    """
    import numpy as np
    import pandas as pd

    from actintrack import plots

    figures, notes = {}, []
    experiment = _experiment_turns(summary)
    c_used = _theory_c(summary)
    chart_turns = experiment
    if sweep_turns is not None and len(sweep_turns):
        chart_turns = pd.concat([experiment, sweep_turns], ignore_index=True) if len(experiment) else sweep_turns
    if len(chart_turns):
        x = pd.to_numeric(chart_turns["mubar_over_c"], errors="coerce").to_numpy(float)
        x = x[np.isfinite(x) & (x > 0)]
        xlim = (min(30.0, 0.5 * x.min()), max(3e5, 2.0 * x.max())) if x.size else (30.0, 3e5)
        # lp/L on a log axis, as in the sweep's chart: on a linear one the rows at lp/L = 0.5 and 1
        # overlapped and the turn counts under the lowest row fell on the tick labels
        y = pd.to_numeric(chart_turns["lp_over_l"], errors="coerce").to_numpy(float)
        y = y[np.isfinite(y) & (y > 0)]
        ylim = (0.6 * y.min(), 1.6 * y.max()) if y.size else None
        figures["phase_chart"] = plots.phase_chart(turns=chart_turns, c=c_used, xlim=xlim, ylim=ylim,
                                                   yscale="log" if y.size else "linear")
        figures["order_parameters"] = plots.order_parameter_figure(chart_turns, c=c_used, xlim=xlim, thermal=thermal)
    else:
        notes.append("phase chart and order-parameter figures skipped: no complete turn with a known mubar")
    figures["tumbling_frequency"] = tumbling_frequency_figure(movies, fits.get("shear_rate"))
    return figures, notes


def write_campaign_outputs(out_dir, tasks: Sequence[Task], *, campaign: Campaign | None = None,
                           report: RunReport | None = None, sweep_turns=None, sweep_dir=None, figures: bool = True):
    """Write the tables, figures, report and ``campaign_meta.json``.

    Returns ``(files, movies, summary, fits, notes)``.
    """
    from actintrack.tables import atomic_write, write_meta, write_table

    out = Path(out_dir)
    parquet = bool(campaign.parquet) if campaign is not None else False
    movies, summary = collect_campaign(out, tasks)
    files = {
        "summary": write_table(summary, out / f"{_STEM}_summary.csv", parquet=parquet),
        "movies": write_table(movies.drop(columns=["thumbnail"]), out / f"{_STEM}_movies.csv", parquet=parquet),
    }
    fits = tumbling_frequency_fits(movies)
    notes: list[str] = []
    c_used = _theory_c(summary)
    pngs: dict[str, bytes] = {}
    if figures:
        figs, fig_notes = campaign_figures(movies, summary, fits, sweep_turns, thermal=read_sweep_thermal(sweep_dir))
        notes.extend(fig_notes)
        pngs = {key: _figure_bytes(fig) for key, fig in figs.items()}
        for key, png in pngs.items():
            files[key] = atomic_write(out / f"{_STEM}_{key}.png", lambda tmp, png=png: Path(tmp).write_bytes(png))
        files["report"] = write_campaign_report(out / f"{_STEM}_report.html", movies, summary, fits, pngs,
                                                campaign=campaign, report=report, notes=notes, sweep_dir=sweep_dir)
    meta = {"campaign": {"title": campaign.title, "source": campaign.source, "n_movies": len(campaign),
                         "parquet": campaign.parquet} if campaign is not None else None,
            "batch_task_version": BATCH_TASK_VERSION,
            "c_used_for_theory_lines": c_used,
            "theory": _theory(c_used),
            "sweep": str(sweep_dir) if sweep_dir else None,
            "tumbling_frequency_fits": {k: v.as_dict() for k, v in fits.items()},
            "tumbling_frequency_definition": "complete turns / (frames processed x frame interval), per movie",
            "report": report.as_dict() if report is not None else None,
            "files": {k: Path(v).name for k, v in files.items()}, "notes": notes}
    files["meta"] = write_meta(out / f"{_STEM}_meta.json", meta)
    return files, movies, summary, fits, notes


def _theory(c) -> dict:
    try:
        from actintrack.theory import c_mode_threshold, uturn_threshold_mubar_over_c
    except ImportError:
        return {}
    return {"c_mode_threshold_mubar_over_c": c_mode_threshold(c) if c else None,
            "uturn_threshold_mubar_over_c": uturn_threshold_mubar_over_c(c) if c else None,
            "c_mode_threshold_large_c": c_mode_threshold(None),
            "uturn_threshold_large_c": uturn_threshold_mubar_over_c(None)}


# --------------------------------------------------------------------------- the report

def _thumbnail_cell(path) -> str:
    import base64
    import html

    if not isinstance(path, str) or not Path(path).is_file():
        return '<span class="note">no thumbnail</span>'
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(Path(path).name)}" style="width:120px" src="data:image/png;base64,{data}">'


def write_campaign_report(path, movies: "pd.DataFrame", summary: "pd.DataFrame", fits: dict, pngs: Mapping,
                          *, campaign: Campaign | None = None, report: RunReport | None = None,
                          notes: Sequence[str] = (), sweep_dir=None) -> Path:
    """The campaign's HTML page: counts, the movies (thumbnail, regime, quality; sortable), figures, failures.

    Self-contained (figures and thumbnails embedded as base64 PNG; the table
    sort is a few lines of inline JavaScript), built on :class:`pipelines.report.HtmlReport`.
    """
    import pandas as pd

    from .html import HtmlReport

    title = campaign.title if campaign is not None else "actintrack campaign"
    page = HtmlReport(title, subtitle=f"{len(movies)} movies" + (f" · {campaign.source}" if campaign and
                                                                 campaign.source else ""),
                      footer="actintrack batch")
    overview = page.section("Overview")
    turns = _complete_turns(summary)
    counts = turns["regime"].value_counts().to_dict() if len(turns) else {}
    items = [("movies", len(movies)),
             ("processed", int((movies["run_status"] == "ok").sum()) if len(movies) else 0),
             ("failed", int((movies["run_status"] == "failed").sum()) if len(movies) else 0),
             ("complete turns", int(len(turns)))]
    items += [(f"turns: {r}", int(counts.get(r, 0))) for r in ("tumble", "C", "U", "S", "unclassified")]
    if report is not None:
        items += [("this run", f"{report.n_done} done, {report.n_skipped} already finished, "
                               f"{report.n_failed} failed ({report.executor})")]
    fit = fits.get("shear_rate")
    if fit is not None:
        err = f" ± {fit.exponent_err:.2f}" if math.isfinite(fit.exponent_err) else ""
        items.append(("tumbling frequency ~ shear rate^", f"{fit.exponent:.3g}{err} (n = {fit.n})"
                      if math.isfinite(fit.exponent) else f"not enough movies (n = {fit.n})"))
    fit_mubar = fits.get("mubar")
    if fit_mubar is not None and math.isfinite(fit_mubar.exponent):
        err = f" ± {fit_mubar.exponent_err:.2f}" if math.isfinite(fit_mubar.exponent_err) else ""
        items.append(("tumbling frequency ~ mubar^", f"{fit_mubar.exponent:.3g}{err} (n = {fit_mubar.n})"))
    if sweep_dir:
        items.append(("simulations from", str(sweep_dir)))
    overview.key_values(items)
    for note in notes:
        overview.text(note, "note")

    section = page.section("Movies", "movies")
    section.text("Click a column header to sort (first click ascending). Rows start sorted by mubar; "
                 "the regime is the most frequent among the movie's complete turns; quality 'check' "
                 "flags numbers to look at (flags: low_ok_fraction below 80 % ok frames, no_shear_rate, "
                 "no_frame_interval, length_varies above 10 % IQR, shear_rate_varies above 20 %).", "note")
    if len(movies):
        table = movies.copy()
        table["thumbnail"] = [_thumbnail_cell(p) for p in table["thumbnail"]]
        table["turns (tumble/C/U/S/?)"] = [
            "/".join(str(int(v)) if v == v else "" for v in row)
            for row in table[["n_tumble", "n_C", "n_U", "n_S", "n_unclassified"]].itertuples(index=False)]
        table["error"] = table["error"].fillna("").astype(str).str.slice(0, 160)
        table = table.sort_values("mubar", na_position="last", kind="stable")
        shown = table[["thumbnail", "movie", "label", "run_status", "dominant_regime", "turns (tumble/C/U/S/?)",
                       "length_um", "shear_rate_s", "mubar", "mubar_over_c", "lp_over_l", "tumbling_frequency_hz",
                       "ok_fraction", "quality", "quality_flags", "status_counts", "error"]]
        shown = shown.rename(columns={"dominant_regime": "regime", "length_um": "L (um)",
                                      "shear_rate_s": "shear rate (1/s)", "mubar_over_c": "mubar/c",
                                      "lp_over_l": "lp/L", "tumbling_frequency_hz": "turns/s",
                                      "ok_fraction": "ok frames", "run_status": "status"})
        for column in ("L (um)", "shear rate (1/s)", "mubar", "mubar/c", "lp/L", "turns/s", "ok frames"):
            shown[column] = pd.to_numeric(shown[column], errors="coerce")
        section.table(shown, sortable=True, raw_html_columns=("thumbnail",),
                      cell_class=lambda c, v: ("fail" if (c == "status" and v == "failed") or
                                               (c == "quality" and v == "check") else None))
    captions = {
        "phase_chart": "Phase chart (Fig. 4 style): every complete turn at its movie's mubar/c and lp/L; "
                       "experiments filled, simulations open; dashed lines: C-buckling and U-turn thresholds.",
        "order_parameters": "Order parameters per turn (Fig. 3 style): max E, min omega, delta chi against mubar/c.",
        "tumbling_frequency": "Tumbling frequency (complete turns per second of movie) against the shear rate, "
                              "with the fitted power law and slopes 2/3 and 3/4 for reference.",
    }
    if pngs:
        figs = page.section("Figures", "figures")
        for key in ("phase_chart", "order_parameters", "tumbling_frequency"):
            if key in pngs:
                figs.figure(pngs[key], caption=captions[key])
    if len(summary) and len(turns):
        section = page.section("Turns", "turns")
        columns = [c for c in ("movie", "turn", "regime", "frame_start", "frame_end", "shear_rate_s", "mubar",
                               "mubar_over_c", "lp_over_l", "max_energy", "min_omega", "delta_chi_rad", "phi_rad",
                               "fold_radius_um", "v_snake_um_s") if c in turns]
        section.table(turns[columns].reset_index(drop=True), sortable=True, max_rows=2000,
                      caption="Complete turns of every movie (all turns, partial ones too, are in "
                              "campaign_summary.csv).")
    failed = movies[movies["run_status"] != "ok"] if len(movies) else movies
    if len(failed):
        section = page.section("Failures", "failures")
        section.text("These movies have no result; the full error and traceback are in errors/<movie>.json. "
                     "Re-running the campaign retries them.", "note")
        section.table(failed[["movie", "file", "run_status", "error"]].reset_index(drop=True))
    return page.write(path)
