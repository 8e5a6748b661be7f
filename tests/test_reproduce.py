"""The reproduce runner on small notebooks made here: status, failures, index, atomicity."""

from __future__ import annotations

import json
import os
import time
from html.parser import HTMLParser
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from leafkit import paths, reproduce
from leafkit.cli import main
from leafkit.errors import InvalidParameter


def _nb(path, cells, figures=()):
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["leafkit"] = {"title": path.stem.title(), "figures": list(figures)}
    params = new_code_cell('mode = "quick"')
    params.metadata["tags"] = ["parameters"]
    nb.cells = [new_markdown_cell(f"# {path.stem}"), params] + [new_code_cell(c) for c in cells]
    nbformat.write(nb, path)


@pytest.fixture
def nbdir(tmp_path):
    d = tmp_path / "notebooks"
    d.mkdir()
    _nb(d / "01_good.ipynb", ["x = {'smoke': 1, 'quick': 2}[mode]", "print('value', x * 21)"], ["Eq 2.1, Table 2.1, Table 2.2"])
    _nb(d / "02_bad.ipynb", ["y = 1", "raise RuntimeError('boom in cell three')", "print('never')"])
    return d


def test_runs_in_order_records_failure_and_builds_index(nbdir, tmp_path):
    out = tmp_path / "reports"
    results = reproduce.run(mode="smoke", out_dir=out, notebooks_dir=nbdir, progress=False)
    assert [r.name for r in results] == ["01_good", "02_bad"]
    good, bad = results
    assert good.ok and not bad.ok
    # the parameters cell is code cell 1, papermill injects one after it: y = 1 is 3, raise is 4
    assert bad.failed_cell == 4 and "boom in cell three" in bad.error
    executed = nbformat.read(out / "01_good.ipynb", as_version=4)
    text = "".join(o.get("text", "") for c in executed.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "value 21" in text  # mode=smoke was injected (quick would print 42)
    status = json.loads((out / "status.json").read_text())
    assert status["01_good"]["status"] == "ok" and status["02_bad"]["status"] == "failed"
    index = (out / "index.html").read_text()
    assert "01_good.html" in index and "failed at code cell 4" in index
    assert (out / "02_bad.html").exists()  # the failed notebook still has a report showing its error
    assert "boom in cell three" in (out / "02_bad.html").read_text()
    # the thesis figure map: a reproducible item links its notebook, a photo says why not
    assert "not reproducible: photographs" in index


def test_only_keeps_other_reports_intact(nbdir, tmp_path):
    out = tmp_path / "reports"
    reproduce.run(mode="smoke", out_dir=out, notebooks_dir=nbdir, progress=False)
    before = (out / "01_good.ipynb").read_bytes()
    reproduce.run(only=["02"], mode="smoke", out_dir=out, notebooks_dir=nbdir, progress=False)
    assert (out / "01_good.ipynb").read_bytes() == before
    status = json.loads((out / "status.json").read_text())
    assert set(status) == {"01_good", "02_bad"}
    assert not list(out.glob(".*tmp*")), "no temporary files left behind"


def test_select_by_number_stem_and_name(nbdir):
    nbs = reproduce.list_notebooks(nbdir)
    assert [p.stem for p in reproduce.select(nbs, ["02"])] == ["02_bad"]
    assert [p.stem for p in reproduce.select(nbs, ["good", "02_bad"])] == ["01_good", "02_bad"]
    with pytest.raises(InvalidParameter, match="no such notebook"):
        reproduce.select(nbs, ["zz"])


def test_cli_exit_codes(nbdir, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("LEAFKIT_NOTEBOOKS", str(nbdir))
    out = tmp_path / "r"
    assert main(["reproduce", "--only", "01", "--mode", "smoke", "--out", str(out)]) == 0
    assert main(["reproduce", "--only", "02", "--mode", "smoke", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "02_bad failed at code cell 4" in err
    assert main(["reproduce", "--only", "nope", "--out", str(out)]) == 2
    assert "no such notebook" in capsys.readouterr().err
    assert main(["reproduce", "--only", "nope", "--out", str(tmp_path / "new")]) == 2
    assert not (tmp_path / "new").exists()  # a mistyped --only creates no report folder
    capsys.readouterr()


def test_a_read_only_or_full_disk_is_one_line(nbdir, tmp_path, monkeypatch, capsys):
    import errno

    monkeypatch.setenv("LEAFKIT_NOTEBOOKS", str(nbdir))

    def read_only(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system", str(tmp_path / "r"))

    monkeypatch.setattr(reproduce, "run_notebook", read_only)
    assert main(["reproduce", "--only", "01", "--mode", "smoke", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"leafkit reproduce: error: Read-only file system: {tmp_path / 'r'}"]

    def other(*a, **k):
        raise OSError(errno.EIO, "Input/output error")  # not a disk-space or read-only error: a traceback

    monkeypatch.setattr(reproduce, "run_notebook", other)
    with pytest.raises(OSError, match="Input/output"):
        main(["reproduce", "--only", "01", "--mode", "smoke", "--out", str(tmp_path / "r")])


def test_report_kernels_show_no_frozen_progress_bars(tmp_path, monkeypatch):
    """A saved report would show a tqdm widget stuck at 0 %: the report kernels run without bars."""
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    d = tmp_path / "notebooks"
    d.mkdir()
    _nb(d / "01_bar.ipynb", ["import os\nfrom leafkit.progress import tqdm\nprint('env', os.environ.get('TQDM_DISABLE'))",
                             "print('sum', sum(tqdm(range(5), desc='work')))"])
    out = tmp_path / "reports"
    [res] = reproduce.run(mode="smoke", out_dir=out, notebooks_dir=d, progress=False)
    assert res.ok
    executed = nbformat.read(out / "01_bar.ipynb", as_version=4)
    outputs = [o for c in executed.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    text = "".join(o.get("text", "") for o in outputs)
    assert "env 1" in text and "sum 10" in text
    assert not [o for o in outputs if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
    assert "work" not in text  # no text bar either
    assert "TQDM_DISABLE" not in __import__("os").environ  # this process's environment is as it was


def _failing_starts(monkeypatch, n_failures):
    """papermill.execute_notebook whose first ``n_failures`` calls die as a kernel that lost the port race."""
    import papermill as pm

    real, calls = pm.execute_notebook, []

    def execute(*args, **kwargs):
        calls.append(args[0])
        if len(calls) <= n_failures:
            raise RuntimeError(reproduce.KERNEL_START_FAILED)
        return real(*args, **kwargs)

    monkeypatch.setattr(pm, "execute_notebook", execute)
    return calls


def test_a_kernel_that_dies_while_starting_is_started_again(tmp_path, monkeypatch, capsys):
    d = tmp_path / "notebooks"
    d.mkdir()
    _nb(d / "01_ok.ipynb", ["print('value', 6 * 7)"])
    calls = _failing_starts(monkeypatch, 1)
    [res] = reproduce.run(mode="smoke", out_dir=tmp_path / "reports", notebooks_dir=d, progress=False)
    assert res.ok and res.error is None and len(calls) == 2
    executed = nbformat.read(tmp_path / "reports" / "01_ok.ipynb", as_version=4)
    assert "value 42" in "".join(o.get("text", "") for c in executed.cells if c.cell_type == "code" for o in c.outputs)
    assert "01_ok.ipynb: the kernel did not start" in capsys.readouterr().err


def test_a_kernel_that_never_starts_is_reported_after_one_more_try(tmp_path, monkeypatch):
    d = tmp_path / "notebooks"
    d.mkdir()
    _nb(d / "01_ok.ipynb", ["print('value', 6 * 7)"])
    calls = _failing_starts(monkeypatch, 10)
    out = tmp_path / "reports"
    [res] = reproduce.run(mode="smoke", out_dir=out, notebooks_dir=d, progress=False)
    assert not res.ok and len(calls) == 1 + reproduce.KERNEL_START_RETRIES
    assert reproduce.KERNEL_START_FAILED in res.error and res.failed_cell is None
    assert (out / "01_ok.ipynb").exists() and not list(out.glob(".*tmp*"))


def test_a_failing_cell_is_not_run_again(tmp_path, monkeypatch):
    d = tmp_path / "notebooks"
    d.mkdir()
    _nb(d / "01_bad.ipynb", ["raise RuntimeError('boom')"])
    calls = _failing_starts(monkeypatch, 0)
    [res] = reproduce.run(mode="smoke", out_dir=tmp_path / "reports", notebooks_dir=d, progress=False)
    assert not res.ok and "boom" in res.error and len(calls) == 1


def test_dead_kernel_names_the_cell_it_died_in(tmp_path):
    """A kernel that dies leaves no error output: the report still names the cell the run stopped in."""
    d = tmp_path / "notebooks"
    d.mkdir()
    _nb(d / "01_die.ipynb", ["import os", "os._exit(3)", "print('never')"])
    out = tmp_path / "reports"
    [res] = reproduce.run(mode="smoke", out_dir=out, notebooks_dir=d, progress=False)
    assert not res.ok and res.failed_cell == 4 and "DeadKernelError" in res.error
    assert "failed at code cell 4" in (out / "index.html").read_text()
    assert not list(out.glob(".*tmp*"))


class _Page(HTMLParser):
    """Tags, links and external resources of an HTML page; raises on a tag closed that was never opened."""

    VOID = {"meta", "link", "br", "img", "hr", "input", "wbr", "source", "col", "area", "base", "embed", "track"}

    def __init__(self):
        super().__init__()
        self.stack, self.links, self.external = [], [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag not in self.VOID:
            self.stack.append(tag)
        for key in ("href", "src"):
            v = a.get(key) or ""
            if tag in ("script", "link", "img", "iframe") and v.startswith(("http:", "https:", "//")):
                self.external.append(v)
            if tag in ("a", "img") and v:
                self.links.append(v)

    def handle_endtag(self, tag):
        if tag in self.VOID:
            return
        while self.stack and self.stack[-1] != tag and self.stack[-1] in ("p", "li", "td", "th", "tr"):
            self.stack.pop()  # optional end tags
        assert self.stack and self.stack[-1] == tag, f"</{tag}> closes {self.stack[-1:] or 'nothing'}"
        self.stack.pop()


def _parse(page):
    p = _Page()
    p.feed(page.read_text(encoding="utf-8"))
    p.close()
    return p


def test_notebook_pages_load_nothing_from_the_network(nbdir, tmp_path):
    """The report pages read offline: no script, style or image from a CDN but MathJax, which only typesets."""
    d = tmp_path / "nb_math"
    d.mkdir()
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    params = new_code_cell('mode = "quick"')
    params.metadata["tags"] = ["parameters"]
    nb.cells = [new_markdown_cell("# Math\n\n$F = \\pi d t \\sigma$"), params, new_code_cell("print(1)")]
    nbformat.write(nb, d / "01_math.ipynb")
    out = tmp_path / "reports"
    reproduce.run(mode="smoke", out_dir=out, notebooks_dir=d, progress=False)
    page = _parse(out / "01_math.html")
    # MathJax is the one script fetched (it typesets the equations online); nothing else
    assert [u for u in page.external if reproduce.MATHJAX_HOST not in u] == [], page.external
    assert len(page.external) == 1  # and it is there
    text = (out / "01_math.html").read_text()
    assert "F = \\pi d t \\sigma" in text  # the equation is on the page as its TeX source, readable offline
    assert _parse(out / "index.html").external == []


def _png(path, w, h, flat=False):
    from PIL import Image, ImageDraw

    im = Image.new("RGB", (w, h), "white")
    if not flat:
        ImageDraw.Draw(im).line((0, 0, w, h), fill="red", width=3)
    path.parent.mkdir(parents=True, exist_ok=True)
    im.save(path)


FIGMAP = """# test map
item,shows,notebook,how,synthetic,files,thesis,ours
Fig 9.1,a photo,—,not reproducible: photograph,,,,
Fig 9.2,a plot,01_figs,synthetic,yes,figs/good.png; figs/tiny.png; figs/flat.png; figs/never.png,,
Table 9.1,a table,01_figs,exact,no,figs/full.csv; figs/header_only.csv,RMSE 6.53 deg,figs/metrics.json#table.rmse_deg
Fig 9.3,old output,01_figs,exact,part: the second half,figs/old.png,,
Fig 9.4,a failing plot,02_fails,synthetic,yes,fails/f.png,,
"""

WRITE_FIGS = """import json, os
from pathlib import Path
from PIL import Image, ImageDraw
d = Path(os.environ['LEAFKIT_REPORTS']) / 'figs'
d.mkdir(parents=True, exist_ok=True)
for name, (w, h, flat) in {'good': (400, 300, False), 'tiny': (10, 10, False), 'flat': (300, 300, True)}.items():
    im = Image.new('RGB', (w, h), 'white')
    if not flat:
        ImageDraw.Draw(im).line((0, 0, w, h), fill='red', width=3)
    im.save(d / f'{name}.png')
(d / 'full.csv').write_text('a,b\\n1,2\\n3,4\\n')
(d / 'header_only.csv').write_text('a,b\\n')
(d / 'metrics.json').write_text(json.dumps({'table': {'rmse_deg': 6.5327}}))
"""


@pytest.fixture
def figmap(tmp_path, monkeypatch):
    data = tmp_path / "data"
    data.mkdir()
    (data / "figures.csv").write_text(FIGMAP, encoding="utf-8")
    monkeypatch.setenv("LEAFKIT_DATA", str(data))
    out = tmp_path / "reports"
    monkeypatch.setenv("LEAFKIT_REPORTS", str(out))
    d = tmp_path / "notebooks"
    d.mkdir()
    _nb(d / "01_figs.ipynb", [WRITE_FIGS], ["Fig 9.2", "Table 9.1", "Fig 9.3"])
    _nb(d / "02_fails.ipynb", ["raise ValueError('no plot today')"], ["Fig 9.4"])
    return d, out


def _row(index, item):
    """The text of the figure-map row of ``item`` (tags kept)."""
    start = index.index(f"<tr><td>{item}</td>")
    return index[start:index.index("</tr>", start)]


def test_index_links_every_figure_file_and_says_what_is_behind_it(figmap):
    d, out = figmap
    _png(out / "figs" / "old.png", 300, 200)  # left by an earlier run: this run does not write it
    os.utime(out / "figs" / "old.png", (time.time() - 3600,) * 2)
    reproduce.run(mode="smoke", out_dir=out, notebooks_dir=d, progress=False)
    index = (out / "index.html").read_text()
    page = _parse(out / "index.html")
    for link in page.links:  # every link resolves, or is a figure the index itself calls missing
        assert (out / link).exists(), link
    fig = _row(index, "Fig 9.2")
    assert '<a href="figs/good.png">' in fig and "400×300 px, by 01_figs, smoke mode" in fig
    assert "image only 10×10 px" in fig and "blank image" in fig
    assert "figs/never.png</code> <span class=bad>missing" in fig and 'href="figs/never.png"' not in fig
    assert "class=syn" in fig and "mode-smoke" in fig
    table = _row(index, "Table 9.1")
    assert "figs/full.csv</a> <span class=meta>2 rows" in table and "empty table" in table
    assert "class=syn" not in table
    assert "thesis <b>6.53 deg</b>, leafkit <b>6.533 deg</b>" in table  # the thesis's value beside ours
    old = _row(index, "Fig 9.3")
    assert "stale" in old and "partly synthetic" in old and "the second half" in old
    failing = _row(index, "Fig 9.4")
    assert "(failed at code cell 3)" in failing and "fails/f.png</code> <span class=bad>missing" in failing
    assert "smoke mode: each notebook" in index and "small Monte Carlo" in index  # smoke results are not presented as the thesis's
    assert "not reproducible: photograph" in _row(index, "Fig 9.1")


def test_rerun_of_one_notebook_keeps_the_others_in_the_index(figmap):
    d, out = figmap
    reproduce.run(mode="smoke", out_dir=out, notebooks_dir=d, progress=False)
    reproduce.run(only=["02"], mode="quick", out_dir=out, notebooks_dir=d, progress=False)
    index = (out / "index.html").read_text()
    assert '<a href="figs/good.png">' in _row(index, "Fig 9.2")  # 01's figures are still linked, as smoke
    assert "mode-smoke" in _row(index, "Fig 9.2") and "mode-quick" in _row(index, "Fig 9.4")
    assert "stale" not in _row(index, "Fig 9.2")


def test_a_file_of_a_multi_notebook_row_must_name_its_notebook():
    row = {"item": "Eq 9", "notebook": "01_a, 02_b", "files": "x/y.png"}
    with pytest.raises(InvalidParameter, match="NOTEBOOK:PATH"):
        reproduce.figure_files(row)
    assert reproduce.figure_files({**row, "files": "02_b:x/y.png"}) == [("02_b", "x/y.png")]


def _figures_md_rows():
    md = paths.repo_root().parent / "shared" / "FIGURES.md"
    if not md.exists():
        pytest.skip(f"{md} is not beside the checkout")
    rows = []
    for line in md.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and len(cells) == 4 and cells[0] not in ("item", "---"):
            rows.append(cells)
    return rows


def test_figure_map_is_figures_md_row_by_row():
    ours = [[r["item"], r["shows"], r["notebook"], r["how"]] for r in reproduce.load_figure_map()]
    assert ours == _figures_md_rows()


def test_figure_map_files_are_written_by_their_notebooks():
    """Each file the index links is named in the source of the notebook said to write it."""
    sources = {p.stem: p.read_text(encoding="utf-8") for p in reproduce.list_notebooks()}
    for r in reproduce.load_figure_map():
        nbs = reproduce._notebooks_of(r["notebook"])
        assert all(n in sources for n in nbs), r["item"]
        assert r["synthetic"] in ("yes", "no") or r["synthetic"].startswith("part:") or not nbs, r["item"]
        for nb, rel in reproduce.figure_files(r):
            assert Path(rel).name in sources[nb], f"{r['item']}: {nb} does not write {rel}"
        if r["thesis"]:
            assert reproduce._parse_thesis(r["thesis"]) and "#" in r["ours"], r["item"]


def test_a_page_that_cannot_be_written_is_a_failure_after_the_cells_ran(tmp_path, monkeypatch):
    """The notebook ran; only its HTML page failed: the report says so, not 'before its first cell'."""
    d = tmp_path / "notebooks"
    d.mkdir()
    _nb(d / "01_fine.ipynb", ["x = 1", "print(x)"])

    def broken(executed, html_path):
        raise RuntimeError("template missing")

    monkeypatch.setattr(reproduce, "write_html", broken)
    out = tmp_path / "reports"
    [res] = reproduce.run(mode="smoke", out_dir=out, notebooks_dir=d, progress=False)
    assert not res.ok and res.failed_cell is None and "HTML export failed: RuntimeError: template missing" in res.error
    index = (out / "index.html").read_text()
    assert "failed after its cells ran, writing its HTML page" in index
    assert "before its first code cell" not in index
    assert "template missing" in (out / "01_fine.html").read_text()  # the stand-in page says what went wrong


def test_out_holds_the_figures_the_notebooks_write(tmp_path, monkeypatch):
    """`--out DIR`: a notebook's own figures (written under leafkit.paths.reports_dir()) go to DIR too,
    so that the index's links to them resolve, and nothing lands in the default reports folder."""
    default = tmp_path / "default_reports"
    monkeypatch.setenv("LEAFKIT_REPORTS", str(default))
    d = tmp_path / "notebooks"
    d.mkdir()
    _nb(d / "01_fig.ipynb", ["from leafkit import paths\n"
                             "f = paths.reports_dir() / 'figs' / 'a.txt'\n"
                             "f.parent.mkdir(parents=True, exist_ok=True)\n"
                             "f.write_text('figure')"])
    out = tmp_path / "elsewhere"
    res = reproduce.run(mode="smoke", out_dir=out, notebooks_dir=d, progress=False)
    assert [r.ok for r in res] == [True]
    assert (out / "figs" / "a.txt").read_text() == "figure"
    assert not default.exists()


def test_a_thesis_value_may_carry_a_note():
    text = "tray torque 0.22 N m; 0.228 is 0.23 to two decimals: the thesis truncates it"
    assert reproduce._parse_thesis(text) == ("tray torque", "0.22", "N m")  # the 0.228 of the note is not the value
    assert reproduce._thesis_note(text) == "0.228 is 0.23 to two decimals: the thesis truncates it"
    assert reproduce._thesis_note("punch force 42.95 N") == ""


def test_the_report_run_prints_no_kernel_or_comm_noise(tmp_path, capfd):
    """Neither the kernel's TCP warning nor nbclient's line for dash's unanswered comm (opened when open3d
    imports dash) is printed; a notebook's own stderr and a real failure still are."""
    pytest.importorskip("dash")
    d = tmp_path / "notebooks"
    d.mkdir()
    _nb(d / "01_dash.ipynb", ["import dash, sys\nprint('own line', file=sys.stderr)\nprint('ok', dash.__name__)"])
    _nb(d / "02_bad.ipynb", ["raise RuntimeError('boom here')"])
    res = reproduce.run(mode="smoke", out_dir=tmp_path / "reports", notebooks_dir=d, progress=False)
    assert [r.ok for r in res] == [True, False] and "boom here" in res[1].error
    err = capfd.readouterr().err
    assert "comm target" not in err and "without encryption" not in err
    executed = nbformat.read(tmp_path / "reports" / "01_dash.ipynb", as_version=4)
    text = "".join(o.get("text", "") for c in executed.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "own line" in text and "ok dash" in text
