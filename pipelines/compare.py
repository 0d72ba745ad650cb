"""``actintrack compare``: an experiment against matched simulations, start to finish.

:func:`compare_movie` processes the movie (:mod:`actintrack.process`),
measures L and takes the local shear rate, matches mubar, c and lp/L
(:mod:`pipelines.compare_matching`), simulates ``seeds`` Brownian runs
(:mod:`simulation`), aligns and scores them (:mod:`pipelines.compare_scores`)
and writes the tables, figures and ``report.html`` (:mod:`pipelines.compare_report`).
The public names of those modules are re-exported here.

How the alignment and the scores work: docs/compare.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from actintrack import outputs, tables
from actintrack.errors import ActintrackError
from actintrack.flow import Flow, Physics, records_from_mapping
from actintrack.resolution import DEFAULT_RESOLUTION

from .compare_matching import (MatchedParameters, child_seeds, match_parameters, measure_length,  # noqa: F401
                               parameters_table, shear_rate_from_channel)
from .compare_scores import (OBSERVABLE_LABELS, OBSERVABLES, AgreementParams, AlignmentEvent,  # noqa: F401
                             ObservableScore, TableComparison, _mirror, _ok_rows, _turns, _with_strain, _wrap_axis,
                             alignment_events, combined_turns, compare_series, compare_tables, regime_counts,
                             series_from_frames, write_comparison_tables)

__all__ = [
    "OBSERVABLES",
    "OBSERVABLE_LABELS",
    "AgreementParams",
    "CompareParams",
    "MatchedParameters",
    "AlignmentEvent",
    "ObservableScore",
    "TableComparison",
    "MovieComparison",
    "series_from_frames",
    "alignment_events",
    "compare_series",
    "compare_tables",
    "match_parameters",
    "measure_length",
    "shear_rate_from_channel",
    "child_seeds",
    "compare_movie",
]


@dataclass(frozen=True)
class CompareParams:
    """Every parameter of ``actintrack compare`` apart from its inputs (recorded in meta.json).

    Attributes
    ----------
    physics : Physics
        Viscosity, lp, temperature, diameter and their uncertainties
        (:class:`actintrack.flow.Physics`).
    seeds : int
        Number of simulations (independent noise); 8: the turns verdict needs
        at least 10 turns of the runs within the movie's strain window, and
        each run shows about as many as the movie (3-5 in 60 strain units,
        fewer in the U-turn regime, where 4 runs gave fewer than 10 turns for
        every movie of ``benchmarks/bench_compare_verdict.py``).
    base_seed : int
        Root of the ``SeedSequence`` whose children seed the runs.
    sim_strain : float or None
        Duration of each simulation in strain units; None: 1.5 times the
        experiment's strain span plus 4.
    n_points : int
        Points on the simulated filament.
    mobility : {"nonlocal", "local"}
        Slender-body mobility of the simulations.
    output_interval_strain : float or None
        Strain between saved simulation frames; None: the experiment's strain
        per frame (capped at sim_strain / 50).
    initial_equilibrium : bool
        Start each run from a thermal shape (at lp/L) at the experiment's initial orientation.
    agreement : AgreementParams
        Alignment and scoring.
    """

    physics: Physics = field(default_factory=Physics)
    seeds: int = 8
    base_seed: int = 0
    sim_strain: float | None = None
    n_points: int = 64
    mobility: str = "nonlocal"
    output_interval_strain: float | None = None
    initial_equilibrium: bool = True
    agreement: AgreementParams = field(default_factory=AgreementParams)

    def __post_init__(self):
        if not isinstance(self.physics, Physics):
            raise TypeError(f"physics must be a Physics, not {type(self.physics).__name__}")
        self.physics.validate()
        if isinstance(self.seeds, bool) or int(self.seeds) != self.seeds or not 1 <= self.seeds <= 1000:
            raise ActintrackError(f"seeds {self.seeds!r}: must be a whole number from 1 to 1000", parameter="seeds")
        if isinstance(self.base_seed, bool) or int(self.base_seed) != self.base_seed or self.base_seed < 0:
            raise ActintrackError(f"base_seed {self.base_seed!r}: must be a non-negative whole number",
                                  parameter="base_seed")
        if self.sim_strain is not None and not (math.isfinite(self.sim_strain) and self.sim_strain > 0):
            raise ActintrackError(f"sim_strain {self.sim_strain!r}: must be a positive number", parameter="sim_strain")
        if isinstance(self.n_points, bool) or int(self.n_points) != self.n_points or not 8 <= self.n_points <= 1024:
            raise ActintrackError(f"n_points {self.n_points!r}: must be a whole number from 8 to 1024",
                                  parameter="n_points")
        if self.mobility not in ("nonlocal", "local"):
            raise ActintrackError(f"mobility {self.mobility!r}: expected 'nonlocal' or 'local'", parameter="mobility")
        if self.output_interval_strain is not None and not (
                math.isfinite(self.output_interval_strain) and self.output_interval_strain > 0):
            raise ActintrackError(f"output interval {self.output_interval_strain!r}: must be a positive strain")


# ---------------------------------------------------------------- the movie pipeline
@dataclass
class MovieComparison:
    """What :func:`compare_movie` returns.

    Attributes
    ----------
    movie : Path
    matched : MatchedParameters
    comparison : TableComparison
        Experiment (reference) against the simulations (members).
    experiment_frames, experiment_centerlines : DataFrame
        The processed movie (strain filled; mirrored when the shear rate is negative).
    simulations : list of dict
        Per run: ``label``, ``seed``, ``params`` (SimulationParams), ``frames``,
        ``centerlines``, ``info``.
    process_meta : dict
        meta.json of the ``process`` step.
    params : CompareParams
    mirrored : bool
        Whether the experiment was reflected (negative shear rate).
    movie_options : dict
        How the movie was read (``pixel_size``, ``frame_interval``, ``channel``, ``z``), for the report's images.
    out : Path
    paths : dict
        Output name -> file written.
    seconds : dict
        Wall time of each step.
    report_notes : dict
        What the report could not show and why (``movie_images``: the
        movie could not be read for the strip's frames).
    """

    movie: Path
    matched: MatchedParameters
    comparison: TableComparison
    experiment_frames: pd.DataFrame
    experiment_centerlines: pd.DataFrame
    simulations: list
    process_meta: dict
    params: CompareParams
    mirrored: bool
    movie_options: dict
    out: Path
    paths: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    report_notes: dict = field(default_factory=dict)
    turns_verdict: object = None

    @property
    def verdict(self) -> str:
        """Curves and turns combined (:func:`pipelines.compare_verdict.combine_verdicts`)."""
        from .compare_verdict import combine_verdicts

        if self.turns_verdict is None:
            return self.comparison.verdict
        return combine_verdicts(self.comparison.verdict, self.turns_verdict.verdict)

    def summary(self) -> dict:
        """JSON-ready summary (what ``--json`` prints)."""
        out = {"input": str(self.movie), "out": str(self.out),
               "matched": tables.to_jsonable(self.matched.to_dict()),
               "seeds": [s["seed"] for s in self.simulations], "mirrored": self.mirrored}
        out.update(self.comparison.summary())
        if self.turns_verdict is not None:
            curves, turns = self.comparison.verdict, self.turns_verdict.verdict
            out.update(curves_verdict=curves, curves_verdict_line=out["verdict_line"], verdict=self.verdict,
                       turns_verdict=self.turns_verdict.summary())
            out["verdict_line"] = (f"{self.verdict.upper()} (curves: {curves}, turns: {turns}; disagree when either "
                                   f"disagrees)\n  curves: {out['curves_verdict_line']}\n  turns: "
                                   f"{self.turns_verdict.reason}")
        out["outputs"] = {k: str(v) for k, v in self.paths.items()}
        return tables.to_jsonable(out)


def _shear_spec(shear_rate, channel) -> str:
    if shear_rate is not None and channel:
        raise ActintrackError("give either shear_rate_s or the channel (width_um, height_um, z_um, "
                              "flow_rate_nl_s, y_um), not both", parameter="shear_rate_s")
    if shear_rate is None and not channel:
        raise ActintrackError("the shear rate is needed: give shear_rate_s, or the channel's flow_rate_nl_s "
                              "and the filament's y_um (with width_um, height_um, z_um)", parameter="shear_rate_s")
    return "given" if shear_rate is not None else "channel"


def compare_movie(movie_path, *, flow: Flow | None = None, physics: Physics | None = None,
                  shear_rate: float | None = None, width_um: float | None = None,
                  height_um: float | None = None, z_um: float | None = None, flow_rate_nl_s: float | None = None,
                  y_um: float | None = None, viscosity: float | None = None, lp_um: float | None = None,
                  diameter_nm: float | None = None, temperature_c: float | None = None, seeds: int = 8, seed: int = 0,
                  sim_strain: float | None = None, n: int = 64, mobility: str = "nonlocal",
                  out=None, quiet: bool = False, pixel_size: float | None = None,
                  frame_interval: float | None = None, channel: int | None = None, frames=None,
                  process_options: dict | None = None, params: CompareParams | None = None,
                  report: bool = True, figure_formats=("png", "pdf")) -> MovieComparison:
    """Process a movie, simulate it at its own mubar, c and lp/L, align, score and report.

    Parameters
    ----------
    movie_path : path-like
        The fluorescence movie.
    flow : Flow, optional
        The local shear rate: ``Flow(shear_rate_s=...)`` or the channel
        (``flow_rate_nl_s`` and ``y_um`` with the channel's size). The loose
        keywords below are folded into it (``shear_rate`` and ``viscosity``
        are deprecated spellings of ``shear_rate_s`` and ``viscosity_pa_s``).
    physics : Physics, optional
        Viscosity, lp, temperature, diameter and their uncertainties (or
        ``params.physics``).
    shear_rate : float, optional
        Local shear rate at the filament (1/s). Or give the channel:
    width_um, height_um, z_um, flow_rate_nl_s, y_um : float
        Channel width (y) and height (z), observation plane, flow rate
        (nL/s) and the filament's position across the channel (um from the
        side wall); the shear rate is ``du/dy`` of the duct flow there.
    viscosity, lp_um, diameter_nm, temperature_c : float
        Pa s, um, nm, Celsius.
    seeds : int
        Number of simulations (8, see :class:`CompareParams`).
    seed : int
        Root seed (``SeedSequence``) of the simulations.
    sim_strain : float, optional
        Duration of each simulation (strain); default 1.5 x the movie's strain span + 4.
    n : int
        Points on the simulated filament.
    mobility : {"nonlocal", "local"}
        Slender-body mobility of the simulations.
    out : path-like, optional
        Output folder (default ``<stem>_compare`` next to the movie).
    quiet : bool
        No progress bars.
    pixel_size, frame_interval, channel, frames
        Passed to :func:`actintrack.process.process_movie` (calibration overrides,
        channel, frame range).
    process_options : dict, optional
        More keyword arguments of ``process_movie`` (segmentation, tracking, overlay ...).
    params : CompareParams, optional
        All parameters at once (the keywords above are then ignored, except the inputs).
    report : bool
        Write the figures and ``report.html``.
    figure_formats : tuple of str
        Formats of the figure files (``png`` is needed: the report embeds it).

    Returns
    -------
    MovieComparison

    Examples
    --------
    A rendered rod tumbling once, against one short simulation (no report):

    >>> import pathlib, tempfile
    >>> from actintrack.render import example_movie
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     movie = pathlib.Path(tmp) / "rod.tif"
    ...     rod = example_movie(movie)
    ...     mc = compare_movie(movie, flow=Flow(shear_rate_s=float(rod.shear_rate_s)), seeds=1, n=16,
    ...                        mobility="local", sim_strain=4.0, quiet=True, report=False,
    ...                        process_options={"overlay": False})
    >>> round(mc.matched.length_um, 1), mc.comparison.alignment["event_kind"].iloc[0]
    (6.0, 'flip')
    """
    from actintrack.process import process_movie
    from simulation import SimulationParams, simulate

    started = time.perf_counter()
    seconds = {}
    movie_path = Path(movie_path)
    if not movie_path.exists():
        raise ActintrackError(f"{movie_path}: no such file")
    loose = {k: v for k, v in (("shear_rate", shear_rate), ("width_um", width_um), ("height_um", height_um),
                                ("z_um", z_um), ("flow_rate_nl_s", flow_rate_nl_s), ("y_um", y_um),
                                ("viscosity", viscosity), ("lp_um", lp_um), ("diameter_nm", diameter_nm),
                                ("temperature_c", temperature_c)) if v is not None}
    if params is not None and physics is not None:
        params = dataclasses.replace(params, physics=physics)
    flow, physics = records_from_mapping(loose, base_flow=flow,
                                         base_physics=physics or (params.physics if params is not None else None))
    kind = _shear_spec(flow.shear_rate_s, flow.flow_rate_nl_s is not None or flow.y_um is not None)
    if kind == "channel" and (flow.flow_rate_nl_s is None or flow.y_um is None):
        raise ActintrackError("the channel needs both flow_rate_nl_s and y_um", parameter="y_um")
    if flow.stage_csv is not None or flow.y_from_velocity is not None:
        name = "stage_csv" if flow.stage_csv is not None else "y_from_velocity"
        raise ActintrackError(f"{name}: compare places the filament at a fixed y_um (or takes shear_rate_s)",
                              parameter=name)
    if params is None:
        params = CompareParams(physics=physics, seeds=seeds, base_seed=seed, sim_strain=sim_strain, n_points=n,
                               mobility=mobility)
    else:
        params = dataclasses.replace(params, physics=physics)
    if kind == "given":
        rate, rate_err, source = float(flow.shear_rate_s), flow.sigma_shear_rate_s, {"kind": "given"}
        if not (math.isfinite(rate) and rate != 0):
            raise ActintrackError(f"shear_rate_s {flow.shear_rate_s!r}: must be a non-zero number (1/s)",
                                  parameter="shear_rate_s")
    else:
        flow.validate()
        rate, rate_err, source = shear_rate_from_channel(
            width_um=flow.width_um, height_um=flow.height_um, z_um=flow.z_um, flow_rate_nl_s=flow.flow_rate_nl_s,
            y_um=flow.y_um, sigma_shear_rate_s=flow.sigma_shear_rate_s, sigma_y_um=flow.sigma_y_um)
        if rate == 0:
            raise ActintrackError(f"y_um {flow.y_um}: the shear rate is zero there (the channel's centre line)",
                                  parameter="y_um")
    out_dir = outputs.resolve_folder(Path(out) if out is not None
                                     else movie_path.parent / f"{movie_path.stem}_compare")
    # Locked and staged beside out_dir from here on, swapped in whole at the end: a failure or an
    # interrupt leaves an earlier comparison as it was (process_movie writes into the same staging).
    with outputs.staged_output(out_dir, owns=compare_outputs(movie_path.stem)) as staging:
        write_dir = staging.path
        stem = movie_path.stem

        # 1. process
        t0 = time.perf_counter()
        options = dict(process_options or {})
        # process gets the local rate at the filament as a constant (the channel's du/dy at y_um)
        result = process_movie(movie_path, out=out_dir, pixel_size=pixel_size, frame_interval=frame_interval,
                               channel=channel, frames=frames, quiet=quiet, physics=params.physics,
                               flow=Flow(shear_rate_s=abs(rate), sigma_shear_rate_s=rate_err),
                               **{"turns": params.agreement.turns, **options})
        seconds["process"] = time.perf_counter() - t0
        if result.length_unit != "um":
            raise ActintrackError(f"{movie_path}: no pixel size in the file; give pixel_size (um per pixel)",
                                  parameter="pixel_size")
        exp_frames = result.frames.copy()
        exp_lines = result.centerlines.copy()
        time_s = pd.to_numeric(exp_frames["time_s"], errors="coerce").to_numpy(dtype=float)
        if not np.all(np.isfinite(time_s)):
            raise ActintrackError(f"{movie_path}: no frame interval in the file; give frame_interval (s)",
                                  parameter="frame_interval")
        # process wrote the strain (its constant |rate| integrated over time_s): used as it is, not recomputed.
        if not np.all(np.isfinite(pd.to_numeric(exp_frames["strain"], errors="coerce").to_numpy(dtype=float))):
            raise ActintrackError(f"{movie_path}: process wrote no strain for some frames", parameter="frame_interval")
        mirrored = rate < 0
        if mirrored:
            exp_frames, exp_lines = _mirror(exp_frames, exp_lines)

        # 2-3. length and dimensionless numbers
        length, length_err, n_len = measure_length(exp_frames, sigma_length_um=params.physics.sigma_length_um,
                                                   label=str(movie_path))
        matched = match_parameters(length, length_err, n_len, rate, rate_err, source, params.physics)

        # 4. simulations
        ok = _ok_rows(exp_frames, str(movie_path))
        if len(ok) < 3:
            raise ActintrackError(f"{movie_path}: fewer than 3 frames with status ok; nothing to compare")
        exp_strain = ok["strain"].to_numpy(dtype=float)
        span = float(exp_strain.max() - exp_strain.min())
        per_frame = float(np.median(np.diff(np.sort(exp_frames["strain"].unique())))) if len(exp_frames) > 1 else span
        duration = params.sim_strain if params.sim_strain is not None else 1.5 * span + 4.0
        interval = params.output_interval_strain or min(per_frame, duration / 50.0)
        interval = max(interval, duration / 5000.0)
        chi0 = float(ok["chi_rad"].iloc[0])
        seeds_list = child_seeds(params.base_seed, params.seeds)
        sims = []
        t0 = time.perf_counter()
        from tqdm.auto import tqdm

        for k, s in enumerate(tqdm(seeds_list, desc="simulations", unit="run", disable=quiet, file=sys.stderr,
                                   leave=False)):
            sp = SimulationParams(mubar=matched.mubar, lp_over_l=matched.lp_over_l, c=matched.c,
                                  n_points=params.n_points, duration=duration, output_interval=interval, seed=s,
                                  initial_angle_deg=math.degrees(chi0), initial_equilibrium=params.initial_equilibrium,
                                  mobility=params.mobility, length_um=length)
            traj = simulate(sp)
            sims.append({"label": f"sim{k}", "seed": s, "params": sp,
                         "frames": traj.frames_table(length_um=length, lp_um=params.physics.lp_um, shear_rate=abs(rate),
                                                     resolution=DEFAULT_RESOLUTION),
                         "centerlines": traj.centerlines_table(length_um=length), "info": traj.info})
        seconds["simulate"] = time.perf_counter() - t0

        # 5. align and score
        t0 = time.perf_counter()
        # The experiment's turns are those process classified (same thresholds, same strain), unless the
        # frames were mirrored for a negative shear rate (then chi changed sign and they are classified again).
        comparison = compare_tables(exp_frames, [s["frames"] for s in sims], a_centerlines=exp_lines,
                                    b_centerlines=[s["centerlines"] for s in sims], a_label="experiment",
                                    b_labels=[s["label"] for s in sims], params=params.agreement,
                                    a_turns=result.turns if not mirrored and options.get("turns", params.agreement.turns)
                                    == params.agreement.turns else None)
        # the experiment's turns against the runs' turns over the movie's strain window
        from .compare_verdict import movie_turns_verdict, write_turns_verdict

        turns_result = movie_turns_verdict(comparison.reference_turns, exp_frames, sims, params.agreement.turns)
        seconds["compare"] = time.perf_counter() - t0

        mc = MovieComparison(movie=movie_path, matched=matched, comparison=comparison, experiment_frames=exp_frames,
                             experiment_centerlines=exp_lines, simulations=sims, process_meta=result.meta,
                             params=params, mirrored=mirrored,
                             movie_options={"pixel_size": pixel_size, "frame_interval": frame_interval,
                                            "channel": channel, "z": options.get("z")},
                             out=out_dir)
        mc.paths.update({f"process_{k}": Path(v) for k, v in result.paths.items()})
        mc.turns_verdict = turns_result

        # 6. tables, figures, report
        t0 = time.perf_counter()
        mc.paths.update(write_comparison_tables(comparison, write_dir, stem))
        mc.paths.update(write_turns_verdict(turns_result, write_dir, stem))
        sim_dir = write_dir / "simulations"
        for s in sims:
            mc.paths[f"{s['label']}_frames"] = tables.write_table(s["frames"], sim_dir / f"{stem}_{s['label']}_frames.csv")
            mc.paths[f"{s['label']}_centerlines"] = tables.write_table(
                s["centerlines"], sim_dir / f"{stem}_{s['label']}_centerlines.csv")
        mc.paths["parameters"] = tables.write_table(parameters_table(matched),
                                                       write_dir / f"{stem}_compare_parameters.csv")
        if report:
            from .compare_report import write_movie_report

            mc.paths.update(write_movie_report(mc, write_dir, stem, formats=figure_formats))
        seconds["report"] = time.perf_counter() - t0
        seconds["total"] = time.perf_counter() - started
        mc.seconds = seconds
        mc.paths = staging.final_paths(mc.paths)  # where the files are once swapped in
        mc.paths["meta"] = staging.final(
            tables.write_meta(write_dir / f"{stem}_compare_meta.json", _movie_meta(mc, movie_path)))
    return mc


def compare_outputs(stem: str):
    """``owns(name)``: what :func:`compare_movie` of ``<stem>`` writes into its folder (and process before it)."""
    from actintrack.process import process_outputs

    of_process = process_outputs(stem)
    return lambda name: (of_process(name) or name.startswith(f"{stem}_compare")
                         or name in ("report.html", "simulations"))


def _movie_meta(mc: MovieComparison, movie_path: Path) -> dict:
    return {
        "command": "compare",
        "input": {"path": str(movie_path.resolve()), "checksum": tables.file_checksum(movie_path)},
        "parameters": dataclasses.asdict(mc.params),
        "matched": mc.matched.to_dict(),
        "mirrored_negative_shear": mc.mirrored,
        "simulations": [{"label": s["label"], "seed": s["seed"], "params": s["params"].to_dict(),
                         "run": s["info"]} for s in mc.simulations],
        "alignment_rule": ("reference strain of an event: gradient crossing of the axis for flips, minimum of "
                           "L_ee/L for folds; experiment aligned on its first complete event, each run on its "
                           "event of the same kind that best covers the experiment"),
        "comparison": mc.comparison.summary(),
        "turns_verdict": mc.turns_verdict.summary() if mc.turns_verdict is not None else None,
        "out": str(mc.out),
        "outputs": {k: str(Path(v).name) for k, v in mc.paths.items()},
        "seconds": mc.seconds,
        "report_notes": dict(mc.report_notes),
    }


def save_summary_json(summary: dict, path) -> Path:
    """Write a JSON summary atomically."""
    text = json.dumps(tables.to_jsonable(summary), indent=2, allow_nan=False)
    return tables.atomic_write(Path(path), lambda tmp: Path(tmp).write_text(text + "\n", encoding="utf-8"))
