"""The report of ``actintrack compare``: the figures of Liu et al. (PNAS 2018) for one movie.

:func:`write_movie_report` (a movie against its matched simulations) and
:func:`write_tables_report` (any frames tables): a strip of experiment frames
beside rendered simulation shapes at the same phase (Fig. 1), the four
observables against strain with the seeds' spread (Fig. 2), the point on the
phase chart with the theory lines (Fig. 4), the turns, the scores and the
verdict, on :mod:`pipelines.html`. Figures are drawn on
:class:`matplotlib.figure.Figure` objects (no pyplot state). It reads the
comparison (:mod:`pipelines.compare_scores`, :mod:`pipelines.compare_matching`)
and is imported by :mod:`pipelines.compare`, never the other way round.
See docs/reports.md.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from .html import HtmlReport, Section, format_value, save_figure, value_with_error

__all__ = ["observables_figure", "phase_chart_figure", "strip_figure", "write_movie_report", "write_tables_report"]


# ---------------------------------------------------------------- comparison figures
_OBS_ORDER = ("omega", "chi_rad", "energy", "lee")


_OBS_AXIS = {"omega": r"$\omega$", "chi_rad": r"$\chi$ (rad)", "energy": r"$E$ ($B/L$)",
             "lee": r"$L_\mathrm{ee}/L$"}


def _new_figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def _break_wraps(x: np.ndarray, y: np.ndarray, *others, jump: float = np.pi / 2):
    """Insert NaN where an axis angle ``y`` wraps (in ``x``, ``y`` and ``others`` alike),
    so that lines and bands are not drawn across the plot."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    arrays = [x, y, *(np.asarray(o, dtype=float) for o in others)]
    if y.size < 2:
        return tuple(arrays)
    cut = np.nonzero(np.abs(np.diff(y)) > jump)[0] + 1
    return tuple(np.insert(a, cut, np.nan) for a in arrays)


