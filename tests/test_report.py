"""Tests of pipelines.report: the generic self-contained HTML builder and the comparison report."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from actintrack.flow import Flow
from pipelines.report import HtmlReport, figure_png, png_data_uri, save_figure, value_with_error

SAMPLE_DATA = Path(__file__).resolve().parents[1] / "sample_data"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _figure():
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 2))
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1])
    return fig


def _data_uris(html: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)]


def _assert_offline(html: str):
    # nothing is fetched: no external images, scripts, style sheets or fonts
    assert not re.search(r'(src|href)\s*=\s*"(https?:)?//', html)
    assert "<link" not in html
    assert not re.search(r"<script[^>]+src=", html)
    assert "@import" not in html and "url(" not in html


def test_report_builder_sections_tables_figures_and_escaping(tmp_path):
    report = HtmlReport("Campaign <1>", subtitle="three & more")
    s = report.section("Summary")
    s.text("a < b")
    s.key_values({"mubar": 1.5e4, "regime": "U"})
    df = pd.DataFrame({"movie": ["a.tif", "<b>.tif"], "mubar": [1234.5678, np.nan], "ok": [True, False]})
    s.table(df, caption="movies", sortable=True, cell_class=lambda c, v: "pass" if c == "ok" and v else None)
    f = report.section("Figures")
    f.figure(_figure(), caption="a line")
    again = report.section("Summary")  # a repeated title gets its own anchor
    path = report.write(tmp_path / "r.html")
    html = path.read_text(encoding="utf-8")
    assert html.startswith("<!DOCTYPE html>")
    assert 'id="summary"' in html and 'id="figures"' in html and f'id="{again.anchor}"' in html
    assert again.anchor == "summary-2"
    assert "Campaign &lt;1&gt;" in html and "a &lt; b" in html and "&lt;b&gt;.tif" in html
    assert "1235" in html  # {:.4g}
    assert '<td class="text pass">yes</td>' in html and '<td class="text">no</td>' in html  # cell_class
    assert 'class="sortable"' in html and "querySelectorAll('table.sortable')" in html
    uris = _data_uris(html)
    assert len(uris) == 1 and uris[0].startswith(PNG_SIGNATURE)
    assert report.n_figures == 1
    _assert_offline(html)


def test_figure_helpers_write_png_and_pdf(tmp_path):
    fig = _figure()
    png = figure_png(fig)
    assert png.startswith(PNG_SIGNATURE)
    assert png_data_uri(png).startswith("data:image/png;base64,")
    paths = save_figure(fig, tmp_path, "f")
    assert paths["png"].read_bytes().startswith(PNG_SIGNATURE)
    assert paths["pdf"].read_bytes().startswith(b"%PDF")
    with pytest.raises(ValueError, match="not PNG"):
        HtmlReport("x").section("s").figure(b"GIF89a")


@pytest.mark.parametrize("value, error, text", [
    (1234.5678, 12.3, "1235 ± 12"),
    (6.0123, 0.5, "6.01 ± 0.50"),
    (2.5e4, 8.1e3, "25000 ± 8100"),
    (9714.0, 3255.0, "9700 ± 3300"),
    (9.71e5, 3.3e5, "(9.7 ± 3.3)e+5"),
    (3.0, float("nan"), "3"),
    (float("nan"), 1.0, "n/a"),
])
def test_value_with_error_rounds_to_the_error(value, error, text):
    assert value_with_error(value, error) == text


SAMPLES = [("tumbling_rod", 2.686), ("c_buckle", 4.523), ("u_turn", 1.0)]


@pytest.fixture(scope="module")
def sample_comparisons(tmp_path_factory):
    from pipelines.compare import compare_movie

    if not (SAMPLE_DATA / "tumbling_rod.tif").exists():
        pytest.skip("sample_data/ is not in this checkout")
    out = {}
    for stem, rate in SAMPLES:
        folder = tmp_path_factory.mktemp(f"report_{stem}")
        # kinematic shapes, not simulations: only the report is checked, with small, fast runs
        formats = ("png", "pdf") if stem == "tumbling_rod" else ("png",)
        out[stem] = compare_movie(SAMPLE_DATA / f"{stem}.tif", flow=Flow(shear_rate_s=rate), seeds=3, n=24, mobility="local",
                                  out=folder, quiet=True, process_options={"overlay": False},
                                  figure_formats=formats)
    return out


EXPECTED_SECTIONS = ("verdict", "parameters", "snapshots", "observables", "alignment", "turns", "phase-chart", "files")


@pytest.mark.parametrize("stem", [s for s, _ in SAMPLES])
def test_report_of_each_sample_movie_has_its_sections_and_embedded_figures(sample_comparisons, stem):
    mc = sample_comparisons[stem]
    html = (mc.out / "report.html").read_text(encoding="utf-8")
    for anchor in EXPECTED_SECTIONS:
        assert f'<section id="{anchor}">' in html, anchor
    uris = _data_uris(html)
    assert len(uris) == 3 and all(u.startswith(PNG_SIGNATURE) for u in uris)  # strip, observables, phase chart
    assert mc.comparison.verdict_line.split(":")[0] in html  # the verdict is shown
    assert "mubar / c" in html and "±" in html  # parameters with uncertainties
    for name in ("omega", "chi_rad", "energy", "lee"):
        assert f"<td class=\"text\">{name}</td>" in html  # one score row per observable
    _assert_offline(html)


def test_sample_report_writes_figures_and_tables_for_papers(sample_comparisons):
    mc = sample_comparisons["tumbling_rod"]
    out = mc.out
    for figure in ("strip", "observables", "phase_chart"):
        assert (out / f"tumbling_rod_compare_{figure}.png").read_bytes().startswith(PNG_SIGNATURE)
        assert (out / f"tumbling_rod_compare_{figure}.pdf").read_bytes().startswith(b"%PDF")
    for table in ("series", "members", "scores", "alignment", "turns", "parameters"):
        df = pd.read_csv(out / f"tumbling_rod_compare_{table}.csv")
        assert len(df) > 0, table
    scores = pd.read_csv(out / "tumbling_rod_compare_scores.csv")
    assert list(scores["observable"]) == ["omega", "chi_rad", "energy", "lee"]
    assert (out / "simulations" / "tumbling_rod_sim0_frames.csv").exists()
    meta = (out / "tumbling_rod_compare_meta.json").read_text()
    assert '"command": "compare"' in meta and "sha256:" in meta
    # the movie is a rigid rod flipping once (truth in sample_data): its turn is a flip, found and aligned
    assert mc.comparison.alignment.iloc[0]["event_kind"] == "flip"
    # L from the image pipeline within 2 % of the rendered 7 um (its accuracy on these movies is ~0.5 %)
    assert mc.matched.length_um == pytest.approx(7.0, rel=0.02)


def test_tables_report_without_centerlines_has_no_snapshot_strip(tmp_path):
    from pipelines.compare import compare_tables
    from pipelines.report import write_tables_report

    truth = pd.read_csv(SAMPLE_DATA / "tumbling_rod_truth_frames.csv") if (SAMPLE_DATA / "tumbling_rod_truth_frames.csv").exists() else None
    if truth is None:
        pytest.skip("sample_data/ is not in this checkout")
    other = truth.copy()
    other["strain"] = other["strain"] + 1.0
    cmp = compare_tables(truth, other, a_label="truth", b_labels=["shifted"])
    paths = write_tables_report(cmp, tmp_path, "truth", formats=("png",))
    html = paths["report"].read_text(encoding="utf-8")
    assert 'id="snapshots"' not in html and 'id="observables"' in html
    assert len(_data_uris(html)) == 1
    assert "no ensemble spread" in html
    with pytest.raises(ValueError, match="png"):
        write_tables_report(cmp, tmp_path, "truth", formats=("pdf",))


def test_report_says_why_the_movie_frames_are_missing(sample_comparisons, tmp_path):
    """When the movie cannot be read again, the strip shows the shapes alone and the report says why
    (and so does the comparison's report_notes, which go into its meta.json)."""
    import dataclasses

    from pipelines.compare_report import write_movie_report

    broken = tmp_path / "c_buckle.tif"
    broken.write_bytes(b"not a tiff")
    mc = dataclasses.replace(sample_comparisons["c_buckle"], movie=broken, report_notes={})
    paths = write_movie_report(mc, tmp_path, "c_buckle", formats=("png",))
    html = paths["report"].read_text(encoding="utf-8")
    assert "could not be read again" in html
    assert "c_buckle.tif" in mc.report_notes["movie_images"]
    assert mc.report_notes["movie_images"].split(":")[0] in html
    # the readable movie's report has no such note
    assert "could not be read again" not in (sample_comparisons["c_buckle"].out / "report.html").read_text()
