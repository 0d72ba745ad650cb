"""Phase-diagram sweeps: many simulations over (mubar/c, lp/L, seed), run on Dask.

A sweep is a grid of points ``(mubar/c, lp/L)`` with ``seeds`` replicates each
(:class:`SweepConfig`, from a TOML file or from options). Every replicate is a
task of :mod:`pipelines.execution`: it runs :func:`simulation.simulate`,
classifies the turns with :func:`actintrack.turns.classify_turns` and stores
its tables into ``<out>/tasks/<name>/``; :func:`write_sweep_outputs` collects
them into the sweep's tables and the phase chart. The outputs and the
U-turn fraction's interval: docs/sweeps.md.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from actintrack.deprecation import deprecated_method
from actintrack.errors import ActintrackError
from actintrack.flow import Physics

from .execution import (RunReport, Task, TaskContext, read_error, read_result, run_tasks, safe_name, task_key,
                        task_seed, to_jsonable)

if TYPE_CHECKING:  # numpy, pandas and the tables module are imported where used (fast `actintrack --help`)
    import pandas as pd

__all__ = [
    "SweepConfig",
    "SweepResult",
    "SWEEP_TASK_VERSION",
    "load_sweep_config",
    "parse_values",
    "sweep_tasks",
    "simulate_point",
    "run_sweep",
    "collect_runs",
    "point_summary",
    "uturn_fraction_table",
    "uturn_fraction_figure",
    "write_sweep_outputs",
]

#: Part of every task's key: bump it when the task's computation changes in a way that
#: invalidates stored results (a re-run then recomputes everything).
SWEEP_TASK_VERSION = 3  # 2: frames and turns at the optical resolution (actintrack.resolution); 3: thermal C criterion, partial turns

#: Columns that precede the turn columns in ``sweep_runs.csv``.
RUN_COLUMNS = ["task", "run_status", "error", "source", "mubar_over_c", "lp_over_l", "replicate", "seed",
               "mubar", "c", "strain", "n_points", "mobility", "length_um", "n_frames", "simulate_s"]

_RESULTS_DIR = "tasks"
_MOBILITIES = ("nonlocal", "local")
_STEM = "sweep"


# --------------------------------------------------------------------------- configuration

def _finite(name, value, *, positive=True) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ActintrackError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v) or (positive and v <= 0):
        raise ActintrackError(f"{name}: must be a {'positive ' if positive else ''}finite number, got {value!r}")
    return v


def _whole(name, value, minimum) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or int(value) != value:
        raise ActintrackError(f"{name}: expected a whole number, got {value!r}")
    if value < minimum:
        raise ActintrackError(f"{name}: must be at least {minimum}, got {value!r}")
    return int(value)


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A sweep over (mubar/c, lp/L) with replicates (recorded in ``sweep_meta.json``).

    Parameters
    ----------
    mubar_over_c : tuple of float
        Values of the elasto-viscous number over the slenderness, ``mubar/c`` (dimensionless).
    lp_over_l : tuple of float
        Persistence length over contour length, ``lp/L`` (dimensionless, > 0; the noise
        amplitude is ``sqrt(L/lp)``).
    seeds : int
        Replicates (independent seeds) per point.
    seed : int
        Base seed of the sweep; each replicate's seed is a ``SeedSequence`` child of it.
    strain : float
        Length of each run in strain units (``shear_rate * t``).
    n_points : int
        Points on the discretised filament.
    c : float, optional
        Slenderness ``c = -ln(eps^2 e)``; default: from ``length_um`` and ``diameter_nm``.
    length_um : float
        Contour length L in um: sets ``c`` (unless given) and the scale of the output positions.
    physics : Physics
        The filament's physics (:class:`actintrack.flow.Physics`): its
        ``diameter_nm`` sets ``c`` (a file's or option's ``diameter_nm`` is
        that field). The runs are dimensionless: lp enters only as ``lp/L``.
    mobility : {'nonlocal', 'local'}
        Slender-body mobility of the simulator.
    output_every : float
        Strain between saved frames (the turn classifier needs several frames per turn).
    dt : float, optional
        Time step in relaxation times ``8 pi mu L^4 / B``; None: the simulator's automatic step.
    initial_angle_deg : float
        Initial mean orientation from the flow direction, degrees.
    initial_equilibrium : bool
        Start from a thermal equilibrium shape at ``lp/L``.
    keep_centerlines : bool
        Store each run's centrelines table too.
    parquet : bool
        Store tables as Parquet instead of CSV.
    """

    mubar_over_c: tuple = (100.0, 300.0, 1000.0, 3000.0, 1e4)
    lp_over_l: tuple = (0.8, 2.0, 4.0)
    seeds: int = 3
    seed: int = 0
    strain: float = 100.0
    n_points: int = 64
    c: float | None = None
    length_um: float = 10.0
    physics: Physics = dataclasses.field(default_factory=Physics)
    mobility: str = "nonlocal"
    output_every: float = 0.25
    dt: float | None = None
    initial_angle_deg: float = 0.0
    initial_equilibrium: bool = True
    keep_centerlines: bool = False
    parquet: bool = False

    def __post_init__(self):
        set_ = lambda name, v: object.__setattr__(self, name, v)  # noqa: E731 (frozen dataclass)
        for name in ("mubar_over_c", "lp_over_l"):
            values = getattr(self, name)
            if isinstance(values, (int, float)):
                values = (values,)
            values = tuple(_finite(name, v) for v in values)
            if not values:
                raise ActintrackError(f"{name}: give at least one value")
            if len(set(values)) != len(values):
                raise ActintrackError(f"{name}: a value appears twice")
            set_(name, values)
        set_("seeds", _whole("seeds", self.seeds, 1))
        set_("seed", _whole("seed", self.seed, 0))
        set_("strain", _finite("strain", self.strain))
        set_("n_points", _whole("n", self.n_points, 8))
        if self.c is not None:
            set_("c", _finite("c", self.c))
        set_("length_um", _finite("length_um", self.length_um))
        if not isinstance(self.physics, Physics):
            raise TypeError(f"physics must be a Physics, not {type(self.physics).__name__}")
        _finite("diameter_nm", self.physics.diameter_nm)
        if self.c is None and not self.physics.diameter_nm * 1e-3 < self.length_um * math.exp(-0.5):
            raise ActintrackError("diameter_nm: too large for the length (slender-body theory needs d << L)")
        if self.mobility not in _MOBILITIES:
            raise ActintrackError(f"mobility: choose one of {', '.join(_MOBILITIES)}, got {self.mobility!r}")
        set_("output_every", _finite("output_every", self.output_every))
        if self.output_every > self.strain:
            raise ActintrackError(f"output_every {self.output_every}: longer than the strain {self.strain}")
        if self.dt is not None:
            set_("dt", _finite("dt", self.dt))
        set_("initial_angle_deg", _finite("initial_angle_deg", self.initial_angle_deg, positive=False))
        for name in ("initial_equilibrium", "keep_centerlines", "parquet"):
            if type(getattr(self, name)).__name__ not in ("bool", "bool_"):
                raise ActintrackError(f"{name}: expected true or false, got {getattr(self, name)!r}")
            set_(name, bool(getattr(self, name)))

    @property
    def slenderness(self) -> float:
        """The ``c`` used: given, or ``-ln((d/L)^2 e)``."""
        if self.c is not None:
            return self.c
        eps = self.physics.diameter_nm * 1e-3 / self.length_um
        return -math.log(eps * eps * math.e)

    @property
    def n_runs(self) -> int:
        return len(self.mubar_over_c) * len(self.lp_over_l) * self.seeds