def observables_figure(comparison, *, clock_label: str | None = None, title: str | None = None):
    """Fig. 2 style: omega, chi, E and L_ee/L against aligned strain.

    The reference (experiment) as symbols, each member (simulation seed) as
    a thin line, their mean as a thick line with a band of one standard
    deviation (the seeds' spread).
    """
    series = comparison.series
    members = comparison.members
    fig = _new_figure(7.2, 8.6)
    axes = fig.subplots(4, 1, sharex=True)
    colors = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"]
    x_ref = series["aligned_strain"].to_numpy(dtype=float)
    lo = np.nanmin(x_ref)
    hi = np.nanmax(x_ref)
    pad = 0.05 * (hi - lo if hi > lo else 1.0)
    for ax, name in zip(axes, _OBS_ORDER):
        for k, (label, piece) in enumerate(members.groupby("member", sort=False)):
            piece = piece.sort_values("aligned_strain")
            x, y = piece["aligned_strain"].to_numpy(float), piece[name].to_numpy(float)
            inside = (x >= lo - pad) & (x <= hi + pad)
            x, y = x[inside], y[inside]
            if name == "chi_rad":
                x, y = _break_wraps(x, y)
            ax.plot(x, y, lw=0.8, alpha=0.55, color=colors[k % len(colors)],
                    label=f"{label}" if name == "omega" else None)
        mean = series[f"{name}_mean"].to_numpy(float)
        sd = series[f"{name}_sd"].to_numpy(float)
        xm, ym = _break_wraps(x_ref, mean) if name == "chi_rad" else (x_ref, mean)
        ax.plot(xm, ym, lw=2.0, color="#333399", label="simulation mean" if name == "omega" else None)
        if name == "chi_rad":
            xb, mb, sb = _break_wraps(x_ref, mean, sd)
        else:
            xb, mb, sb = x_ref, mean, sd
        ax.fill_between(xb, mb - sb, mb + sb, color="#333399", alpha=0.15, lw=0,
                        label="± 1 sd of the seeds" if name == "omega" else None)
        ax.plot(x_ref, series[name].to_numpy(float), "o", ms=3.2, mfc="none", mec="black", mew=0.9,
                label=comparison.reference_label if name == "omega" else None)
        ax.set_ylabel(_OBS_AXIS[name])
        ax.grid(alpha=0.25)
        s = comparison.scores[name]
        ax.text(0.99, 0.04, f"score {s.score:.2f}" if math.isfinite(s.score) else "score n/a",
                transform=ax.transAxes, ha="right", va="bottom", fontsize=8,
                color="#157a2e" if s.passed else "#b3261e")
    axes[1].set_ylim(-np.pi / 2 - 0.1, np.pi / 2 + 0.1)
    axes[1].set_yticks([-np.pi / 2, -np.pi / 4, 0, np.pi / 4, np.pi / 2])
    axes[1].set_yticklabels([r"$-\pi/2$", r"$-\pi/4$", "0", r"$\pi/4$", r"$\pi/2$"])
    axes[0].set_ylim(-0.03, 1.05)
    axes[3].set_ylim(-0.03, 1.05)
    axes[-1].set_xlim(lo - pad, hi + pad)
    clock = clock_label or ("strain from the aligned event" if comparison.clock == "strain"
                            else "time from the aligned event (s)")
    axes[-1].set_xlabel(clock)
    axes[0].legend(fontsize=7, ncol=4, loc="lower left", bbox_to_anchor=(0.0, 1.02), frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def phase_chart_figure(points, c: float | None = None, title: str | None = None, sim_offset: float = 1.2):
    """Phase chart in (mubar/c, lp/L) with the theory lines (Fig. 4 style), by :func:`actintrack.plots.phase_chart`.

    Parameters
    ----------
    points : list of dict
        Each with ``mubar_over_c``, ``lp_over_l``, ``regimes`` (a list: one
        marker per regime present, ``unclassified`` when empty), ``source``
        (``experiment``: filled, ``simulation``: open) and optional
        ``mubar_over_c_err``, ``lp_over_l_err`` (drawn as error bars).
    c : float, optional
        Slenderness of the theory lines (None: their large-c limits).
    sim_offset : float
        Simulation points are drawn at ``lp/L * sim_offset`` so that they do
        not hide the experiment they were matched to (the caption says so).
    """
    from actintrack.plots import phase_chart

    rows = []
    for p in points:
        regimes = list(p.get("regimes") or []) or ["unclassified"]
        y = p["lp_over_l"] * (sim_offset if p.get("source") == "simulation" else 1.0)
        for regime in regimes:
            rows.append({"mubar_over_c": p["mubar_over_c"], "lp_over_l": y, "regime": regime,
                         "source": p.get("source", "experiment")})
    turns = pd.DataFrame(rows)
    from actintrack.plots import theory_thresholds

    xs = [p["mubar_over_c"] for p in points if math.isfinite(p["mubar_over_c"]) and p["mubar_over_c"] > 0]
    ys = [p["lp_over_l"] for p in points if math.isfinite(p["lp_over_l"]) and p["lp_over_l"] > 0]
    lines = list(theory_thresholds(c).values())
    # a window around the points that always shows both theory lines
    xlim = (min([0.4 * min(lines)] + [0.3 * x for x in xs]), max([2.5 * max(lines)] + [3.0 * x for x in xs]))
    ylim = (min([0.5] + [0.4 * y for y in ys]), max([5.0] + [2.5 * sim_offset * y for y in ys]))
    fig = phase_chart(turns=turns, c=c, xlim=xlim, ylim=ylim, yscale="log")
    ax = fig.axes[0]
    for collection in ax.collections:  # markers large enough to read a single point
        collection.set_sizes([110.0])
    from matplotlib.ticker import FuncFormatter

    def plain(v, _pos):
        return f"{v:g}" if v > 0 else ""

    def twos_and_fives(v, _pos):  # label 2 and 5 between decades, as on log paper
        if v <= 0:
            return ""
        lead = round(v / 10 ** math.floor(math.log10(v) + 1e-9))
        return f"{v:g}" if lead in (2, 5) else ""

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(FuncFormatter(plain))
        axis.set_minor_formatter(FuncFormatter(twos_and_fives))
    for p in points:
        xerr, yerr = p.get("mubar_over_c_err"), p.get("lp_over_l_err")
        if (xerr and math.isfinite(xerr)) or (yerr and math.isfinite(yerr)):
            ax.errorbar([p["mubar_over_c"]], [p["lp_over_l"]], xerr=[[xerr or 0.0]], yerr=[[yerr or 0.0]],
                        fmt="none", ecolor="black", elinewidth=1.0, capsize=3, zorder=2)
    ax.grid(alpha=0.25)
    if title:
        ax.set_title(title, fontsize=10)
    return fig


def _closest_member(comparison) -> str:
    """The member whose aligned omega and L_ee/L are nearest the reference's (RMS)."""
    series, members = comparison.series, comparison.members
    x = series["aligned_strain"].to_numpy(float)
    best, best_cost = None, math.inf
    for label, piece in members.groupby("member", sort=False):
        piece = piece.sort_values("aligned_strain")
        px = piece["aligned_strain"].to_numpy(float)
        cost, n = 0.0, 0
        for name in ("omega", "lee"):
            inside = (x >= px[0]) & (x <= px[-1])
            if not np.any(inside):
                continue
            d = series[name].to_numpy(float)[inside] - np.interp(x[inside], px, piece[name].to_numpy(float))
            cost += float(np.nanmean(d**2))
            n += 1
        if n and cost / n < best_cost:
            best, best_cost = label, cost / n
    return best if best is not None else comparison.member_labels[0]


def _strip_phases(comparison, n_phases: int) -> np.ndarray:
    """Aligned strains of the strip's columns: across the aligned event (or the whole series)."""
    align = comparison.alignment
    series = comparison.series
    x = series["aligned_strain"].to_numpy(float)
    ref = align.iloc[0]
    lo, hi = float(np.nanmin(x)), float(np.nanmax(x))
    if ref["aligned"] and comparison.reference_turns is not None and not comparison.reference_turns.empty:
        turns = comparison.reference_turns
        frames = series["frame"].to_numpy(int)
        # the turn's event window around the aligned event, in aligned strain
        for _, t in turns.iterrows():
            a = t.get("event_frame_start")
            b = t.get("event_frame_end")
            if a is None or b is None or not (np.isfinite(a) and np.isfinite(b)):
                continue
            xa = x[np.searchsorted(frames, int(a), side="left").clip(0, len(x) - 1)]
            xb = x[np.searchsorted(frames, int(b), side="left").clip(0, len(x) - 1)]
            if xa <= 0 <= xb or abs(xa) < 1e-9 or abs(xb) < 1e-9:
                width = xb - xa
                lo, hi = max(lo, xa - 0.15 * width), min(hi, xb + 0.15 * width)
                break
    return np.linspace(lo, hi, n_phases)


def strip_figure(comparison, reference_shape, member_shape, *, n_phases: int = 6, reference_image=None,
                 member_image=None, title: str | None = None):
    """Fig. 1 style: the reference's frames beside a member's shapes at the same aligned strain.

    Parameters
    ----------
    comparison : TableComparison
    reference_shape : callable
        ``frame -> (N, 2) centreline in um or None`` for the reference.
    member_shape : callable
        ``(member_label, frame) -> (N, 2) centreline in um or None``.
    n_phases : int
        Number of columns.
    reference_image : callable, optional
        ``(frame, center_xy_um, half_width_um) -> (image, extent)`` for the
        reference's camera image around a point (``extent`` as for imshow, um).
    member_image : callable, optional
        ``(centreline_um, center_xy_um, half_width_um) -> (image, extent)``:
        the member's shape rendered as a camera image.
    """
    series, members = comparison.series, comparison.members
    phases = _strip_phases(comparison, n_phases)
    member = _closest_member(comparison)
    piece = members[members["member"] == member].sort_values("aligned_strain")
    ref_x = series["aligned_strain"].to_numpy(float)
    fig = _new_figure(1.75 * n_phases, 4.2)
    axes = np.atleast_2d(fig.subplots(2, n_phases))
    shapes = []
    for phase in phases:
        i = int(np.nanargmin(np.abs(ref_x - phase)))
        ref_frame = int(series["frame"].iloc[i])
        j = int(np.nanargmin(np.abs(piece["aligned_strain"].to_numpy(float) - ref_x[i])))
        mem_frame = int(piece["frame"].iloc[j])
        shapes.append((ref_x[i], ref_frame, reference_shape(ref_frame),
                       float(piece["aligned_strain"].iloc[j]), mem_frame, member_shape(member, mem_frame)))
    lengths = [float(np.sum(np.hypot(*np.diff(s, axis=0).T))) for _, _, s, *_ in shapes if s is not None]
    half = 0.5 * (max(lengths) if lengths else 10.0) + 0.8
    for col, (xr, fr, r_shape, xm, fm, m_shape) in enumerate(shapes):
        for row, (shape_um, color) in enumerate([(r_shape, "#ffcc00"), (m_shape, "#00e5ff")]):
            ax = axes[row, col]
            ax.set_xticks([])
            ax.set_yticks([])
            if shape_um is None:
                ax.text(0.5, 0.5, "no shape", ha="center", va="center", transform=ax.transAxes, fontsize=8)
                continue
            center = 0.5 * (shape_um.min(axis=0) + shape_um.max(axis=0))
            image = None
            if row == 0 and reference_image is not None:
                image = reference_image(fr, center, half)
            elif row == 1 and member_image is not None:
                image = member_image(shape_um, center, half)
            if image is not None:
                img, extent = image
                lo_v, hi_v = np.percentile(img, [1, 99.8])
                ax.imshow(img, cmap="gray", extent=extent, origin="upper", vmin=lo_v, vmax=max(hi_v, lo_v + 1),
                          interpolation="nearest")
                ax.plot(shape_um[:, 0], shape_um[:, 1], "-", color=color, lw=1.0, alpha=0.9)
            else:
                ax.set_facecolor("#111")
                ax.plot(shape_um[:, 0], shape_um[:, 1], "-", color=color, lw=2.0)
            ax.set_xlim(center[0] - half, center[0] + half)
            ax.set_ylim(center[1] - half, center[1] + half)
            ax.set_aspect("equal")
            ax.set_title(f"{xr if row == 0 else xm:+.2f}", fontsize=8)
            if col == 0:
                ax.set_ylabel(comparison.reference_label if row == 0 else f"simulation ({member})", fontsize=8)
        if col == 0:
            # scale bar of 1 um in the first reference panel
            ax0 = axes[0, 0]
            x0, x1 = ax0.get_xlim()
            y0, y1 = ax0.get_ylim()
            ax0.plot([x0 + 0.08 * (x1 - x0), x0 + 0.08 * (x1 - x0) + 1.0], [y0 + 0.08 * (y1 - y0)] * 2, color="white",
                     lw=2.5)
            ax0.text(x0 + 0.08 * (x1 - x0) + 0.5, y0 + 0.12 * (y1 - y0), "1 µm", color="white", ha="center",
                     va="bottom", fontsize=7)
    fig.suptitle(title or "aligned strain of each column (reference above, simulation below)", fontsize=9)
    return fig


# ---------------------------------------------------------------- comparison report
def _centerline_lookup(centerlines: pd.DataFrame | None):
    if centerlines is None or centerlines.empty:
        return lambda frame: None
    df = centerlines
    if "filament" in df:
        df = df[df["filament"] == 0]
    groups = {int(f): g.sort_values("point")[["x_um", "y_um"]].to_numpy(float) for f, g in df.groupby("frame")}
    return lambda frame: groups.get(int(frame))


def _turns_verdict_section(section: Section, verdict):
    """The experiment's turns against the ensemble's (:mod:`pipelines.compare_verdict`)."""
    section.verdict(f"turns: {verdict.reason}", {"agree": "good", "disagree": "bad"}.get(verdict.verdict, "neutral"))
    table = verdict.observables_table()
    if table.empty:
        return
    section.table(table,
                  caption=f"Turns: {verdict.n_experiment_turns} experimental against {verdict.n_ensemble_turns} "
                          f"simulated turns of {verdict.n_members} runs over the movie's strain window "
                          "(ensemble quantiles, permutation p-values)")


def _scores_section(section: Section, comparison):
    scores = comparison.scores_table()
    section.verdict(comparison.verdict_line, {"agree": "good", "disagree": "bad"}.get(comparison.verdict, "neutral"))
    section.table(scores, caption="Agreement per observable (score = RMS difference after alignment in units "
                                  "of the seeds' spread, floor included)",
                  formats={"score": "{:.2f}", "leave_one_out": "{:.2f}", "coverage": "{:.0%}",
                           "agree_score": "{:g}"},
                  cell_class=lambda c, v: ("pass" if v else "fail") if c == "passed" else None)
    loo = scores["leave_one_out"].to_numpy(float)
    if np.any(np.isfinite(loo)):
        section.text("leave_one_out: the median score of each simulation against the others, at the same "
                     "aligned strains: the level that a run of the model itself reaches.", css_class="note")
    section.text(f"Verdict rule: agree when every observable scores at most {comparison.params.agree_score:g}; "
                 f"inconclusive when fewer than {comparison.params.min_samples} samples or "
                 f"{100 * comparison.params.min_coverage:.0f} % of the reference are covered by the simulations. "
                 "Floors (measurement resolution): "
                 f"omega {comparison.params.omega_floor:g}, chi {comparison.params.chi_floor_rad:g} rad, "
                 f"E {comparison.params.energy_floor:g} + {100 * comparison.params.energy_rel_floor:g} %, "
                 f"L_ee/L {comparison.params.lee_floor:g}.", css_class="note")


def _alignment_section(section: Section, comparison):
    section.text("Strain is the common clock. Each series is aligned on a turn event: flips (tumble, C) at "
                 "the strain where the axis crosses the gradient direction, folds without a flip (U, S) at "
                 "the minimum of L_ee/L. The reference uses its first complete event; each simulation its "
                 "event of the same kind that best covers the reference. Series without an event are "
                 "aligned at their start. E is compared as measured (simulations at the optical resolution).")
    section.table(comparison.alignment, caption="Alignment", formats={"reference_strain": "{:.3f}",
                                                                      "offset": "{:.3f}",
                                                                      "energy_baseline": "{:.3g}"})


_TURN_COLUMNS = ["source", "turn", "regime", "complete", "strain_start", "strain_end", "max_energy", "min_omega",
                 "delta_chi_rad", "phi_rad", "fold_radius_um", "v_snake_um_s", "min_end_to_end_ratio", "reason"]


def _turns_section(section: Section, comparison):
    from .compare_scores import combined_turns, regime_counts

    turns = combined_turns(comparison)
    ref = regime_counts(comparison.reference_turns)
    mem = regime_counts(comparison.member_turns)
    section.text(f"Regimes (complete turns): {comparison.reference_label}: "
                 f"{', '.join(f'{k} x{v}' for k, v in ref.items()) or 'none'}; simulations: "
                 f"{', '.join(f'{k} x{v}' for k, v in mem.items()) or 'none'}.")
    if turns.empty:
        section.text("No turn was found in either series.", css_class="note")
        return
    cols = [c for c in _TURN_COLUMNS if c in turns.columns]
    section.table(turns[cols], caption="Turns of the reference and of every simulation "
                                       "(actintrack.turns.classify_turns; energies in B/L)",
                  sortable=True, formats={"strain_start": "{:.2f}", "strain_end": "{:.2f}"})


def write_movie_report(mc, out_dir, stem: str, n_phases: int = 6, formats=("png", "pdf")) -> dict:
    """Figures (PNG, and PDF for papers) and ``report.html`` of a :class:`pipelines.compare.MovieComparison`.

    ``formats`` must include ``png`` (the report embeds the PNG files).
    Returns {name: path} of the files written.
    """
    formats = _png_first(formats)
    from actintrack import coords
    from actintrack.io import read_movie
    from actintrack.render import RenderParams, photons_per_um_for_snr, render_frame

    out_dir = Path(out_dir)
    comparison = mc.comparison
    matched = mc.matched
    paths = {}
    report = HtmlReport(f"actintrack compare: {mc.movie.name}",
                        subtitle=f"experiment against {len(mc.simulations)} matched simulations "
                                 f"(mubar = {matched.mubar:.4g}, c = {matched.c:.3g}, lp/L = {matched.lp_over_l:.3g})",
                        footer=str(mc.movie))

    # --- verdict first: the combined one, then the curves' and the turns' parts
    s = report.section("Verdict", "verdict")
    tv = getattr(mc, "turns_verdict", None)
    if tv is not None:
        s.verdict(f"{mc.verdict.upper()} overall (curves: {comparison.verdict}, turns: {tv.verdict}; "
                  "disagree when either disagrees)",
                  {"agree": "good", "disagree": "bad"}.get(mc.verdict, "neutral"))
    _scores_section(s, comparison)
    if tv is not None:
        _turns_verdict_section(s, tv)

    # --- parameters
    s = report.section("Parameters", "parameters")
    from .compare_matching import parameters_table

    ptable = parameters_table(matched)
    ptable["value ± error"] = [value_with_error(v, e) for v, e in zip(ptable["value"], ptable["error"])]
    s.table(ptable[["quantity", "value ± error", "unit"]], caption="Experiment and matched dimensionless numbers "
            "(1-sigma errors, first-order propagation, actintrack.shear)")
    src = matched.shear_source
    shear_text = ("given on the command line" if src.get("kind") == "given" else
                  f"du/dy of the duct flow at y = {src.get('y_um')} um (W = {src.get('width_um')} um, "
                  f"H = {src.get('height_um')} um, z = {src.get('z_um')} um, Q = {src.get('flow_rate_nl_s')} nL/s; "
                  f"u = {src.get('velocity_um_s', float('nan')):.4g} um/s there)")
    sim0 = mc.simulations[0]["params"] if mc.simulations else None
    info = mc.simulations[0]["info"] if mc.simulations else {}
    kv = [("shear rate", shear_text),
          ("L measured over", f"{matched.length_n_frames} ok frames (median)"),
          ("expected regime (theory at this c)", matched.expected_regime),
          ("experiment mirrored (negative shear rate)", "yes" if mc.mirrored else "no"),
          ("simulations", f"{len(mc.simulations)} seeds {[x['seed'] for x in mc.simulations]}"),
          ]
    if sim0 is not None:
        kv += [("simulation points N", sim0.n_points), ("mobility", sim0.mobility),
               ("duration (strain)", f"{sim0.total_duration:g}"),
               ("initial state", f"thermal shape at lp/L, axis at {sim0.initial_angle_deg:.1f} deg "
                                 "(the experiment's first ok frame)" if sim0.initial_equilibrium else
                f"straight at {sim0.initial_angle_deg:.1f} deg"),
               ("time step (strain)", format_value(info.get("dt_strain"), "{:.3g}")),
               ("scheme", info.get("scheme", ""))]
    s.key_values(kv)

    # --- Fig. 1: strip
    s = report.section("Snapshots", "snapshots")
    cal = mc.process_meta.get("calibration", {})
    pixel = float(cal.get("pixel_size_um") or 0.103)
    matrix = np.array(mc.process_meta.get("coordinate_frame", {}).get("matrix_image_lab_to_output",
                                                                      [[1.0, 0.0], [0.0, 1.0]]), dtype=float)
    mirror = np.diag([1.0, -1.0]) if mc.mirrored else np.eye(2)
    # comparison frame (possibly mirrored output frame) -> image lab frame: undo the mirror, then out -> lab
    to_lab = lambda r: (np.asarray(r, float) @ mirror) @ matrix  # noqa: E731
    exp_lines = _centerline_lookup(mc.experiment_centerlines)
    sim_lines = {sim["label"]: _centerline_lookup(sim["centerlines"]) for sim in mc.simulations}

    def ref_shape(frame):
        r = exp_lines(frame)
        return None if r is None else to_lab(r)

    def mem_shape(label, frame):
        r = sim_lines[label](frame)
        if r is None:
            return None
        r = to_lab(r)
        return r

    movie = None
    options = getattr(mc, "movie_options", {}) or {}
    try:
        movie = read_movie(mc.movie, pixel_size=options.get("pixel_size"),
                           frame_interval=options.get("frame_interval"), channel=options.get("channel"),
                           z=options.get("z"))
    except Exception as exc:  # noqa: BLE001 - without the images the strip draws the shapes alone
        movie = None
        # ... and says why, in the report and in the comparison's meta.json (report_notes)
        reason = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:300]
        if getattr(mc, "report_notes", None) is not None:
            mc.report_notes["movie_images"] = reason
    render_params = RenderParams(pixel_size_um=pixel, shape=(8, 8))
    photons = photons_per_um_for_snr(10.0, render_params)

    def ref_image(frame, center, half):
        if movie is None:
            return None
        image = np.asarray(movie[int(frame)], dtype=float)
        ny, nx = image.shape
        rc = coords.um_to_px(np.asarray(center).reshape(1, 2), pixel, ny)[0]
        h = int(math.ceil(half / pixel)) + 1
        r0, r1 = max(int(round(rc[0])) - h, 0), min(int(round(rc[0])) + h + 1, ny)
        c0, c1 = max(int(round(rc[1])) - h, 0), min(int(round(rc[1])) + h + 1, nx)
        crop = image[r0:r1, c0:c1]
        # extent in lab um: columns -> x, rows -> y (row r0 is the top, highest y)
        extent = [(c0 - 0.5) * pixel, (c1 - 0.5) * pixel, (ny - 1 - (r1 - 1) - 0.5) * pixel, (ny - 1 - r0 + 0.5) * pixel]
        return crop, extent

    def mem_image(shape_um, center, half):
        n = 2 * int(math.ceil(half / pixel)) + 1
        params = RenderParams(pixel_size_um=pixel, shape=(n, n), photons_per_um=photons)
        origin = (center[0] - (n - 1) / 2 * pixel, center[1] - (n - 1) / 2 * pixel)
        img = render_frame(shape_um, params, np.random.default_rng(0), origin_um=origin)
        extent = [origin[0] - 0.5 * pixel, origin[0] + (n - 0.5) * pixel, origin[1] - 0.5 * pixel,
                  origin[1] + (n - 0.5) * pixel]
        return img.astype(float), extent

    try:
        fig = strip_figure(comparison, ref_shape, mem_shape, n_phases=n_phases, reference_image=ref_image,
                           member_image=mem_image,
                           title="aligned strain of each column; top: movie with the reconstructed centreline "
                                 "(yellow); bottom: simulation rendered by actintrack.render (cyan: its centreline)")
    finally:
        if movie is not None:
            movie.close()
    paths.update({f"strip_{k}": v for k, v in save_figure(fig, out_dir, f"{stem}_compare_strip", formats).items()})
    s.figure(paths["strip_png"], caption="Fig. 1 style: frames of the movie (top) with the reconstructed "
             "centreline beside the closest simulation (bottom) rendered with the same pixel size, a Gaussian "
             "PSF of 1.3 px and a peak SNR of 10, at the same strain from the aligned event.")
    if movie is None:
        s.text(f"The movie's frames are not shown (only the centrelines): it could not be read again "
                    f"({reason}).")

    _common_sections(report, mc.comparison, out_dir, stem, paths, formats,
                     phase_points=_phase_points(mc), c=matched.c)
    files = report.section("Files", "files")
    files.table(pd.DataFrame({"output": list(paths) + ["tables"],
                              "file": [Path(p).name for p in paths.values()] +
                                      [f"{stem}_compare_*.csv, simulations/*.csv, {stem}_frames.csv"]}),
                caption="Written in the output folder")
    paths["report"] = report.write(out_dir / "report.html")
    return paths


