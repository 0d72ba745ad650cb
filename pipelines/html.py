"""Self-contained HTML pages: sections, tables, embedded figures, a verdict banner.

:class:`HtmlReport` and :class:`Section` build one offline page (no external
style sheet, script, font or image; sortable tables with a few lines of
inline JavaScript; figures as base64 PNG data URIs), so a report can be
mailed as one file. :func:`figure_png` and :func:`save_figure` turn a
matplotlib figure into PNG bytes or PNG/PDF files. Generic: the comparison
report (:mod:`pipelines.compare_report`) and the campaign report
(:mod:`pipelines.campaign_report`) are built on it, and it imports neither.
See docs/reports.md.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import io
import math
from pathlib import Path

import numpy as np
import pandas as pd

from actintrack import tables

__all__ = ["HtmlReport", "Section", "figure_png", "png_data_uri", "save_figure", "format_value", "value_with_error"]


# ---------------------------------------------------------------- generic layer
_CSS = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; margin: 0 auto; max-width: 1180px;
       padding: 0 24px 48px; color: #1d1d1f; line-height: 1.45; }
header { border-bottom: 2px solid #ddd; margin-bottom: 12px; }
h1 { font-size: 1.6em; margin: 18px 0 4px; }
h2 { font-size: 1.25em; margin-top: 28px; border-bottom: 1px solid #e3e3e3; padding-bottom: 3px; }
h3 { font-size: 1.05em; margin-top: 18px; }
.subtitle { color: #555; margin: 0 0 10px; }
nav { font-size: 0.9em; margin: 8px 0 14px; }
nav a { margin-right: 14px; color: #0b5cad; text-decoration: none; }
.table-wrap { overflow-x: auto; max-width: 100%; }
table { border-collapse: collapse; margin: 8px 0 14px; font-size: 0.88em; }
th, td { border: 1px solid #d7d7d7; padding: 3px 8px; text-align: right; }
th { background: #f3f4f6; }
td.text, th.text { text-align: left; }
table.sortable th { cursor: pointer; }
table.sortable th:hover { background: #e6e9ee; }
caption { caption-side: top; text-align: left; color: #444; padding: 4px 0; font-size: 0.95em; }
figure { margin: 10px 0 18px; }
figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { color: #444; font-size: 0.9em; margin-top: 4px; }
.verdict { padding: 10px 14px; border-radius: 6px; font-weight: 600; margin: 10px 0; }
.verdict.good { background: #e3f5e6; border: 1px solid #7cc58a; }
.verdict.bad { background: #fde8e7; border: 1px solid #e0827c; }
.verdict.neutral { background: #fff6dc; border: 1px solid #e2c265; }
.pass { color: #157a2e; font-weight: 600; }
.fail { color: #b3261e; font-weight: 600; }
.note { color: #555; font-size: 0.9em; }
dl.kv { display: grid; grid-template-columns: max-content auto; gap: 2px 16px; font-size: 0.92em; }
dl.kv dt { color: #555; }
dl.kv dd { margin: 0; }
footer { margin-top: 36px; color: #777; font-size: 0.85em; border-top: 1px solid #eee; padding-top: 8px; }
"""


# Click a header to sort by that column (numbers numerically, NaN last); click again to reverse.
_SORT_JS = """
document.querySelectorAll('table.sortable').forEach(function (table) {
  table.querySelectorAll('th').forEach(function (th, col) {
    th.addEventListener('click', function () {
      var body = table.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      var asc = th.getAttribute('data-order') !== 'asc';
      table.querySelectorAll('th').forEach(function (h) { h.removeAttribute('data-order'); });
      th.setAttribute('data-order', asc ? 'asc' : 'desc');
      function key(row) {
        var cell = row.cells[col], raw = cell.getAttribute('data-value');
        var text = raw !== null ? raw : cell.textContent.trim();
        var num = parseFloat(text);
        return isNaN(num) || !/^[-+]?[0-9.]/.test(text) ? [1, text.toLowerCase()] : [0, num];
      }
      rows.sort(function (a, b) {
        var ka = key(a), kb = key(b);
        if (ka[0] !== kb[0]) return ka[0] - kb[0];
        var r = ka[1] < kb[1] ? -1 : (ka[1] > kb[1] ? 1 : 0);
        return asc ? r : -r;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def format_value(value, float_format: str = "{:.4g}") -> str:
    """Text of a table cell: floats formatted, NaN and None as an empty cell."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return ""
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return float_format.format(v)
    return str(value)


