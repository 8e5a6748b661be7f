"""Run the notebooks with papermill into reports/ and build reports/index.html.

``leafkit reproduce [--only NAME ...] [--mode smoke|quick|thesis]`` executes
``notebooks/*.ipynb`` in name order.  For each notebook it writes

* ``reports/NAME.ipynb``: the executed notebook (the report itself),
* ``reports/NAME.html``: a self-contained HTML page of it (images inlined,
  nothing loaded from the network),

and after each of them ``reports/status.json`` (one entry per notebook: status,
seconds, mode, failing cell, start time) and ``reports/index.html``, which lists
every notebook with its status, run time and mode, and maps every thesis figure,
table, equation and algorithm (``data/figures.csv``) to
the report and the files that regenerate it, each checked (an image that opens
and is not tiny or blank, a table with rows, a file written by the notebook's
last run), labelled synthetic where it is, with the thesis's own value beside
ours where the thesis gives one; or it says why the item cannot be regenerated.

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
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from leafkit import paths
from leafkit.errors import DataNotFound, InvalidParameter, choice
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
    started_unix: float = 0.0  # when the run began (time.time()): a report file older than this is stale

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
    """1-based index of the code cell the run stopped in, and its error's summary (None when it has no error output).

    That is the first code cell whose output is an error; when none has one (the kernel died, or
    was stopped, inside a cell), the last code cell papermill started.
    """
    n, last_started = 0, None
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        n += 1
        for out in cell.get("outputs", []):
            if out.get("output_type") == "error":
                return n, f"{out.get('ename')}: {out.get('evalue')}"
        if cell.get("metadata", {}).get("papermill", {}).get("start_time"):
            last_started = n
    return last_started, None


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


# A kernel that dies while it starts, before any cell: nbclient's message.  Jupyter picks a kernel's
# ports by binding and releasing them, so two kernels started at the same moment (parallel test
# workers, another Jupyter on the machine) can pick the same port, and one dies with ZMQError "Address
# already in use" (a known race: nteract/papermill#511).  Nothing has run, so it is started again.
KERNEL_START_FAILED = "Kernel died before replying to kernel_info"
KERNEL_START_RETRIES = 1


# Two lines of noise that every notebook printed in `make reproduce`, neither about the notebook:
# * the kernel's "Kernel is running over TCP without encryption" warning (the kernel listens on
#   127.0.0.1 only, papermill's default); the kernel's log is kept to errors (KERNEL_ARGS);
# * nbclient's "No handler found for comm target 'dash'": open3d imports dash, whose Jupyter support
#   opens a comm to a notebook front end at import, and under papermill there is none to answer it.
KERNEL_ARGS = ["--IPKernelApp.log_level=ERROR"]
UNANSWERED_COMMS = ("dash",)


class _UnansweredCommFilter:
    """Drops nbclient's warning for a comm that only a front end would answer (UNANSWERED_COMMS)."""

    def filter(self, record) -> bool:
        msg = record.getMessage()
        return not any(msg == f"No handler found for comm target {t!r}" for t in UNANSWERED_COMMS)


_COMM_FILTER = _UnansweredCommFilter()


