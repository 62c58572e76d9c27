"""The report of a reproduce run (``reports/index.html``): every link resolves, the targets
and metrics are shown, a failed notebook says why (#17's report)."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
pytest.importorskip("nbconvert")

from labkit.runner import report  # noqa: E402
from labkit.runner.reproduce import NotebookResult, clear_outputs  # noqa: E402

# a 1x1 PNG
PNG = bytes.fromhex(
    "89504e470d0a1a0a0000000d4948445200000001000000010806000000"
    "1f15c4890000000d49444154789c6360000002000154a24f5d0000000049454e44ae426082"
)


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        for key in ("href", "src"):
            if a.get(key):
                self.links.append(a[key])


def _executed(path: Path, text: str) -> None:
    nb = nbformat.v4.new_notebook()
    code = nbformat.v4.new_code_cell("print('hello')")
    code.outputs = [nbformat.v4.new_output("stream", name="stdout", text=text)]
    nb.cells = [nbformat.v4.new_markdown_cell("# A notebook"), code]
    path.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, str(path))


@pytest.fixture
def reports(tmp_path):
    root = tmp_path / "reports"
    _executed(root / "notebooks" / "01_scan.ipynb", "the scan ran\n")
    figs = root / "figures" / "01_scan"
    figs.mkdir(parents=True)
    (figs / "scan mesh.png").write_bytes(PNG)  # a space: the link must be quoted
    (figs / "targets.csv").write_text(
        "target,value,limit,status\nwall_rms_mm <= 9.7,8.48,9.7,met\nseam_mm <= 3,13.2,3,missed\n"
    )
    (figs / "mobile_metrics.csv").write_text(",value\nmesh_accuracy_mm,5.98123456\n")
    (figs / "drift.csv").write_text("variant,drift\nregistered,3.95\n")
    results = [
        NotebookResult("01_scan", "ok", 12.5, 1),
        NotebookResult("02_broken", "failed", 3.0, 0, "ValueError: <bad> & worse (cell 4)"),
    ]
    index = report.write_report(results, root, quick=True, seed=0)
    return root, index


def test_every_link_of_the_report_resolves(reports):
    root, index = reports
    assert index == root / "index.html"
    parser = _Links()
    parser.feed(index.read_text(encoding="utf-8"))
    assert parser.links, "the report links nothing"
    from urllib.parse import unquote

    for link in parser.links:
        if link.startswith("#"):
            assert link[1:] in parser.ids, link
            continue
        target = root / unquote(link)
        assert target.is_file(), f"{link} does not resolve"
    # the notebook as HTML, the executed notebook, the figure and each table are linked
    for want in ("html/01_scan.html", "notebooks/01_scan.ipynb", "figures/01_scan/drift.csv"):
        assert want in parser.links
    assert "figures/01_scan/scan%20mesh.png" in parser.links  # percent-encoded
    assert "hello" in (root / "html" / "01_scan.html").read_text(encoding="utf-8")


def test_the_report_shows_targets_metrics_times_and_failures(reports):
    _, index = reports
    text = index.read_text(encoding="utf-8")
    assert '<td class="met">met</td>' in text and '<td class="missed">missed</td>' in text
    assert "5.981" in text and "5.98123456" not in text  # metrics inline, rounded
    assert "12.5" in text and "15.5 s" in text  # a notebook's time and the run's total
    # the failure's message, escaped
    assert "ValueError: &lt;bad&gt; &amp; worse (cell 4)" in text
    assert "QUICK mode, seed 0" in text


def test_a_new_run_clears_what_an_earlier_run_left(tmp_path):
    out = tmp_path / "figures" / "03_mobile"
    out.mkdir(parents=True)
    (out / "old_mesh_methods.csv").write_text("x\n1\n")
    (out / "old.png").write_bytes(PNG)
    (out / "notes.txt").write_text("a user's file")
    (out / "sub").mkdir()
    clear_outputs(out)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "sub"]
    clear_outputs(tmp_path / "missing")  # nothing to clear: no error
