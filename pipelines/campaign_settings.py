"""Campaign settings: what ``actintrack batch`` knows about each movie, read from a TOML file, a CSV or options.

:func:`load_campaign` reads a campaign (a TOML file with ``[defaults]``,
``[process]``, ``[turns]``, ``[[movies]]``; a CSV manifest; or movie paths and
globs), checks every value with a one-line error that names the file, the
entry and the key, and layers the settings (the most specific wins) into one
:class:`MovieSettings` per movie. The flow and physics keys are the fields of
:class:`actintrack.flow.Flow` and :class:`actintrack.flow.Physics`, one to one;
old spellings (``viscosity``, ``shear_rate``, ``sigma_shear_rate``) are
accepted with a DeprecationWarning. Also the campaign's layout on disk
(:data:`BATCH_TASK_VERSION`, the results folder). See docs/campaigns.md.
"""

from __future__ import annotations

import dataclasses
import glob
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from actintrack.deprecation import deprecated_method
from actintrack.errors import ActintrackError
from actintrack.flow import FLOW_FIELDS, PHYSICS_FIELDS, Flow, Physics, records_from_mapping

from .execution import safe_name, to_jsonable

__all__ = ["BATCH_TASK_VERSION", "MovieSettings", "Campaign", "load_campaign", "load_channel_config", "CHANNEL_KEYS",
           "EXECUTION_KEYS", "CAMPAIGN_KEYS"]


#: Part of every task's key: bump it when the per-movie computation changes in a way
#: that invalidates stored results (a re-run then redoes every movie).
BATCH_TASK_VERSION = 2  # 2: settings hold the Flow and Physics records (actintrack.flow)

#: The campaign's layout on disk: one folder per movie under <out>/movies/, files <out>/campaign_*.
_RESULTS_DIR = "movies"


_STEM = "campaign"


_MOVIE_SUFFIXES = (".tif", ".tiff")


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

    def to_dict(self) -> dict:
        return to_jsonable(dataclasses.asdict(self))

    as_dict = deprecated_method("to_dict", "as_dict")

    @classmethod
    def from_dict(cls, record: Mapping) -> "MovieSettings":
        """The settings of :meth:`to_dict` (a task's parameters) again."""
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
    from actintrack.parsing import parse_xy

    return parse_xy(value, parameter=_where(where, key))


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

    Examples
    --------
    >>> import pathlib, tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     folder = pathlib.Path(tmp)
    ...     (folder / "a.tif").write_bytes(b"")
    ...     _ = (folder / "c.toml").write_text('[defaults]\\nshear_rate_s = 2.0\\n[[movies]]\\npath = "a.tif"\\n'
    ...                                        'lp_um = 16.0\\n')
    ...     campaign = load_campaign(folder / "c.toml")
    0
    >>> movie, = campaign.movies
    >>> movie.flow.shear_rate_s, movie.physics.lp_um, movie.shear_source
    (2.0, 16.0, 'constant')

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


def _read_any_table(folder: Path, stem: str, what: str):
    from actintrack.tables import read_table

    for suffix in ("parquet", "csv"):
        path = folder / f"{stem}_{what}.{suffix}"
        if path.exists():
            return read_table(path)
    return None