def run_notebook(
    path: Path, out_dir: Path, mode: str = "quick", timeout_s: float | None = None, progress: bool = False
) -> NotebookResult:
    """Execute one notebook into ``out_dir`` (executed .ipynb + self-contained .html)."""
    import logging

    import nbformat
    import papermill as pm

    pm_log = logging.getLogger("papermill")  # nbclient logs through papermill's logger
    if _COMM_FILTER not in pm_log.filters:
        pm_log.addFilter(_COMM_FILTER)
    title, figures = notebook_meta(path)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{path.stem}.ipynb"
    started = time.time()
    t0 = time.perf_counter()
    status, failed_cell, error = "ok", None, None
    # a kernel copies this process's environment; LEAFKIT_REPORTS points the notebook's own figures and
    # metrics (leafkit.paths.reports_dir()) at out_dir too, so that `--out DIR` holds the whole report
    kernel_env = {**KERNEL_ENV, "LEAFKIT_REPORTS": str(out_dir.resolve())}
    with atomic_path(target) as tmp, environ(kernel_env):
        for attempt in range(1 + KERNEL_START_RETRIES):
            status, error = "ok", None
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
                    extra_arguments=KERNEL_ARGS,
                )
            except pm.PapermillExecutionError as exc:
                status, error = "failed", f"{exc.ename}: {exc.evalue}"
            except Exception as exc:  # kernel died, timeout, bad notebook: still a report
                status, error = "failed", f"{type(exc).__name__}: {exc}"
                if KERNEL_START_FAILED in str(exc) and attempt < KERNEL_START_RETRIES:
                    # no cell has run: start a fresh kernel (new ports) rather than report a failure
                    print(f"{path.name}: the kernel did not start ({exc}); starting another", file=sys.stderr)
                    continue
            break
        if status != "ok" and tmp.exists() and tmp.stat().st_size:
            try:
                failed_cell, err2 = _failing_cell(nbformat.read(tmp, as_version=4))
                error = error or err2
            except Exception:  # pragma: no cover - unreadable partial output
                pass
        if not tmp.exists() or not tmp.stat().st_size:
            nbformat.write(nbformat.read(path, as_version=4), tmp)
    seconds = time.perf_counter() - t0
    try:
        write_html(target, out_dir / f"{path.stem}.html")
    except Exception as exc:  # noqa: BLE001 - the other notebooks still run; the page says what went wrong
        status = "failed"
        error = (f"{error}; " if error else "") + f"HTML export failed: {type(exc).__name__}: {exc}"
        with atomic_write(out_dir / f"{path.stem}.html") as fh:
            fh.write(f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(path.stem)}</title>'
                     f"</head><body><h1>{html.escape(title)}</h1><p>{html.escape(error)}</p>"
                     f'<p>The executed notebook: <a href="{html.escape(path.stem)}.ipynb">{html.escape(path.stem)}.ipynb</a></p>'
                     "</body></html>\n")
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
        started,
    )


# The lab template without the scripts it loads from a CDN that no report output needs
# (require.js, mermaid, the widget manager).  MathJax stays, the one script a page may fetch: it
# typesets the equations where the network is there; offline they read as their TeX source ($...$),
# which is what the notebook holds, and nothing else on the page depends on it.
MATHJAX_HOST = "cdnjs.cloudflare.com/ajax/libs/mathjax"
_OFFLINE_TEMPLATE = """{%- extends 'lab/index.html.j2' -%}
{%- block html_head_js_requirejs -%}{%- endblock html_head_js_requirejs -%}
{%- block html_head_js_mermaidjs -%}{%- endblock html_head_js_mermaidjs -%}
{%- block jupyter_widgets -%}{%- endblock jupyter_widgets -%}
"""


def write_html(executed: Path, html_path: Path) -> None:
    """A self-contained HTML page of an executed notebook: images inlined; nothing from the network but MathJax."""
    import nbformat
    from jinja2 import DictLoader
    from nbconvert import HTMLExporter

    exporter = HTMLExporter(
        template_name="lab",
        template_file="leafkit_offline.html.j2",
        extra_loaders=[DictLoader({"leafkit_offline.html.j2": _OFFLINE_TEMPLATE})],
        embed_images=True,
    )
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
    choice("--mode", mode, MODES)
    out = Path(out_dir or paths.reports_dir())
    chosen = select(list_notebooks(notebooks_dir), only)  # a mistyped --only creates no report folder
    if not chosen:
        raise DataNotFound(f"no notebooks found in {notebooks_dir or paths.notebooks_dir()}")
    from leafkit.fsutil import make_dir

    out = make_dir(out, "report folder")
    results = []
    from tqdm.auto import tqdm

    bar = tqdm(chosen, desc=f"reproduce ({mode})", unit="notebook", disable=not progress or None)
    current = False  # whether index.html matches status.json
    try:
        for nb in bar:
            bar.set_postfix_str(nb.stem)
            res = run_notebook(nb, out, mode=mode, timeout_s=timeout_s)
            results.append(res)
            _merge_status(out, [res])
            current = False
            write_index(out, notebooks_dir)  # after each notebook: the index shows the run so far
            current = True
            tqdm.write(f"{'ok' if res.ok else 'FAILED':>6}  {res.name}  {res.seconds:.0f} s" + ("" if res.ok else f"  {where_failed(asdict(res))}: {res.error}"))
    finally:  # an interrupted run still leaves an index that matches status.json
        if not current:
            write_index(out, notebooks_dir)
    return results


