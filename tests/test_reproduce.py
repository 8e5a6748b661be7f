"""The reproduce runner on small notebooks made here: status, failures, index, atomicity."""

from __future__ import annotations

import json

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from leafkit import reproduce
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
    assert "01_good.html" in index and "failed at cell 4" in index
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