def _phase_points(mc) -> list:
    from .compare_scores import regime_counts

    m = mc.matched
    return [
        {"mubar_over_c": m.mubar_over_c, "lp_over_l": m.lp_over_l, "mubar_over_c_err": m.mubar_over_c_err,
         "lp_over_l_err": m.lp_over_l_err, "regimes": list(regime_counts(mc.comparison.reference_turns)),
         "source": "experiment"},
        {"mubar_over_c": m.mubar_over_c, "lp_over_l": m.lp_over_l,
         "regimes": list(regime_counts(mc.comparison.member_turns)), "source": "simulation"},
    ]


def _png_first(formats) -> tuple:
    formats = tuple(dict.fromkeys(str(f).lower().lstrip(".") for f in formats))
    if "png" not in formats:
        raise ValueError("formats: the report embeds PNG figures; include 'png'")
    return formats


def _common_sections(report: HtmlReport, comparison, out_dir: Path, stem: str, paths: dict, formats, *,
                     phase_points=None, c=None):
    s = report.section("Observables against strain", "observables")
    fig = observables_figure(comparison)
    paths.update({f"observables_{k}": v for k, v in save_figure(fig, out_dir, f"{stem}_compare_observables", formats).items()})
    s.figure(paths["observables_png"], caption="Fig. 2 style: the reference as symbols; every simulation seed "
             "as a thin line, their mean as a thick line and the seeds' spread (± 1 sd) as a band; the simulations' E "
             "is at the optical resolution, on the movie's scale.")
    s = report.section("Alignment", "alignment")
    _alignment_section(s, comparison)
    s = report.section("Turns and regimes", "turns")
    _turns_section(s, comparison)
    if phase_points:
        s = report.section("Phase chart", "phase-chart")
        fig = phase_chart_figure(phase_points, c=c)
        paths.update({f"phase_chart_{k}": v for k, v in save_figure(fig, out_dir, f"{stem}_compare_phase_chart", formats).items()})
        s.figure(paths["phase_chart_png"], caption="Fig. 4 style (actintrack.plots.phase_chart): the experiment "
                 "(filled, one marker per regime its turns took, with 1-sigma error bars) and its simulations "
                 "(open, drawn 20 % higher in lp/L so that they stay visible; they were run at the experiment's lp/L) in (mubar/c, lp/L), with the "
                 "C-buckling threshold (linear stability) and the U-turn threshold (J-shape model) at this c.")