def _read_status(out: Path) -> dict:
    """``out/status.json`` (one entry per notebook), or {} when there is none or it is not JSON."""
    try:
        return json.loads((out / "status.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def _merge_status(out: Path, results: list[NotebookResult]) -> dict:
    status_path = out / "status.json"
    status = _read_status(out)
    for r in results:
        status[r.name] = asdict(r)
    write_json(status_path, status)
    return status


def load_figure_map() -> list[dict[str, str]]:
    """data/figures.csv: item, shows, notebook ('-' or '—' when not reproducible), how, synthetic, files, thesis, ours."""
    path = paths.data_file("figures.csv")
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))]
    for r in rows:
        for k in ("synthetic", "files", "thesis", "ours"):
            r[k] = r.get(k) or ""
    return rows


def _notebooks_of(cell: str) -> list[str]:
    return [n.strip() for n in cell.replace(";", ",").split(",") if n.strip() and n.strip() not in ("-", "—")]


def figure_files(row: dict[str, str]) -> list[tuple[str, str]]:
    """(notebook, path relative to reports/) for each file of a figure-map row.

    An entry is ``PATH`` in a row with one notebook, or ``NOTEBOOK:PATH``, where NOTEBOOK may also be
    another notebook that draws the item (the row's column lists the one FIGURES.md names); a bare PATH
    in a row of several notebooks, or in a row of none, is an InvalidParameter naming the row.
    """
    nbs = _notebooks_of(row["notebook"])
    out = []
    for entry in (e.strip() for e in row.get("files", "").split(";")):
        if not entry:
            continue
        nb, sep, rel = entry.partition(":")
        if not sep:
            nb, rel = (nbs[0] if len(nbs) == 1 else ""), entry
        if not nb.strip() or (not sep and nb not in nbs):
            raise InvalidParameter(
                f"data/figures.csv, {row['item']}: file {entry!r} needs one of the row's notebooks "
                f"({', '.join(nbs) or 'none'}) as NOTEBOOK:PATH"
            )
        out.append((nb.strip(), rel.strip()))
    return out


_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".svg", ".gif", ".webp")
MIN_IMAGE_PX = 100  # a figure narrower or lower than this is not a readable figure


def check_file(path: Path) -> tuple[str | None, str]:
    """(problem or None, short description) for a report file: what a reader would find behind the link.

    An image must open, be at least MIN_IMAGE_PX on each side and not be one flat colour; a CSV
    table needs a header and at least one row; a JSON file must parse to something non-empty;
    anything else must not be empty.
    """
    if not path.is_file():
        return "missing", ""
    size = path.stat().st_size
    suffix = path.suffix.lower()
    if size == 0:
        return "empty file", "0 bytes"
    if suffix in _IMAGE_SUFFIXES and suffix != ".svg":
        try:
            from PIL import Image

            with Image.open(path) as im:
                im.load()
                w, h = im.size
                extrema = im.convert("RGB").getextrema()
        except Exception as exc:  # noqa: BLE001 - any decoding error means "not an image"
            return f"not a readable image ({type(exc).__name__})", f"{size // 1024} KB"
        if w < MIN_IMAGE_PX or h < MIN_IMAGE_PX:
            return f"image only {w}×{h} px", f"{w}×{h} px"
        if all(lo == hi for lo, hi in extrema):
            return "blank image (one flat colour)", f"{w}×{h} px"
        return None, f"{w}×{h} px"
    if suffix == ".csv":
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                rows = [r for r in csv.reader(fh) if any(c.strip() for c in r)]
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            return f"unreadable table ({type(exc).__name__})", ""
        if len(rows) < 2:
            return "empty table (no rows under the header)", "0 rows"
        return None, f"{len(rows) - 1} row{'s' if len(rows) != 2 else ''}"
    if suffix == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            return f"unreadable JSON ({type(exc).__name__})", ""
        if not data:
            return "empty JSON", ""
        return None, f"{len(data)} entries" if isinstance(data, (dict, list)) else "1 value"
    return None, f"{size // 1024} KB"


