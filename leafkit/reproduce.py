"""Run the notebooks with papermill into reports/ and build reports/index.html.

``leafkit reproduce [--only NAME ...] [--mode smoke|quick|thesis]`` executes
``notebooks/*.ipynb`` in name order.  For each notebook it writes

* ``reports/NAME.ipynb``: the executed notebook (the report itself),
* ``reports/NAME.html``: a self-contained HTML page of it (images inlined),

and after all of them ``reports/status.json`` (one entry per notebook: status,
seconds, mode, failing cell) and ``reports/index.html``, which lists every
notebook with its status and run time, and maps every thesis figure, table,
equation and algorithm (``data/figures.csv``) to the report that regenerates
it, or says why it cannot be regenerated.

A failing notebook does not stop the others; the command exits non-zero and
names the notebook and its failing cell.  Every file is written atomically, so
an interrupted or failed run never leaves a half-written report, and the
reports of notebooks that were not run (``--only``) stay as they were.

Each notebook has one cell tagged ``parameters`` with ``mode``; the runner
injects the chosen mode.  The three modes:

smoke   seconds per notebook; what the test suite runs
quick   minutes on a 2-core CPU; what ``make reproduce`` runs (the default)
thesis  the thesis's full setting, meant for a GPU machine
"""

from __future__ import annotations

import contextlib
import csv
import html
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from leafkit import paths
from leafkit.errors import DataNotFound, InvalidParameter
from leafkit.fsutil import atomic_path, atomic_write, write_json

MODES = ("smoke", "quick", "thesis")


@dataclass
class NotebookResult:
    name: str
    title: str
    status: str  # "ok", "failed"
    seconds: float
    mode: str
    figures: list[str] = field(default_factory=list)
    failed_cell: int | None = None  # 1-based index among the notebook's code cells
    error: str | None = None
    finished_utc: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def list_notebooks(notebooks_dir: Path | None = None) -> list[Path]:
    """The notebooks in run order (by file name)."""
    nb_dir = Path(notebooks_dir or paths.notebooks_dir())
    if not nb_dir.is_dir():
        raise DataNotFound(f"notebooks folder {nb_dir} does not exist")
    return sorted(p for p in nb_dir.glob("*.ipynb") if not p.name.startswith("."))


def select(notebooks: Sequence[Path], only: Iterable[str] | None) -> list[Path]:
    """Notebooks matching ``only``: a stem ("01_sizing"), its number ("01") or its name part ("sizing")."""
    if not only:
        return list(notebooks)
    chosen: list[Path] = []
    for key in only:
        key = key.removesuffix(".ipynb")
        hits = [p for p in notebooks if p.stem == key or p.stem.split("_", 1)[0] == key or p.stem.split("_", 1)[-1] == key]
        if not hits:
            names = ", ".join(p.stem for p in notebooks) or "none"
            raise InvalidParameter(f"--only {key}: no such notebook (available: {names})")
        chosen += [h for h in hits if h not in chosen]
    return [p for p in notebooks if p in chosen]


def notebook_meta(path: Path) -> tuple[str, list[str]]:
    """(title, figures) from the notebook's ``metadata.leafkit``; the title falls back to the first heading."""
    import nbformat

    nb = nbformat.read(path, as_version=4)
    meta = nb.metadata.get("leafkit", {})
    title = meta.get("title")
    if not title:
        for cell in nb.cells:
            if cell.cell_type == "markdown":
                for line in cell.source.splitlines():
                    if line.startswith("#"):
                        title = line.lstrip("#").strip()
                        break
            if title:
                break
    return title or path.stem, list(meta.get("figures", []))


def _failing_cell(nb) -> tuple[int | None, str | None]:
    """1-based index of the first code cell whose output is an error, and that error's summary."""
    n = 0
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        n += 1
        for out in cell.get("outputs", []):
            if out.get("output_type") == "error":
                return n, f"{out.get('ename')}: {out.get('evalue')}"
    return None, None


# What the report kernels inherit: no progress bars (a saved report would show each one as a widget
# frozen at 0 %; `leafkit reproduce` shows its own progress) and no banner of open3d's web visualiser,
# which leafkit does not use.  Notebooks opened in Jupyter keep both.
KERNEL_ENV = {"TQDM_DISABLE": "1", "OPEN3D_DISABLE_WEB_VISUALIZER": "true"}