def write_tables_report(comparison, out_dir, stem: str, *, title: str | None = None,
                        reference_centerlines=None, member_centerlines=None, n_phases: int = 6,
                        formats=("png", "pdf")) -> dict:
    """Figures and ``report.html`` of :func:`pipelines.compare.compare_tables` (no movie, no matched numbers).

    The strip shows drawn centrelines when centrelines are given.
    """
    formats = _png_first(formats)
    out_dir = Path(out_dir)
    paths = {}
    report = HtmlReport(title or f"actintrack compare: {comparison.reference_label} against "
                                 f"{', '.join(comparison.member_labels)}",
                        subtitle="two frames tables compared (no movie)")
    s = report.section("Verdict", "verdict")
    _scores_section(s, comparison)
    if len(comparison.member_labels) == 1:
        s.text("One table compared: there is no ensemble spread, so the scores are differences in units of the "
               "measurement floors.", css_class="note")
    if reference_centerlines is not None and member_centerlines is not None:
        s = report.section("Snapshots", "snapshots")
        ref_lookup = _centerline_lookup(reference_centerlines)
        mem_lookup = {lab: _centerline_lookup(c) for lab, c in zip(comparison.member_labels, member_centerlines)}
        fig = strip_figure(comparison, ref_lookup, lambda lab, f: mem_lookup[lab](f), n_phases=n_phases)
        paths.update({f"strip_{k}": v for k, v in save_figure(fig, out_dir, f"{stem}_compare_strip", formats).items()})
        s.figure(paths["strip_png"], caption="Shapes of the reference (top) and of the closest compared series "
                 "(bottom) at the same strain from the aligned event.")
    _common_sections(report, comparison, out_dir, stem, paths, formats)
    paths["report"] = report.write(out_dir / "report.html")
    return paths
