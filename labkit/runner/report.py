"""The report of a ``labkit reproduce`` run: ``reports/index.html``.

One page that links every executed notebook (converted to HTML by nbconvert, its outputs
embedded, beside the ``.ipynb``), shows its figures (each a link to the PNG), its tables (the
CSVs its run wrote: ``targets.csv`` as a met / missed table, every ``*metrics*.csv`` inline,
the others linked) and how long it ran, with the run's mode, seed, total time and labkit's
version. Every link is relative to ``reports/``, so the folder can be moved or archived.
"""

from __future__ import annotations

import csv
import datetime
import html
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from labkit.atomic import atomic_write_text

__all__ = ["write_report", "notebook_html", "INDEX"]

#: the report's file name inside the reports folder
INDEX = "index.html"

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 72em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; }
th { background: #f3f3f3; }
.ok, .met { color: #176117; font-weight: 600; }
.failed, .missed { color: #a01010; font-weight: 600; }
.skipped, .absent, .within { color: #7a6000; font-weight: 600; }
.figs img { max-width: 22em; max-height: 16em; margin: 0.3em; border: 1px solid #ddd; }
section { border-top: 1px solid #ccc; margin-top: 1.5em; }
"""


def notebook_html(executed: Path, out: Path) -> Path | None:
    """``executed`` (an executed ``.ipynb``) as a self-contained HTML page at ``out`` (its
    images embedded); None when the notebook is missing or cannot be read."""
    import nbconvert
    import nbformat

    if not executed.is_file():
        return None
    try:
        nb = nbformat.read(str(executed), as_version=4)
        body, _ = nbconvert.HTMLExporter().from_notebook_node(nb)
    except Exception:  # noqa: BLE001 - a broken notebook is reported, not fatal
        return None
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, body)
    return out


def _rel(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` as a URL (percent-encoded, HTML-escaped)."""
    from urllib.parse import quote

    return html.escape(quote(Path(os.path.relpath(path, root)).as_posix()), quote=True)


def _csv_table(path: Path, max_rows: int = 60) -> str:
    """An HTML table of a CSV file (at most ``max_rows`` rows; a status column coloured)."""
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        return f"<p>{html.escape(path.name)}: unreadable ({html.escape(str(exc))})</p>"
    if not rows:
        return f"<p>{html.escape(path.name)}: empty</p>"
    head, body = rows[0], rows[1:]
    status = head.index("status") if "status" in head else -1
    out = ["<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"]
    for row in body[:max_rows]:
        cells = []
        for i, cell in enumerate(row):
            cls = f' class="{html.escape(cell)}"' if i == status else ""
            cells.append(f"<td{cls}>{html.escape(_short(cell))}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    if len(body) > max_rows:
        out.append(f"<p>... {len(body) - max_rows} more rows in the CSV</p>")
    return "\n".join(out)


def _short(cell: str) -> str:
    """A numeric cell with at most 4 significant decimals; other text as it is."""
    try:
        value = float(cell)
    except ValueError:
        return cell
    return cell if cell.lstrip("-").isdigit() else f"{value:.4g}"


def _section(result: Any, reports: Path) -> str:
    """The report's part for one notebook."""
    name = result.name
    figures = reports / "figures" / name
    executed = reports / "notebooks" / f"{name}.ipynb"
    page = notebook_html(executed, reports / "html" / f"{name}.html")
    parts = [
        f'<section id="{html.escape(name)}"><h2>{html.escape(name)}</h2>',
        f'<p><span class="{html.escape(result.status)}">{html.escape(result.status)}</span> '
        f"in {result.seconds:.1f} s"
        + (f": {html.escape(result.message)}" if result.message else "")
        + "</p>",
    ]
    links = []
    if page is not None:
        links.append(f'<a href="{_rel(page, reports)}">notebook (HTML)</a>')
    if executed.is_file():
        links.append(f'<a href="{_rel(executed, reports)}">notebook (.ipynb)</a>')
    if links:
        parts.append("<p>" + " · ".join(links) + "</p>")
    csvs = sorted(figures.glob("*.csv")) if figures.is_dir() else []
    targets = [p for p in csvs if p.name in ("targets.csv", "targets_over_seeds.csv")]
    for p in targets:
        what = "Targets over seeds (95 % intervals)" if "seeds" in p.name else "Targets"
        parts.append(f'<h3>{what} (<a href="{_rel(p, reports)}">{p.name}</a>)</h3>')
        parts.append(_csv_table(p))
    for p in (p for p in csvs if "metrics" in p.name):
        parts.append(f'<h3>Metrics (<a href="{_rel(p, reports)}">{p.name}</a>)</h3>')
        parts.append(_csv_table(p))
    others = [p for p in csvs if p not in targets and "metrics" not in p.name]
    if others:
        items = ", ".join(f'<a href="{_rel(p, reports)}">{html.escape(p.name)}</a>' for p in others)
        parts.append(f"<p>Tables: {items}</p>")
    pngs = sorted(figures.glob("*.png")) if figures.is_dir() else []
    if pngs:
        imgs = "".join(
            f'<a href="{_rel(p, reports)}"><img src="{_rel(p, reports)}" '
            f'alt="{html.escape(p.stem)}" title="{html.escape(p.name)}"></a>'
            for p in pngs
        )
        parts.append(f'<h3>Figures</h3><div class="figs">{imgs}</div>')
    parts.append("</section>")
    return "\n".join(parts)


def write_report(
    results: Sequence[Any],
    reports: Path,
    *,
    quick: bool,
    seed: int,
    jobs: int = 1,
    wall_s: float | None = None,
) -> Path:
    """Write ``reports/index.html`` for the notebooks of one run (``results``:
    :class:`labkit.runner.reproduce.NotebookResult`, in order) and their HTML pages
    (``reports/html/``); returns the index's path. ``jobs``: notebooks that ran at once;
    ``wall_s``: the run's wall time (the notebooks' own times add up to more when several ran
    at once)."""
    from labkit import __version__

    reports = Path(reports)
    reports.mkdir(parents=True, exist_ok=True)
    total = sum(r.seconds for r in results)
    if jobs > 1:
        took = f"{wall_s:.1f} s" if wall_s is not None else "?"
        timing = (
            f"{took}, {int(jobs)} at a time ({total:.1f} s of notebook time; the times a "
            "notebook measures were taken beside another notebook)"
        )
    else:
        timing = f"{wall_s if wall_s is not None else total:.1f} s, one at a time"
    when = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    rows = "".join(
        f'<tr><td><a href="#{html.escape(r.name)}">{html.escape(r.name)}</a></td>'
        f'<td class="{html.escape(r.status)}">{html.escape(r.status)}</td>'
        f"<td>{r.seconds:.1f}</td><td>{r.figures}</td></tr>"
        for r in results
    )
    page = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>labkit reproduce</title>",
        f"<style>{_STYLE}</style></head><body>",
        "<h1>labkit reproduce</h1>",
        f"<p>{'QUICK' if quick else 'full'} mode, seed {int(seed)}, labkit "
        f"{html.escape(str(__version__))}, {html.escape(when)}: {len(results)} notebooks in "
        f"{html.escape(timing)}.</p>",
        "<table><tr><th>notebook</th><th>status</th><th>seconds</th><th>figures</th></tr>",
        rows,
        "</table>",
    ]
    page += [_section(r, reports) for r in results]
    page.append("</body></html>")
    index = reports / INDEX
    atomic_write_text(index, "\n".join(page) + "\n")
    return index