# TOML/option names -> SweepConfig fields (dashes and underscores both accepted)
_ALIASES = {
    "mu_bar_over_c": "mubar_over_c", "mubar_over_c": "mubar_over_c",
    "lp_over_l": "lp_over_l",
    "seeds": "seeds", "seed": "seed", "strain": "strain",
    "n": "n_points", "n_points": "n_points",
    "c": "c", "length_um": "length_um", "diameter_nm": "diameter_nm",
    "mobility": "mobility", "output_every": "output_every", "dt": "dt",
    "initial_angle_deg": "initial_angle_deg", "initial_equilibrium": "initial_equilibrium",
    "centerlines": "keep_centerlines", "keep_centerlines": "keep_centerlines",
    "parquet": "parquet",
}
#: Keys of the ``[execution]`` table of a sweep file (how to run, not what).
EXECUTION_KEYS = ("workers", "scheduler", "cluster", "cluster_config", "retries")


def parse_values(text, name: str) -> tuple[float, ...]:
    """Values of a grid axis: ``"100,300,1e4"``, a list, or ``{start, stop, num, spacing}``.

    ``spacing`` is ``"log"`` (default, geometric) or ``"linear"``; as an option
    string the same reads ``"100:1e4:9"`` (log) or ``"100:1e4:9:linear"``.
    """
    if isinstance(text, Mapping):
        unknown = set(text) - {"start", "stop", "num", "spacing"}
        if unknown or not {"start", "stop", "num"} <= set(text):
            raise ActintrackError(f"{name}: a range needs start, stop, num (and optional spacing), got {dict(text)}")
        start, stop = _finite(f"{name}.start", text["start"]), _finite(f"{name}.stop", text["stop"])
        num = _whole(f"{name}.num", text["num"], 1)
        spacing = text.get("spacing", "log")
        if num == 1:
            return (start,)
        if spacing == "log":
            ratio = math.log(stop / start)
            return tuple([start * math.exp(ratio * i / (num - 1)) for i in range(num - 1)] + [stop])
        if spacing == "linear":
            return tuple([start + (stop - start) * i / (num - 1) for i in range(num - 1)] + [stop])
        raise ActintrackError(f"{name}.spacing: 'log' or 'linear', got {spacing!r}")
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        return (_finite(name, text),)
    if isinstance(text, Sequence) and not isinstance(text, str):
        return tuple(_finite(name, v) for v in text)
    if isinstance(text, str):
        if ":" in text:
            parts = text.split(":")
            if len(parts) not in (3, 4):
                raise ActintrackError(f"{name} {text!r}: expected START:STOP:NUM[:log|linear]")
            spec = {"start": parts[0], "stop": parts[1], "spacing": parts[3] if len(parts) == 4 else "log"}
            try:
                spec["num"] = int(parts[2])
            except ValueError:
                raise ActintrackError(f"{name} {text!r}: NUM must be a whole number") from None
            return parse_values(spec, name)
        items = [t for t in text.replace(";", ",").split(",") if t.strip()]
        if not items:
            raise ActintrackError(f"{name}: give at least one value")
        return tuple(_finite(name, t) for t in items)
    raise ActintrackError(f"{name}: expected numbers, got {text!r}")


