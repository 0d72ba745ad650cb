"""Figures of actintrack (matplotlib, safe without a display).

Every function builds on :class:`matplotlib.figure.Figure` directly (no
pyplot state, so it works under any backend, including Agg in batch jobs)
and returns the Figure; save it with ``fig.savefig(path)``.

- :func:`phase_chart`: the (mubar/c, lp/L) phase chart of Fig. 4 of Liu et
  al. (2018), with the theoretical C-buckling and U-turn thresholds and any
  set of classified turns (experiments filled, simulations open).
- :func:`order_parameter_figure`: max E, min omega and delta chi against
  mubar/c (Fig. 3), with the same thresholds.
- :func:`observables_figure`: omega, chi, E and L_ee/L of one filament of a
  frames table against time (Fig. 2; ``<stem>_observables.png`` of
  ``actintrack process``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from .errors import ActintrackError

__all__ = ["REGIME_STYLES", "theory_thresholds", "phase_chart", "order_parameter_figure",
           "observables_figure"]

#: Marker and colour per regime (U in green, as in the paper's phase chart).
REGIME_STYLES = {
    "tumble": {"marker": "o", "color": "#1f77b4", "label": "tumbling"},
    "C": {"marker": "s", "color": "#ff7f0e", "label": "C buckling"},
    "U": {"marker": "^", "color": "#2ca02c", "label": "U turn"},
    "S": {"marker": "D", "color": "#9467bd", "label": "S turn"},
    "unclassified": {"marker": "X", "color": "#7f7f7f", "label": "unclassified"},
}
_SOURCES = ("experiment", "simulation")
_LINE_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.2}


def theory_thresholds(c: float | None = None) -> dict:
    """``{"c_buckling": mubar_c1/c, "u_turn": mubar_c2/c}`` computed by :mod:`actintrack.theory`.

    ``c = None`` gives the large-c limits (306.4 from the linear stability; the
    J-shape model's 2/eps_c, about 1555); a finite ``c`` gives the values at that
    slenderness (about 337 and 1808 for a 20 um actin filament).
    """
    from . import theory

    return {"c_buckling": theory.c_mode_threshold(c), "u_turn": theory.uturn_threshold_mubar_over_c(c)}


def _check_columns(turns: pd.DataFrame, needed, what: str) -> pd.DataFrame:
    missing = [c for c in needed if c not in turns.columns]
    if missing:
        raise ActintrackError(f"{what}: turns table lacks column(s) {', '.join(missing)}")
    turns = turns.copy()
    if "source" not in turns.columns:
        turns["source"] = "experiment"
    unknown_regimes = set(turns["regime"].astype(str)) - set(REGIME_STYLES)
    if unknown_regimes:
        raise ActintrackError(f"{what}: unknown regime(s) {sorted(unknown_regimes)}; "
                              f"expected {', '.join(REGIME_STYLES)}")
    unknown_sources = set(turns["source"].astype(str)) - set(_SOURCES)
    if unknown_sources:
        raise ActintrackError(f"{what}: unknown source(s) {sorted(unknown_sources)}; expected experiment or simulation")
    return turns


def _scatter_turns(ax, turns: pd.DataFrame, x: str, y: str, size: float = 36.0, edge: str | None = None) -> dict:
    """One scatter per (regime, source); returns the regimes drawn, in REGIME_STYLES order."""
    drawn = {}
    for regime, style in REGIME_STYLES.items():
        for source in _SOURCES:
            rows = turns[(turns["regime"].astype(str) == regime) & (turns["source"].astype(str) == source)]
            rows = rows[np.isfinite(rows[x].to_numpy(float)) & np.isfinite(rows[y].to_numpy(float))]
            if rows.empty:
                continue
            filled = source == "experiment"
            ax.scatter(rows[x], rows[y], s=size, marker=style["marker"], linewidths=1.2,
                       facecolors=style["color"] if filled else "none",
                       edgecolors=edge if (edge and filled) else style["color"],
                       label=f"_{regime} ({source})", zorder=4)
            drawn[regime] = True
    return drawn


def _legend_handles(drawn: dict, sources: set, extra=()) -> list:
    handles = [Line2D([], [], linestyle="none", marker=REGIME_STYLES[r]["marker"], color=REGIME_STYLES[r]["color"],
                      markerfacecolor=REGIME_STYLES[r]["color"], label=REGIME_STYLES[r]["label"]) for r in drawn]
    if "experiment" in sources:
        handles.append(Line2D([], [], linestyle="none", marker="o", color="black", label="experiments (filled)"))
    if "simulation" in sources:
        handles.append(Line2D([], [], linestyle="none", marker="o", color="black", markerfacecolor="none",
                              label="simulations (open)"))
    handles.append(Line2D([], [], label="theory thresholds", **_LINE_STYLE))
    handles.extend(extra)
    return handles


def _regime_counts(rows: pd.DataFrame) -> dict:
    counts = rows["regime"].astype(str).value_counts()
    return {regime: int(counts.get(regime, 0)) for regime in REGIME_STYLES}


def _pie(ax, x: float, y: float, counts: dict, radius_pt: float) -> None:
    """A pie of regime shares of ``radius_pt`` points centred on the data point (x, y).

    Drawn as patches in a transform that places inches at the data point, so
    the pie stays round on log axes and at any figure size.
    """
    from matplotlib.patches import Wedge
    from matplotlib.transforms import Affine2D, ScaledTranslation

    total = sum(counts.values())
    if not total:
        return
    transform = (Affine2D().scale(radius_pt / 72.0) + ax.figure.dpi_scale_trans
                 + ScaledTranslation(x, y, ax.transData))
    start = 90.0
    for regime, n in counts.items():
        if not n:
            continue
        sweep = 360.0 * n / total
        wedge = Wedge((0.0, 0.0), 1.0, start, start + sweep, facecolor=REGIME_STYLES[regime]["color"],
                      edgecolor="white", linewidth=0.4, transform=transform, zorder=2,
                      gid=f"share_{regime}")
        ax.add_artist(wedge)
        start += sweep


def _draw_thresholds(ax, thresholds: dict, nonlocal_c: float | None, c: float | None) -> str:
    """Dashed lines at the local-drag thresholds and a dotted one at the non-local simulator's C threshold.

    Each line gets a short tag above the axes (staggered, so that close lines
    stay readable); the full labels are returned, for a note beside the chart.
    """
    c_text = "large c" if c is None else f"c = {c:.3g}"
    tags = [("c_buckling", "C", thresholds["c_buckling"]), ("u_turn", "U", thresholds["u_turn"])]
    for key, _, value in tags:
        ax.axvline(value, gid=f"threshold_{key}", zorder=1, **_LINE_STYLE)
    lines = [f"C buckling, local drag ({c_text}): {thresholds['c_buckling']:.0f}",
             f"U turn, J-shape model ({c_text}): {thresholds['u_turn']:.0f}"]
    if nonlocal_c is not None:
        ax.axvline(nonlocal_c, gid="threshold_c_buckling_nonlocal", zorder=1, color="0.35", linestyle=":",
                   linewidth=1.2)
        tags.append(("c_buckling_nonlocal", "C (non-local)", nonlocal_c))
        lines.append(f"C buckling, non-local simulator\n  (its linearisation): {nonlocal_c:.0f}")
    # staggered heights for tags whose lines are closer than a factor 1.6
    tags.sort(key=lambda t: t[2])
    level, previous = 0, None
    for _, tag, value in tags:
        level = level + 1 if previous is not None and value / previous < 1.6 else 0
        ax.text(value, 1.01 + 0.05 * level, f"{tag} {value:.0f}", transform=ax.get_xaxis_transform(),
                ha="center", va="bottom", fontsize=7, color="0.35" if "non-local" in tag else "black")
        previous = value
    return "thresholds (mubar/c):\n" + "\n".join(lines)


def phase_chart(ax=None, turns: pd.DataFrame | None = None, c: float | None = None,
                xlim=(30.0, 3e5), ylim=None, yscale: str = "linear", legend: bool = True,
                nonlocal_c_threshold: float | None = None, pie_radius_pt: float = 9.0):
    """The (mubar/c, lp/L) phase chart with the theoretical thresholds (Fig. 4 of the paper).

    Simulations are drawn per grid point (mubar/c, lp/L): a small pie of the
    shares of the regimes among its turns, inside an open circle, with the
    number of turns below it (near the thresholds, where noise makes regimes
    coexist, the shares are the result). Experiments are drawn per turn as
    filled markers on top of them.

    Parameters
    ----------
    ax : matplotlib Axes, optional
        Where to draw; by default a new Figure with one Axes.
    turns : DataFrame, optional
        Classified turns with columns ``mubar_over_c``, ``lp_over_l``, ``regime``
        (tumble, C, U, S, unclassified) and optionally ``source`` (``experiment``:
        filled markers, the default; ``simulation``: pies in open circles).
    c : float, optional
        Slenderness for the theory lines (local drag, as in the paper); ``None``: their large-c limits.
    xlim, ylim : tuple, optional
        Axis limits (x is logarithmic in mubar/c).
    yscale : {"linear", "log"}
        Scale of the lp/L axis.
    legend : bool
        Draw a legend: one entry per regime present, the two sources, the theory lines.
    nonlocal_c_threshold : float, optional
        The C-buckling threshold (mubar/c) of the non-local simulator, from its
        linearisation (:func:`simulation.linearised.buckling_threshold`): a
        dotted line, labelled.
    pie_radius_pt : float
        Radius of a grid point's pie, in points.

    Returns
    -------
    matplotlib.figure.Figure
        The figure that holds ``ax``. The threshold lines carry the gids
        ``threshold_c_buckling``, ``threshold_u_turn`` (and
        ``threshold_c_buckling_nonlocal``); the pies' wedges ``share_<regime>``.
    """
    if ax is None:
        fig = Figure(figsize=(7.0, 4.2), layout="constrained")
        ax = fig.add_subplot()
    thresholds = theory_thresholds(c)
    ax.set_xscale("log")
    ax.set_yscale(yscale)
    ax.set_xlim(*xlim)
    if ylim is not None:
        ax.set_ylim(*ylim)
    drawn, sources = {}, set()
    if turns is not None and len(turns):
        turns = _check_columns(turns, ("mubar_over_c", "lp_over_l", "regime"), "phase chart")
        sources = set(turns["source"].astype(str))
        sims = turns[turns["source"].astype(str) == "simulation"]
        x = pd.to_numeric(sims["mubar_over_c"], errors="coerce")
        y = pd.to_numeric(sims["lp_over_l"], errors="coerce")
        sims = sims[np.isfinite(x) & np.isfinite(y)]
        centres = []
        for (px, py), rows in sims.groupby(["mubar_over_c", "lp_over_l"], sort=True):
            counts = _regime_counts(rows)
            _pie(ax, float(px), float(py), counts, pie_radius_pt)
            centres.append((float(px), float(py)))
            ax.annotate(f"{len(rows)}", (float(px), float(py)), xytext=(0, -pie_radius_pt - 1.0),
                        textcoords="offset points", ha="center", va="top", fontsize=6, color="0.25")
            for regime, n in counts.items():
                if n:
                    drawn[regime] = True
        if centres:
            xy = np.array(centres)
            ax.scatter(xy[:, 0], xy[:, 1], s=(2 * pie_radius_pt + 1.5) ** 2, marker="o", facecolors="none",
                       edgecolors="0.2", linewidths=0.8, label="_grid points (simulation)", zorder=3)
        experiments = turns[turns["source"].astype(str) == "experiment"]
        # black edges: an experiment stays visible on a pie of its own colour
        drawn.update(_scatter_turns(ax, experiments, "mubar_over_c", "lp_over_l", size=30.0, edge="black"))
        drawn = {r: True for r in REGIME_STYLES if r in drawn}
    note = _draw_thresholds(ax, thresholds, nonlocal_c_threshold, c)
    ax.set_xlabel(r"$\bar\mu / c$")
    ax.set_ylabel(r"$\ell_p / L$")
    if yscale == "log":
        # plain numbers at the lp/L values drawn (log axes otherwise read 6x10^0)
        from matplotlib.ticker import FuncFormatter, NullFormatter

        if turns is not None and len(turns):
            # ticks at the simulations' grid values (experiments lie anywhere), else at the experiments'
            grid = turns[turns["source"].astype(str) == "simulation"]
            grid = grid if len(grid) else turns
            values = np.unique(pd.to_numeric(grid["lp_over_l"], errors="coerce").dropna().to_numpy(float))
            values = values[values > 0]
            if 0 < values.size <= 8:
                ax.set_yticks(values)
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(NullFormatter())
    if legend:
        extra = []
        if "simulation" in sources:
            note += "\n\nsimulations: a pie per grid point\n(regime shares of its turns;\nnumber below: its turns)"
        ax.text(1.02, 0.0, note, transform=ax.transAxes, fontsize=7, va="bottom", ha="left")
        if nonlocal_c_threshold is not None:
            extra.append(Line2D([], [], color="0.35", linestyle=":", linewidth=1.2,
                                label="C threshold, non-local"))
        ax.legend(handles=_legend_handles(drawn, sources, extra), fontsize=7, loc="upper left",
                  bbox_to_anchor=(1.01, 1.0), frameon=False)
    return ax.figure


#: Columns of the order-parameter figure's panels: (column, axis label, scale).
_ORDER_PANELS = (("max_energy", r"max $E$ ($B/L$; plateau mean for U, S)", "log"),
                 ("min_omega", r"min $\omega$", "linear"),
                 ("delta_chi_rad", r"$\Delta\chi$ (rad)", "linear"))


def _dodge(values, index: int, count: int, step: float = 0.035):
    """Multiplicative x offsets (log axis) that set ``count`` groups side by side."""
    return np.asarray(values, dtype=float) * 10 ** (step * (index - (count - 1) / 2))


def order_parameter_figure(turns: pd.DataFrame, c: float | None = None, xlim=None,
                           thermal: pd.DataFrame | None = None, nonlocal_c_threshold: float | None = None):
    """Order parameters against mubar/c (Fig. 3 of the paper).

    Three stacked panels sharing the log mubar/c axis: ``max_energy`` (max E in
    units of B/L, the plateau mean for U turns; log scale), ``min_omega`` and
    ``delta_chi_rad`` (with a dotted line at pi, the value of tumbles and C
    buckles). Simulations are summarised per grid point and regime: the
    median (open marker) and the interquartile range (bar) of the turns of
    that regime at that (mubar/c, lp/L); the lp/L values of one mubar/c are
    set side by side (increasing lp/L from left to right). Experiments are
    drawn per turn as filled markers. The theory thresholds are dashed
    vertical lines (gids ``threshold_c_buckling``, ``threshold_u_turn``).

    Parameters
    ----------
    turns : DataFrame
        Columns ``mubar_over_c``, ``max_energy``, ``min_omega``, ``delta_chi_rad``,
        ``regime`` and optionally ``source`` and ``lp_over_l``.
    c : float, optional
        Slenderness for the theory lines (``None``: large-c limits).
    xlim : tuple, optional
        Limits of mubar/c.
    thermal : DataFrame, optional
        The thermal level at the optical resolution per lp/L
        (:func:`actintrack.resolution.thermal_levels` rows: ``lp_over_l``,
        ``max_energy_per_turn``, ``min_omega_per_turn``): grey horizontal lines
        in the E and omega panels (gid ``thermal_energy`` / ``thermal_omega``), labelled by lp/L.
    nonlocal_c_threshold : float, optional
        The non-local simulator's linearised C threshold (dotted line).

    Returns
    -------
    matplotlib.figure.Figure
    """
    turns = _check_columns(turns, ("mubar_over_c", "max_energy", "min_omega", "delta_chi_rad", "regime"),
                           "order-parameter figure")
    thresholds = theory_thresholds(c)
    fig = Figure(figsize=(8.0, 7.5), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    sims = turns[turns["source"].astype(str) == "simulation"].copy()
    experiments = turns[turns["source"].astype(str) == "experiment"]
    if "lp_over_l" not in sims:
        sims["lp_over_l"] = np.nan
    lp_values = sorted(v for v in pd.to_numeric(sims["lp_over_l"], errors="coerce").unique() if np.isfinite(v))
    drawn = {}
    for index, (ax, (column, label, scale)) in enumerate(zip(axes, _ORDER_PANELS)):
        ax.set_xscale("log")
        ax.set_yscale(scale)
        for regime, style in REGIME_STYLES.items():
            if regime == "unclassified":  # not a regime: the phase chart shows how many there are
                continue
            sub = sims[sims["regime"].astype(str) == regime]
            if sub.empty:
                continue
            values = pd.to_numeric(sub[column], errors="coerce")
            groups = pd.DataFrame({"x": pd.to_numeric(sub["mubar_over_c"], errors="coerce"),
                                   "lp": pd.to_numeric(sub["lp_over_l"], errors="coerce").fillna(-1.0),
                                   "v": values}).dropna(subset=["x", "v"])
            if scale == "log":
                groups = groups[groups["v"] > 0]
            if groups.empty:
                continue
            stats = groups.groupby(["x", "lp"])["v"].quantile([0.25, 0.5, 0.75]).unstack().reset_index()
            order = {lp: i for i, lp in enumerate(lp_values)}
            xs = np.array([_dodge([x], order.get(lp, 0), max(len(lp_values), 1))[0]
                           for x, lp in zip(stats["x"], stats["lp"])])
            ax.vlines(xs, stats[0.25], stats[0.75], colors=style["color"], linewidth=1.2, zorder=2)
            ax.scatter(xs, stats[0.5], s=30, marker=style["marker"], facecolors="none",
                       edgecolors=style["color"], linewidths=1.2, label=f"_{regime} (simulation)", zorder=3)
            drawn[regime] = True
        drawn.update(_scatter_turns(ax, experiments, "mubar_over_c", column, size=30.0))
        for key, value in thresholds.items():
            ax.axvline(value, gid=f"threshold_{key}", zorder=1, **_LINE_STYLE)
        if nonlocal_c_threshold is not None:
            ax.axvline(nonlocal_c_threshold, gid="threshold_c_buckling_nonlocal", zorder=1, color="0.35",
                       linestyle=":", linewidth=1.2)
        ax.set_ylabel(label)
    if thermal is not None and len(thermal):
        for _, row in thermal.sort_values("lp_over_l").iterrows():
            for ax, key, gid in ((axes[0], "max_energy_per_turn", "thermal_energy"),
                                 (axes[1], "min_omega_per_turn", "thermal_omega")):
                ax.axhline(row[key], color="0.6", linestyle="-.", linewidth=0.9, gid=gid, zorder=1)
                ax.text(0.005, row[key], f"thermal, lp/L = {row['lp_over_l']:g}", transform=ax.get_yaxis_transform(),
                        fontsize=6, color="0.4", va="bottom", ha="left")
    for key, value in thresholds.items():
        name = "C" if key == "c_buckling" else "U"
        axes[0].text(value, 1.01, f"{name} {value:.0f}", transform=axes[0].get_xaxis_transform(),
                     ha="left" if key == "c_buckling" else "center", va="bottom", fontsize=7)
    if nonlocal_c_threshold is not None:
        axes[0].text(nonlocal_c_threshold, 1.01, f"C (non-local) {nonlocal_c_threshold:.0f}",
                     transform=axes[0].get_xaxis_transform(), ha="right", va="bottom", fontsize=7, color="0.35")
    from matplotlib.ticker import FuncFormatter

    axes[0].yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))  # 30, not 3x10^1
    axes[0].yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if str(f"{v:g}")[0] in "25" else ""))
    axes[2].axhline(np.pi, color="grey", linestyle=":", linewidth=1.0, gid="delta_chi_pi")
    axes[2].set_ylim(-0.1, 3.6)
    axes[1].set_ylim(-0.05, 1.05)
    axes[2].set_xlabel(r"$\bar\mu / c$")
    if xlim is not None:
        axes[2].set_xlim(*xlim)
    drawn = {r: True for r in REGIME_STYLES if r in drawn}
    extra = []
    if len(sims):
        extra.append(Line2D([], [], color="0.3", marker="o", markerfacecolor="none", linewidth=1.2,
                            label="simulations: median and IQR\nper grid point and regime"
                                  + (f"\n(lp/L = {', '.join(f'{v:g}' for v in lp_values)}, left to right)"
                                     if len(lp_values) > 1 else "")))
    if thermal is not None and len(thermal):
        extra.append(Line2D([], [], color="0.6", linestyle="-.", linewidth=0.9,
                            label="thermal max E / min omega\nof a turn at the optical resolution"))
    axes[0].legend(handles=_legend_handles(drawn, set(turns["source"].astype(str)), extra), fontsize=7,
                   loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return fig


def observables_figure(frames: pd.DataFrame, *, title: str = "", time_column: str = "time_s",
                       filament: int = 0, length_unit: str = "um"):
    """Omega, chi, E and L_ee/L of one filament against time (cf. Fig. 2 of the paper).

    ``actintrack process`` saves it as ``<stem>_observables.png``. Frames
    whose status is not ``ok`` break the lines (no made-up values) and are
    marked by grey bars.

    Parameters
    ----------
    frames : DataFrame
        A frames table (``frame``, ``filament``, ``status``, ``omega``,
        ``chi_rad``, ``energy``, ``length_<unit>``, ``end_to_end_<unit>``).
    title : str
        Figure title.
    time_column : str
        ``time_s``; when it is all NaN the frame index is used instead.
    filament : int
        Which filament (0 = filament of interest).
    length_unit : str
        ``um`` or ``px``: which length columns the table has.

    Returns
    -------
    matplotlib.figure.Figure
        Four panels sharing the time axis; save with ``fig.savefig(path)``.
    """
    rows = frames[frames["filament"] == filament].sort_values("frame")
    if time_column in rows and np.isfinite(rows[time_column].to_numpy(dtype=float)).any():
        t = rows[time_column].to_numpy(dtype=float)
        t_label = "time (s)"
    else:
        t = rows["frame"].to_numpy(dtype=float)
        t_label = "frame"
    ok = (rows["status"] == "ok").to_numpy()
    omega = np.where(ok, rows["omega"].to_numpy(dtype=float), np.nan)
    chi = np.where(ok, np.degrees(rows["chi_rad"].to_numpy(dtype=float)), np.nan)
    # chi wraps at +-90 deg: break the line there instead of drawing a jump across the panel.
    chi_line = chi.copy()
    jumps = np.flatnonzero(np.abs(np.diff(chi)) > 90) + 1
    if jumps.size:
        chi_line = np.insert(chi_line, jumps, np.nan)
        t_chi = np.insert(t, jumps, np.nan)
    else:
        t_chi = t
    energy = np.where(ok, rows["energy"].to_numpy(dtype=float), np.nan)
    length = rows[f"length_{length_unit}"].to_numpy(dtype=float)
    ree = rows[f"end_to_end_{length_unit}"].to_numpy(dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(ok, ree / length, np.nan)

    # A fixed layout: constrained_layout costs more than the rest of the figure.
    fig = Figure(figsize=(7.0, 8.0))
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.07, top=0.94, hspace=0.12)
    axes = fig.subplots(4, 1, sharex=True)
    # Plain Unicode labels: mathtext would cost more than the rest of the figure.
    series = [(omega, "\u03c9", (0, 1.05)), (chi, "\u03c7 (deg)", (-95, 95)),
              (energy, "E (B/L)", None), (ratio, "L_ee / L", (0, 1.05))]
    for k, (ax, (values, label, limits)) in enumerate(zip(axes, series)):
        if k == 1:
            ax.plot(t_chi, chi_line, "-", color="tab:blue", lw=1.0)
        else:
            ax.plot(t, values, "-", color="tab:blue", lw=1.0)
        ax.plot(t, values, ".", color="tab:blue", ms=3)
        ax.set_ylabel(label)
        if limits:
            ax.set_ylim(*limits)
        if (~ok).any():
            ax.vlines(t[~ok], 0, 1, transform=ax.get_xaxis_transform(), colors="0.85", lw=0.8, zorder=0)
    # Few ticks: rendering tick labels is most of the figure's cost (it is drawn for every movie).
    for ax, ticks in zip(axes, ([0, 0.5, 1], [-90, -45, 0, 45, 90], None, [0, 0.5, 1])):
        if ticks is None:
            ax.yaxis.set_major_locator(MaxNLocator(4))
        else:
            ax.set_yticks(ticks)
    axes[-1].xaxis.set_major_locator(MaxNLocator(6))
    axes[-1].set_xlabel(t_label)
    n_ok = int(ok.sum())
    fig.suptitle(f"{title}  filament {filament}: {n_ok}/{len(rows)} frames ok (grey: not ok)",
                 fontsize=10)
    return fig