@contextlib.contextmanager
def environ(values: dict[str, str]):
    """Set these environment variables inside the block, then put back what was there (or nothing)."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_notebook(
    path: Path, out_dir: Path, mode: str = "quick", timeout_s: float | None = None, progress: bool = False
) -> NotebookResult:
    """Execute one notebook into ``out_dir`` (executed .ipynb + self-contained .html)."""
    import nbformat
    import papermill as pm

    title, figures = notebook_meta(path)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{path.stem}.ipynb"
    t0 = time.perf_counter()
    status, failed_cell, error = "ok", None, None
    with atomic_path(target) as tmp, environ(KERNEL_ENV):  # a kernel copies this process's environment
        try:
            pm.execute_notebook(
                str(path),
                str(tmp),
                parameters={"mode": mode},
                kernel_name="python3",
                cwd=str(paths.repo_root()),
                progress_bar=progress,
                execution_timeout=timeout_s,
                log_output=False,
                report_mode=False,
            )
        except pm.PapermillExecutionError as exc:
            status, error = "failed", f"{exc.ename}: {exc.evalue}"
        except Exception as exc:  # kernel died, timeout, bad notebook: still a report
            status, error = "failed", f"{type(exc).__name__}: {exc}"
        if status != "ok" and tmp.exists() and tmp.stat().st_size:
            try:
                failed_cell, err2 = _failing_cell(nbformat.read(tmp, as_version=4))
                error = error or err2
            except Exception:  # pragma: no cover - unreadable partial output
                pass
        if not tmp.exists() or not tmp.stat().st_size:
            nbformat.write(nbformat.read(path, as_version=4), tmp)
    seconds = time.perf_counter() - t0
    write_html(target, out_dir / f"{path.stem}.html")
    return NotebookResult(
        path.stem,
        title,
        status,
        round(seconds, 1),
        mode,
        figures,
        failed_cell,
        error,
        time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
    )


def write_html(executed: Path, html_path: Path) -> None:
    """A self-contained HTML page of an executed notebook (images inlined)."""
    import nbformat
    from nbconvert import HTMLExporter

    exporter = HTMLExporter(template_name="lab", embed_images=True)
    body, _ = exporter.from_notebook_node(nbformat.read(executed, as_version=4))
    with atomic_write(html_path) as fh:
        fh.write(body)


def run(
    only: Iterable[str] | None = None,
    mode: str = "quick",
    out_dir: Path | None = None,
    notebooks_dir: Path | None = None,
    timeout_s: float | None = None,
    progress: bool = True,
) -> list[NotebookResult]:
    """Run the selected notebooks in order, then rewrite status.json and index.html."""
    if mode not in MODES:
        raise InvalidParameter(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    out = Path(out_dir or paths.reports_dir())
    out.mkdir(parents=True, exist_ok=True)
    chosen = select(list_notebooks(notebooks_dir), only)
    if not chosen:
        raise DataNotFound(f"no notebooks found in {notebooks_dir or paths.notebooks_dir()}")
    results = []
    from tqdm.auto import tqdm

    bar = tqdm(chosen, desc=f"reproduce ({mode})", unit="notebook", disable=not progress or None)
    for nb in bar:
        bar.set_postfix_str(nb.stem)
        res = run_notebook(nb, out, mode=mode, timeout_s=timeout_s)
        results.append(res)
        _merge_status(out, [res])
        tqdm.write(f"{'ok' if res.ok else 'FAILED':>6}  {res.name}  {res.seconds:.0f} s" + ("" if res.ok else f"  cell {res.failed_cell}: {res.error}"))
    write_index(out, notebooks_dir)
    return results


def _merge_status(out: Path, results: list[NotebookResult]) -> dict:
    status_path = out / "status.json"
    status = {}
    if status_path.exists():
        try:
            status = json.loads(status_path.read_text())
        except json.JSONDecodeError:
            status = {}
    for r in results:
        status[r.name] = asdict(r)
    write_json(status_path, status)
    return status


def load_figure_map() -> list[dict[str, str]]:
    """data/figures.csv: item, shows, notebook ('-' or '—' when not reproducible), how."""
    path = paths.data_file("figures.csv")
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))]
    return rows


def _notebooks_of(cell: str) -> list[str]:
    return [n.strip() for n in cell.replace(";", ",").split(",") if n.strip() and n.strip() not in ("-", "—")]


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:72rem;margin:2rem auto;padding:0 1rem;color:#222}
h1{font-size:1.6rem}h2{font-size:1.2rem;margin-top:2rem}table{border-collapse:collapse;width:100%;font-size:.92rem}
th,td{border-bottom:1px solid #ddd;padding:.35rem .5rem;text-align:left;vertical-align:top}th{background:#f4f6f4}
.ok{color:#1e7b34;font-weight:600}.failed{color:#b03a2e;font-weight:600}.missing{color:#888}
.nr{color:#777;font-style:italic}code{background:#f3f3f3;padding:0 .2rem}
"""