def load_sweep_config(path=None, overrides: Mapping | None = None) -> tuple[SweepConfig, dict]:
    """Build a :class:`SweepConfig` from a TOML file and/or overrides (the command's options).

    The file holds the sweep's keys at the top level or in a ``[sweep]`` table
    (names as the options without the dashes: ``mu_bar_over_c``, ``lp_over_l``,
    ``seeds``, ``seed``, ``strain``, ``n``, ``c``, ``length_um``, ``diameter_nm``,
    ``mobility``, ``output_every``, ``dt``, ``initial_angle_deg``,
    ``initial_equilibrium``, ``centerlines``, ``parquet``) and optionally an
    ``[execution]`` table (``workers``, ``scheduler``, ``cluster``,
    ``cluster_config``, ``retries``). Overrides (not None) win over the file.

    Examples
    --------
    >>> config, execution = load_sweep_config(overrides={"mubar_over_c": "100,1000", "lp_over_l": "2",
    ...                                                  "diameter_nm": 8.0, "n": 16})
    >>> config.mubar_over_c, config.n_points, config.physics.diameter_nm, config.n_runs
    ((100.0, 1000.0), 16, 8.0, 6)

    Returns
    -------
    (SweepConfig, execution options dict)
    """
    import tomllib

    values: dict = {}
    execution: dict = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ActintrackError(f"{path}: sweep file not found")
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ActintrackError(f"{path}: not valid TOML ({exc})") from None
        execution_table = data.pop("execution", {})
        table = data.pop("sweep", None)
        if table is None:
            table = data
        elif data:
            raise ActintrackError(f"{path}: unknown table or key {sorted(data)[0]!r} (use [sweep] and [execution])")
        for raw, value in table.items():
            key = str(raw).replace("-", "_").lower()
            if key not in _ALIASES:
                raise ActintrackError(f"{path}: unknown sweep key {raw!r}")
            values[_ALIASES[key]] = value
        if not isinstance(execution_table, Mapping):
            raise ActintrackError(f"{path}: [execution] must be a table")
        for raw, value in execution_table.items():
            key = str(raw).replace("-", "_")
            if key not in EXECUTION_KEYS:
                raise ActintrackError(f"{path}: unknown [execution] key {raw!r} (known: {', '.join(EXECUTION_KEYS)})")
            execution[key] = value
        if "cluster_config" in execution and execution["cluster_config"] is not None:
            # a relative path in the file is relative to the file
            execution["cluster_config"] = str((path.parent / str(execution["cluster_config"])).resolve())
    for key, value in (overrides or {}).items():
        if value is None:
            continue
        field = _ALIASES.get(key.replace("-", "_"), key)
        values[field] = value
    for axis in ("mubar_over_c", "lp_over_l"):
        if axis in values:
            values[axis] = parse_values(values[axis], axis.replace("mubar", "mu_bar"))
    if "diameter_nm" in values:  # a field of the Physics record, under its own name
        values["physics"] = Physics(diameter_nm=values.pop("diameter_nm"))
    known = {f.name for f in dataclasses.fields(SweepConfig)}
    unknown = set(values) - known
    if unknown:
        raise ActintrackError(f"sweep: unknown parameter {sorted(unknown)[0]!r}")
    return SweepConfig(**values), execution