def _lookup(out: Path, ref: str):
    """The value at ``FILE#KEY.KEY`` in a JSON file under ``out`` (None when it is not there)."""
    file, _, keys = ref.partition("#")
    try:
        value = json.loads((out / file).read_text(encoding="utf-8"))
        for k in filter(None, keys.split(".")):
            value = value[k]
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return None
    return value if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _parse_thesis(text: str) -> tuple[str, str, str] | None:
    """'punch force 42.95 N' -> ('punch force', '42.95', 'N'); a note after ';' is left out (:func:`_thesis_note`)."""
    import re

    m = re.match(r"^(.*?)\s*(-?\d+(?:\.\d+)?)\s*(.*)$", text.partition(";")[0].strip())
    return (m.group(1), m.group(2), m.group(3)) if m else None


def _thesis_note(text: str) -> str:
    """'tray torque 0.22 N m; the thesis truncates 0.228' -> 'the thesis truncates 0.228'."""
    return text.partition(";")[2].strip()


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:76rem;margin:2rem auto;padding:0 1rem;color:#222}
h1{font-size:1.6rem}h2{font-size:1.2rem;margin-top:2rem}table{border-collapse:collapse;width:100%;font-size:.92rem}
th,td{border-bottom:1px solid #ddd;padding:.35rem .5rem;text-align:left;vertical-align:top}th{background:#f4f6f4}
.ok{color:#1e7b34;font-weight:600}.failed,.bad{color:#b03a2e;font-weight:600}.missing{color:#888}
.nr{color:#777;font-style:italic}code{background:#f3f3f3;padding:0 .2rem}.meta{color:#666;font-size:.85em}
.syn{background:#b03a2e;color:#fff;border-radius:3px;padding:0 .3rem;font-size:.8em;font-weight:600}
.mode-smoke,.mode-quick{background:#f2c14e;color:#222;border-radius:3px;padding:0 .3rem;font-size:.8em}
.mode-thesis{background:#cfe8d5;color:#222;border-radius:3px;padding:0 .3rem;font-size:.8em}
.warn{background:#fff4d6;border-left:4px solid #f2c14e;padding:.5rem .8rem}ul.files{margin:.2rem 0;padding-left:1.1rem}
"""

_MODE_NOTE = {
    "smoke": "smoke mode: each notebook's smallest setting (a few frames, one training epoch, a small "
    "Monte Carlo, coarse renders, a few simulated runs), to show that every step runs; "
    "its figures and numbers are not the thesis's results",
    "quick": "quick mode: reduced settings that run in minutes on a CPU; closer to the thesis's "
    "results than smoke, but not its full setting",
    "thesis": "thesis mode: the thesis's full setting",
}


def _mode_badge(mode: str) -> str:
    return f'<span class="mode-{html.escape(mode)}" title="{html.escape(_MODE_NOTE.get(mode, mode))}">{html.escape(mode)}</span>'


def where_failed(s: dict) -> str:
    """Where a failed notebook stopped, from its status entry: 'at code cell N', or what is known instead."""
    if s.get("failed_cell"):
        return f"at code cell {s['failed_cell']}"
    if str(s.get("error") or "").startswith("HTML export failed"):
        return "after its cells ran, writing its HTML page"
    return "before its first code cell finished"


def write_index(out: Path, notebooks_dir: Path | None = None) -> Path:
    """Rewrite ``out/index.html`` from status.json, the notebooks present and the figure map."""
    status = _read_status(out)
    try:
        notebooks = list_notebooks(notebooks_dir)
    except DataNotFound:
        notebooks = []
    e = html.escape
    ran = {nb.stem: status[nb.stem] for nb in notebooks if nb.stem in status and (out / f"{nb.stem}.html").exists()}
    rows = []
    for nb in notebooks:
        s = ran.get(nb.stem)
        title, figures = notebook_meta(nb)
        if s:
            cls = "ok" if s["status"] == "ok" else "failed"
            state = "ok" if cls == "ok" else f"failed {where_failed(s)}: {e(s.get('error') or '')}"
            link = f'<a href="{e(nb.stem)}.html">{e(title)}</a> (<a href="{e(nb.stem)}.ipynb">ipynb</a>)'
            rows.append(
                f"<tr><td>{link}</td><td class={cls}>{state}</td><td>{s['seconds']:.0f} s</td>"
                f"<td>{_mode_badge(s['mode'])}</td><td>{e(', '.join(figures))}</td><td>{e(s.get('finished_utc', ''))}</td></tr>"
            )
        else:
            rows.append(
                f"<tr><td>{e(title)} <code>{e(nb.stem)}</code></td><td class=missing>not run yet</td>"
                f"<td></td><td></td><td>{e(', '.join(figures))}</td><td></td></tr>"
            )
    fig_rows = []
    n_problems = 0
    for r in load_figure_map():
        nbs = _notebooks_of(r["notebook"])
        syn = r.get("synthetic", "").strip()
        if syn == "yes":
            label = ' <span class=syn title="regenerated on synthetic scenes with known truth">synthetic</span>'
        elif syn.startswith("part"):
            label = f' <span class=syn>partly synthetic</span> <span class=meta>({e(syn.partition(":")[2].strip())})</span>'
        else:
            label = ""
        if not nbs:
            where = f'<span class=nr>{e(r["how"])}</span>'
        else:
            links = []
            for n in nbs:
                s = ran.get(n)
                if s is None:
                    links.append(f"<code>{e(n)}</code> <span class=missing>(not run yet)</span>")
                    continue
                state = "" if s["status"] == "ok" else f" <span class=bad>(failed {where_failed(s)})</span>"
                links.append(f'<a href="{e(n)}.html">{e(n)}</a> {_mode_badge(s["mode"])}{state}')
            where = ", ".join(links) + f" — {e(r['how'])}{label}"
            items = []
            for n, rel in figure_files(r):
                s = ran.get(n)
                if s is None:
                    items.append(f"<li><code>{e(rel)}</code> <span class=missing>({e(n)} not run yet)</span></li>")
                    continue
                problem, desc = check_file(out / rel)
                if problem is None and s.get("started_unix") and (out / rel).stat().st_mtime < s["started_unix"] - 1:
                    problem = f"stale: left by an earlier run, not written by the last run of {n}"
                if problem == "missing":
                    items.append(f"<li><code>{e(rel)}</code> <span class=bad>missing: {e(n)} did not write it</span></li>")
                else:
                    note = f" <span class=bad>{e(problem)}</span>" if problem else ""
                    items.append(
                        f'<li><a href="{e(rel)}">{e(rel)}</a> <span class=meta>{e(desc)}, by {e(n)}, '
                        f'{e(s["mode"])} mode</span>{note}</li>'
                    )
                n_problems += problem is not None
            if items:
                where += f"<ul class=files>{''.join(items)}</ul>"
            thesis = _parse_thesis(r["thesis"]) if r["thesis"] else None
            if thesis:
                what, value, unit = thesis
                ours = _lookup(out, r["ours"]) if r["ours"] else None
                digits = len(value.partition(".")[2]) + 1
                ours_txt = f"{ours:.{digits}f} {unit}" if ours is not None else "not computed yet"
                note = _thesis_note(r["thesis"])
                where += (f"<div class=compare>{e(what)}: thesis <b>{e(value)} {e(unit)}</b>, "
                          f"leafkit <b>{e(ours_txt)}</b>{f' <span class=meta>({e(note)})</span>' if note else ''}</div>")
        fig_rows.append(f"<tr><td>{e(r['item'])}</td><td>{e(r['shows'])}</td><td>{where}</td></tr>")
    n_ok = sum(1 for s in ran.values() if s.get("status") == "ok")
    modes = sorted({s["mode"] for s in ran.values()}, key=lambda m: MODES.index(m) if m in MODES else 9)
    notes = ""
    for m in modes:
        if m == "thesis":
            continue
        names = [n for n, s in ran.items() if s["mode"] == m]
        who = f"all {len(names)} notebooks" if len(names) == len(notebooks) else ", ".join(names)
        notes += f"<p class=warn><b>{e(m)}</b>: {e(who)} ran in {e(_MODE_NOTE.get(m, m + ' mode'))}.</p>"
    if n_problems:
        notes += f"<p class=warn><b>{n_problems}</b> report file(s) below are missing, empty or stale (marked in red).</p>"
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>leafkit reproduction report</title>
<style>{_CSS}</style></head><body>
<h1>leafkit: reproduction of “The mechanical and algorithmic design of in-field robotic leaf sampling device”</h1>
<p>{n_ok} of {len(notebooks)} notebooks ran successfully. Each report is the executed notebook.
Figures marked <span class=syn>synthetic</span> were regenerated on synthetic scenes with known truth: the thesis's own
images and point clouds are not public. Generated on {e(time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime()))}.</p>
{notes}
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