def write_index(out: Path, notebooks_dir: Path | None = None) -> Path:
    """Rewrite ``out/index.html`` from status.json, the notebooks present and the figure map."""
    status = {}
    if (out / "status.json").exists():
        status = json.loads((out / "status.json").read_text())
    try:
        notebooks = list_notebooks(notebooks_dir)
    except DataNotFound:
        notebooks = []
    e = html.escape
    rows = []
    for nb in notebooks:
        s = status.get(nb.stem)
        title, figures = notebook_meta(nb)
        if s and (out / f"{nb.stem}.html").exists():
            cls = "ok" if s["status"] == "ok" else "failed"
            state = "ok" if cls == "ok" else f"failed at cell {s.get('failed_cell')}: {e(s.get('error') or '')}"
            link = f'<a href="{e(nb.stem)}.html">{e(title)}</a> (<a href="{e(nb.stem)}.ipynb">ipynb</a>)'
            rows.append(
                f"<tr><td>{link}</td><td class={cls}>{state}</td><td>{s['seconds']:.0f} s</td>"
                f"<td>{e(s['mode'])}</td><td>{e(', '.join(figures))}</td><td>{e(s.get('finished_utc', ''))}</td></tr>"
            )
        else:
            rows.append(
                f"<tr><td>{e(title)} <code>{e(nb.stem)}</code></td><td class=missing>not run yet</td>"
                f"<td></td><td></td><td>{e(', '.join(figures))}</td><td></td></tr>"
            )
    fig_rows = []
    for r in load_figure_map():
        nbs = _notebooks_of(r["notebook"])
        if not nbs:
            where = f'<span class=nr>{e(r["how"])}</span>'
        else:
            links = []
            for n in nbs:
                if (out / f"{n}.html").exists():
                    links.append(f'<a href="{e(n)}.html">{e(n)}</a>')
                else:
                    links.append(f"<code>{e(n)}</code> <span class=missing>(not run yet)</span>")
            where = ", ".join(links) + f" — {e(r['how'])}"
        fig_rows.append(f"<tr><td>{e(r['item'])}</td><td>{e(r['shows'])}</td><td>{where}</td></tr>")
    n_ok = sum(1 for nb in notebooks if status.get(nb.stem, {}).get("status") == "ok")
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>leafkit reproduction report</title>
<style>{_CSS}</style></head><body>
<h1>leafkit: reproduction of “The mechanical and algorithmic design of in-field robotic leaf sampling device”</h1>
<p>{n_ok} of {len(notebooks)} notebooks ran successfully. Each report is the executed notebook.
Figures marked <b>synthetic</b> were regenerated on synthetic scenes with known truth: the thesis's own
images and point clouds are not public. Generated on {e(time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime()))}.</p>
<h2>Notebooks</h2>
<table><tr><th>notebook</th><th>status</th><th>run time</th><th>mode</th><th>regenerates</th><th>finished</th></tr>
{''.join(rows)}
</table>
<h2>Every thesis figure, table, equation and algorithm</h2>
<table><tr><th>item</th><th>what it shows</th><th>where it is regenerated, or why it cannot be</th></tr>
{''.join(fig_rows)}
</table>
</body></html>
"""
    with atomic_write(out / "index.html") as fh:
        fh.write(page)
    return out / "index.html"


def failures(results: list[NotebookResult]) -> list[NotebookResult]:
    return [r for r in results if not r.ok]


def default_timeout(mode: str) -> float | None:
    """Per-cell timeout: generous in smoke (tests), none otherwise. Override with LEAFKIT_CELL_TIMEOUT."""
    env = os.environ.get("LEAFKIT_CELL_TIMEOUT")
    if env:
        return float(env)
    return 600.0 if mode == "smoke" else None