# --------------------------------------------------------------------------- tasks

def _point_name(mbc: float, lp: float, replicate: int) -> str:
    return safe_name(f"mbc{mbc:.6g}_lpL{lp:.6g}_r{replicate}")


def sweep_tasks(config: SweepConfig) -> list[Task]:
    """One task per point and replicate, in grid order (lp/L, then mubar/c, then replicate)."""
    c = config.slenderness
    tasks = []
    names = set()
    for lp in config.lp_over_l:
        for mbc in config.mubar_over_c:
            for replicate in range(config.seeds):
                identity = f"mbc={mbc!r}|lpL={lp!r}|r={replicate}"
                seed = task_seed(config.seed, identity)
                name = _point_name(mbc, lp, replicate)
                if name in names:  # values equal to 6 digits: fall back on the exact identity
                    name = safe_name(f"{name}_{task_key({'identity': identity})[:8]}")
                names.add(name)
                simulation = {
                    "mubar": mbc * c,
                    "lp_over_l": lp,
                    "c": c,
                    "n_points": config.n_points,
                    "dt": config.dt,
                    "duration": config.strain,
                    "output_interval": config.output_every,
                    "seed": seed,
                    "initial_angle_deg": config.initial_angle_deg,
                    "initial_equilibrium": config.initial_equilibrium,
                    "mobility": config.mobility,
                    "length_um": config.length_um,
                }
                params = {
                    "task": "actintrack.sweep.simulate_point",
                    "version": SWEEP_TASK_VERSION,
                    "point": {"mubar_over_c": mbc, "lp_over_l": lp, "replicate": replicate,
                              "seed_identity": identity},
                    "simulation": simulation,
                    "store": {"centerlines": config.keep_centerlines, "parquet": config.parquet},
                }
                tasks.append(Task(name=name, params=params, seed_key=identity))
    return tasks


def simulate_point(context: TaskContext) -> dict:
    """The task of one sweep run: simulate, classify the turns, store the tables.

    Runs on a Dask worker; imports the simulator there.
    """
    from simulation import SimulationParams, simulate

    from actintrack.resolution import DEFAULT_RESOLUTION
    from actintrack.tables import write_meta, write_table
    from actintrack.turns import classify_turns

    try:
        from actintrack.turns import turn_params_dict
    except ImportError:
        turn_params_dict = None

    params = context.params
    store = params["store"]
    sim_params = SimulationParams(**params["simulation"])
    t0 = time.perf_counter()
    trajectory = simulate(sim_params)
    simulate_s = time.perf_counter() - t0
    # E and omega as a movie of the filament would show them (one scale with the experiments)
    frames = trajectory.frames_table(resolution=DEFAULT_RESOLUTION)
    centerlines = trajectory.centerlines_table()
    t1 = time.perf_counter()
    turns = classify_turns(frames, centerlines)
    classify_s = time.perf_counter() - t1
    parquet = bool(store.get("parquet"))
    stem = context.task.name
    write_table(frames, context.workdir / f"{stem}_frames.csv", parquet=parquet)
    write_table(turns, context.workdir / f"{stem}_turns.csv", parquet=parquet)
    if store.get("centerlines"):
        write_table(centerlines, context.workdir / f"{stem}_centerlines.csv", parquet=parquet)
    # The run's own meta (kind, params, seed, run facts, units) as ``Trajectory.write`` records it, so
    # that readers of a simulation folder (``actintrack persistence``) find mubar under ``params``.
    meta = trajectory.meta()
    meta.update({"stem": stem, "sweep_point": params["point"],
                 "turns": turn_params_dict() if turn_params_dict else None,
                 "observed_resolution": DEFAULT_RESOLUTION.to_dict()})
    write_meta(context.workdir / f"{stem}_meta.json", meta)
    complete = turns[turns["complete"].astype(bool)] if "complete" in turns else turns
    counts = complete["regime"].value_counts().to_dict() if len(complete) else {}
    return {
        "n_frames": int(len(frames)),
        "n_turns": int(len(turns)),
        "n_complete_turns": int(len(complete)),
        "regimes": {str(k): int(v) for k, v in counts.items()},
        "simulate_s": simulate_s,
        "classify_s": classify_s,
        "c_used": sim_params.slenderness,
    }


# --------------------------------------------------------------------------- the sweep