def value_with_error(value: float, error: float | None, digits: int = 2) -> str:
    """``value +- error`` rounded to the error's ``digits`` significant digits."""
    if value is None or not math.isfinite(float(value)):
        return "n/a"
    value = float(value)
    if error is None or not math.isfinite(float(error)) or float(error) <= 0:
        return f"{value:.4g}"
    error = float(error)
    exponent = math.floor(math.log10(error)) - (digits - 1)
    if abs(value) >= 1e5 or abs(value) < 1e-3:
        scale = math.floor(math.log10(abs(value))) if value != 0 else 0
        v, e = value / 10**scale, error / 10**scale
        dec = max(0, -(math.floor(math.log10(e)) - (digits - 1))) if e > 0 else 3
        return f"({v:.{dec}f} ± {e:.{dec}f})e{scale:+d}"
    if exponent > 0:
        q = 10.0**exponent
        return f"{round(value / q) * q:.0f} ± {round(error / q) * q:.0f}"
    dec = -exponent
    return f"{value:.{dec}f} ± {error:.{dec}f}"


def figure_png(fig, dpi: int = 110) -> bytes:
    """PNG bytes of a matplotlib figure."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def png_data_uri(png: bytes) -> str:
    """``data:image/png;base64,...`` for an ``<img src>``."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def save_figure(fig, out_dir, stem: str, formats=("png", "pdf"), dpi: int = 130) -> dict:
    """Save a figure as ``<out_dir>/<stem>.<fmt>`` for each format (atomically); returns {fmt: path}.

    The figures of this module use matplotlib's constrained layout, so no
    ``bbox_inches="tight"`` pass (a second full draw) is needed.
    """
    out_dir = Path(out_dir)
    paths = {}
    for fmt in formats:
        path = out_dir / f"{stem}.{fmt}"
        tables.atomic_write(path, lambda tmp, fmt=fmt: fig.savefig(tmp, format=fmt, dpi=dpi))
        paths[fmt] = path
    return paths


class Section:
    """A part of an :class:`HtmlReport`: a heading and its content, in order."""

    def __init__(self, title: str, anchor: str, level: int = 2):
        self.title = title
        self.anchor = anchor
        self.level = level
        self._parts: list[str] = []
        self.n_figures = 0
        self.n_tables = 0

    def text(self, text: str, css_class: str | None = None) -> "Section":
        """A paragraph of plain text (escaped)."""
        cls = f' class="{html.escape(css_class)}"' if css_class else ""
        self._parts.append(f"<p{cls}>{html.escape(str(text))}</p>")
        return self

    def html(self, raw: str) -> "Section":
        """Raw HTML (the caller escapes what needs escaping)."""
        self._parts.append(raw)
        return self

    def verdict(self, text: str, status: str = "neutral") -> "Section":
        """A coloured banner; ``status`` is ``good``, ``bad`` or ``neutral``."""
        status = status if status in ("good", "bad", "neutral") else "neutral"
        self._parts.append(f'<div class="verdict {status}">{html.escape(text)}</div>')
        return self

    def key_values(self, items, caption: str | None = None) -> "Section":
        """A two-column list of names and values (a dict or (name, value) pairs)."""
        pairs = items.items() if isinstance(items, dict) else items
        body = "".join(f"<dt>{html.escape(str(k))}</dt><dd>{html.escape(format_value(v))}</dd>" for k, v in pairs)
        head = f"<h{self.level + 1}>{html.escape(caption)}</h{self.level + 1}>" if caption else ""
        self._parts.append(f'{head}<dl class="kv">{body}</dl>')
        return self

    def table(self, df: pd.DataFrame, caption: str | None = None, float_format: str = "{:.4g}",
              sortable: bool = False, max_rows: int | None = None, formats: dict | None = None,
              cell_class=None, raw_html_columns=()) -> "Section":
        """A table from a DataFrame.

        Parameters
        ----------
        df : DataFrame
        caption : str, optional
        float_format : str
            Default format of float cells.
        sortable : bool
            Click a header to sort (numbers numerically).
        max_rows : int, optional
            Show at most this many rows (a note says how many were left out).
        formats : dict, optional
            Column -> format string or callable(value) -> str.
        cell_class : callable, optional
            ``(column, value) -> css class or None`` (e.g. ``pass``/``fail``).
        raw_html_columns : iterable of str
            Columns whose values are already HTML (not escaped).
        """
        formats = formats or {}
        raw_cols = set(raw_html_columns)
        shown = df if max_rows is None else df.head(max_rows)
        numeric = {c: pd.api.types.is_numeric_dtype(df[c]) and not pd.api.types.is_bool_dtype(df[c])
                   for c in df.columns}
        head = "".join(f'<th class="{"" if numeric[c] else "text"}">{html.escape(str(c))}</th>' for c in df.columns)
        rows = []
        for _, row in shown.iterrows():
            cells = []
            for c in df.columns:
                value = row[c]
                fmt = formats.get(c)
                if callable(fmt):
                    text = fmt(value)
                elif isinstance(fmt, str):
                    text = format_value(value, fmt)
                else:
                    text = format_value(value, float_format)
                classes = [] if numeric[c] else ["text"]
                extra = cell_class(c, value) if cell_class else None
                if extra:
                    classes.append(extra)
                attr = f' class="{" ".join(classes)}"' if classes else ""
                if numeric[c] and isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(float(value)):
                    attr += f' data-value="{float(value)!r}"'
                content = text if c in raw_cols else html.escape(text)
                cells.append(f"<td{attr}>{content}</td>")
            rows.append("<tr>" + "".join(cells) + "</tr>")
        cls = ' class="sortable"' if sortable else ""
        cap = f"<caption>{html.escape(caption)}</caption>" if caption else ""
        note = ""
        if max_rows is not None and len(df) > max_rows:
            note = f'<p class="note">{len(df) - max_rows} more rows in the CSV file.</p>'
        self._parts.append(f'<div class="table-wrap"><table{cls}>{cap}<thead><tr>{head}</tr></thead>'
                           f"<tbody>{''.join(rows)}</tbody></table></div>{note}")
        self.n_tables += 1
        return self

    def figure(self, fig_or_png, caption: str | None = None, alt: str | None = None, dpi: int = 110,
               width: str | None = None) -> "Section":
        """An embedded PNG: a matplotlib figure, PNG bytes, or the path of a PNG file."""
        if isinstance(fig_or_png, (bytes, bytearray)):
            png = bytes(fig_or_png)
        elif isinstance(fig_or_png, (str, Path)):
            png = Path(fig_or_png).read_bytes()
        else:
            png = figure_png(fig_or_png, dpi=dpi)
        if png[:8] != b"\x89PNG\r\n\x1a\n":
            raise ValueError("figure: not PNG data")
        style = f' style="width:{html.escape(width)}"' if width else ""
        alt_text = html.escape(alt or caption or self.title)
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        self._parts.append(f'<figure><img alt="{alt_text}"{style} src="{png_data_uri(png)}">{cap}</figure>')
        self.n_figures += 1
        return self

    def render(self) -> str:
        h = f"h{self.level}"
        return (f'<section id="{html.escape(self.anchor)}"><{h}>{html.escape(self.title)}</{h}>'
                + "\n".join(self._parts) + "</section>")


