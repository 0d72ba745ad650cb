"""The campaign's tables, fits, figures and HTML report (``actintrack batch``).

:func:`collect_campaign` gathers every movie's result into the tidy
``campaign_summary.csv`` (one row per movie and turn) and
``campaign_movies.csv`` (one row per movie); :func:`fit_power_law` and
:func:`tumbling_frequency_fits` fit the tumbling frequency against the shear
rate and mubar; :func:`campaign_figures` draws the phase chart, the order
parameters and the tumbling frequency (Liu et al. 2018, Figs. 3 and 4), with
the simulations of ``actintrack sweep`` beside them; :func:`write_campaign_report`
writes the offline page (:mod:`pipelines.html`). Reads the task results,
runs nothing. See docs/campaigns.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from actintrack.deprecation import deprecated_method
from actintrack.errors import ActintrackError

from .execution import RunReport, Task, read_error, read_result, to_jsonable

if TYPE_CHECKING:  # heavy imports where used: `actintrack --help` stays fast
    import pandas as pd

from .campaign_settings import _RESULTS_DIR, _STEM, BATCH_TASK_VERSION, Campaign, MovieSettings, _read_any_table

__all__ = ["PowerLawFit", "SUMMARY_COLUMNS", "MOVIE_COLUMNS", "fit_power_law", "tumbling_frequency_fits",
           "tumbling_frequency_figure", "collect_campaign", "read_sweep_turns", "read_sweep_thermal",
           "campaign_figures", "write_campaign_outputs", "write_campaign_report"]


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

    def to_dict(self) -> dict:
        return to_jsonable(dataclasses.asdict(self))

    as_dict = deprecated_method("to_dict", "as_dict")


def fit_power_law(x, y, x_name: str = "x") -> PowerLawFit:
    """Least-squares fit of ``log y = log A + beta log x`` over the positive, finite points.

    With ``n`` points the standard error of ``beta`` is ``s / sqrt(Sxx)``, ``s^2``
    the residual variance with ``n - 2`` degrees of freedom (NaN for ``n < 3``);
    ``n < 2`` (or all x equal) gives NaN everywhere.

    Examples
    --------
    >>> fit = fit_power_law([1.0, 2.0, 4.0, 8.0], [3.0, 6.0, 12.0, 24.0], "shear_rate_s")
    >>> round(fit.exponent, 6), round(fit.prefactor, 6)
    (1.0, 3.0)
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
        raise ActintrackError(f"sweep {folder}: no sweep_runs.csv in it (the folder of an 'actintrack sweep' run)",
                              parameter="sweep")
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
            "tumbling_frequency_fits": {k: v.to_dict() for k, v in fits.items()},
            "tumbling_frequency_definition": "complete turns / (frames processed x frame interval), per movie",
            "report": report.to_dict() if report is not None else None,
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