@dataclasses.dataclass
class SweepResult:
    """What :func:`run_sweep` returns: the run report, the tidy table, the files written."""

    config: SweepConfig
    report: RunReport
    runs: "pd.DataFrame"
    points: "pd.DataFrame"
    files: dict
    notes: list

    def to_dict(self) -> dict:
        return {**self.report.to_dict(), "n_runs": self.config.n_runs,
                "files": {k: str(v) for k, v in self.files.items()},
                "points": to_jsonable(self.points.to_dict(orient="records")), "notes": list(self.notes)}

    as_dict = deprecated_method("to_dict", "as_dict")


def run_sweep(config: SweepConfig, out_dir, *, workers: int | None = None, scheduler: str | None = None,
              cluster: str | None = None, cluster_config=None, retries: int = 1, progress: bool = True,
              figures: bool = True, task_function=None) -> SweepResult:
    """Run (or resume) a sweep and write its summary table and figures.

    Execution arguments as for :func:`pipelines.execution.run_tasks`.
    ``task_function`` replaces :func:`simulate_point` (another simulator, or a
    stand-in in tests); it must write ``<name>_turns.csv`` (or ``.parquet``)
    into the task's folder as :func:`simulate_point` does.

    Examples
    --------
    One point, one short run, in this process:

    >>> import pathlib, tempfile
    >>> config = SweepConfig(mubar_over_c=(100.0,), lp_over_l=(2.0,), seeds=1, strain=2.0, n_points=16)
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     result = run_sweep(config, pathlib.Path(tmp) / "sweep", workers=0, progress=False, figures=False)
    >>> [outcome.status for outcome in result.report.outcomes]
    ['done']
    """
    from actintrack.outputs import output_lock

    out = Path(out_dir)
    tasks = sweep_tasks(config)
    # Resumable in place (finished runs stay), so not staged whole: the lock (beside out_dir) keeps a
    # second sweep out for the whole run, summaries included; every file is written atomically.
    with output_lock(out):
        report = run_tasks(tasks, task_function or simulate_point, out, workers=workers, scheduler=scheduler,
                           cluster=cluster, cluster_config=cluster_config, retries=retries, progress=progress,
                           base_seed=config.seed, results_dir=_RESULTS_DIR, description="sweep")
        files, runs, points, notes = write_sweep_outputs(out, tasks, config=config, report=report,
                                                         figures=figures)
    return SweepResult(config=config, report=report, runs=runs, points=points, files=files, notes=notes)


def _read_turns(folder: Path) -> "pd.DataFrame | None":
    from actintrack.tables import read_table

    for suffix in ("parquet", "csv"):
        path = folder / f"{folder.name}_turns.{suffix}"
        if path.exists():
            return read_table(path)
    return None


def collect_runs(out_dir, tasks: Sequence[Task] | None = None) -> pd.DataFrame:
    """The tidy table of a sweep folder: one row per turn of every run (``RUN_COLUMNS`` + turn columns).

    ``tasks`` restricts it to (and orders it by) those tasks; by default every
    run found in the folder. A run without a turn, and a failed or missing run,
    keep one row whose turn columns are empty (``run_status`` says why).
    """
    import numpy as np
    import pandas as pd

    from actintrack.tables import TURNS_COLUMNS

    out = Path(out_dir)
    if tasks is None:
        root = out / _RESULTS_DIR
        names = sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
        entries = [(name, None) for name in names]
    else:
        entries = [(t.name, t) for t in tasks]
    pieces = []
    for name, task in entries:
        record = read_result(out, name, _RESULTS_DIR)
        current = record is not None and record.get("status") == "ok" and (task is None or record.get("key") == task.key)
        params = record["params"] if current else (task.params if task is not None else None)
        if params is None:
            continue
        point, sim = params["point"], params["simulation"]
        base = {"task": name, "source": "simulation", "mubar_over_c": point["mubar_over_c"],
                "lp_over_l": point["lp_over_l"], "replicate": point["replicate"], "seed": sim["seed"],
                "mubar": sim["mubar"], "c": sim["c"], "strain": sim["duration"], "n_points": sim["n_points"],
                "mobility": sim["mobility"], "length_um": sim["length_um"], "error": None,
                "n_frames": np.nan, "simulate_s": np.nan}
        if not current:
            error = read_error(out, name)
            base["run_status"] = "failed" if error else "missing"
            base["error"] = error.get("error") if error else None
            pieces.append(pd.DataFrame([base]))
            continue
        summary = record.get("result") or {}
        base["n_frames"] = summary.get("n_frames", np.nan)
        base["simulate_s"] = summary.get("simulate_s", np.nan)
        turns = _read_turns(out / _RESULTS_DIR / name)
        if turns is None or turns.empty:
            base["run_status"] = "no_turns"
            pieces.append(pd.DataFrame([base]))
            continue
        base["run_status"] = "ok"
        block = turns.copy()
        for key, value in reversed(list(base.items())):
            block.insert(0, key, value)
        pieces.append(block)
    if not pieces:
        return pd.DataFrame(columns=RUN_COLUMNS + TURNS_COLUMNS)
    table = pd.concat(pieces, ignore_index=True)
    for column in RUN_COLUMNS + TURNS_COLUMNS:
        if column not in table:
            table[column] = np.nan
    extra = [c for c in table.columns if c not in RUN_COLUMNS + TURNS_COLUMNS]
    return table[RUN_COLUMNS + TURNS_COLUMNS + extra]


