"""Figures (actintrack.plots): the phase chart and the order-parameter figure."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PathCollection
from matplotlib.colors import to_rgba

from actintrack import plots
from actintrack.errors import ActintrackError
from actintrack import theory


def _turns():
    """Nine turns: 3 tumbles, 2 C, 2 U (one simulated), 1 S (simulated), 1 unclassified."""
    return pd.DataFrame({
        "mubar_over_c": [100.0, 150.0, 200.0, 500.0, 900.0, 3000.0, 8000.0, 2e4, 1600.0],
        "lp_over_l": [3.0, 2.0, 1.0, 2.5, 1.5, 0.8, 1.2, 0.9, 1.1],
        "regime": ["tumble", "tumble", "tumble", "C", "C", "U", "U", "S", "unclassified"],
        "source": ["experiment"] * 6 + ["simulation", "simulation", "experiment"],
        "max_energy": [0.5, 0.6, 0.4, 20.0, 25.0, 60.0, 55.0, 120.0, 40.0],
        "min_omega": [0.95, 0.9, 0.93, 0.6, 0.55, 0.3, 0.32, 0.2, 0.5],
        "delta_chi_rad": [np.pi, np.pi, 3.1, np.pi, 3.1, 1.0, 0.9, 0.7, 2.0],
    })


def _threshold_x(ax, gid):
    lines = [ln for ln in ax.get_lines() if ln.get_gid() == gid]
    assert len(lines) == 1
    return float(lines[0].get_xdata()[0])


def _points(ax):
    return sum(len(c.get_offsets()) for c in ax.collections if isinstance(c, PathCollection))


def test_phase_chart_lines_points_and_legend(tmp_path):
    turns = _turns()
    fig = plots.phase_chart(turns=turns)
    ax = fig.axes[0]
    # the lines sit at the thresholds computed by actintrack.theory (large-c limits by default)
    assert _threshold_x(ax, "threshold_c_buckling") == pytest.approx(theory.c_mode_threshold())
    assert _threshold_x(ax, "threshold_c_buckling") == pytest.approx(306.4, abs=0.05)
    assert _threshold_x(ax, "threshold_u_turn") == pytest.approx(theory.uturn_threshold_mubar_over_c())
    assert ax.get_xscale() == "log"
    assert _points(ax) == len(turns)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["tumbling", "C buckling", "U turn", "S turn", "unclassified", "experiments (filled)",
                      "simulations (open)", "theory thresholds"]
    # experiments filled, simulations open
    for collection in ax.collections:
        sim = collection.get_label().endswith("(simulation)")
        face_alpha = to_rgba(collection.get_facecolor()[0])[3] if len(collection.get_facecolor()) else 0.0
        assert (face_alpha == 0.0) == sim
    path = tmp_path / "phase.png"
    fig.savefig(path, dpi=60)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_phase_chart_at_finite_c_and_on_given_axes():
    from matplotlib.figure import Figure

    fig = Figure()
    ax = fig.add_subplot()
    out = plots.phase_chart(ax=ax, c=14.65, legend=False)
    assert out is fig and ax.get_legend() is None
    assert _threshold_x(ax, "threshold_c_buckling") == pytest.approx(theory.c_mode_threshold(14.65))
    assert _threshold_x(ax, "threshold_u_turn") == pytest.approx(theory.uturn_threshold_mubar_over_c(14.65))
    assert _points(ax) == 0


def test_order_parameter_figure(tmp_path):
    turns = _turns()
    fig = plots.order_parameter_figure(turns)
    assert len(fig.axes) == 3
    for ax in fig.axes:
        assert _points(ax) == len(turns)
        assert _threshold_x(ax, "threshold_u_turn") == pytest.approx(theory.uturn_threshold_mubar_over_c())
        assert _threshold_x(ax, "threshold_c_buckling") == pytest.approx(theory.c_mode_threshold())
    assert fig.axes[0].get_yscale() == "log"
    assert any(ln.get_gid() == "delta_chi_pi" for ln in fig.axes[2].get_lines())
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels[:5] == ["tumbling", "C buckling", "U turn", "S turn", "unclassified"]
    path = tmp_path / "order.png"
    fig.savefig(path, dpi=50)
    assert path.stat().st_size > 1000


def test_only_regimes_present_are_in_the_legend():
    turns = _turns()
    turns = turns[turns.regime.isin(["tumble", "U"]) & (turns.source == "experiment")]
    labels = [t.get_text() for t in plots.phase_chart(turns=turns).axes[0].get_legend().get_texts()]
    assert labels == ["tumbling", "U turn", "experiments (filled)", "theory thresholds"]


def test_bad_tables_are_refused():
    turns = _turns()
    with pytest.raises(ActintrackError, match="lp_over_l"):
        plots.phase_chart(turns=turns.drop(columns="lp_over_l"))
    with pytest.raises(ActintrackError, match="regime"):
        plots.phase_chart(turns=turns.assign(regime="zigzag"))
    with pytest.raises(ActintrackError, match="source"):
        plots.order_parameter_figure(turns.assign(source="movie"))


def _wedges(ax):
    from matplotlib.patches import Wedge

    return [p for p in ax.get_children() if isinstance(p, Wedge)]


def test_phase_chart_shows_regime_shares_counts_and_the_simulator_threshold():
    # One grid point with 6 tumbles, 3 C and 1 unclassified turn, another with 4 U:
    # a pie per point whose wedges span 360 deg x share, the turn count beside it,
    # experiments (filled) on top, and the non-local threshold as its own labelled line.
    sims = pd.DataFrame({"mubar_over_c": [100.0] * 10 + [1e4] * 4, "lp_over_l": [2.0] * 14,
                         "regime": ["tumble"] * 6 + ["C"] * 3 + ["unclassified"] + ["U"] * 4,
                         "source": "simulation"})
    experiment = pd.DataFrame({"mubar_over_c": [500.0], "lp_over_l": [1.7], "regime": ["C"],
                               "source": "experiment"})
    fig = plots.phase_chart(turns=pd.concat([sims, experiment]), nonlocal_c_threshold=287.0, yscale="log")
    ax = fig.axes[0]
    spans = {}
    for wedge in _wedges(ax):
        regime = wedge.get_gid().removeprefix("share_")
        spans.setdefault(regime, []).append(wedge.theta2 - wedge.theta1)
    assert spans == {"tumble": [pytest.approx(216.0)], "C": [pytest.approx(108.0)],
                     "unclassified": [pytest.approx(36.0)], "U": [pytest.approx(360.0)]}
    texts = {t.get_text() for t in ax.texts}
    assert {"10", "4"} <= texts
    assert _threshold_x(ax, "threshold_c_buckling_nonlocal") == pytest.approx(287.0)
    assert any("non-local" in t and "287" in t for t in texts)
    # one open outline per grid point, one filled marker per experiment turn
    open_, filled = 0, 0
    for collection in ax.collections:
        faces = collection.get_facecolors()
        if len(faces) and faces[0][3] > 0:
            filled += len(collection.get_offsets())
        else:
            open_ += len(collection.get_offsets())
    assert (open_, filled) == (2, 1)


def test_order_parameter_figure_summarises_simulations_per_point_with_the_thermal_level():
    # 5 C turns at one point: one marker at their median, a bar from the 25th to the 75th percentile.
    energies = [2.0, 4.0, 6.0, 8.0, 100.0]
    sims = pd.DataFrame({"mubar_over_c": [600.0] * 5, "lp_over_l": [2.0] * 5, "regime": ["C"] * 5,
                         "source": "simulation", "max_energy": energies, "min_omega": [0.5] * 5,
                         "delta_chi_rad": [3.0] * 5})
    thermal = pd.DataFrame({"lp_over_l": [2.0], "max_energy_per_turn": [5.4], "min_omega_per_turn": [0.78]})
    fig = plots.order_parameter_figure(sims, thermal=thermal)
    ax = fig.axes[0]
    (offsets,) = [c.get_offsets() for c in ax.collections if isinstance(c, PathCollection)]
    assert offsets[0][1] == pytest.approx(np.median(energies))
    (bars,) = [c for c in ax.collections if not isinstance(c, PathCollection)]
    (segment,) = bars.get_segments()
    assert sorted(segment[:, 1]) == pytest.approx([np.percentile(energies, 25), np.percentile(energies, 75)])
    thermal_lines = [ln for ln in ax.get_lines() if ln.get_gid() == "thermal_energy"]
    assert len(thermal_lines) == 1 and thermal_lines[0].get_ydata()[0] == pytest.approx(5.4)
    assert [ln.get_ydata()[0] for ln in fig.axes[1].get_lines() if ln.get_gid() == "thermal_omega"] == [0.78]