class HtmlReport:
    """A self-contained HTML page made of sections.

    >>> report = HtmlReport("My campaign")
    >>> s = report.section("Summary")
    >>> _ = s.text("Three movies.")
    >>> "<h2>Summary</h2>" in report.render()
    True
    """

    def __init__(self, title: str, subtitle: str | None = None, footer: str | None = None):
        self.title = title
        self.subtitle = subtitle
        self.footer = footer
        self.sections: list[Section] = []

    def section(self, title: str, anchor: str | None = None) -> Section:
        """Append a section and return it."""
        base = anchor or "".join(ch if ch.isalnum() else "-" for ch in title.lower()).strip("-") or "section"
        used = {s.anchor for s in self.sections}
        anchor_id, k = base, 2
        while anchor_id in used:
            anchor_id, k = f"{base}-{k}", k + 1
        s = Section(title, anchor_id)
        self.sections.append(s)
        return s

    @property
    def n_figures(self) -> int:
        return sum(s.n_figures for s in self.sections)

    def render(self) -> str:
        """The whole page as a string."""
        from actintrack import __version__

        nav = "".join(f'<a href="#{html.escape(s.anchor)}">{html.escape(s.title)}</a>' for s in self.sections)
        sub = f'<p class="subtitle">{html.escape(self.subtitle)}</p>' if self.subtitle else ""
        stamp = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        foot = html.escape(self.footer) + " · " if self.footer else ""
        body = "\n".join(s.render() for s in self.sections)
        return (
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{html.escape(self.title)}</title><style>{_CSS}</style></head><body>"
            f"<header><h1>{html.escape(self.title)}</h1>{sub}<nav>{nav}</nav></header>\n{body}\n"
            f"<footer>{foot}actintrack {html.escape(__version__)} · written {stamp} (UTC) · "
            "self-contained page: every figure is embedded</footer>"
            f"<script>{_SORT_JS}</script></body></html>\n"
        )

    def write(self, path) -> Path:
        """Write the page atomically (UTF-8)."""
        text = self.render()
        return tables.atomic_write(Path(path), lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