def _counted_turns(runs: pd.DataFrame) -> pd.DataFrame:
    """Complete turns of finished runs (partial turns' extremes were not observed)."""
    df = runs[(runs["run_status"] == "ok") & runs["regime"].notna()]
    if "complete" in df:
        df = df[df["complete"].astype(str).str.lower().isin(["true", "1", "1.0"])]
    return df


def point_summary(runs: pd.DataFrame) -> pd.DataFrame:
    """Per point (mubar/c, lp/L): runs, failures, turns of each regime and the dominant regime.

    Counts are over complete turns; ``dominant_regime`` is the most frequent of
    tumble, C, U, S (NaN when no turn was classified). ``<measure>_median``,
    ``_q25`` and ``_q75`` (max_energy, min_omega, delta_chi_rad) are over all
    complete turns of the point, on the optical-resolution scale of the frames.
    """
    import pandas as pd

    from actintrack.turns import REGIMES

    rows = []
    turns = _counted_turns(runs)
    for (mbc, lp), group in runs.groupby(["mubar_over_c", "lp_over_l"], sort=True):
        per_run = group.drop_duplicates("task")
        sub = turns[(turns["mubar_over_c"] == mbc) & (turns["lp_over_l"] == lp)]
        counts = sub["regime"].value_counts()
        row = {"mubar_over_c": mbc, "lp_over_l": lp, "mubar": float(per_run["mubar"].iloc[0]),
               "c": float(per_run["c"].iloc[0]), "n_runs": len(per_run),
               "n_failed": int((per_run["run_status"].isin(["failed", "missing"])).sum()),
               "n_turns": int(len(sub))}
        for regime in REGIMES:
            row[f"n_{regime}"] = int(counts.get(regime, 0))
        classified = {r: row[f"n_{r}"] for r in REGIMES[:4]}
        total = sum(classified.values())
        row["dominant_regime"] = max(classified, key=classified.get) if total else None
        row["dominant_fraction"] = max(classified.values()) / total if total else float("nan")
        for measure in ("max_energy", "min_omega", "delta_chi_rad"):
            values = pd.to_numeric(sub[measure], errors="coerce") if measure in sub else pd.Series(dtype=float)
            row[f"{measure}_median"] = float(values.median()) if values.notna().any() else float("nan")
            row[f"{measure}_q25"] = float(values.quantile(0.25)) if values.notna().any() else float("nan")
            row[f"{measure}_q75"] = float(values.quantile(0.75)) if values.notna().any() else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)


def _wilson(k, n, z: float = 1.959963984540054):
    """Wilson score interval of a binomial proportion (95 % by default)."""
    import numpy as np

    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # clipped so that rounding never puts p outside its own interval (p = 0 or 1)
    return np.clip(np.minimum(centre - half, p), 0.0, 1.0), np.clip(np.maximum(centre + half, p), 0.0, 1.0)


def uturn_fraction_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Fraction of U turns among the buckled turns (C or U), per point.

    As in the paper's SI (Fig. S6: the probability of either shape near the
    second transition): ``uturn_fraction = n_U / (n_C + n_U)`` over complete
    turns, with its 95 % Wilson interval (``_low``, ``_high``); tumbles and S
    turns are counted alongside but not in the fraction. NaN where no C or U
    turn was seen.
    """
    import numpy as np
    import pandas as pd

    turns = _counted_turns(runs)
    rows = []
    keys = runs[["mubar_over_c", "lp_over_l"]].drop_duplicates().sort_values(["lp_over_l", "mubar_over_c"])
    for mbc, lp in keys.itertuples(index=False):
        sub = turns[(turns["mubar_over_c"] == mbc) & (turns["lp_over_l"] == lp)]
        counts = sub["regime"].value_counts()
        n_c, n_u = int(counts.get("C", 0)), int(counts.get("U", 0))
        n = n_c + n_u
        low, high = _wilson(n_u, n) if n else (np.nan, np.nan)
        rows.append({"mubar_over_c": mbc, "lp_over_l": lp, "n_C": n_c, "n_U": n_u,
                     "n_tumble": int(counts.get("tumble", 0)), "n_S": int(counts.get("S", 0)),
                     "uturn_fraction": n_u / n if n else np.nan,
                     "uturn_fraction_low": float(low), "uturn_fraction_high": float(high)})
    return pd.DataFrame(rows)


def uturn_fraction_figure(runs_or_table: pd.DataFrame, c: float | None = None, ax=None):
    """Fraction of U turns among C and U turns against mubar/c, one curve per lp/L (SI Fig. S6).

    Parameters
    ----------
    runs_or_table : DataFrame
        The tidy runs table (:func:`collect_runs`) or a :func:`uturn_fraction_table`.
    c : float, optional
        Slenderness for the J-shape threshold line (``None``: the table's median
        ``c`` when it has one, else the large-c limit).
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    import numpy as np
    from matplotlib.figure import Figure

    table = runs_or_table if "uturn_fraction" in runs_or_table else uturn_fraction_table(runs_or_table)
    if c is None and "c" in runs_or_table and runs_or_table["c"].notna().any():
        c = float(runs_or_table["c"].median())
    if ax is None:  # a bare Figure (no pyplot state): safe in batch jobs and on workers
        fig = Figure(figsize=(6.4, 3.6), layout="constrained")
        ax = fig.subplots()
    else:
        fig = ax.figure
    markers = "osD^v<>p*h"
    for i, (lp, group) in enumerate(table.groupby("lp_over_l", sort=True)):
        group = group.sort_values("mubar_over_c")
        ok = group["uturn_fraction"].notna()
        g = group[ok]
        yerr = np.clip(np.vstack([g["uturn_fraction"] - g["uturn_fraction_low"],
                                  g["uturn_fraction_high"] - g["uturn_fraction"]]), 0.0, None)
        # lp/L values side by side at each mubar/c (a few % apart on the log axis), so intervals do not overlap
        n_lp = table["lp_over_l"].nunique()
        x = g["mubar_over_c"] * 10 ** (0.03 * (i - (n_lp - 1) / 2))
        ax.errorbar(x, g["uturn_fraction"], yerr=yerr, marker=markers[i % len(markers)],
                    mfc="none", capsize=2, lw=1, label=f"$\\ell_p/L$ = {lp:g}")
    try:
        from actintrack.theory import uturn_threshold_mubar_over_c

        threshold = uturn_threshold_mubar_over_c(c)
        ax.axvline(threshold, color="k", ls="--", lw=1,
                   label=f"J-shape threshold {threshold:.0f}" + ("" if c is None else f" (c = {c:.3g})"))
    except ImportError:  # theory not available: the data alone
        pass
    ax.set_xscale("log")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel(r"$\bar\mu / c$")
    ax.set_ylabel("fraction of U turns among C and U")
    if ax.get_legend_handles_labels()[0]:
        # beside the axes: inside, it covered the points at small mubar/c (seen on the whole chart)
        ax.legend(fontsize=8, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def _theory_lines(c: float) -> dict:
    try:
        from actintrack.theory import c_mode_threshold, uturn_threshold_mubar_over_c
    except ImportError:
        return {}
    return {"c_mode_threshold_mubar_over_c": c_mode_threshold(c),
            "c_mode_threshold_large_c": c_mode_threshold(None),
            "uturn_threshold_mubar_over_c": uturn_threshold_mubar_over_c(c),
            "uturn_threshold_large_c": uturn_threshold_mubar_over_c(None)}


def _chart_xlim(turns) -> tuple:
    """mubar/c window: the points with half a decade of margin, and always both theory lines."""
    import numpy as np

    x = _numeric(turns["mubar_over_c"])
    x = x[np.isfinite(x) & (x > 0)]
    lo, hi = (float(x.min()), float(x.max())) if x.size else (30.0, 3e5)
    return min(0.4 * lo, 100.0), max(2.5 * hi, 5000.0)


def _chart_ylim(turns) -> tuple:
    import numpy as np

    y = _numeric(turns["lp_over_l"])
    y = y[np.isfinite(y) & (y > 0)]
    return (0.6 * float(y.min()), 1.6 * float(y.max())) if y.size else (0.3, 10.0)


def _numeric(series):
    import pandas as pd

    return pd.to_numeric(series, errors="coerce").to_numpy(dtype=float)


def _simulator_c_threshold(config: SweepConfig | None, c: float | None) -> float | None:
    """The C threshold (mubar/c) of the sweep's non-local simulator, from its linearisation (None otherwise)."""
    if config is None or config.mobility != "nonlocal" or c is None:
        return None
    try:
        from simulation.linearised import buckling_threshold
    except ImportError:
        return None
    try:
        return buckling_threshold(c, n_points=config.n_points, mobility="nonlocal")
    except ValueError:  # no crossing in the bracket: nothing to draw
        return None


def thermal_table(runs: pd.DataFrame, config: SweepConfig | None = None) -> pd.DataFrame:
    """The thermal level at the optical resolution per lp/L of a sweep (``sweep_thermal.csv``).

    :func:`actintrack.resolution.thermal_levels` for each lp/L, with the
    sweep's N and length, over as many independent frames as the median turn
    of the sweep has ok frames (an upper estimate of the independent frames
    of a turn, so an upper estimate of the thermal max E of a turn).
    """
    import numpy as np
    import pandas as pd

    from actintrack.resolution import thermal_levels

    turns = _counted_turns(runs)
    frames = _numeric(turns["n_ok_frames"]) if "n_ok_frames" in turns else np.array([])
    frames = frames[np.isfinite(frames)]
    per_turn = int(np.clip(np.median(frames), 5, 200)) if frames.size else 20
    n_points = config.n_points if config is not None else int(np.nanmedian(_numeric(runs["n_points"])))
    length = config.length_um if config is not None else float(np.nanmedian(_numeric(runs["length_um"])))
    rows = [thermal_levels(float(lp), length, n_points=n_points, frames_per_turn=per_turn,
                           n_samples=max(1000, 10 * per_turn))
            for lp in sorted(runs["lp_over_l"].dropna().unique())]
    return pd.DataFrame(rows)


def write_sweep_outputs(out_dir, tasks: Sequence[Task] | None = None, *, config: SweepConfig | None = None,
                        report: RunReport | None = None, figures: bool = True):
    """Write the tidy table, the per-point summary, the figures and ``sweep_meta.json``.

    Returns ``(files, runs, points, notes)``.
    """
    import pandas as pd

    from actintrack.tables import write_meta, write_table

    out = Path(out_dir)
    parquet = bool(config.parquet) if config is not None else False
    runs = collect_runs(out, tasks)
    points = point_summary(runs) if len(runs) else pd.DataFrame()
    fractions = uturn_fraction_table(runs) if len(runs) else pd.DataFrame()
    files = {
        "runs": write_table(runs, out / f"{_STEM}_runs.csv", parquet=parquet),
        "points": write_table(points, out / f"{_STEM}_points.csv", parquet=parquet),
        "uturn_fraction_table": write_table(fractions, out / f"{_STEM}_uturn_fraction.csv", parquet=parquet),
    }
    notes = []
    c = config.slenderness if config is not None else (float(runs["c"].median()) if len(runs) else None)
    if figures and len(runs):
        turns = _counted_turns(runs)

        def save(fig, key):
            path = out / f"{_STEM}_{key}.png"
            tmp = out / f".{_STEM}_{key}.part.png"
            fig.savefig(tmp, dpi=150)
            tmp.replace(path)  # atomic, like every other output
            files[key] = path

        save(uturn_fraction_figure(fractions, c=c), "uturn_fraction")
        try:
            from actintrack import plots
        except ImportError:
            notes.append("phase chart and order-parameter figures skipped: actintrack.plots is not available")
        else:
            if len(turns):
                simulator_c = _simulator_c_threshold(config, c)
                thermal = thermal_table(runs, config)
                files["thermal"] = write_table(thermal, out / f"{_STEM}_thermal.csv", parquet=parquet)
                save(plots.phase_chart(turns=turns, c=c, xlim=_chart_xlim(turns), yscale="log",
                                       ylim=_chart_ylim(turns), nonlocal_c_threshold=simulator_c), "phase_chart")
                save(plots.order_parameter_figure(turns, c=c, xlim=_chart_xlim(turns), thermal=thermal,
                                                  nonlocal_c_threshold=simulator_c), "order_parameters")
            else:
                notes.append("phase chart and order-parameter figures skipped: no complete turn yet")
    meta = {"sweep": dataclasses.asdict(config) if config is not None else None,
            "c_used": c, "theory": _theory_lines(c) if c else {},
            "n_tasks": len(tasks) if tasks is not None else None,
            "report": report.to_dict() if report is not None else None,
            "files": {k: Path(v).name for k, v in files.items()}, "notes": notes}
    files["meta"] = write_meta(out / f"{_STEM}_meta.json", meta)
    return files, runs, points, notes
